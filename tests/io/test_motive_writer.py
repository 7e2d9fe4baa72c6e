"""The Motive 1.23 writer: byte layout checked with the csv module against real exports."""

import csv
from pathlib import Path

import numpy as np
import pytest

from phshape.io.motive_writer import (
    MARKER_COLUMNS,
    RIGID_BODY_COLUMNS,
    RIGID_BODY_MARKER_COLUMNS,
    MotiveEntity,
    motive_capture,
    write_motive_csv,
)

SAMPLES = Path(__file__).with_name("data")
SAMPLE_121 = SAMPLES / "cmuphyscomp_hmv-s16_sample_optitrack_take.csv"


def small_take(tmp_path, n=5):
    rng = np.random.default_rng(3)
    rb = np.column_stack([np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)), rng.normal(size=(n, 3)),
                          np.full(n, 0.00012)])
    rb[2] = np.nan
    rbm = np.column_stack([rng.normal(size=(n, 3)), np.ones(n)])
    mk = rng.normal(size=(n, 3))
    mk[[1, 3]] = np.nan
    ents = [
        MotiveEntity("Rigid Body", "Tip", "38A5CB7D59611EAF17AD399EC4068AA0", RIGID_BODY_COLUMNS, rb),
        MotiveEntity("Rigid Body Marker", "Tip:Marker1", "38A5CB7D59611EAF17AD399EC4068AA0",
                     RIGID_BODY_MARKER_COLUMNS, rbm),
        MotiveEntity("Marker", "Tip:Marker1", "CCF60", MARKER_COLUMNS, mk),
    ]
    path = write_motive_csv(motive_capture(np.arange(10, 10 + n), ents, take_name="T 1"),
                            tmp_path / "take.csv", line_end="\r\n")
    return path, ents


def rows_of(path):
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.reader(fh))


def test_header_block_is_motive_1_23(tmp_path):
    path, _ = small_take(tmp_path)
    rows = rows_of(path)
    meta = dict(zip(rows[0][::2], rows[0][1::2], strict=True))
    assert meta["Format Version"] == "1.23"
    assert meta["Take Notes"] == ""
    assert meta["Rotation Type"] == "Quaternion"
    assert meta["Length Units"] == "Meters"
    assert meta["Coordinate Space"] == "Global"
    assert meta["Export Frame Rate"] == "120.000000"
    assert meta["Total Exported Frames"] == "5"
    assert rows[0][:2] == ["Format Version", "1.23"]
    assert rows[1] == []  # truly empty line 2
    assert [r[:2] for r in rows[2:7]] == [["", "Type"], ["", "Name"], ["", "ID"], ["", ""],
                                          ["Frame", "Time (Seconds)"]]
    width = {len(r) for r in rows[2:]}
    assert width == {2 + 8 + 4 + 3}
    assert rows[5][2:] == ["Rotation"] * 4 + ["Position"] * 3 + ["Mean Marker Error"] + \
        ["Position"] * 3 + ["Marker Quality"] + ["Position"] * 3
    assert rows[6][2:] == list("XYZW") + list("XYZ") + [""] + list("XYZ") + [""] + list("XYZ")
    # Rigid body and its markers share the ID; the measured marker has its own.
    assert set(rows[4][2:14]) == {"38A5CB7D59611EAF17AD399EC4068AA0"} and rows[4][14] == "CCF60"
    assert path.read_bytes().count(b"\r\n") == len(rows)  # CRLF everywhere


def test_data_rows_times_and_blank_entities(tmp_path):
    path, ents = small_take(tmp_path)
    rows = rows_of(path)[7:]
    assert [r[0] for r in rows] == ["10", "11", "12", "13", "14"]
    assert [r[1] for r in rows] == [f"{f / 120:.6f}" for f in range(10, 15)]
    assert rows[2][2:10] == [""] * 8  # whole rigid body blank together
    assert rows[1][14:17] == [""] * 3 and rows[3][14:17] == [""] * 3
    assert all(c != "" for c in rows[0][2:])
    vals = np.array([[float(c) for c in r[10:14]] for r in rows])
    np.testing.assert_allclose(vals, ents[1].values, atol=5e-7)
    assert rows[0][9] == "0.000120"


def test_layout_matches_a_real_export_apart_from_version_differences(tmp_path):
    """Same row roles and per-entity column patterns as the real 1.21 export (OPTITRACK.md 1.2)."""
    real = rows_of(SAMPLE_121)
    ours = rows_of(small_take(tmp_path)[0])
    assert real[1] == ours[1] == []
    assert real[6][0] == ours[6][0] == "Frame"
    # Rigid body block: Rotation x4 (X,Y,Z,W), Position x3, one quality column with empty axis.
    assert real[5][2:10] == ours[5][2:9] + ["Error Per Marker"]  # 1.21 name; 1.23: Mean Marker Error
    assert real[6][2:10] == ours[6][2:10]
    # Rigid body marker block: Position x3 + Marker Quality.
    assert real[5][10:14] == ours[5][10:14] and real[6][10:14] == ours[6][10:14]
    assert real[2][10] == ours[2][10] == "Rigid Body Marker"
    # Metadata keys of the real file are a subset of ours, in the same order.
    real_keys = real[0][::2]
    our_keys = ours[0][::2]
    assert [k for k in our_keys if k in real_keys] == real_keys


def test_bad_shapes_and_cells_are_rejected(tmp_path):
    bad = MotiveEntity("Marker", "M", "1", MARKER_COLUMNS, np.zeros((4, 3)))
    with pytest.raises(ValueError, match="shape"):
        write_motive_csv(motive_capture(np.arange(5), [bad]), tmp_path / "a.csv")
    comma = MotiveEntity("Marker", "M,1", "1", MARKER_COLUMNS, np.zeros((5, 3)))
    with pytest.raises(ValueError, match="comma"):
        write_motive_csv(motive_capture(np.arange(5), [comma]), tmp_path / "a.csv")
    assert list(tmp_path.iterdir()) == []  # nothing half-written

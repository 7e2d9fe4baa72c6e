"""Fingerprints of the two real Motive exports, and the lossless CSV -> Parquet -> memory trip."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from support.motive_text import V124, write

from phshape.errors import CaptureFormatError
from phshape.io import read_take, write_take_parquet
from phshape.io.parquet import flat_name
from phshape.take.capture import ColumnKey

DATA = Path(__file__).parent / "data"
CMU = DATA / "cmuphyscomp_hmv-s16_sample_optitrack_take.csv"
RBM = DATA / "phausamann_rigid-body-motion_optitrack.csv"


def test_cmuphyscomp_121_fingerprint():
    cap = read_take(CMU)
    assert cap.format_version == "1.21"
    assert cap.take_name == "Take 2016-01-05 03.49.50 PM"
    assert cap.n_frames == 250 and cap.frame[0] == 0 and cap.frame[-1] == 249
    assert cap.frame_gaps() == []
    assert cap.data.shape == (250, 47)
    assert int(np.isnan(cap.data).sum()) == 2250  # 3 never-tracked unlabelled markers x 250 x 3
    assert cap.length_units == "m" and cap.rotation_type == "Quaternion"
    assert cap.names("Rigid Body") == ["Rigid Body 1"]
    assert cap.names("Rigid Body Marker") == ["Rigid Body 1_1", "Rigid Body 1_2", "Rigid Body 1_3"]
    assert len(cap.names("Marker")) == 9
    assert cap.columns[7] == ColumnKey("Rigid Body", "Rigid Body 1", "Error Per Marker", "",
                                       "CF5107FCB3ED11E565670A50E6808782")
    for name in ("Unlabeled:105", "Unlabeled:106", "Unlabeled:107"):
        assert cap.missing_fraction("Marker", name) == 1.0
    assert cap.missing_fraction("Marker", "Rigid Body 1:Marker1") == 0.0
    np.testing.assert_array_equal(cap.data[0, :8],
                                  [3.5e-05, 1.6e-05, -3e-05, -1.0, 0.060002, 0.01915, 0.076611, 4e-06])
    np.testing.assert_allclose(cap.position("Rigid Body", "Rigid Body 1")[0],
                               [60.002, 19.15, 76.611])
    assert cap.time[1] == 0.008333 and cap.time[-1] == 2.075
    q = cap.quaternion("Rigid Body", "Rigid Body 1")
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    assert np.all(np.einsum("ij,ij->i", q[1:], q[:-1]) > 0)  # sign-continuous


@pytest.mark.parametrize("path", [CMU, RBM], ids=["1.21", "1.22"])
def test_real_files_use_the_vectorised_engine(path):
    assert read_take(path).extra["engine"] == "pyarrow"


def test_export_rate_below_capture_rate_gives_time_from_export_rate():
    from phshape.take.poses import frame_time

    cap = read_take(RBM)
    time, recomputed = frame_time(cap)
    assert recomputed
    np.testing.assert_array_equal(time, cap.frame / 60.0)
    assert np.max(np.abs(time - cap.time)) < 1e-6 < np.max(np.abs(cap.frame / 240.0 - cap.time))


def test_rigid_body_motion_122_fingerprint():
    cap = read_take(RBM)
    assert cap.format_version == "1.22"
    assert cap.n_frames == 227 and cap.frame[0] == 0 and cap.frame[-1] == 226
    assert cap.capture_frame_rate == 240.0 and cap.export_frame_rate == 60.0
    assert cap.metadata["Total Frames in Take"] == "904"
    assert cap.data.shape == (227, 45)
    assert int(np.isnan(cap.data).sum()) == 756
    assert cap.length_units is None  # no Length Units key: nothing is guessed
    assert cap.rotation_type == "XYZ" and cap.extra["rotation_type_assumed"] is True
    assert cap.names("Rigid Body") == ["RigidBody 01", "RigidBody 02"]
    assert round(cap.missing_fraction("Marker", "Unlabeled 30388"), 4) == 0.348
    assert round(cap.missing_fraction("Marker", "Unlabeled 30390"), 4) == 0.7621
    np.testing.assert_array_equal(cap.data[0, :6],
                                  [-5.911591, 29.923708, 2.317891, -10.650912, 155.687256,
                                   -27.749178])
    np.testing.assert_array_equal(cap.data[-1, -3:], [6.944162, 167.005188, -21.591803])
    assert cap.time[-1] == 3.766667
    assert set(cap.metadata) == {"Format Version", "Take Name", "Capture Frame Rate",
                                 "Export Frame Rate", "Capture Start Time",
                                 "Total Frames in Take", "Total Exported Frames"}


@pytest.mark.parametrize("path", [CMU, RBM], ids=["1.21", "1.22"])
def test_csv_parquet_round_trip_is_lossless(tmp_path, path):
    cap = read_take(path)
    out = write_take_parquet(cap, tmp_path / "take.parquet")
    back = read_take(out)
    assert back.columns == cap.columns
    assert back.metadata == cap.metadata
    assert list(back.metadata) == list(cap.metadata)
    assert back.length_units == cap.length_units
    assert back.rotation_type == cap.rotation_type
    assert back.frame.dtype == np.int64
    np.testing.assert_array_equal(back.frame, cap.frame)
    assert np.array_equal(back.time.view(np.uint64), cap.time.view(np.uint64))
    np.testing.assert_array_equal(np.isnan(back.data), np.isnan(cap.data))
    assert np.array_equal(back.data.view(np.uint64), cap.data.view(np.uint64))  # bit-equal


def test_parquet_schema_is_self_describing(tmp_path):
    import pyarrow.parquet as pq

    cap = read_take(CMU)
    out = write_take_parquet(cap, tmp_path / "t.parquet")
    table = pq.read_table(out)
    assert table.column_names[:2] == ["frame", "time"]
    assert table.column_names[2] == "Rigid Body|Rigid Body 1|Rotation|X"
    assert "Rigid Body|Rigid Body 1|Error Per Marker|" in table.column_names
    meta = {k.decode(): v.decode() for k, v in table.schema.metadata.items()}
    assert meta["phshape.schema"] == "phshape.capture"
    assert meta["phshape.schema_version"] == "1"
    assert json.loads(meta["phshape.motive"])[0] == ["Format Version", "1.21"]
    cols = json.loads(meta["phshape.columns"])
    assert [flat_name(ColumnKey(*c)) for c in cols] == table.column_names[2:]


def test_parquet_detected_by_content_and_atomic(tmp_path):
    cap = read_take(RBM)
    odd = tmp_path / "looks_like.csv"
    write_take_parquet(cap, odd)
    assert read_take(odd).extra["reader"] == "phshape-parquet"
    assert [p.name for p in tmp_path.iterdir()] == ["looks_like.csv"]  # no temp file left


def test_foreign_parquet_rejected(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    p = tmp_path / "other.parquet"
    pq.write_table(pa.table({"a": [1.0]}), p)
    with pytest.raises(CaptureFormatError, match="without phshape metadata"):
        read_take(p)
    t = pa.table({"frame": [0], "time": [0.0]}).replace_schema_metadata(
        {"phshape.schema": "phshape.capture", "phshape.schema_version": "2",
         "phshape.columns": "[]"})
    pq.write_table(t, p)
    with pytest.raises(CaptureFormatError, match="schema version '2'"):
        read_take(p)


def test_timecode_survives_parquet(tmp_path):
    cap = read_take(write(tmp_path, V124))
    back = read_take(write_take_parquet(cap, tmp_path / "t.parquet"))
    assert list(back.timecode) == list(cap.timecode)
    np.testing.assert_array_equal(back.data, cap.data)

"""Poses computed block by block during the read (PoseStream) equal compute_poses on the whole take."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from support.takes import DATA, cut_take

from phshape.errors import CaptureFormatError, ConfigError, InputError
from phshape.io import motive, read_take
from phshape.pipeline.common import load_take, read_lengths
from phshape.take.config import load_config
from phshape.take.poses import PoseStream, compute_poses, config_entities, streams_poses

FIELDS = ("frame", "time", "time_file", "base", "base_tangent", "tip", "tip_tangent", "tip_x",
          "valid", "reason", "world_to_base", "lengths_total", "lengths_section1")


def assert_same_poses(a, b) -> None:
    """Every array of two Poses bit for bit (NaN where NaN), and the same dicts and flags."""
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert x.dtype == y.dtype, name
            np.testing.assert_array_equal(x, y, err_msg=name)
    assert a.level_names == b.level_names
    for key in ("levels", "level_missing", "fit_error_mm", "offsets_mm"):
        da, db = getattr(a, key), getattr(b, key)
        assert list(da) == list(db), key
        for k in da:
            np.testing.assert_array_equal(da[k], db[k], err_msg=f"{key}[{k}]")
    assert (a.time_recomputed, a.up_axis, a.source, a.reference_residual_mm) == (
        b.time_recomputed, b.up_axis, b.source, b.reference_residual_mm)


def _config(folder: Path, text_edit=None) -> Path:
    path = folder / "config.toml"
    if text_edit is not None:
        path.write_text(text_edit(path.read_text()))
    return path


def _marker_ends(text: str) -> str:
    """Base and tip from three of their markers (the ``markers`` source), not the rigid bodies."""
    for end, body in (("base", "Base"), ("tip", "Tip")):
        names = ", ".join(f'"{body}:Marker{i}"' for i in (1, 2, 3))
        text = re.sub(rf'\[{end}\]\nrigid_body = "{body}"\ntangent_axis = "\+z"\nx_axis = "\+x"\n',
                      f'[{end}]\nmarkers = [{names}]\n', text)
    assert "markers = [\"Base:Marker1\"" in text
    return text


def _cluster_tip(text: str) -> str:
    """The tip as a marker cluster with a given layout (any layout: the test compares reads)."""
    layout = "[[0.0, 0.0, 0.0], [30.0, 0.0, 0.0], [0.0, 30.0, 0.0], [0.0, 0.0, 30.0]]"
    names = ", ".join(f'"Tip:Marker{i}"' for i in (1, 2, 3, 4))
    out = re.sub(r'\[tip\]\nrigid_body = "Tip"\n',
                 f'[tip]\ncluster = [{names}]\ncluster_layout_mm = {layout}\n', text)
    assert "cluster =" in out
    return out


@pytest.fixture(scope="module")
def take(tmp_path_factory) -> Path:
    """The workspace take's first 300 frames; some without a tip pose."""
    folder = cut_take(DATA / "cbha_workspace", tmp_path_factory.mktemp("stream"), 300,
                      blank_tip_rows=(0, 17, 18, 150, 299))
    return folder / "take.csv"


@pytest.mark.parametrize("edit", [None, _marker_ends, _cluster_tip], ids=["rigid", "markers",
                                                                            "cluster"])
def test_streamed_poses_equal_the_whole_take(take, tmp_path, monkeypatch, edit):
    monkeypatch.setattr(motive, "_BLOCK", 2048)      # about 4 rows per block: 80 blocks
    folder = cut_take(take.parent, tmp_path / "t", 300)
    cfg = load_config(_config(folder, edit))
    assert streams_poses(cfg)
    got = load_take(folder / "take.csv", cfg)
    assert got.capture.extra["streamed"] and got.capture.data.shape == (300, 0)
    want = compute_poses(read_take(folder / "take.csv"), cfg, read_lengths(cfg))
    assert want.valid.sum() > 250
    assert_same_poses(got.poses, want)


def test_blocks_of_any_size_give_the_same_poses(take):
    cfg = load_config(take.parent / "config.toml")
    cap = read_take(take)
    want = compute_poses(cap, cfg, read_lengths(cfg))
    assert not want.valid[[0, 17, 18, 150, 299]].any()
    stream = PoseStream(cfg)
    assert stream.accepts(cap)
    edges = [0, 1, 2, 4, 7, 64, 65, 200, 299, 300]     # blocks of 1, 2, 3, 57, 1, ... rows
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        stream.add(cap.__class__(source=cap.source, metadata=cap.metadata, frame=cap.frame[a:b],
                                 time=cap.time[a:b], columns=cap.columns, data=cap.data[a:b],
                                 length_units=cap.length_units,
                                 rotation_type=cap.rotation_type))
    assert_same_poses(stream.finish(cap, read_lengths(cfg)), want)


def test_whole_take_estimates_are_not_streamed(take, tmp_path):
    """[reference] offsets and cluster layouts from frames need the whole take: not streamed,
    but still only the needed columns, and the same poses."""
    folder = cut_take(take.parent, tmp_path / "t", 300)
    cfg = load_config(_config(folder, lambda t: t + "\n[reference]\nframes = [0, 40]\n"
                                                  "estimate = [\"tip\"]\n"))
    assert not streams_poses(cfg)
    with pytest.raises(ConfigError):
        PoseStream(cfg)
    got = load_take(folder / "take.csv", cfg)
    assert not got.capture.extra["streamed"]
    assert {k.entity for k in got.capture.columns} == config_entities(cfg)
    assert_same_poses(got.poses, compute_poses(read_take(folder / "take.csv"), cfg,
                                               read_lengths(cfg)))


def test_a_missing_entity_is_the_same_error(take, tmp_path):
    folder = cut_take(take.parent, tmp_path / "t", 50)
    cfg = load_config(_config(folder, lambda t: t.replace('rigid_body = "Tip"',
                                                          'rigid_body = "Tip2"')))
    with pytest.raises(InputError) as whole:
        compute_poses(read_take(folder / "take.csv"), cfg, read_lengths(cfg))
    with pytest.raises(InputError) as streamed:
        load_take(folder / "take.csv", cfg)
    assert str(streamed.value) == str(whole.value)
    assert "the take has: Base, Tip" in str(whole.value)


def test_unknown_unit_is_not_streamed_and_is_the_same_error(take, tmp_path):
    folder = cut_take(take.parent, tmp_path / "t", 50)
    csv = folder / "take.csv"
    csv.write_text(csv.read_text().replace(",Length Units,Meters", "", 1))
    cfg = load_config(folder / "config.toml")
    with pytest.raises(ConfigError) as whole:
        compute_poses(read_take(csv), cfg, read_lengths(cfg))
    with pytest.raises(ConfigError) as streamed:
        load_take(csv, cfg)
    assert str(streamed.value) == str(whole.value)
    assert "length unit" in str(whole.value)


def test_bad_cell_in_a_column_the_config_does_not_read(take, tmp_path, monkeypatch):
    """Every cell is still checked: the error names its line and column, as a whole read does."""
    monkeypatch.setattr(motive, "_BLOCK", 4096)
    folder = cut_take(take.parent, tmp_path / "t", 200)
    csv = folder / "take.csv"
    lines = csv.read_text().split("\n")
    row = next(i for i, s in enumerate(lines) if s.startswith("Frame,")) + 151
    cells = lines[row].split(",")
    cells[-1] = "0.12x"          # the last column: a marker no pose reads
    lines[row] = ",".join(cells)
    csv.write_text("\n".join(lines))
    cfg = load_config(folder / "config.toml")
    assert ("Marker", "CBHA:tip_t3") not in config_entities(cfg)
    with pytest.raises(CaptureFormatError) as err:
        load_take(csv, cfg)
    assert (err.value.line, err.value.column) == (row + 1, len(cells))

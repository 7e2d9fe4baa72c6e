"""Values no arm can have (issue 22 item 6): missing samples in the poses, errors in the config.

Positions beyond ``POSITION_BOUND_FACTOR`` (1e4) x the configured arm length, and non-finite
cells, are missing samples with one warning (counted), whole take or streamed; config lengths,
radii and offsets that are not finite, not positive or beyond 1e5 mm are config errors naming
the key.
"""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest
from support.takes import DATA, cut_take

from phshape.errors import ConfigError
from phshape.io import motive, read_take
from phshape.pipeline.common import load_take, read_lengths
from phshape.pipeline.run import collect
from phshape.take.config import config_from_dict, load_config
from phshape.take.poses import POSITION_BOUND_FACTOR, compute_poses


class _Seen:
    """The warnings logged since the fixture began (or the last ``clear``), caught as a run
    catches them (:func:`phshape.pipeline.run.collect`)."""

    def __init__(self, caught) -> None:
        self.caught, self.skip = caught, 0

    def __iter__(self):
        return iter(self.caught.messages()[self.skip:])

    def clear(self) -> None:
        self.skip = len(self.caught.messages())


@pytest.fixture()
def sink():
    with collect() as caught:
        yield _Seen(caught)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return cut_take(DATA / "cbha_trajectory", tmp_path_factory.mktemp("absurd") / "t", 40)


def _base_cols(cap):
    return [cap.column_index("Rigid Body", "Base", "Position", a) for a in "XYZ"]


@pytest.mark.parametrize("value", [1e300, np.inf, -np.inf, "bound"])
def test_absurd_base_positions_are_missing_samples_with_one_warning(folder, sink, value):
    cfg = load_config(folder / "config.toml")
    cap = read_take(folder / "take.csv")
    clean = compute_poses(cap, cfg, read_lengths(cfg))
    sink.clear()
    data = cap.data.copy()
    bound_m = POSITION_BOUND_FACTOR * cfg.robot.nominal_length_mm / 1000.0  # the take is in m
    v = bound_m * 1.001 if value == "bound" else value
    data[5:10, _base_cols(cap)[0]] = v
    poses = compute_poses(replace(cap, data=data), cfg, read_lengths(cfg))
    assert poses.valid[:5].all() and not poses.valid[5:10].any() and poses.valid[10:].all()
    np.testing.assert_array_equal(poses.tip[10:], clean.tip[10:])
    assert np.isnan(poses.world_to_base[5:10]).all()
    beyond = [w for w in sink if "beyond" in w]
    assert beyond == [f"{cap.source}: 5 samples (an entity in one frame) with a coordinate "
                      f"beyond {POSITION_BOUND_FACTOR * cfg.robot.nominal_length_mm:.4g} mm "
                      "(1e4 x the arm's configured length) or not finite are read as missing"]
    assert any("5 of 40 frames have no base/tip pose" in w for w in sink)


def test_a_position_just_inside_the_bound_is_kept(folder, sink):
    cfg = load_config(folder / "config.toml")
    cap = read_take(folder / "take.csv")
    data = cap.data.copy()
    data[3, _base_cols(cap)[1]] = POSITION_BOUND_FACTOR * cfg.robot.nominal_length_mm / 1000 * 0.99
    poses = compute_poses(replace(cap, data=data), cfg, read_lengths(cfg))
    assert poses.valid[3] and not any("beyond" in w for w in sink)


def test_a_streamed_take_warns_once_with_the_total(folder, tmp_path, monkeypatch, sink):
    monkeypatch.setattr(motive, "_BLOCK", 2048)      # a few rows per block
    t = cut_take(folder, tmp_path / "s", 40)
    lines = (t / "take.csv").read_text().splitlines(keepends=True)
    k = next(i for i, ln in enumerate(lines) if ln.startswith("Frame,")) + 1
    for r in (3, 20, 33):                             # three different blocks
        cells = lines[k + r].rstrip("\r\n").split(",")
        cells[6] = "1e300"                            # Base Position X
        lines[k + r] = ",".join(cells) + "\r\n"
    (t / "take.csv").write_text("".join(lines))
    cfg = load_config(t / "config.toml")
    got = load_take(t / "take.csv", cfg)
    assert got.capture.extra["streamed"]
    assert got.poses.n_invalid == 3 and not got.poses.valid[[3, 20, 33]].any()
    assert [w for w in sink if "beyond" in w] == [
        f"{t / 'take.csv'}: 3 samples (an entity in one frame) with a coordinate beyond "
        f"{POSITION_BOUND_FACTOR * cfg.robot.nominal_length_mm:.4g} mm (1e4 x the arm's "
        "configured length) or not finite are read as missing"]
    whole = compute_poses(read_take(t / "take.csv"), cfg, read_lengths(cfg))  # not streamed
    np.testing.assert_array_equal(got.poses.valid, whole.valid)
    np.testing.assert_array_equal(got.poses.tip, whole.tip)


def test_without_a_sink_the_warnings_are_logged(folder, caplog):
    cfg = load_config(folder / "config.toml")
    cap = read_take(folder / "take.csv")
    data = cap.data.copy()
    data[0, _base_cols(cap)[2]] = np.inf
    with caplog.at_level("WARNING", logger="phshape.take.poses"):
        compute_poses(replace(cap, data=data), cfg, read_lengths(cfg))
    assert any("1 sample (an entity in one frame)" in r.getMessage() for r in caplog.records)


BASE = {
    "robot": {"name": "R", "sections": 2, "section_lengths_mm": [140, 120],
              "tube_radius_mm": [28, 18]},
    "base": {"rigid_body": "Base"},
    "tip": {"rigid_body": "Tip"},
}


def _with(path: tuple, value) -> dict:
    d = copy.deepcopy(BASE)
    t = d
    for k in path[:-1]:
        t = t.setdefault(k, {})
    t[path[-1]] = value
    return d


@pytest.mark.parametrize(("path", "value", "match"), [
    (("robot", "section_lengths_mm"), [1e308, 1e308], r"\[robot\] section_lengths_mm: must be "
     r"at most 100000 mm"),
    (("robot", "section_lengths_mm"), [2e5, 120], r"\[robot\] section_lengths_mm: must be at most"),
    (("robot", "section_lengths_mm"), [-140, 120], r"\[robot\] section_lengths_mm: must be "
     r"positive"),
    (("robot", "section_lengths_mm"), [0, 120], r"\[robot\] section_lengths_mm: must be positive"),
    (("robot", "section_lengths_mm"), [float("nan"), 120], r"\[robot\] section_lengths_mm: must "
     r"be finite"),
    (("robot", "tube_radius_mm"), [300, 18], r"\[robot\] tube_radius_mm: section 1's radius "
     r"\d+(\.\d+)? mm is larger than its length 140 mm"),
    (("robot", "tube_radius_mm"), [[28, 28], [18, 150]], r"\[robot\] tube_radius_mm: section 2's "
     r"radius 150 mm is larger than its length 120 mm"),
    (("robot", "tube_radius_mm"), [float("nan"), 18], r"\[robot\] tube_radius_mm: must be finite"),
    (("base", "offset_mm"), [0, 0, 1e300], r"\[base\] offset_mm: must be at most"),
])
def test_absurd_config_values_are_errors_naming_the_key(path, value, match):
    with pytest.raises(ConfigError, match=match):
        config_from_dict(_with(path, value))


def test_the_bound_does_not_refuse_real_arms():
    cfg = config_from_dict(_with(("robot", "section_lengths_mm"), [1e5, 5e4]))
    assert cfg.robot.nominal_length_mm == 1.5e5

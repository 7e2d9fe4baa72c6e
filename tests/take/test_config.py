"""phshape.take.config: the reference config loads; bad configs fail with a useful message."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest

from phshape.errors import ConfigError
from phshape.take.config import axis_vector, config_from_dict, load_config

ROOT = Path(__file__).parents[2]


def test_reference_config_loads():
    cfg = load_config(ROOT / "configs" / "cbha.toml")
    assert cfg.path == (ROOT / "configs" / "cbha.toml").resolve()
    assert cfg.capture.length_units == "auto" and cfg.capture.up_axis == "y"
    assert cfg.robot.name == "CBHA" and cfg.robot.sections == 2
    assert cfg.robot.section_lengths_mm == (140.0, 120.0)
    assert cfg.robot.nominal_length_mm == 260.0
    assert cfg.robot.tube_radius_mm == (28.0, 18.0)
    assert cfg.robot.tube_angles_deg == (90.0, 210.0, 330.0)
    assert cfg.base.source == "rigid_body" and cfg.base.rigid_body == "Base"
    assert cfg.tip.tangent_axis == "+z" and cfg.tip.offset_mm == (0.0, 0.0, 0.0)
    assert [lv.name for lv in cfg.levels] == ["mid1", "junction", "mid2"]
    assert cfg.junction_level == "junction"
    assert cfg.levels[1].markers == ("CBHA:junction_t1", "CBHA:junction_t2", "CBHA:junction_t3")
    assert cfg.lengths is None and cfg.reference is None


BASE = {
    "robot": {"name": "R", "sections": 2, "section_lengths_mm": [140, 120],
              "tube_radius_mm": [28, 18]},
    "base": {"rigid_body": "Base"},
    "tip": {"rigid_body": "Tip"},
}


def with_(**changes):
    data = copy.deepcopy(BASE)
    for dotted, value in changes.items():
        section, _, key = dotted.partition("__")
        if key:
            data.setdefault(section, {})[key] = value
        else:
            data[section] = value
    return data


def test_defaults_and_no_junction():
    cfg = config_from_dict(BASE)
    assert cfg.junction_level is None and cfg.levels == ()
    assert cfg.base.tangent_axis == "+z" and cfg.base.x_axis == "+x"
    assert cfg.robot.tube_angles_deg == (90.0, 210.0, 330.0)


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (with_(robot__colour="red"), r"\[robot\]: unknown key\(s\) 'colour'; valid keys: name, "
                                     r"sections, section_lengths_mm"),
        (with_(camera={}), r"top level: unknown key\(s\) 'camera'; valid keys: capture, robot"),
        (with_(capture={"length_units": "inch"}), r"length_units: must be one of 'auto', 'm'"),
        (with_(capture={"up_axis": "x"}), "up_axis"),
        (with_(robot__section_lengths_mm=[140]), "must have 2 values, got 1"),
        (with_(robot__section_lengths_mm=[140, -1]), "must be positive"),
        (with_(robot__tube_radius_mm=[28]), "tube_radius_mm: must have 2 values"),
        (with_(robot__sections=0), "positive integer"),
        ({"robot": BASE["robot"], "base": BASE["base"]}, r"\[tip\]: section is required"),
        (with_(base={"rigid_body": "B", "markers": ["a", "b", "c"]}), "exactly one source"),
        (with_(base={}), "exactly one source"),
        (with_(base={"rigid_body": "B", "tangent_axis": "+w"}), "tangent_axis"),
        (with_(base={"rigid_body": "B", "x_axis": "-z"}), "parallel to tangent_axis"),
        (with_(base={"markers": ["a", "b"]}), "must list 3 names"),
        (with_(base={"markers": ["a", "a", "b"]}), "repeats a name"),
        (with_(base={"markers": ["a", "b", "c"], "tangent_axis": "+z"}), "do not apply"),
        (with_(base={"position_mm": [0, 0, 0], "tangent": [0, 0, 1]}), "also needs x"),
        (with_(base={"position_mm": [0, 0, 0], "tangent": [0, 0, 1], "x": [0, 0, 2]}),
         "not parallel"),
        (with_(levels=[{"name": "a", "markers": ["x", "y", "z"], "rol": "junction"}]),
         "unknown key"),
        (with_(levels=[{"name": "a", "markers": ["x", "y", "z"], "role": "middle"}]), "role"),
        (with_(levels=[{"name": "a"}]), "exactly one of markers"),
        (with_(levels=[{"markers": ["x", "y", "z"]}]), "needs a name"),
        (with_(levels=[{"name": "a", "rigid_body": "A"}, {"name": "a", "rigid_body": "B"}]),
         "unique"),
        (with_(levels=[{"name": "a", "rigid_body": "A", "role": "junction"},
                       {"name": "b", "rigid_body": "B", "role": "junction"}]), "at most one"),
        (with_(lengths={"file": "l.csv"}), r"\[lengths\]: total is required"),
        (with_(reference={"frame": 1, "frames": [1, 2]}), "exactly one of frame"),
        (with_(reference={"frames": [5, 2]}), "first <= last"),
        (with_(reference={"frame": 1, "estimate": ["middle"]}), "estimate"),
        (with_(base={"markers": ["a", "b", "c"]}, reference={"frame": 1, "estimate": ["base"]}),
         "rigid_body source only"),
        (with_(take={"mass_g": -5}), "mass_g"),
    ],
)
def test_invalid_configs(data, match):
    with pytest.raises(ConfigError, match=match):
        config_from_dict(data)


def test_sources_and_extensions():
    cfg = config_from_dict(with_(
        base={"markers": ["a", "b", "c"], "marker_type": "Rigid Body Marker"},
        tip={"position_mm": [1, 2, 3], "tangent": [0, 1, 0], "x": [1, 0, 0]},
        levels=[{"name": "m", "rigid_body": "Mid", "offset_mm": [1, 2, 3], "role": "junction"}],
        take={"mass_g": 200}, simulator={"frame_rate_hz": 120.0},
    ))
    assert cfg.base.source == "markers" and cfg.base.marker_type == "Rigid Body Marker"
    assert cfg.tip.source == "fixed" and cfg.tip.position_mm == (1.0, 2.0, 3.0)
    assert cfg.junction_level == "m" and cfg.levels[0].offset_mm == (1.0, 2.0, 3.0)
    assert cfg.take.mass_g == 200.0 and cfg.simulator == {"frame_rate_hz": 120.0}
    ref = config_from_dict(with_(reference={"frames": [10, 20]}))
    assert (ref.reference.first_frame, ref.reference.last_frame) == (10, 20)
    assert ref.reference.estimate == ("base", "tip")


def test_relative_lengths_path_resolved_against_config_folder(tmp_path):
    (tmp_path / "sub").mkdir()
    text = (ROOT / "configs" / "cbha.toml").read_text() + (
        '\n[lengths]\nfile = "data/lengths.csv"\ntotal = ["L1", "L2", "L3"]\n')
    p = tmp_path / "sub" / "robot.toml"
    p.write_text(text)
    cfg = load_config(p)
    assert cfg.lengths.file == (tmp_path / "sub" / "data" / "lengths.csv").resolve()
    assert cfg.lengths.section1 is None and cfg.lengths.frame_column == "frame"


def test_toml_syntax_error_and_missing_file(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[robot\nname = 1\n")
    with pytest.raises(ConfigError, match=r"bad.toml: invalid TOML: .*line 1"):
        load_config(p)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "none.toml")


def test_axis_vector():
    assert axis_vector("-y").tolist() == [0.0, -1.0, 0.0]
    assert axis_vector("+z").tolist() == [0.0, 0.0, 1.0]

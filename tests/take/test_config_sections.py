"""phshape.take.config for N-section arms (issue 15 §2, docs/nsec contract): both radius/angle
forms, synonyms, tendon actuators, length bounds, several junctions, ``[lengths] columns``."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from phshape.errors import ConfigError
from phshape.take.config import config_from_dict, load_config

ROOT = Path(__file__).parents[2]

TDCR = """
[robot]
name = "TDCR-3x4"
sections = 3
section_lengths_mm = [100.0, 90.0, 80.0]
actuator = "tendon"
tube_radius_mm = [[9.0, 9.0], [8.0, 8.0], [7.0, 7.0]]
tube_angles_deg = [[0.0, 90.0, 180.0, 270.0], [30.0, 120.0, 210.0, 300.0], [60.0, 150.0, 240.0, 330.0]]
actuator_length_bounds_mm = [[95.0, 105.0], [180.0, 200.0], [255.0, 285.0]]

[base]
rigid_body = "Base"

[tip]
rigid_body = "Tip"

[[levels]]
name = "mid1"
markers = ["a1", "a2", "a3"]

[[levels]]
name = "junction1"
markers = ["b1", "b2", "b3"]
role = "junction"
section = 1

[[levels]]
name = "mid2"
markers = ["c1", "c2", "c3"]

[[levels]]
name = "junction2"
markers = ["d1", "d2", "d3"]
role = "junction"
section = 2

[lengths]
file = "lengths.csv"
"""


def load_text(tmp_path, text, name="robot.toml"):
    p = tmp_path / name
    p.write_text(text)
    return load_config(p)


def test_cbha_configs_parse_as_before():
    for name in ("cbha.toml",):
        cfg = load_config(ROOT / "configs" / name)
        r = cfg.robot
        assert r.tube_radius_mm == (28.0, 18.0) and r.tube_angles_deg == (90.0, 210.0, 330.0)
        # [28, 18] over 140 + 120 mm: 28 - 10 * 140 / 260 at the junction
        j = 28.0 - 10.0 * 140.0 / 260.0
        np.testing.assert_allclose(r.section_radii_mm, [[28.0, j], [j, 18.0]], rtol=0, atol=1e-12)
        assert r.section_radii_mm[0][0] == 28.0 and r.section_radii_mm[1][1] == 18.0
        assert r.section_angles_deg == ((90.0, 210.0, 330.0),) * 2
        assert r.actuator == "tube" and r.actuator_length_bounds_mm is None
        assert r.n_actuators == (3, 3) and r.is_cbha_layout
        assert r.length_columns == (("l1", "l2", "l3"), ("L1", "L2", "L3"))
        assert cfg.junction_level == "junction"
        assert cfg.junction_levels == ((1, "junction"),)
        assert [lv.section for lv in cfg.levels] == [None, 1, None]


def test_cbha_lengths_table_as_before(tmp_path):
    text = (ROOT / "configs" / "cbha.toml").read_text()
    cfg = load_text(tmp_path, text + '\n[lengths]\nfile = "l.csv"\ntotal = ["A", "B", "C"]\n')
    assert cfg.lengths.total == ("A", "B", "C") and cfg.lengths.section1 is None
    assert cfg.lengths.columns is None and cfg.length_columns is None
    cfg = load_text(tmp_path, text + '\n[lengths]\nfile = "l.csv"\ntotal = ["L1", "L2", "L3"]\n'
                    'section1 = ["l1", "l2", "l3"]\n')
    assert cfg.lengths.columns == ("l1", "l2", "l3", "L1", "L2", "L3")
    assert cfg.length_columns == (("l1", "l2", "l3"), ("L1", "L2", "L3"))
    cfg = load_text(tmp_path, text + '\n[lengths]\nfile = "l.csv"\n'
                    'columns = ["a", "b", "c", "d", "e", "f"]\n')
    assert cfg.lengths.section1 == ("a", "b", "c") and cfg.lengths.total == ("d", "e", "f")


def test_tdcr_3x4_config(tmp_path):
    cfg = load_text(tmp_path, TDCR)
    r = cfg.robot
    assert r.sections == 3 and r.actuator == "tendon" and r.nominal_length_mm == 270.0
    assert r.section_radii_mm == ((9.0, 9.0), (8.0, 8.0), (7.0, 7.0))
    assert r.tube_radius_mm == (9.0, 7.0)
    assert r.tube_angles_deg == (0.0, 90.0, 180.0, 270.0)
    assert r.section_angles_deg[2] == (60.0, 150.0, 240.0, 330.0)
    assert r.n_actuators == (4, 4, 4) and not r.is_cbha_layout
    assert r.actuator_length_bounds_mm == ((95.0, 105.0), (180.0, 200.0), (255.0, 285.0))
    assert cfg.junction_levels == ((1, "junction1"), (2, "junction2"))
    assert cfg.junction_level == "junction1"
    want = tuple(tuple(f"L{k}_{a}" for a in range(1, 5)) for k in range(1, 4))
    assert r.length_columns == want and cfg.length_columns == want
    assert cfg.lengths.total == want[2] and cfg.lengths.section1 == want[0]
    assert cfg.lengths.file == (tmp_path / "lengths.csv").resolve()


def test_synonyms_and_whole_arm_forms(tmp_path):
    text = TDCR.replace("tube_radius_mm = [[9.0, 9.0], [8.0, 8.0], [7.0, 7.0]]",
                        "actuator_radius_mm = [10.0, 4.0]")
    text = text.replace("tube_angles_deg = [[", "actuator_angles_deg = [[")
    cfg = load_text(tmp_path, text)
    # linear over 270 mm: 10 - 6 s / 270 at s = 0, 100, 190, 270
    r = [10.0 - 6.0 * s / 270.0 for s in (0.0, 100.0, 190.0, 270.0)]
    np.testing.assert_allclose(cfg.robot.section_radii_mm,
                               [[r[0], r[1]], [r[1], r[2]], [r[2], r[3]]], rtol=0, atol=1e-12)
    assert cfg.robot.tube_radius_mm == (10.0, 4.0)
    assert cfg.robot.section_angles_deg[1] == (30.0, 120.0, 210.0, 300.0)
    one = load_text(tmp_path, TDCR.replace(
        "tube_angles_deg = [[0.0, 90.0, 180.0, 270.0], [30.0, 120.0, 210.0, 300.0], "
        "[60.0, 150.0, 240.0, 330.0]]", "tube_angles_deg = [0.0, 120.0, 240.0]"))
    assert one.robot.section_angles_deg == ((0.0, 120.0, 240.0),) * 3
    assert one.robot.n_actuators == (3, 3, 3)
    assert one.lengths.columns[:4] == ("L1_1", "L1_2", "L1_3", "L2_1")


def test_two_sections_with_four_actuators_is_not_cbha():
    data = copy.deepcopy(BASE)
    data["robot"]["tube_angles_deg"] = [0, 90, 180, 270]
    cfg = config_from_dict(data)
    assert not cfg.robot.is_cbha_layout and cfg.robot.n_actuators == (4, 4)
    data["robot"]["tube_angles_deg"] = [[90, 210, 330], [30, 150, 270]]
    cfg = config_from_dict(data)
    assert not cfg.robot.is_cbha_layout and cfg.robot.n_actuators == (3, 3)
    assert cfg.robot.length_columns[1] == ("L2_1", "L2_2", "L2_3")


def test_lengths_columns_named(tmp_path):
    names = [f"pot{i}" for i in range(12)]
    cfg = load_text(tmp_path, TDCR + f"columns = {names!r}\n".replace("'", '"'))
    assert cfg.lengths.columns == tuple(names)
    assert cfg.length_columns[1] == tuple(names[4:8])
    assert cfg.lengths.total == tuple(names[8:])


BASE = {
    "robot": {"name": "R", "sections": 2, "section_lengths_mm": [140, 120],
              "tube_radius_mm": [28, 18]},
    "base": {"rigid_body": "Base"},
    "tip": {"rigid_body": "Tip"},
}
THREE = {
    "robot": {"name": "R", "sections": 3, "section_lengths_mm": [100, 90, 80],
              "tube_radius_mm": [9, 7]},
    "base": {"rigid_body": "Base"},
    "tip": {"rigid_body": "Tip"},
}


def doc(base=THREE, levels=None, lengths=None, **robot):
    data = copy.deepcopy(base)
    data["robot"].update(robot)
    if levels is not None:
        data["levels"] = levels
    if lengths is not None:
        data["lengths"] = lengths
    return data


def junction(name, section=None):
    lv = {"name": name, "rigid_body": name, "role": "junction"}
    if section is not None:
        lv["section"] = section
    return lv


@pytest.mark.parametrize(("data", "match"), [
    (doc(actuator_radius_mm=[9, 7]),
     r"\[robot\]: tube_radius_mm and actuator_radius_mm are synonyms: give one"),
    (doc(tube_angles_deg=[0, 120, 240], actuator_angles_deg=[0, 120, 240]),
     r"\[robot\]: tube_angles_deg and actuator_angles_deg are synonyms"),
    ({**doc(), "robot": {k: v for k, v in THREE["robot"].items() if k != "tube_radius_mm"}},
     r"\[robot\]: tube_radius_mm \(or its synonym actuator_radius_mm\) is required"),
    (doc(tube_radius_mm=[[9, 9], [8, 8]]),
     r"\[robot\] tube_radius_mm: the per-section form needs one \[base, tip\] per section \(3\)"),
    (doc(tube_radius_mm=[[9, 9], [8], [7, 7]]),
     r"tube_radius_mm \(section 2\): must have 2 values"),
    (doc(tube_radius_mm=[[9, 9], [8, -8], [7, 7]]), r"tube_radius_mm \(section 2\): must be "
                                                     "positive"),
    (doc(tube_radius_mm=[[9, 9], 8, [7, 7]]), r"tube_radius_mm: must be a list of numbers"),
    (doc(tube_angles_deg=[[0, 120, 240], [0, 120, 240]]),
     r"tube_angles_deg: the per-section form needs one list of angles per section \(3\), got 2"),
    (doc(tube_angles_deg=[[0, 120, 240], [0, 180], [0, 120, 240]]),
     r"tube_angles_deg \(section 2\): needs at least 3 angles, got 2"),
    (doc(tube_angles_deg=[0, 90]), r"\[robot\] tube_angles_deg: needs at least 3 angles"),
    (doc(tube_angles_deg=[0, 120, 360]), r"repeats an angle \(modulo 360\)"),
    (doc(actuator_angles_deg=[[0, 120, 240], [0, 120, "x"], [0, 120, 240]]),
     r"actuator_angles_deg \(section 2\): must be a list of numbers"),
    (doc(actuator="cable"), r"\[robot\] actuator: must be one of 'tube', 'tendon'"),
    (doc(actuator_length_bounds_mm=[[95, 105], [180, 200]]),
     r"actuator_length_bounds_mm: must list one \[min, max\] per section \(3\)"),
    (doc(actuator_length_bounds_mm=[95, 105]), r"actuator_length_bounds_mm: must list one"),
    (doc(actuator_length_bounds_mm=[[95, 105], [200, 180], [255, 285]]),
     r"actuator_length_bounds_mm \(section 2\): needs min < max"),
    (doc(actuator_length_bounds_mm=[[95, 105], [180, 200], [255]]),
     r"actuator_length_bounds_mm \(section 3\): must have 2 values"),
    (doc(levels=[junction("j1")]),
     r"\[\[levels\]\] 'j1': a junction of a 3-section arm needs section = k \(1 \.\. 2"),
    (doc(levels=[junction("j1", 3)]), r"\[\[levels\]\] 'j1' section: must be 1 \.\. 2"),
    (doc(levels=[junction("j1", 0)]), r"'j1' section: must be a positive integer"),
    (doc(levels=[junction("j1", True)]), r"'j1' section: must be a positive integer"),
    (doc(levels=[{"name": "m", "rigid_body": "M", "section": 1}]),
     r"'m' section: applies to a level with role = \"junction\" only"),
    (doc(levels=[junction("j1", 1), junction("j2", 1)]),
     r"at most one junction level per section end: 'j1' and 'j2' both end section 1"),
    (doc(levels=[junction("j2", 2), junction("j1", 1)]),
     r"'j1': levels are ordered base -> tip, but this junction \(section 1\) comes after"),
    (doc(base=BASE, levels=[junction("j1", 2)]), r"'j1' section: must be 1 \.\. 1"),
    (doc(base=BASE, levels=[junction("a"), junction("b")]), "at most one junction level"),
    ({**copy.deepcopy(BASE), "robot": {**BASE["robot"], "sections": 1,
                                        "section_lengths_mm": [100]},
      "levels": [junction("j")]}, r"'j': role = \"junction\" needs an arm of 2 or more"),
    (doc(lengths={"file": "l.csv", "total": ["a", "b", "c"]}),
     r"\[lengths\] total: total/section1 name the 2 x 3 tube columns of the CBHA layout; this "
     r"robot has 3 sections of 3/3/3 actuators: use columns"),
    (doc(lengths={"file": "l.csv", "columns": ["a"] * 9}), r"\[lengths\] columns: repeats a name"),
    (doc(lengths={"file": "l.csv", "columns": ["a", "b"]}),
     r"\[lengths\] columns: must list 9 names, got 2"),
    (doc(base=BASE, lengths={"file": "l.csv", "columns": list("abcdef"), "total": list("abc")}),
     r"\[lengths\]: columns replaces total: give one form"),
    (doc(base=BASE, lengths={"file": "l.csv"}), r"\[lengths\]: total is required"),
    (doc(lengths={"total": ["a", "b", "c"]}), r"\[lengths\]: file is required"),
])
def test_invalid_section_configs(data, match):
    with pytest.raises(ConfigError, match=match):
        config_from_dict(data)


def test_errors_name_the_file(tmp_path):
    with pytest.raises(ConfigError, match=r"^arm.toml: \[\[levels\]\] 'junction2' section: "
                                          r"must be 1 \.\. 2"):
        load_text(tmp_path, TDCR.replace("section = 2", "section = 3"), "arm.toml")
    with pytest.raises(ConfigError, match=r"^arm.toml: \[robot\] tube_angles_deg \(section 3\)"):
        load_text(tmp_path, TDCR.replace("[60.0, 150.0, 240.0, 330.0]", "[60.0, 150.0]"),
                  "arm.toml")


def test_two_section_junction_defaults_to_section_one():
    cfg = config_from_dict(doc(base=BASE, levels=[{"name": "m", "rigid_body": "M"},
                                                  junction("j")]))
    assert cfg.junction_levels == ((1, "j"),) and cfg.levels[1].section == 1
    assert cfg.levels[0].section is None
    cfg = config_from_dict(doc(levels=[junction("j2", 2)]))
    assert cfg.junction_level == "j2" and cfg.junction_levels == ((2, "j2"),)
    assert config_from_dict(doc()).junction_levels == ()

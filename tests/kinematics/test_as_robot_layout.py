"""``as_robot`` refuses a config that is not the CBHA layout instead of modelling another robot.

Found by running ``phshape calibrate-fk`` / ``train-hybrid`` on fresh simulated takes
(``phshape simulate --config configs/tdcr3x4.toml --sections 2 --actuators 3``: section 2's
tendons are rotated by 60 degrees): the CBHA geometry was built from section 1's angles alone and
the fit went on, on the wrong robot; a 3-section take got the unrelated message "`section_lengths`
must be two positive lengths".
"""

from __future__ import annotations

import numpy as np
import pytest

from phshape.errors import InputError
from phshape.kinematics import require_cbha
from phshape.kinematics.tubes import RobotGeometry, as_robot
from phshape.take.config import RobotConfig

CBHA = {"section_lengths_mm": [140.0, 120.0], "tube_radius_mm": [28.0, 18.0],
        "tube_angles_deg": [90.0, 210.0, 330.0]}


def _robot_config(**over) -> RobotConfig:
    """A RobotConfig as the config loader builds it (what the pipelines pass to as_robot)."""
    fields = dict(name="arm", sections=2, section_lengths_mm=(135.0, 135.0),
                  tube_radius_mm=(9.0, 7.0), tube_angles_deg=(0.0, 120.0, 240.0))
    fields.update(over)
    return RobotConfig(**fields)


def test_cbha_config_still_builds_the_same_geometry():
    g = as_robot(CBHA)
    assert g == RobotGeometry((140.0, 120.0), 28.0, 18.0,
                              tuple(np.deg2rad([90.0, 210.0, 330.0]).tolist()))


def test_rotated_second_section_is_refused_not_modelled_with_section_one_angles():
    # what `phshape simulate --config configs/tdcr3x4.toml --sections 2 --actuators 3` writes
    cfg = _robot_config(section_angles_deg=((0.0, 120.0, 240.0), (60.0, 180.0, 300.0)))
    with pytest.raises(InputError, match=r"CBHA layout only.*2 sections x 3 actuators"):
        as_robot(cfg)


def test_three_sections_get_the_layout_message():
    cfg = {"section_lengths_mm": [100.0, 90.0, 80.0], "tube_radius_mm": [10.0, 7.0],
           "tube_angles_deg": [0.0, 90.0, 180.0, 270.0]}
    with pytest.raises(InputError, match=r"CBHA layout only.*3 sections x 4 actuators.*arc"):
        as_robot(cfg)


def test_radius_jump_between_sections_is_refused():
    cfg = dict(CBHA, section_radii_mm=[[28.0, 23.0], [20.0, 18.0]])
    with pytest.raises(InputError, match="CBHA layout only"):
        as_robot(cfg)


def test_require_cbha_message_unchanged():
    cfg = {"section_lengths_mm": [100.0, 90.0, 80.0], "tube_radius_mm": [10.0, 7.0],
           "tube_angles_deg": [0.0, 90.0, 180.0, 270.0]}
    with pytest.raises(InputError, match=r"^--methods rod: the rod FK models the CBHA layout only "
                                         r"\(2 sections x 3 tubes at the same angles, one radius "
                                         r"taper\); this robot has 3 sections x 4 actuators: use "
                                         r"the IK methods ph / pcc-nr or the FK method arc\.$"):
        require_cbha(cfg, "--methods rod: the rod FK")

"""PH-IKM on the prescribed-length backbone (``family="quintic-ph-length"``, issue 25 part 4).

Oracle: the simulator's actuator lengths of a rod-mechanics tendon take (bundled
``data/tdcr3x4_trajectory``: inextensible sections), against today's min-energy backbone.
"""

from __future__ import annotations

import numpy as np
import pytest
from support.takes import DATA, cut_take

from phshape.errors import InputError
from phshape.kinematics import get_ik_method, ph_ik
from phshape.kinematics.tubes import as_arm, as_robot
from phshape.pipeline.common import load_config_for, load_take


def _take(tmp_path, name, n):
    folder = cut_take(DATA / name, tmp_path / name, n)
    cfg = load_config_for(None, folder / "take.csv")
    take = load_take(folder / "take.csv", cfg)
    p = take.poses
    return cfg, p, np.flatnonzero(np.asarray(p.valid, bool))


def test_prescribed_length_backbone_on_an_inextensible_arm(tmp_path):
    # whole take: 3.91 mm (quintic-ph) -> 0.25 mm mean |L error| over the 12 tendon lengths
    cfg, p, idx = _take(tmp_path, "tdcr3x4_trajectory", 20)
    arm = as_arm(cfg.robot)
    args = (p.base[idx], p.base_tangent[idx], p.tip[idx], p.tip_tangent[idx], arm)
    table = np.genfromtxt(DATA / "tdcr3x4_trajectory" / "lengths.csv", delimiter=",",
                          names=True)
    rows = np.searchsorted(table["frame"], np.asarray(p.frame)[idx])
    measured = np.stack([table[c][rows] for c in arm.columns], axis=1)
    today = get_ik_method("ph").solve(*args)
    fixed = get_ik_method("ph").solve(*args, family="quintic-ph-length")
    assert np.all(fixed.status == "ok")
    np.testing.assert_allclose(fixed.result.backbone_length, arm.total_length, rtol=1e-10)
    e_today = np.nanmean(np.abs(today.lengths - measured))
    e_fixed = np.nanmean(np.abs(fixed.lengths - measured))
    assert e_today > 2.0
    assert e_fixed < 0.5 and e_fixed < 0.2 * e_today


def test_cbha_longer_than_nominal_has_no_solution_and_bad_family_raises(tmp_path):
    # the CBHA's bellows extend (about 303 mm against 260 mm nominal): the nominal length is
    # shorter than most chords, so those frames get no-solution, not a silent fallback
    cfg, p, idx = _take(tmp_path, "cbha_trajectory", 10)
    robot = as_robot(cfg.robot)
    args = (p.base[idx], p.base_tangent[idx], p.tip[idx], p.tip_tangent[idx], robot)
    r = ph_ik(*args, family="quintic-ph-length")
    chord = np.linalg.norm(p.tip[idx] - p.base[idx], axis=1)
    np.testing.assert_array_equal(r.status == "no-solution", chord >= 260.0)
    assert np.any(r.status == "no-solution")
    ok = r.status == "ok"
    if np.any(ok):
        np.testing.assert_allclose(r.backbone_length[ok], 260.0, rtol=1e-10)
    given = ph_ik(*args, family="quintic-ph-length", length=np.full(idx.size, 320.0))
    assert np.all(given.status == "ok")
    with pytest.raises(InputError, match="family"):
        ph_ik(*args, family="arc")

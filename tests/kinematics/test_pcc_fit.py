"""PCC-NR on the whole tracked pose (pcc_ik_fit): tip + direction + tracked junctions.

Oracles: poses made by the PCC model itself from known arc parameters (the fit must return
them), and the rod-mechanics takes of ``phshape simulate`` (bundled, never seen by the model:
the fitted actuator lengths are compared with the simulator's, against today's position-only
PCC-NR on the same frames).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from support.pcc_take import random_arcs
from support.takes import DATA, cut_take

from phshape.errors import InputError
from phshape.kinematics import get_ik_method, pcc_fk_sections, pcc_ik_fit
from phshape.kinematics.cc import lengths_from_arcs
from phshape.kinematics.tubes import as_arm, as_robot
from phshape.pipeline.common import load_config_for, load_take
from phshape.take.config import load_config


def _arm(name):
    return as_arm(load_config(DATA / name / "config.toml").robot)


@pytest.mark.parametrize("name", ["tdcr3x4_trajectory", "cbha_trajectory"])
def test_fit_recovers_the_model_pose(name):
    arm = _arm(name)
    x = random_arcs(arm, 12, seed=4, bend=0.5, stretch=3.0)
    tip, rot, ends = pcc_fk_sections(x, arm)
    want = lengths_from_arcs(x, arm)
    r = pcc_ik_fit(tip, rot[:, :, 2], ends[:, :-1], arm=arm, regularisation=1e-10)
    assert list(r.status) == ["ok"] * 12
    np.testing.assert_allclose(r.lengths, want, atol=1e-5)
    assert np.max(r.position_error) < 1e-6
    # the default regularisation's bias (FIT_REGULARISATION's comment: ~2e-3 mm)
    d = pcc_ik_fit(tip, rot[:, :, 2], ends[:, :-1], arm=arm)
    assert list(d.status) == ["ok"] * 12
    assert 1e-6 < np.max(np.abs(d.lengths - want)) < 5e-3


def test_untracked_junctions_drop_out_and_bad_shapes_raise():
    arm = _arm("tdcr3x4_trajectory")
    x = random_arcs(arm, 6, seed=2)
    tip, rot, ends = pcc_fk_sections(x, arm)
    j = ends[:, :-1].copy()
    j[2] = np.nan          # frame 2: no junction tracked
    j[4, 0] = np.nan       # frame 4: only the second one
    r = pcc_ik_fit(tip, rot[:, :, 2], j, arm=arm)
    alone = pcc_ik_fit(tip[2:3], rot[2:3, :, 2], None, arm=arm)
    assert list(r.status) == ["ok"] * 6 and alone.status[0] == "ok"
    np.testing.assert_allclose(r.lengths[2], alone.lengths[0], atol=1e-6)
    # underdetermined (tip + direction: 5 equations, 9 unknowns): near the straight pose, the
    # targets met to the regularisation's bias
    assert alone.position_error[0] < 5e-3
    np.testing.assert_allclose(r.lengths[[0, 1, 3, 5]], lengths_from_arcs(x[[0, 1, 3, 5]], arm),
                               atol=5e-3)
    with pytest.raises(InputError, match="junctions"):
        pcc_ik_fit(tip, rot[:, :, 2], ends, arm=arm)
    with pytest.raises(InputError, match="tip_tangent"):
        pcc_ik_fit(tip, None, j, arm=arm, tip_x=rot[:, :, 0])


def _take(tmp_path, name, n):
    folder = cut_take(DATA / name, tmp_path / name, n)
    cfg = load_config_for(None, folder / "take.csv")
    take = load_take(folder / "take.csv", cfg)
    p = take.poses
    idx = np.flatnonzero(np.asarray(p.valid, bool))
    levels = [take.level_names.index(lv) for _, lv in cfg.junction_levels]
    junctions = take.level_points[idx][:, levels]
    return cfg, p, idx, junctions


def test_error_drops_on_a_rod_take_three_sections(tmp_path):
    # bundled 3 x 4 tendon take (rod mechanics): on the whole take position-only PCC-NR is
    # 1.72 mm mean |L error| over the 12 lengths, the fit with tip direction + junctions 0.21 mm
    cfg, p, idx, junctions = _take(tmp_path, "tdcr3x4_trajectory", 24)
    arm = as_arm(cfg.robot)
    args = (p.base[idx], p.base_tangent[idx], p.tip[idx], p.tip_tangent[idx], arm)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        today = get_ik_method("pcc-nr").solve(*args)
    fit = get_ik_method("pcc-nr").solve(*args, use_tangent=True, junctions=junctions)
    table = np.genfromtxt(DATA / "tdcr3x4_trajectory" / "lengths.csv", delimiter=",",
                          names=True)
    rows = np.searchsorted(table["frame"], np.asarray(p.frame)[idx])
    measured = np.stack([table[c][rows] for c in arm.columns], axis=1)
    e_today = np.nanmean(np.abs(today.lengths - measured))
    e_fit = np.nanmean(np.abs(fit.lengths - measured))
    assert np.all(fit.status == "ok")
    assert e_today > 1.0
    assert e_fit < 0.35 and e_fit < 0.3 * e_today


def test_error_drops_on_a_rod_take_cbha(tmp_path):
    # bundled CBHA take (rod mechanics, bellows): 5.97 mm -> 0.53 mm on the whole take
    cfg, p, idx, junctions = _take(tmp_path, "cbha_trajectory", 40)
    rb = as_robot(cfg.robot)
    args = (p.base[idx], p.base_tangent[idx], p.tip[idx], p.tip_tangent[idx], rb)
    today = get_ik_method("pcc-nr").solve(*args)
    fit = get_ik_method("pcc-nr").solve(*args, use_tangent=True, junction=junctions[:, 0])
    measured = np.concatenate([p.lengths_total[idx], p.lengths_section1[idx]], axis=1)

    def err(sol):
        return np.nanmean(np.abs(np.concatenate([sol.total, sol.section1], axis=1) - measured))

    assert np.all(fit.status == "ok")
    assert err(today) > 3.0
    assert err(fit) < 1.0 and err(fit) < 0.2 * err(today)

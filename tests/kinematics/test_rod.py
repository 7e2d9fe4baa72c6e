"""Rod-statics kinematics (phshape.kinematics.rod): the simulator's rod model inverted."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from phshape.errors import InputError
from phshape.kinematics import FK_METHODS, IK_METHODS, get_fk_method, get_ik_method
from phshape.kinematics.rod import forward, free_length_pressures, rod_fk, rod_ik, settings_for

DATA = Path(__file__).resolve().parents[2] / "data" / "cbha_trajectory"
ROBOT = {"section_lengths_mm": [140.0, 120.0], "tube_radius_mm": [28.0, 18.0],
         "tube_angles_deg": [90.0, 210.0, 330.0]}


@pytest.fixture(scope="module")
def truth():
    """Three frames of the bundled trajectory: inputs, true lengths and true tip pose."""
    tf = pd.read_parquet(DATA / "truth_frames.parquet").iloc[[0, 5, 10]]
    rot = Rotation.from_quat(tf[["tip_qx", "tip_qy", "tip_qz", "tip_qw"]].to_numpy()).as_matrix()
    return {"p": tf[[f"p{i}" for i in range(1, 7)]].to_numpy(),
            "lengths": tf[["L1", "L2", "L3", "l1", "l2", "l3"]].to_numpy(),
            "tip": tf[["tip_x", "tip_y", "tip_z"]].to_numpy(), "rot": rot,
            "junction": tf[["junction_x", "junction_y", "junction_z"]].to_numpy()}


@pytest.fixture(scope="module")
def settings():
    return settings_for(ROBOT)


def _base(n):
    return np.zeros((n, 3)), np.tile([0.0, 0.0, 1.0], (n, 1))


def test_forward_is_the_simulator(truth, settings):
    tip, rot, lengths, _, ok, junction = forward(settings, truth["p"])
    assert ok.all()
    np.testing.assert_allclose(lengths, truth["lengths"], atol=1e-6)
    np.testing.assert_allclose(tip, truth["tip"], atol=1e-5)
    np.testing.assert_allclose(junction, truth["junction"], atol=1e-5)
    np.testing.assert_allclose(rot, truth["rot"], atol=1e-6)


def test_ik_full_pose_reproduces_the_generating_inputs(truth, settings):
    """Position + full tip rotation determine the six inputs (exact targets, predictor start)."""
    n = truth["p"].shape[0]
    base, bt = _base(n)
    r = rod_ik(base, bt, truth["tip"], truth["rot"][:, :, 2], settings=settings, target="full",
               tip_x=truth["rot"][:, :, 0], warm_start="predictor", tol=1e-7)
    assert list(r.status) == ["ok"] * n
    # the tip-roll direction is weak (singular value ~0.05 mm/bar), hence 1e-4 bar
    np.testing.assert_allclose(r.pressures, truth["p"], atol=1e-4)
    np.testing.assert_allclose(np.c_[r.total, r.section1], truth["lengths"], atol=1e-3)
    assert np.all(r.position_error < 1e-6)


def test_ik_pose_and_junction_reproduces_the_inputs(truth, settings):
    n = truth["p"].shape[0]
    base, bt = _base(n)
    r = rod_ik(base, bt, truth["tip"], truth["rot"][:, :, 2], settings=settings, target="pose",
               junction=truth["junction"], warm_start="predictor")
    assert list(r.status) == ["ok"] * n
    np.testing.assert_allclose(r.pressures, truth["p"], atol=1e-5)


def test_fk_from_true_lengths_reproduces_inputs_and_tip(truth, settings):
    L = truth["lengths"]
    r = rod_fk(L[:, :3], L[:, 3:], settings=settings)
    assert list(r.status) == ["ok"] * len(L)
    np.testing.assert_allclose(r.pressures, truth["p"], atol=1e-6)
    np.testing.assert_allclose(r.tip, truth["tip"], atol=1e-4)
    assert np.all(r.length_error < 1e-5)


def test_free_length_predictor_inverts_the_natural_shape(settings):
    p = np.array([[0.2, 0.9, 1.4, 0.0, 0.7, 1.1]])
    no_gravity = settings.with_(gravity_world_m_s2=(0.0, 0.0, 0.0))
    _, _, lengths, _, ok, _ = forward(no_gravity, p)
    assert ok.all()
    # the taper's (dr/ds)^2/2 term only: well below 0.01 bar
    np.testing.assert_allclose(free_length_pressures(no_gravity, lengths[:, :3], lengths[:, 3:]),
                               p, atol=5e-3)


def test_invalid_frames_and_options(truth, settings):
    n = truth["p"].shape[0]
    base, bt = _base(n)
    tip = truth["tip"].copy()
    tip[1] = np.nan
    r = rod_ik(base, bt, tip, truth["rot"][:, :, 2], settings=settings, warm_start="predictor",
               max_iter=1)
    assert r.status[1] == "invalid-input" and np.isnan(r.total[1]).all()
    with pytest.raises(InputError, match="target"):
        rod_ik(base, bt, tip, None, settings=settings, target="orientation")
    with pytest.raises(InputError, match="tip_x"):
        rod_ik(base, bt, tip, truth["rot"][:, :, 2], settings=settings, target="full")
    with pytest.raises(InputError, match="section-1"):
        rod_fk(truth["lengths"][:, :3], None, settings=settings)


def test_registered_in_both_registries(truth, settings):
    assert "rod" in IK_METHODS and "rod" in FK_METHODS
    assert {"ph", "pcc-nr"} <= set(IK_METHODS) and {"ph", "arc"} <= set(FK_METHODS)
    L = truth["lengths"][:1]
    sol = get_fk_method("rod").solve(L[:, :3], None, ROBOT, section1=L[:, 3:], settings=settings)
    np.testing.assert_allclose(sol.tip, truth["tip"][:1], atol=1e-4)
    base, bt = _base(1)
    sol = get_ik_method("rod").solve(base, bt, truth["tip"][:1], truth["rot"][:1, :, 2], ROBOT,
                                     settings=settings, junction=truth["junction"][:1],
                                     warm_start="predictor")
    np.testing.assert_allclose(np.c_[sol.total, sol.section1], L, atol=1e-4)


def test_trajectory_warm_start_fills_a_frame_without_junction(settings):
    """Every 3rd frame from the predictor, the others from their neighbours: a frame whose
    junction is not tracked (pose target, one free input direction) lands near its true inputs."""
    tf = pd.read_parquet(DATA / "truth_frames.parquet").iloc[:10]
    rot = Rotation.from_quat(tf[["tip_qx", "tip_qy", "tip_qz", "tip_qw"]].to_numpy()).as_matrix()
    p = tf[[f"p{i}" for i in range(1, 7)]].to_numpy()
    junction = tf[["junction_x", "junction_y", "junction_z"]].to_numpy().copy()
    junction[4] = np.nan
    base, bt = _base(10)
    r = rod_ik(base, bt, tf[["tip_x", "tip_y", "tip_z"]].to_numpy(), rot[:, :, 2],
               settings=settings, junction=junction, stride=3)
    assert (r.status == "ok").all()
    err = np.abs(r.pressures - p).max(axis=1)
    assert np.delete(err, 4).max() < 1e-5
    assert 1e-6 < err[4] < 0.02  # not pinned by the junction, but close to the truth


def test_ik_and_fk_with_a_tip_payload_recover_the_inputs(settings):
    """The analytic Jacobian carries the tip force: targets of a 200 g payload's equilibrium
    (the simulator's forward map) give back its inputs."""
    p = np.array([[0.2, 0.9, 1.4, 0.0, 0.7, 1.1], [1.2, 0.1, 0.5, 1.5, 0.3, 0.0]])
    tip, rot, lengths, _, ok, junction = forward(settings, p, mass_g=200.0)
    assert ok.all()
    base, bt = _base(2)
    r = rod_ik(base, bt, tip, rot[:, :, 2], settings=settings, junction=junction, mass_g=200.0,
               warm_start="predictor")
    assert list(r.status) == ["ok"] * 2
    np.testing.assert_allclose(r.pressures, p, atol=1e-5)
    f = rod_fk(lengths[:, :3], lengths[:, 3:], settings=settings, mass_g=200.0)
    assert list(f.status) == ["ok"] * 2
    np.testing.assert_allclose(f.pressures, p, atol=1e-6)
    np.testing.assert_allclose(f.tip, tip, atol=1e-5)


def test_reported_equilibrium_is_the_simulators(truth, settings):
    """Tip, rotation and lengths of the IK/FK answers are the simulator's forward map (DOP853)
    at the returned pressures, to far below the inversions' tolerances."""
    n = truth["p"].shape[0]
    base, bt = _base(n)
    r = rod_ik(base, bt, truth["tip"], truth["rot"][:, :, 2], settings=settings,
               junction=truth["junction"], warm_start="predictor")
    f = rod_fk(truth["lengths"][:, :3], truth["lengths"][:, 3:], settings=settings)
    for res in (r, f):
        tip, rot, lengths, _, ok, _ = forward(settings, res.pressures)
        assert ok.all()
        np.testing.assert_allclose(res.tip, tip, atol=2e-7)
        np.testing.assert_allclose(res.tip_rotation, rot, atol=1e-9)
        np.testing.assert_allclose(np.c_[res.total, res.section1], lengths, atol=2e-7)

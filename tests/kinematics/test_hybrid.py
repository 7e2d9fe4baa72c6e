"""Hybrid vertebra-chain kinematics (phshape.kinematics.hybrid, thesis §2.4.3)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from phshape.errors import InputError, ModelFileError
from phshape.kinematics import FK_METHODS, IK_METHODS
from phshape.kinematics.hybrid import (
    HybridModel,
    chain_frames,
    fit_modules,
    hybrid_fk,
    hybrid_ik,
    leg_lengths,
    module_rotation,
    module_transform,
    tube_lengths_from_modules,
    vertebra_layout,
)
from phshape.kinematics.tubes import RobotGeometry
from phshape.learn.nn import fit
from phshape.pipeline.hybrid import load_hybrid, save_hybrid

DATA = Path(__file__).resolve().parents[2] / "data" / "cbha_workspace"
ROBOT = RobotGeometry()
ROBOT_DICT = {"section_lengths_mm": [140.0, 120.0], "tube_radius_mm": [28.0, 18.0],
              "tube_angles_deg": [90.0, 210.0, 330.0]}


def test_module_transform_is_eq_2_10():
    th, ps, z = 0.3, -0.2, 17.0
    c, s = math.cos, math.sin
    expected = np.array([[c(th), s(th) * s(ps), s(th) * c(ps), 0.0],
                         [0.0, c(ps), -s(ps), 0.0],
                         [-s(th), s(ps) * c(th), c(th) * c(ps), z],
                         [0.0, 0.0, 0.0, 1.0]])
    np.testing.assert_allclose(module_transform(z, th, ps), expected, atol=1e-15)
    ry = np.array([[c(th), 0, s(th)], [0, 1, 0], [-s(th), 0, c(th)]])
    rx = np.array([[1, 0, 0], [0, c(ps), -s(ps)], [0, s(ps), c(ps)]])
    np.testing.assert_allclose(module_rotation(th, ps), ry @ rx, atol=1e-15)


def test_leg_lengths_match_point_to_point_distances():
    """Corrected eq. 2.9 against |T b_m - a_m| with the attachment points built one by one."""
    rng = np.random.default_rng(4)
    n = 50
    z = rng.uniform(5.0, 25.0, n)
    th = rng.uniform(-0.6, 0.6, n)
    ps = rng.uniform(-0.6, 0.6, n)
    r0 = rng.uniform(15.0, 30.0, n)
    r1 = r0 - rng.uniform(0.0, 2.0, n)
    angles = np.deg2rad([90.0, 210.0, 330.0])
    q = leg_lengths(z, th, ps, r0, r1, angles)
    assert q.shape == (n, 3)
    for i in range(n):  # oracle: explicit points and the homogeneous transform
        t = module_transform(z[i], th[i], ps[i])
        for m, a in enumerate(angles):
            lower = np.array([r0[i] * math.cos(a), r0[i] * math.sin(a), 0.0])
            upper = t @ np.array([r1[i] * math.cos(a), r1[i] * math.sin(a), 0.0, 1.0])
            assert q[i, m] == pytest.approx(np.linalg.norm(upper[:3] - lower), rel=1e-12, abs=1e-12)
    # straight module: every leg is the height
    np.testing.assert_allclose(leg_lengths(10.0, 0.0, 0.0, 20.0, 20.0, angles), [10.0] * 3)


def test_chain_frames_compose_modules():
    rng = np.random.default_rng(1)
    params = np.stack([rng.uniform(10, 20, (3, 5)), rng.uniform(-0.2, 0.2, (3, 5)),
                       rng.uniform(-0.2, 0.2, (3, 5))], axis=-1)
    frames = chain_frames(params)
    for i in range(3):
        t = np.eye(4)
        for k in range(5):
            t = t @ module_transform(*params[i, k])
            np.testing.assert_allclose(frames[i, k + 1], t, atol=1e-12)


@pytest.fixture(scope="module")
def workspace():
    tf = pd.read_parquet(DATA / "truth_frames.parquet")
    tb = pd.read_parquet(DATA / "truth.parquet", columns=["frame", "s", "x", "y", "z"])
    keep = tf.frame.to_numpy()[:6]
    tb = tb[tb.frame.isin(keep)].sort_values(["frame", "s"])
    n_s = int(tb.groupby("frame").size().iloc[0])
    pts = tb[["x", "y", "z"]].to_numpy(float).reshape(len(keep), n_s, 3)
    from scipy.spatial.transform import Rotation

    tf = tf.iloc[:6]
    rot = Rotation.from_quat(tf[["tip_qx", "tip_qy", "tip_qz", "tip_qw"]].to_numpy()).as_matrix()
    return tb.s.to_numpy(float)[:n_s], pts, tf, rot


def test_fitted_chain_follows_the_true_backbone(workspace):
    s, pts, tf, rot = workspace
    lay = vertebra_layout(ROBOT, (8, 8))
    assert lay.n_modules == 16 and lay.s[8] == 140.0 and lay.radius[0] == 28.0
    assert np.all(np.diff(lay.radius) < 0)  # radii decrease along the arm
    params = fit_modules(s, pts, rot[:, :, 2], lay)
    frames = chain_frames(params)
    np.testing.assert_allclose(frames[:, -1, :3, 3], tf[["tip_x", "tip_y", "tip_z"]], atol=1e-3)
    np.testing.assert_allclose(frames[:, 8, :3, 3],
                               tf[["junction_x", "junction_y", "junction_z"]], atol=1e-3)
    np.testing.assert_allclose(frames[:, -1, :3, 2], rot[:, :, 2], atol=1e-9)
    total, sec1 = tube_lengths_from_modules(params, lay)
    assert np.abs(total - tf[["L1", "L2", "L3"]].to_numpy()).max() < 2.5
    assert np.abs(sec1 - tf[["l1", "l2", "l3"]].to_numpy()).max() < 2.5


def _tiny_model(seed=0):
    rng = np.random.default_rng(seed)
    nets = {}
    for key, n_out in (("junction", 3), ("ik_section1", 6), ("ik_section2", 6),
                       ("fk_section1", 6), ("fk_section2", 6)):
        x = rng.normal(size=(30, 3))
        y = np.tanh(x @ rng.normal(size=(3, n_out)))
        nets[key] = fit(x, y, hidden=(3,), seed=seed, max_epochs=3).model
    return HybridModel(robot=ROBOT_DICT, modules=(2, 2), networks=nets, training={"note": "t"})


def test_json_round_trip(tmp_path):
    model = _tiny_model()
    path = tmp_path / "m.json"
    save_hybrid(model, path)
    back = load_hybrid(path)
    assert back.modules == (2, 2) and back.training == {"note": "t"}
    x = np.random.default_rng(2).normal(size=(4, 3)) * 10 + [0, 0, 200]
    z, e3 = np.zeros((4, 3)), np.tile([0.0, 0.0, 1.0], (4, 1))
    a = hybrid_ik(z, e3, x, ROBOT, model=model)
    b = hybrid_ik(z, e3, x, ROBOT, model=back)
    np.testing.assert_array_equal(a.total, b.total)
    with pytest.raises(InputError, match="HybridModel"):
        hybrid_ik(z, e3, x, ROBOT, model=path)  # kinematics reads no files
    lengths = np.full((4, 3), 280.0), np.full((4, 3), 150.0)
    np.testing.assert_array_equal(hybrid_fk(*lengths, ROBOT, model=model).tip,
                                  hybrid_fk(*lengths, ROBOT, model=back).tip)
    assert "pickle" not in path.read_text()


@pytest.mark.parametrize("corrupt, match", [
    (lambda d: d.update(schema="phshape.calibration"), "schema"),
    (lambda d: d.update(version=99), "version"),
    (lambda d: d.pop("networks"), "missing"),
    (lambda d: d.update(modules_per_section=[2]), "modules_per_section"),
    (lambda d: d["networks"].pop("junction"), "networks"),
    (lambda d: d["networks"].update(ik_section1=d["networks"]["junction"]), "expected 3 -> 6"),
    (lambda d: d.update(robot={"section_lengths_mm": [140.0]}), "robot"),
])
def test_corrupt_files_are_rejected(tmp_path, corrupt, match):
    d = json.loads(json.dumps(_tiny_model().to_dict()))
    corrupt(d)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(d))
    with pytest.raises(ModelFileError, match=match):
        load_hybrid(path)


def test_truncated_and_non_finite_files_are_rejected(tmp_path):
    text = json.dumps(_tiny_model().to_dict())
    (tmp_path / "cut.json").write_text(text[: len(text) // 2])
    with pytest.raises(ModelFileError):
        load_hybrid(tmp_path / "cut.json")
    d = json.loads(text)
    d["networks"]["fk_section2"]["layers"][0]["weight"][0][0] = float("nan")
    (tmp_path / "nan.json").write_text(json.dumps(d))  # writes the non-standard token NaN
    with pytest.raises(ModelFileError):
        load_hybrid(tmp_path / "nan.json")


def test_robot_mismatch_and_invalid_frames():
    model = _tiny_model()
    other = RobotGeometry(section_lengths=(150.0, 120.0))
    z, e3 = np.zeros((2, 3)), np.tile([0.0, 0.0, 1.0], (2, 1))
    with pytest.raises(InputError, match="another robot"):
        hybrid_ik(z, e3, np.ones((2, 3)), other, model=model)
    with pytest.raises(InputError, match="model"):
        hybrid_ik(z, e3, np.ones((2, 3)), ROBOT, model=None)
    tip = np.array([[1.0, 2.0, 250.0], [np.nan, 0.0, 0.0]])
    r = hybrid_ik(z, e3, tip, ROBOT, model=model)
    assert list(r.status) == ["ok", "invalid-input"] and np.isnan(r.total[1]).all()
    assert "hybrid" in IK_METHODS and "hybrid" in FK_METHODS


def test_tracked_junction_replaces_the_junction_network():
    model = _tiny_model()
    rng = np.random.default_rng(5)
    x = rng.normal(size=(6, 3)) * 10 + [0, 0, 200]
    z, e3 = np.zeros((6, 3)), np.tile([0.0, 0.0, 1.0], (6, 1))
    learned = hybrid_ik(z, e3, x, ROBOT, model=model)
    assert set(learned.junction_source) == {"learned"}
    # the network's own junction given as "tracked": the same lengths
    same = hybrid_ik(z, e3, x, ROBOT, model=model, junction=learned.junction)
    np.testing.assert_allclose(same.total, learned.total, atol=1e-12)
    junction = learned.junction + [3.0, -2.0, 1.0]
    junction[2] = np.nan  # not tracked in that frame: the network's
    r = hybrid_ik(z, e3, x, ROBOT, model=model, junction=junction)
    assert list(r.junction_source) == ["tracked", "tracked", "learned", "tracked", "tracked",
                                       "tracked"]
    np.testing.assert_allclose(r.junction[[0, 1, 3]], junction[[0, 1, 3]], atol=1e-12)
    np.testing.assert_allclose(r.total[2], learned.total[2], atol=1e-12)
    assert np.abs(r.total[0] - learned.total[0]).max() > 1e-6

"""Simulated takes: CBHA map, scenes, markers, rigid bodies, lengths and the output folder."""

import csv
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import tomllib
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from phshape.errors import ConfigError, InputError
from phshape.geometry.rigid import fit_rigid_body
from phshape.io import read_take
from phshape.kinematics.actuation import SimulatorSettings
from phshape.pipeline.simulate import write_simulated_take as write_take
from phshape.sim import scenes
from phshape.sim.take import occlusion_mask, simulate_take, solve_shapes
from phshape.take.config import load_config

ROOT = Path(__file__).resolve().parents[2]
CBHA = ROOT / "configs" / "cbha.toml"


@pytest.fixture(scope="module")
def settings():
    return SimulatorSettings.from_toml(CBHA)


def parse_take(path):
    """Minimal independent parse of a Motive CSV: {(type, name, prop, axis): column} and data."""
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    keys = {}
    for j in range(2, len(rows[6])):
        keys[(rows[2][j], rows[3][j], rows[5][j], rows[6][j])] = j
    data = np.array([[float(c) if c else np.nan for c in r] for r in rows[7:]])
    return dict(zip(rows[0][::2], rows[0][1::2], strict=True)), keys, data


def entity(keys, data, typ, name, prop="Position", axes="XYZ"):
    return data[:, [keys[(typ, name, prop, a)] for a in axes]]


@pytest.fixture(scope="module")
def exact_take(tmp_path_factory, settings):
    s = settings.with_(potentiometer_noise_mm=0.0)
    take = simulate_take(s, "random", 8, mass_g=200.0, seed=4, noise_mm=0.0)
    out = write_take(take, tmp_path_factory.mktemp("exact") / "run")
    return take, out


@pytest.fixture(scope="module")
def noisy_take(tmp_path_factory, settings):
    take = simulate_take(settings, "trajectory", 40, seed=2, noise_mm=0.3, occlusion=0.1)
    out = write_take(take, tmp_path_factory.mktemp("noisy") / "run")
    return take, out


# ---- CBHA actuation map --------------------------------------------------------------------
def test_pressurising_a_tube_bends_the_section_away_from_it(settings):
    p = np.zeros((1, 6))
    p[0, 0] = 1.5  # tube 1 of section 1, at +y (90 deg)
    stretch, bstar, stiff = settings.rod_inputs(p)
    assert stretch[0, 0] == pytest.approx(1 + 0.2 * 1.5 / 3)
    assert stretch[0, 1] == 1.0
    eq = solve_shapes(settings.with_(gravity_world_m_s2=(0.0, 0.0, 0.0)), p)
    tip = eq.positions[0, -1]
    assert tip[1] < -20 and abs(tip[0]) < 1e-6  # away from +y, in the y-z plane


def test_equal_pressures_give_a_straight_extended_arm(settings):
    stretch, bstar, _ = settings.rod_inputs(np.full((2, 6), 1.0))
    np.testing.assert_allclose(bstar, 0.0, atol=1e-15)
    np.testing.assert_allclose(stretch, 1.2)


def test_unloaded_curvature_varies_along_a_section(settings):
    s0 = settings.with_(gravity_world_m_s2=(0.0, 0.0, 0.0))
    eq = solve_shapes(s0, [[1.5, 0.0, 0.3, 0.2, 1.0, 0.0]])
    t = eq.rotations[0, :, :, 2]
    ds = np.diff(eq.s)
    kappa = np.linalg.norm(np.diff(t, axis=0), axis=1) / ds
    sec1 = kappa[eq.s[1:] <= 140.0]
    r = settings.rod.radius_at(eq.s[1:][eq.s[1:] <= 140.0] - 1.0)
    # unloaded and without gravity m = 0, so kappa = |b| / (lam r(s)): grows as the tubes taper
    np.testing.assert_allclose(sec1 / sec1[0], r[0] / r, rtol=2e-3)
    assert sec1[-1] > 1.2 * sec1[0]


def test_simulator_table_is_validated(tmp_path):
    bad = tmp_path / "sim.toml"
    bad.write_text("[simulator]\nstiffnes = 3\n")
    with pytest.raises(ConfigError, match="unknown key"):
        SimulatorSettings.from_toml(CBHA, bad)
    bad.write_text("[simulator]\nbending_stiffness_Nmm2 = [1.0]\n")
    with pytest.raises(ConfigError, match="2 values"):
        SimulatorSettings.from_toml(CBHA, bad)
    ok = tmp_path / "ok.toml"
    ok.write_text("[simulator]\ntorsion_ratio = 9\n")
    assert SimulatorSettings.from_toml(CBHA, ok).torsion_ratio == 9.0
    assert SimulatorSettings.from_toml(CBHA, ROOT / "configs" / "cbha_sim.toml") == \
        SimulatorSettings.from_toml(CBHA)


# ---- scenes --------------------------------------------------------------------------------
def test_scenes_stay_in_range_and_are_reproducible(settings):
    for mode in scenes.MODES:
        a = scenes.make_inputs(mode, 50, settings.tube_angles, (0.0, 1.5), seed=3)
        b = scenes.make_inputs(mode, 50, settings.tube_angles, (0.0, 1.5), seed=3)
        assert a.shape == (50, 6) and np.array_equal(a, b)
        assert a.min() >= 0.0 and a.max() <= 1.5
    grid = scenes.workspace(5000, 3, (0.0, 1.5))
    assert grid.shape == (4096, 6) and set(np.unique(grid)) == {0.0, 0.5, 1.0, 1.5}
    traj = scenes.trajectory(300, settings.tube_angles, (0.0, 1.5), seed=1)
    assert np.max(np.abs(np.diff(traj, axis=0))) < 0.1  # smooth path


def test_trajectory_has_c_and_s_shapes(settings):
    p = scenes.trajectory(300, settings.tube_angles, (0.0, 1.5), seed=1)
    _, bstar, _ = settings.rod_inputs(p)
    cosang = np.sum(bstar[:, 0] * bstar[:, 1], axis=1) / (
        np.linalg.norm(bstar[:, 0], axis=1) * np.linalg.norm(bstar[:, 1], axis=1))
    assert cosang.max() > 0.9 and cosang.min() < -0.9


# ---- markers, rigid bodies, occlusion ------------------------------------------------------
def test_occlusion_gaps_are_contiguous_with_the_requested_fraction():
    mask = occlusion_mask(np.random.default_rng(0), 5000, 20, 0.05)
    assert 0.035 < mask.mean() < 0.065
    runs = np.diff(mask.astype(int), axis=0)
    starts = (runs == 1).sum()
    assert mask.sum() / starts > 2.0  # gaps, not isolated samples
    assert not occlusion_mask(np.random.default_rng(0), 100, 3, 0.0).any()


def test_rigid_body_fit_recovers_the_pose_and_needs_three_markers():
    rot = Rotation.random(6, random_state=1)
    pos = np.random.default_rng(1).normal(size=(6, 3)) * 100
    local = np.array([[55.0, 0, -12], [-20, 50, -12], [-35, -40, -12], [10, -62, -12]])
    meas = np.einsum("fij,kj->fki", rot.as_matrix(), local) + pos[:, None]
    vis = np.ones((6, 4), bool)
    vis[2, 0] = False
    vis[3, :2] = False
    r, p, tracked = fit_rigid_body(local, meas, vis)
    assert tracked.tolist() == [True, True, True, False, True, True]
    np.testing.assert_allclose(r[tracked], rot.as_matrix()[tracked], atol=1e-12)
    np.testing.assert_allclose(p[tracked], pos[tracked], atol=1e-9)
    assert np.isnan(p[3]).all()


def test_noise_free_take_reproduces_the_truth_exactly(exact_take):
    take, out = exact_take
    meta, keys, data = parse_take(out / "take.csv")
    assert meta["Length Units"] == "Meters"
    truth = pd.read_parquet(out / "truth.parquet")
    frames = pd.read_parquet(out / "truth_frames.parquet")
    info = json.loads(pq.read_schema(out / "truth.parquet").metadata[b"phshape"])
    to_world = Rotation.from_quat(info["base_to_world"]["rotation_xyzw"])
    t_wb = np.array(info["base_to_world"]["translation_mm"])
    # Base rigid body = the base frame.
    bq = entity(keys, data, "Rigid Body", "Base", "Rotation", "XYZW")
    bp = entity(keys, data, "Rigid Body", "Base") * 1000
    np.testing.assert_allclose(bp, np.tile(t_wb, (8, 1)), atol=1e-3)
    assert np.all((Rotation.from_quat(bq) * to_world.inv()).magnitude() < 1e-5)
    # Level centroids and tip = truth backbone at the level arc lengths.
    for level, s_level in zip(info["levels"], info["level_s_mm"], strict=True):
        pts = np.stack([entity(keys, data, "Marker", f"CBHA:{level}_t{i}") for i in (1, 2, 3)])
        centre_base = to_world.inv().apply(pts.mean(axis=0) * 1000 - t_wb)
        ref = truth[np.isclose(truth.s, s_level)].sort_values("frame")[["x", "y", "z"]].to_numpy()
        np.testing.assert_allclose(centre_base, ref, atol=2e-3)
        # markers sit at the tube radius r(s) from the backbone
        r = take.settings.rod.radius_at(s_level)
        d = np.linalg.norm(pts[0] * 1000 - to_world.apply(ref) - t_wb, axis=1)
        np.testing.assert_allclose(d, r, atol=2e-3)
    tq = Rotation.from_quat(entity(keys, data, "Rigid Body", "Tip", "Rotation", "XYZW"))
    true_tip = to_world * Rotation.from_quat(frames[["tip_qx", "tip_qy", "tip_qz", "tip_qw"]])
    assert np.all((tq * true_tip.inv()).magnitude() < 1e-5)
    lengths = pd.read_csv(out / "lengths.csv")
    np.testing.assert_allclose(lengths[["L1", "L2", "L3", "l1", "l2", "l3"]],
                               frames[["L1", "L2", "L3", "l1", "l2", "l3"]], atol=6e-4)
    assert (frames.mass_g == 200.0).all() and frames.converged.all()


def test_noisy_take_recovers_the_truth_within_noise(noisy_take):
    take, out = noisy_take
    _, keys, data = parse_take(out / "take.csv")
    truth = pd.read_parquet(out / "truth.parquet")
    errs = []
    for level, s_level in zip(("mid1", "junction", "mid2"), take.level_s[1:4], strict=True):
        pts = np.stack([entity(keys, data, "Marker", f"CBHA:{level}_t{i}") for i in (1, 2, 3)])
        centre = take.settings.base_rotation.inv().apply(
            pts.mean(axis=0) * 1000 - take.settings.base_position_mm)
        ref = truth[np.isclose(truth.s, s_level)].sort_values("frame")[["x", "y", "z"]].to_numpy()
        ok = ~np.isnan(centre[:, 0])
        errs.append(np.linalg.norm(centre[ok] - ref[ok], axis=1))
    err = np.concatenate(errs)
    assert 0.15 < err.mean() < 0.45  # 0.3 mm per axis / sqrt(3) markers -> ~0.28 mm mean
    # Occlusion: gaps present, each entity blank together.
    mk = entity(keys, data, "Marker", "CBHA:mid2_t2")
    assert 0 < np.isnan(mk[:, 0]).sum() < 20
    assert np.array_equal(np.isnan(mk).any(axis=1), np.isnan(mk).all(axis=1))
    rb = data[:, [keys[("Rigid Body", "Tip", p, a)] for p, a in
                  [("Rotation", "X"), ("Position", "Z"), ("Mean Marker Error", "")]]]
    assert np.array_equal(np.isnan(rb).any(axis=1), np.isnan(rb).all(axis=1))
    mme = rb[:, 2][~np.isnan(rb[:, 2])] * 1000
    assert 0.1 < np.median(mme) < 0.6  # Mean Marker Error in metres in the file
    lengths = pd.read_csv(out / "lengths.csv")
    dl = lengths[["L1", "l1"]].to_numpy() - take.lengths_true[:, [0, 3]]
    assert 0.1 < dl.std() < 0.3


def test_written_config_has_the_reference_structure(noisy_take):
    _, out = noisy_take
    ours = tomllib.loads((out / "config.toml").read_text())
    ref = tomllib.loads(CBHA.read_text())
    for table in ("capture", "robot", "base", "tip"):
        assert set(ref[table]) <= set(ours[table])
        for key, value in ref[table].items():
            assert ours[table][key] == value
    assert [lv["name"] for lv in ours["levels"]] == [lv["name"] for lv in ref["levels"]]
    assert [lv["markers"] for lv in ours["levels"]] == [lv["markers"] for lv in ref["levels"]]
    assert [lv.get("role") for lv in ours["levels"]] == [None, "junction", None]
    assert ours["lengths"] == {"file": "lengths.csv", "total": ["L1", "L2", "L3"],
                               "section1": ["l1", "l2", "l3"]}
    assert ours["take"] == {"mass_g": 0.0}
    cfg = load_config(out / "config.toml")
    assert cfg.base.source == cfg.tip.source == "rigid_body"
    assert cfg.junction_level == "junction" and cfg.level_names == ("mid1", "junction", "mid2")


def test_output_folder_is_refused_when_not_empty(noisy_take, tmp_path):
    take, _ = noisy_take
    (tmp_path / "x").write_text("keep")
    with pytest.raises(InputError, match="not empty"):
        write_take(take, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x"]
    write_take(take, tmp_path / "run")
    write_take(take, tmp_path / "run", overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "x"]


def test_read_back_with_the_phshape_reader(noisy_take):
    """The phshape reader recovers the truth from the written take."""
    take, out = noisy_take
    cap = read_take(out / "take.csv")
    cap = cap.with_length_units("m") if cap.length_units is None else cap
    assert cap.n_frames == take.n_frames
    truth = pd.read_parquet(out / "truth.parquet")
    for level, s_level in zip(("mid1", "junction", "mid2"), take.level_s[1:4], strict=True):
        pts = np.stack([cap.position("Marker", f"CBHA:{level}_t{i}") for i in (1, 2, 3)])
        centre = take.settings.base_rotation.inv().apply(
            pts.mean(axis=0) - take.settings.base_position_mm)
        ref = truth[np.isclose(truth.s, s_level)].sort_values("frame")[["x", "y", "z"]].to_numpy()
        ok = ~np.isnan(centre[:, 0])
        assert ok.sum() > 10
        assert np.linalg.norm(centre[ok] - ref[ok], axis=1).max() < 1.2
    q = cap.quaternion("Rigid Body", "Base")
    ok = ~np.isnan(q[:, 0])
    ang = (Rotation.from_quat(q[ok]) * take.settings.base_rotation.inv()).magnitude()
    assert ang.max() < 0.02


# ---- CLI -----------------------------------------------------------------------------------
def test_cli_simulate_writes_a_run_folder_and_maps_errors(tmp_path):
    from phshape.cli import app

    runner = CliRunner()
    out = tmp_path / "run"
    res = runner.invoke(app, ["simulate", "--config", str(CBHA), "--out", str(out), "--mode",
                              "workspace", "--frames", "5", "--mass-g", "100", "--seed", "2"])
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in out.iterdir()) == [
        "config.toml", "lengths.csv", "manifest.json", "take.csv", "truth.parquet", "truth_frames.parquet"]
    frames = pd.read_parquet(out / "truth_frames.parquet")
    assert set(np.unique(frames[[f"p{i}" for i in range(1, 7)]])) <= {0.0, 0.5, 1.0, 1.5}
    res = runner.invoke(app, ["simulate", "--config", str(CBHA), "--out", str(out), "-n", "2"])
    assert res.exit_code == 3 and "not empty" in res.output
    res = runner.invoke(app, ["simulate", "--config", str(CBHA), "--out", str(tmp_path / "b"),
                              "--mode", "spiral"])
    assert res.exit_code == 2
    res = runner.invoke(app, ["simulate", "--config", str(tmp_path / "none.toml"), "--out",
                              str(tmp_path / "c")])
    assert res.exit_code == 3 and "not found" in res.output


def test_two_inflection_points_are_possible(settings):
    """Horizontal mount: section 1 bends slightly up, section 2 down, a 350 g payload sags the
    base region down: curvature changes sign inside section 1 and again at the junction."""
    s = settings.with_(base_euler_xyz_deg=(0.0, 90.0, 0.0))  # base z -> world +x, gravity -y
    p = np.array([[0.0, 0.3, 0.3, 0.6, 0.0, 0.0]])

    def n_inflections(eq):
        t = eq.rotations[0, :, :, 2]
        assert np.max(np.abs(t[:, 0])) < 1e-9  # planar (y-z plane)
        kappa = np.diff(np.unwrap(np.arctan2(t[:, 1], t[:, 2])))
        sig = np.sign(kappa[np.abs(kappa) > 0.05 * np.abs(kappa).max()])
        return int(np.sum(sig[1:] != sig[:-1]))

    assert n_inflections(solve_shapes(s, p, 0.0)) == 1  # S-shape: the junction only
    assert n_inflections(solve_shapes(s, p, 350.0)) == 2

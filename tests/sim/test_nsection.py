"""N-section simulator (issue 15 §2): N sections x M actuators, tendons, the CBHA unchanged.

Oracles: the CBHA outputs of main (commit 761c247, its folders in tests/sim/reference/,
compared by value), dense polylines of the truth backbone offset in its material
frame (not the solver's path integrals), the ring-marker geometry, the config reader.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from scipy.integrate import quad
from support.content import assert_same_folder

from phshape.errors import InputError
from phshape.io import read_take
from phshape.kinematics.actuation import SimulatorSettings
from phshape.pipeline.common import read_lengths
from phshape.pipeline.simulate import SimulateOptions, simulate
from phshape.sim.take import level_layout, simulate_take, solve_shapes
from phshape.take.config import load_config
from phshape.take.poses import compute_poses

ROOT = Path(__file__).resolve().parents[2]
CBHA = ROOT / "configs" / "cbha.toml"
TDCR = ROOT / "configs" / "tdcr3x4.toml"


# main (761c247): `simulate` with the options below, written by that commit's code into
# tests/sim/reference/ and compared by value (support.content: never the bytes of a Parquet or
# C3D file, which carry their writer's version and layout)
REFERENCE = Path(__file__).with_name("reference")


def test_cbha_simulate_writes_what_main_wrote(tmp_path):
    simulate(SimulateOptions(config=CBHA, out=tmp_path / "csv", mode="trajectory", frames=12,
                             seed=3, occlusion=0.05))
    assert_same_folder(tmp_path / "csv", REFERENCE / "cbha_trajectory_12")
    simulate(SimulateOptions(config=CBHA, out=tmp_path / "c3d", mode="workspace", frames=10,
                             seed=2, mass_g=150.0, take_format="c3d"))
    assert_same_folder(tmp_path / "c3d", REFERENCE / "cbha_workspace_c3d_10")
    # the same layout asked for explicitly changes nothing
    simulate(SimulateOptions(config=CBHA, out=tmp_path / "same", mode="trajectory", frames=12,
                             seed=3, occlusion=0.05, sections=2, actuators=3))
    assert_same_folder(tmp_path / "same", REFERENCE / "cbha_trajectory_12")


def test_the_reference_comparison_sees_a_changed_value(tmp_path):
    """The comparison is not blind: one changed potentiometer length is caught."""
    import shutil
    ref = REFERENCE / "cbha_trajectory_12"
    shutil.copytree(ref, tmp_path / "x")
    text = (tmp_path / "x" / "lengths.csv").read_text().splitlines()
    fields = text[1].split(",")
    fields[1] = f"{float(fields[1]) + 0.001:.3f}"
    text[1] = ",".join(fields)
    (tmp_path / "x" / "lengths.csv").write_text("\n".join(text) + "\n")
    with pytest.raises(AssertionError, match="lengths.csv, line 2, field 2"):
        assert_same_folder(tmp_path / "x", ref)
    t = pq.read_table(ref / "truth_frames.parquet")
    tip_x = t.column("tip_x").to_numpy().copy()
    tip_x[3] += 1e-6
    t = t.set_column(t.column_names.index("tip_x"), "tip_x", pa.array(tip_x))
    (tmp_path / "x" / "lengths.csv").write_text((ref / "lengths.csv").read_text())
    pq.write_table(t, tmp_path / "x" / "truth_frames.parquet")
    with pytest.raises(AssertionError, match="tip_x"):
        assert_same_folder(tmp_path / "x", ref)


@pytest.fixture(scope="module")
def tdcr():
    return SimulatorSettings.from_toml(TDCR)


def test_tdcr_settings_from_the_config(tdcr):
    assert tdcr.actuator == "tendon" and tdcr.n_actuators == (4, 4, 4)
    assert tdcr.section_radii_mm == ((9.0, 9.0), (8.0, 8.0), (7.0, 7.0))
    assert tdcr.section_angles_deg[1] == (30.0, 120.0, 210.0, 300.0)
    assert tdcr.input_range == (0.0, 4.0) and tdcr.bending_stiffness_Nmm2 == (8.0e3, 5.0e3)
    assert not tdcr.is_cbha and not tdcr.is_cbha_layout
    assert "pressure_range_bar" not in tdcr.toml_table and tdcr.toml_table["tension_range_N"] == [
        0.0, 4.0]


def test_tendon_moment_accumulates_over_the_sections_it_crosses(tdcr):
    t = np.zeros((1, 12))
    t[0, 8] = 2.0                      # tendon 1 of section 3, at 60 deg
    t[0, 1] = 1.0                      # tendon 2 of section 1, at 90 deg
    a = tdcr.actuator_moment(t)[0]
    psi3, psi1 = math.radians(60.0), math.radians(90.0)
    own3 = 2.0 * np.array([-math.sin(psi3), math.cos(psi3)])
    own1 = 1.0 * np.array([-math.sin(psi1), math.cos(psi1)])
    np.testing.assert_allclose(a, [own3 + own1, own3, own3], atol=1e-15)
    stretch, bstar, stiff = tdcr.rod_inputs(t)
    assert np.all(stretch == 1.0) and np.all(bstar == 0.0) and np.all(stiff == 1.0)


def test_pulling_a_tendon_bends_its_section_toward_it(tdcr):
    s = tdcr.with_(gravity_world_m_s2=(0.0, 0.0, 0.0))
    t = np.zeros((1, 12))
    t[0, 4] = 2.0                      # tendon 1 of section 2, at 30 deg: sections 1 and 2 bend
    eq = solve_shapes(s, t)
    assert eq.success.all()
    end1 = int(np.argmin(np.abs(eq.s - 100.0)))
    end2 = int(np.argmin(np.abs(eq.s - 190.0)))
    p2 = eq.positions[0, end2]
    assert math.degrees(math.atan2(p2[1], p2[0])) == pytest.approx(30.0, abs=1e-6)
    assert np.hypot(*eq.positions[0, end1, :2]) > 5.0
    # section 3 is not pulled: straight along the tangent at its base
    tangent = eq.rotations[0, end2, :, 2]
    np.testing.assert_allclose(eq.positions[0, -1] - p2, 80.0 * tangent, atol=1e-6)
    # planar bending of curvature kappa(s) = T r(s) / EI(s): a section-2 path at angle psi is
    # int (1 - kappa r cos(psi - 30 deg)) ds over sections 1 and 2 (KINEMATICS.md eq. 1)
    def ei(x):
        return 8.0e3 + (5.0e3 - 8.0e3) * x / 270.0

    shorten = 2.0 * (81.0 * quad(lambda x: 1 / ei(x), 0, 100)[0]
                     + 64.0 * quad(lambda x: 1 / ei(x), 100, 190)[0])
    lengths = s.actuator_lengths(eq.tube_lengths)[0]
    np.testing.assert_allclose(lengths[4:8], 190.0 - shorten * np.cos(np.deg2rad([0, 90, 180, 270])),
                               atol=1e-6)
    assert shorten > 3.0


@pytest.fixture(scope="module")
def exact_tdcr(tdcr):
    """A 3 x 4 tendon take without noise, truth sampled every 0.5 mm."""
    s = tdcr.with_(potentiometer_noise_mm=0.0, sample_step_mm=0.5)
    return simulate_take(s, "random", 5, seed=7, noise_mm=0.0, mass_g=5.0)


def polyline_lengths(take) -> np.ndarray:
    """Every actuator path from a dense polyline of the truth backbone offset in its frame.

    Actuator (k, a) at angle psi_ka runs through sections 1..k at r(s) of each section:
    q = p + r (cos psi d1 + sin psi d2), summed |dq| over the samples of each section.
    """
    s = take.settings
    eq = take.eq
    lengths = np.asarray(s.section_lengths_mm)
    ends = np.concatenate([[0.0], np.cumsum(lengths)])
    out = []
    for k, angles in enumerate(s.section_angles_deg):
        for psi in np.deg2rad(angles):
            total = np.zeros(take.n_frames)
            for j in range(k + 1):
                sel = (eq.s >= ends[j] - 1e-9) & (eq.s <= ends[j + 1] + 1e-9)
                (r0, r1), sj = s.section_radii_mm[j], eq.s[sel]
                r = r0 + (r1 - r0) * (sj - ends[j]) / lengths[j]
                rot = eq.rotations[:, sel]
                q = eq.positions[:, sel] + r[None, :, None] * (
                    math.cos(psi) * rot[..., 0] + math.sin(psi) * rot[..., 1])
                total += np.linalg.norm(np.diff(q, axis=1), axis=2).sum(axis=1)
            out.append(total)
    return np.stack(out, axis=1)


def test_truth_lengths_are_the_actuator_paths_of_the_truth_backbone(exact_tdcr):
    take = exact_tdcr
    assert take.eq.success.all()
    assert take.length_columns == tuple(f"L{k}_{a}" for k in (1, 2, 3) for a in (1, 2, 3, 4))
    poly = polyline_lengths(take)
    # the chord of a 0.5 mm step on a curvature <= 0.03 / mm is short by < 1e-6 mm per step
    np.testing.assert_allclose(take.lengths_true, poly, rtol=0, atol=2e-3)
    # and they are not the nominal lengths: the arm is bent
    nominal = np.repeat([100.0, 190.0, 270.0], 4)
    assert np.abs(take.lengths_true - nominal).max() > 5.0
    np.testing.assert_array_equal(take.lengths_measured, take.lengths_true)


def test_section_ends_land_on_the_junction_markers(exact_tdcr):
    take = exact_tdcr
    layout = level_layout(take.settings)
    assert layout.names == ("base", "mid1", "junction1", "mid2", "junction2", "mid3", "tip")
    np.testing.assert_allclose(layout.s, [0, 50, 100, 145, 190, 230, 270])
    for name, s_end in (("junction1", 100.0), ("junction2", 190.0), ("tip", 270.0)):
        i = int(np.argmin(np.abs(take.eq.s - s_end)))
        ring = np.stack([take.markers_true[f"Arm:{name}_m{m}"] for m in (1, 2, 3)], axis=1)
        centroid = take.settings.base_rotation.inv().apply(
            ring.mean(axis=1) - take.settings.base_position_mm)
        np.testing.assert_allclose(centroid, take.eq.positions[:, i], atol=1e-9)
        # the ring sits at the section's radius, 120 deg apart
        dist = np.linalg.norm(ring - take.world(take.eq.positions[:, i])[:, None], axis=2)
        np.testing.assert_allclose(dist, {"junction1": 9.0, "junction2": 8.0, "tip": 7.0}[name],
                                   atol=1e-9)


@pytest.fixture(scope="module")
def tdcr_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("tdcr") / "take"
    res = simulate(SimulateOptions(config=TDCR, out=out, frames=24, seed=1, occlusion=0.0,
                                   noise_mm=0.0))
    assert res.n_failed == 0
    return out


def test_tdcr_folder_reads_back_through_its_config(tdcr_folder):
    cfg = load_config(tdcr_folder / "config.toml")
    assert cfg.robot.sections == 3 and cfg.robot.actuator == "tendon"
    assert cfg.robot.section_angles_deg == load_config(TDCR).robot.section_angles_deg
    assert cfg.junction_levels == ((1, "junction1"), (2, "junction2"))
    assert cfg.level_names == ("mid1", "junction1", "mid2", "junction2", "mid3")
    lengths = pd.read_csv(tdcr_folder / "lengths.csv")
    assert list(lengths.columns) == ["frame"] + [f"L{k}_{a}" for k in (1, 2, 3)
                                                 for a in (1, 2, 3, 4)]
    frames = pd.read_parquet(tdcr_folder / "truth_frames.parquet")
    assert [c for c in frames.columns if c.startswith("T")] == [
        f"T{k}_{a}" for k in (1, 2, 3) for a in (1, 2, 3, 4)]
    noise = (lengths.iloc[:, 1:].to_numpy() - frames[lengths.columns[1:]].to_numpy()).ravel()
    assert 0.05 < noise.std() < 0.15                              # the config's 0.1 mm
    meta = json.loads(pq.read_schema(tdcr_folder / "truth.parquet").metadata[b"phshape"])
    assert meta["inputs"]["unit"] == "N" and meta["inputs"]["kind"] == "tendon tension"
    assert meta["sections"] == 3 and meta["levels"][2] == "junction1"
    # poses: the junction levels are the truth's section ends (no marker noise here)
    rows = read_lengths(cfg)
    poses = compute_poses(read_take(tdcr_folder / "take.csv"), cfg, lengths=rows)
    assert poses.lengths_total.shape == (24, 4) and poses.lengths_section1.shape == (24, 4)
    np.testing.assert_allclose(poses.lengths_total, lengths[["L3_1", "L3_2", "L3_3", "L3_4"]])
    for k in (1, 2):
        got = poses.levels[f"junction{k}"]                       # base frame, mm
        want = frames[[f"junction{k}_{ax}" for ax in "xyz"]].to_numpy()
        err = np.linalg.norm(got - want, axis=1)
        assert np.isfinite(err).all() and err.max() < 0.01       # Motive CSV: 1e-6 m digits
    np.testing.assert_allclose(poses.tip, frames[["tip_x", "tip_y", "tip_z"]], atol=0.01)


def test_four_sections_and_other_layouts(tmp_path):
    out = tmp_path / "t4"
    res = simulate(SimulateOptions(config=TDCR, out=out, mode="random", frames=4, seed=2,
                                   sections=4, actuators=3))
    assert res.n_failed == 0
    cfg = load_config(out / "config.toml")
    r = cfg.robot
    assert r.sections == 4 and r.n_actuators == (3, 3, 3, 3) and r.actuator == "tendon"
    assert r.section_lengths_mm == (67.5,) * 4
    assert r.section_angles_deg[1] == (30.0, 150.0, 270.0)      # rotated 360 / (3 * 4)
    assert cfg.junction_levels == ((1, "junction1"), (2, "junction2"), (3, "junction3"))
    assert r.actuator_length_bounds_mm is None                   # the 3-section bounds dropped
    assert len(pd.read_csv(out / "lengths.csv").columns) == 1 + 12
    # a CBHA config as 3 sections of 4 tubes (same angles in every section: glued tubes)
    res = simulate(SimulateOptions(config=CBHA, out=tmp_path / "c34", mode="trajectory",
                                   frames=3, seed=1, sections=3, actuators=4, take_format="c3d"))
    assert res.n_failed == 0
    cfg = load_config(tmp_path / "c34" / "config.toml")
    assert cfg.robot.actuator == "tube" and cfg.robot.n_actuators == (4, 4, 4)
    assert cfg.robot.section_angles_deg == ((90.0, 180.0, 270.0, 0.0),) * 3
    assert cfg.robot.tube_radius_mm == (28.0, 18.0) and cfg.base.source == "cluster"
    poses = compute_poses(read_take(tmp_path / "c34" / "take.c3d"), cfg,
                          lengths=read_lengths(cfg))
    assert poses.valid.all()
    frames = pd.read_parquet(tmp_path / "c34" / "truth_frames.parquet")
    assert "p3_4" in frames.columns and "junction2_x" in frames.columns


@pytest.mark.parametrize(("kw", "match"), [
    ({"sections": 0}, "--sections must be >= 1"),
    ({"actuators": 2}, "--actuators must be >= 3"),
    ({"scene": "chain", "sections": 3}, "--scene chain simulates two CBHA arms"),
])
def test_layout_option_errors(tmp_path, kw, match):
    with pytest.raises(InputError, match=match):
        simulate(SimulateOptions(config=CBHA, out=tmp_path / "x", frames=2, **kw))


def test_chain_needs_a_cbha_config(tmp_path):
    with pytest.raises(InputError, match="--scene chain simulates CBHA arms"):
        simulate(SimulateOptions(config=TDCR, out=tmp_path / "x", scene="chain", frames=2))

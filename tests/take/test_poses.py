"""compute_poses on synthetic CBHA takes with known geometry (constant-curvature arcs)."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from phshape.errors import ConfigError, InputError
from phshape.pipeline.common import read_lengths
from phshape.take.capture import Capture, ColumnKey
from phshape.take.config import config_from_dict
from phshape.take.poses import compute_poses, estimate_offsets, quat_to_matrix

L1, L2 = 140.0, 120.0
L = L1 + L2
LEVELS = {"mid1": 70.0, "junction": 140.0, "mid2": 200.0}
ANGLES = np.radians([90.0, 210.0, 330.0])
# Body axes -> base axes when the body's +y runs along the backbone: x->x, y->z, z->-y.
M_BODY = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])


def ry(a):
    a = np.asarray(a, float)
    c, s = np.cos(a), np.sin(a)
    r = np.zeros(a.shape + (3, 3))
    r[..., 0, 0] = c
    r[..., 0, 2] = s
    r[..., 1, 1] = 1
    r[..., 2, 0] = -s
    r[..., 2, 2] = c
    return r


def arc_point(kappa, s):
    """Backbone point (n, 3) at arc length s of a planar arc in the base x-z plane."""
    kappa = np.asarray(kappa, float)
    ks = kappa * s
    with np.errstate(invalid="ignore", divide="ignore"):
        x = np.where(kappa == 0, 0.0, (1 - np.cos(ks)) / np.where(kappa == 0, 1, kappa))
        z = np.where(kappa == 0, s, np.sin(ks) / np.where(kappa == 0, 1, kappa))
    return np.stack([x, np.zeros_like(x), z], axis=-1)


def make_take(kappa, *, world_rot, world_t, base_offset=(0, 0, 0), tip_offset=(0, 0, 0),
              units="mm", rate=120.0, round_time=6, frames=None):
    """A capture of a planar arc; returns (capture, ground truth dict in base frame)."""
    kappa = np.asarray(kappa, float)
    n = kappa.size
    frames = np.arange(n) if frames is None else np.asarray(frames)
    w = world_rot.as_matrix()
    cols, data = [], []

    def add_body(name, r_body_base, point_base, offset):
        r_world = w @ r_body_base                     # (n, 3, 3) body -> world
        ps_world = point_base @ w.T + world_t
        pivot = ps_world - r_world @ np.asarray(offset, float)
        q = Rotation.from_matrix(r_world).as_quat()
        for ax, v in zip("XYZW", q.T, strict=True):
            cols.append(ColumnKey("Rigid Body", name, "Rotation", ax))
            data.append(v)
        for ax, v in zip("XYZ", pivot.T, strict=True):
            cols.append(ColumnKey("Rigid Body", name, "Position", ax))
            data.append(v)
        cols.append(ColumnKey("Rigid Body", name, "Mean Marker Error", ""))
        data.append(np.full(n, 1e-4 * 1000))

    add_body("Base", np.broadcast_to(M_BODY, (n, 3, 3)), np.zeros((n, 3)), base_offset)
    r_tip = ry(kappa * L)
    add_body("Tip", r_tip @ M_BODY, arc_point(kappa, L), tip_offset)
    truth = {"tip": arc_point(kappa, L), "tip_tangent": r_tip[:, :, 2], "tip_x": r_tip[:, :, 0],
             "levels": {}}
    for lev, s in {"base": 0.0, **LEVELS, "tip": L}.items():
        centre = arc_point(kappa, s)
        frame_rot = ry(kappa * s)
        rad = 28.0 + (18.0 - 28.0) * s / L
        for i, a in enumerate(ANGLES):
            p = centre + rad * (np.cos(a) * frame_rot[:, :, 0] + np.sin(a) * frame_rot[:, :, 1])
            pw = p @ w.T + world_t
            for ax, v in zip("XYZ", pw.T, strict=True):
                cols.append(ColumnKey("Marker", f"CBHA:{lev}_t{i + 1}", "Position", ax))
                data.append(v)
        truth["levels"][lev] = centre
    mm = {"m": 1000.0, "cm": 10.0, "mm": 1.0}[units or "mm"]
    arr = np.stack(data, axis=1)
    scale = np.array([1.0 if (k.property == "Rotation") else 1 / mm for k in cols])
    time = np.round(frames / rate, round_time)
    cap = Capture(source="synthetic.csv",
                  metadata={"Format Version": "1.23", "Export Frame Rate": f"{rate:.6f}",
                            "Capture Frame Rate": f"{rate:.6f}"},
                  frame=frames.astype(np.int64), time=time, columns=tuple(cols),
                  data=arr * scale, length_units=units)
    return cap, truth


CFG = {
    "capture": {"length_units": "auto", "up_axis": "y"},
    "robot": {"name": "CBHA", "sections": 2, "section_lengths_mm": [L1, L2],
              "tube_radius_mm": [28.0, 18.0], "tube_angles_deg": [90.0, 210.0, 330.0]},
    "base": {"rigid_body": "Base", "tangent_axis": "+y", "x_axis": "+x"},
    "tip": {"rigid_body": "Tip", "tangent_axis": "+y", "x_axis": "+x"},
    "levels": [
        {"name": n, "markers": [f"CBHA:{n}_t{i}" for i in (1, 2, 3)],
         **({"role": "junction"} if n == "junction" else {})}
        for n in LEVELS
    ],
}


def cfg_with(**sections):
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in CFG.items()}
    for key, value in sections.items():
        if value is None:
            data.pop(key, None)
        else:
            data[key] = value
    return config_from_dict(data)


KAPPA = np.linspace(0.0, 1.2 * np.pi / L, 25)   # straight to strongly bent
WORLDS = [
    (Rotation.identity(), np.zeros(3)),
    (Rotation.from_euler("XYZ", [35.0, -70.0, 120.0], degrees=True), np.array([512.0, -80.0, 1333.0])),
]


@pytest.mark.parametrize(("world_rot", "world_t"), WORLDS, ids=["identity", "rotated"])
def test_bent_arm_in_base_frame(world_rot, world_t):
    cap, truth = make_take(KAPPA, world_rot=world_rot, world_t=world_t,
                           base_offset=(5.0, -12.0, 3.0), tip_offset=(-4.0, 7.0, 2.0))
    cfg = cfg_with(base={**CFG["base"], "offset_mm": [5.0, -12.0, 3.0]},
                   tip={**CFG["tip"], "offset_mm": [-4.0, 7.0, 2.0]})
    poses = compute_poses(cap, cfg)
    assert poses.valid.all() and (poses.reason == "").all()
    np.testing.assert_allclose(poses.base, 0.0, atol=1e-9)
    np.testing.assert_allclose(poses.base_tangent, np.tile([0, 0, 1.0], (25, 1)))
    np.testing.assert_allclose(poses.tip, truth["tip"], atol=1e-6)
    np.testing.assert_allclose(poses.tip_tangent, truth["tip_tangent"], atol=1e-9)
    np.testing.assert_allclose(poses.tip_x, truth["tip_x"], atol=1e-9)
    assert poses.level_names == ("mid1", "junction", "mid2")
    for name in LEVELS:
        np.testing.assert_allclose(poses.levels[name], truth["levels"][name], atol=1e-6)
        assert not poses.level_missing[name].any()
    # world_to_base maps the world tip point to the base-frame tip.
    tip_world = truth["tip"] @ world_rot.as_matrix().T + world_t
    hom = np.concatenate([tip_world, np.ones((25, 1))], axis=1)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", poses.world_to_base, hom)[:, :3],
                               truth["tip"], atol=1e-6)
    assert poses.offsets_mm["base"].tolist() == [5.0, -12.0, 3.0]


def test_wrong_offset_gives_wrong_tip():
    """The offset really is applied (guards against an always-passing geometry test)."""
    cap, truth = make_take(KAPPA, world_rot=WORLDS[1][0], world_t=WORLDS[1][1],
                           tip_offset=(0.0, 10.0, 0.0))
    poses = compute_poses(cap, cfg_with())
    assert np.max(np.abs(poses.tip - truth["tip"])) > 5.0


def test_vectorised_matches_per_frame_scipy_oracle():
    rng = np.random.default_rng(1)
    n = 40
    cap, _ = make_take(rng.uniform(0, 0.01, n), world_rot=WORLDS[1][0], world_t=WORLDS[1][1])
    poses = compute_poses(cap, cfg_with())
    pb, qb = cap.position("Rigid Body", "Base"), cap.quaternion("Rigid Body", "Base")
    pt, qt = cap.position("Rigid Body", "Tip"), cap.quaternion("Rigid Body", "Tip")
    for k in range(n):  # slow oracle: one frame at a time with scipy
        rb, rt = Rotation.from_quat(qb[k]), Rotation.from_quat(qt[k])
        z = rb.apply([0, 1.0, 0])
        x = rb.apply([1.0, 0, 0])
        x = (x - x.dot(z) * z) / np.linalg.norm(x - x.dot(z) * z)
        basis = np.stack([x, np.cross(z, x), z])
        np.testing.assert_allclose(poses.tip[k], basis @ (pt[k] - pb[k]), atol=1e-9)
        np.testing.assert_allclose(poses.tip_tangent[k], basis @ rt.apply([0, 1.0, 0]), atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(qb), Rotation.from_quat(qb).as_matrix(), atol=1e-12)


def test_missing_tip_and_level_are_recorded_not_dropped(caplog):
    cap, truth = make_take(KAPPA, world_rot=WORLDS[1][0], world_t=WORLDS[1][1])
    data = cap.data.copy()
    tip_cols = cap.entity_columns("Rigid Body", "Tip")
    data[np.ix_([3, 4], tip_cols)] = np.nan
    base_cols = cap.entity_columns("Rigid Body", "Base")
    data[np.ix_([4, 9], base_cols)] = np.nan
    m2 = cap.entity_columns("Marker", "CBHA:mid1_t2")
    data[np.ix_([7], m2)] = np.nan
    from dataclasses import replace

    cap = replace(cap, data=data)
    with caplog.at_level(logging.WARNING, logger="phshape.take.poses"):
        poses = compute_poses(cap, cfg_with())
    assert poses.n_frames == 25 and poses.n_invalid == 3
    np.testing.assert_array_equal(np.flatnonzero(~poses.valid), [3, 4, 9])
    assert poses.reason[3] == "tip rigid body 'Tip' not tracked"
    assert poses.reason[4] == "base rigid body 'Base' not tracked; tip rigid body 'Tip' not tracked"
    assert poses.reason[9] == "base rigid body 'Base' not tracked"
    assert poses.invalid_reasons()["tip rigid body 'Tip' not tracked"] == 1
    assert np.isnan(poses.tip[3]).all() and np.isnan(poses.base[9]).all()
    # A missing level marker drops that level in that frame only.
    assert poses.valid[7] and poses.level_missing["mid1"][7]
    assert np.isnan(poses.levels["mid1"][7]).all()
    np.testing.assert_allclose(poses.levels["junction"][7], truth["levels"]["junction"][7], atol=1e-6)
    assert poses.level_missing["mid1"].sum() == 3  # frame 7, and 4 and 9 (no base frame)
    assert "3 of 25 frames have no base/tip pose" in caplog.text
    assert "22 of 25 frames" in poses.summary()


def test_virtual_bodies_from_markers_oriented_base_to_tip():
    cap, truth = make_take(KAPPA, world_rot=WORLDS[1][0], world_t=WORLDS[1][1])
    # Listing the base markers clockwise makes the raw normal point away from the tip.
    cfg = cfg_with(base={"markers": ["CBHA:base_t1", "CBHA:base_t3", "CBHA:base_t2"]},
                   tip={"markers": ["CBHA:tip_t1", "CBHA:tip_t2", "CBHA:tip_t3"]})
    poses = compute_poses(cap, cfg)
    assert poses.valid.all()
    # x points from the centroid to the first tube marker, at 90 deg (the body-based frame's y):
    # virtual (x, y, z) = (y, -x, z) of the body-based base frame.
    def to_virtual(v):
        return np.stack([v[:, 1], -v[:, 0], v[:, 2]], axis=1)

    np.testing.assert_allclose(poses.tip, to_virtual(truth["tip"]), atol=1e-6)
    np.testing.assert_allclose(poses.tip_tangent, to_virtual(truth["tip_tangent"]), atol=1e-9)
    np.testing.assert_allclose(poses.levels["mid2"], to_virtual(truth["levels"]["mid2"]),
                               atol=1e-6)
    assert np.all(poses.levels["mid1"][:, 2] > 0)  # the normal was flipped toward the tip


def test_fixed_base_pose():
    rot, t = WORLDS[1]
    cap, truth = make_take(KAPPA, world_rot=rot, world_t=t)
    w = rot.as_matrix()
    cfg = cfg_with(base={"position_mm": t.tolist(), "tangent": (w @ [0, 0, 1.0]).tolist(),
                         "x": (w @ [1.0, 0, 0]).tolist()})
    poses = compute_poses(cap, cfg)
    np.testing.assert_allclose(poses.tip, truth["tip"], atol=1e-6)


def test_reference_frames_estimate_pivot_offsets():
    kappa = np.concatenate([np.zeros(10), np.linspace(0.002, 0.01, 15)])
    true_base, true_tip = np.array([6.0, 0.0, -9.0]), np.array([-5.0, 0.0, 4.0])
    cap, truth = make_take(kappa, world_rot=WORLDS[1][0], world_t=WORLDS[1][1],
                           base_offset=true_base, tip_offset=true_tip)
    cfg = cfg_with(reference={"frames": [0, 9]})
    offsets, residual, used = estimate_offsets(cap, cfg)
    assert used == 10 and residual < 1e-6
    # Body +y is the tangent axis: only x and z are observable; y keeps the configured 0.
    np.testing.assert_allclose(offsets["base"], true_base, atol=1e-6)
    np.testing.assert_allclose(offsets["tip"], true_tip, atol=1e-6)
    poses = compute_poses(cap, cfg)
    np.testing.assert_allclose(poses.tip, truth["tip"], atol=1e-5)
    assert poses.reference_residual_mm < 1e-6
    with pytest.raises(ConfigError, match="not in synthetic.csv"):
        estimate_offsets(cap, cfg_with(reference={"frame": 999}))


def test_reference_without_levels_is_underdetermined():
    kappa = np.zeros(5)
    cap, _ = make_take(kappa, world_rot=WORLDS[1][0], world_t=WORLDS[1][1])
    with pytest.raises(ConfigError, match="do not determine"):
        estimate_offsets(cap, cfg_with(levels=None, reference={"frame": 2}))


def test_units_from_config_or_error():
    cap, truth = make_take(KAPPA, world_rot=WORLDS[1][0], world_t=WORLDS[1][1], units="m")
    from dataclasses import replace

    unknown = replace(cap, length_units=None)
    with pytest.raises(ConfigError, match=r"length_units"):
        compute_poses(unknown, cfg_with())
    poses = compute_poses(unknown, cfg_with(capture={"length_units": "m"}))
    np.testing.assert_allclose(poses.tip, truth["tip"], atol=1e-6)


def test_time_recomputed_from_frame_and_rate():
    frames = np.array([72210, 72211, 72212, 75773, 75774])
    cap, _ = make_take(np.zeros(5), world_rot=WORLDS[0][0], world_t=WORLDS[0][1],
                       round_time=3, frames=frames)
    poses = compute_poses(cap, cfg_with())
    assert poses.time_recomputed
    np.testing.assert_array_equal(poses.time, frames / 120.0)
    np.testing.assert_array_equal(poses.time_file, np.round(frames / 120.0, 3))
    assert not np.array_equal(poses.time, poses.time_file)


def test_lengths_table_joined_on_frame(tmp_path):
    cap, _ = make_take(np.zeros(6), world_rot=WORLDS[0][0], world_t=WORLDS[0][1])
    (tmp_path / "lengths.csv").write_text(
        "frame,L1,L2,L3,l1,l2,l3\n"
        "5,265,266,267,145,146,147\n0,260,261,262,140,141,142\n2,,263,264,142,143,144\n"
        "99,1,1,1,1,1,1\n"
    )
    data = {**CFG, "lengths": {"file": "lengths.csv", "total": ["L1", "L2", "L3"],
                               "section1": ["l1", "l2", "l3"]}}
    cfg = config_from_dict(data, tmp_path / "robot.toml")
    with pytest.raises(ConfigError, match=r"lengths.csv: the config has a \[lengths\] table"):
        compute_poses(cap, cfg)  # arrays in: poses never read the table themselves
    poses = compute_poses(cap, cfg, read_lengths(cfg))
    np.testing.assert_array_equal(poses.lengths_total[0], [260, 261, 262])
    np.testing.assert_array_equal(poses.lengths_section1[5], [145, 146, 147])
    assert np.isnan(poses.lengths_total[2, 0]) and poses.lengths_total[2, 1] == 263
    assert np.isnan(poses.lengths_total[[1, 3, 4]]).all()


def test_lengths_table_errors(tmp_path):
    from phshape.errors import CaptureFormatError

    cap, _ = make_take(np.zeros(3), world_rot=WORLDS[0][0], world_t=WORLDS[0][1])
    data = {**CFG, "lengths": {"file": "lengths.csv", "total": ["L1", "L2", "L3"]}}
    cfg = config_from_dict(data, tmp_path / "robot.toml")
    (tmp_path / "lengths.csv").write_text("frame,L1,L2\n0,1,2\n")
    with pytest.raises(CaptureFormatError, match=r"lengths.csv: lengths table has no column\(s\) L3"):
        read_lengths(cfg)
    (tmp_path / "lengths.csv").write_text("frame,L1,L2,L3\n0,1,2,3\n1,1,x,3\n")
    with pytest.raises(CaptureFormatError, match="line 3, column 3: column 'L2': expected a number"):
        read_lengths(cfg)
    (tmp_path / "lengths.csv").write_text("frame,L1,L2,L3\n0,1,2,3\n0,1,2,3\n")
    with pytest.raises(CaptureFormatError, match="repeats frame numbers"):
        read_lengths(cfg)


def test_unknown_rigid_body_is_a_clear_error():
    cap, _ = make_take(np.zeros(3), world_rot=WORLDS[0][0], world_t=WORLDS[0][1])
    with pytest.raises(InputError, match=r"no Rigid Body named 'End' \(the take has: Base, Tip\)"):
        compute_poses(cap, cfg_with(tip={"rigid_body": "End"}))


@pytest.mark.parametrize("module", ["phshape.take.poses", "phshape.take.config"])
def test_poses_and_config_do_not_import_pandas(module):
    import subprocess
    import sys

    code = f"import sys, {module}; print(','.join(m for m in ('pandas', 'pyarrow', 'matplotlib', 'typer') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""

"""The marker-cluster pose source (config ``cluster``), for takes without rigid bodies (C3D)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from phshape.errors import ConfigError
from phshape.io import read_take
from phshape.kinematics.actuation import SimulatorSettings
from phshape.pipeline.common import read_lengths
from phshape.pipeline.simulate import write_simulated_take
from phshape.sim.take import simulate_take
from phshape.take.config import config_from_dict, load_config
from phshape.take.poses import compute_poses

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def twin(tmp_path_factory):
    """The same simulated take written as Motive CSV and as C3D."""
    settings = SimulatorSettings.from_toml(ROOT / "configs" / "cbha.toml")
    take = simulate_take(settings, "random", 12, seed=8, occlusion=0.05)
    root = tmp_path_factory.mktemp("twin")
    return (write_simulated_take(take, root / "csv"),
            write_simulated_take(take, root / "c3d", take_format="c3d"))


def test_cluster_poses_equal_the_rigid_body_poses(twin):
    csv, c3d = twin
    cfg_csv, cfg_c3d = load_config(csv / "config.toml"), load_config(c3d / "config.toml")
    pc = compute_poses(read_take(csv / "take.csv"), cfg_csv, read_lengths(cfg_csv))
    p3 = compute_poses(read_take(c3d / "take.c3d"), cfg_c3d, read_lengths(cfg_c3d))
    np.testing.assert_array_equal(p3.frame, pc.frame + 1)          # C3D counts from 1
    np.testing.assert_array_equal(p3.valid, pc.valid)
    ok = pc.valid
    assert ok.sum() >= 8
    # the CSV rounds to 1 um (metres, 6 decimals); the C3D holds float32 mm
    np.testing.assert_allclose(p3.tip[ok], pc.tip[ok], atol=5e-3)
    np.testing.assert_allclose(p3.tip_tangent[ok], pc.tip_tangent[ok], atol=1e-4)
    for name in pc.level_names:
        np.testing.assert_allclose(p3.levels[name], pc.levels[name], atol=5e-3)
    # the fit residual is what Motive calls Mean Marker Error (the CSV's rigid-body column)
    cap = read_take(csv / "take.csv")
    for end, body in (("base", "Base"), ("tip", "Tip")):
        mme = cap.quality("Rigid Body", body)
        np.testing.assert_allclose(p3.fit_error_mm[end], mme, atol=2e-3)
        assert np.nanmean(p3.fit_error_mm[end]) > 0.05      # 0.3 mm noise: not zero


def test_cluster_without_layout_uses_the_first_full_frame(twin):
    """Without cluster_layout_mm: world axes at the first fully seen frame, centroid origin."""
    _, c3d = twin
    cap = read_take(c3d / "take.c3d")
    text = (c3d / "config.toml").read_text()
    text = re.sub(r"\ncluster_layout_mm = .*", "", text)
    (c3d / "no_layout.toml").write_text(text)
    cfg = load_config(c3d / "no_layout.toml")
    assert cfg.tip.cluster_layout_mm is None
    p = compute_poses(cap, cfg, read_lengths(cfg))
    names = cfg.tip.cluster
    pts = np.stack([cap.position("Marker", m) for m in names], axis=1)
    full = int(np.flatnonzero(np.isfinite(pts).all(axis=(1, 2)))[0])
    # At that frame the body is the identity pose at the centroid: the tip point is the centroid
    # expressed in the base frame.
    w2b = p.world_to_base[full]
    want = w2b[:3, :3] @ pts[full].mean(axis=0) + w2b[:3, 3]
    np.testing.assert_allclose(p.tip[full], want, atol=1e-9)


def base_doc(**tip):
    return {"robot": {"name": "r", "sections": 1, "section_lengths_mm": [100.0],
                      "tube_radius_mm": [10.0, 10.0]},
            "base": {"position_mm": [0, 0, 0], "tangent": [0, 0, 1], "x": [1, 0, 0]},
            "tip": tip}


@pytest.mark.parametrize(("tip", "match"), [
    ({"cluster": ["a", "b"]}, "at least 3"),
    ({"cluster": ["a", "b", "c"], "cluster_layout_mm": [[0, 0, 0], [1, 0, 0]]}, "one \\[x, y, z\\]"),
    ({"cluster": ["a", "b", "c"], "cluster_layout_mm": [[0, 0, 0], [1, 0, 0], [2, 0, 0]]},
     "collinear"),
    ({"cluster": ["a", "b", "c"], "tangent": [0, 0, 1]}, "do not apply"),
    ({"rigid_body": "T", "cluster_layout_mm": [[0, 0, 0]]}, "cluster source only"),
    ({"cluster": ["a", "b", "c"], "markers": ["a", "b", "c"]}, "exactly one source"),
])
def test_bad_cluster_configs(tip, match):
    with pytest.raises(ConfigError, match=match):
        config_from_dict(base_doc(**tip))


def test_the_vicon_example_in_docs_config_md_loads(tmp_path):
    text = (ROOT / "docs" / "config.md").read_text()
    block = re.search(r"Example for a Vicon.*?```toml\n(.*?)```", text, re.S).group(1)
    (tmp_path / "vicon.toml").write_text(block)
    cfg = load_config(tmp_path / "vicon.toml")
    assert cfg.base.source == cfg.tip.source == "cluster"
    assert len(cfg.base.cluster_layout_mm) == 4 and cfg.tip.cluster_layout_mm is None
    assert cfg.tip.offset_mm == (0.0, 0.0, -12.0) and cfg.junction_level == "junction"

"""The two-arm-rope scene (phshape.sim.chain): rope statics, coupling, markers, chain config."""

import numpy as np
import pytest

from phshape.kinematics.actuation import SimulatorSettings
from phshape.kinematics.rod_statics import G0
from phshape.sim.chain import ChainSceneSettings, chain_config_text, simulate_chain, solve_rope
from phshape.take.chain import chain_config_from_dict

# End-to-end runs of the command (seconds each): part of the full suite, not the fast subset.
pytestmark = pytest.mark.slow

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib


def test_rope_is_a_clamped_inextensible_hanging_rod():
    sc = ChainSceneSettings()
    a, c = np.array([[-180.0, 1000.0, 10.0]]), np.array([[170.0, 1020.0, -5.0]])
    ang = np.deg2rad(sc.clip_angle_deg)
    ta = np.array([[np.sin(ang), np.cos(ang), 0.0]])
    tc = np.array([[np.sin(ang), -np.cos(ang), 0.0]])
    rope, _ = solve_rope(a, ta, c, tc, sc)
    assert rope.success.all()
    p, t = rope.positions[0], rope.tangents[0]
    np.testing.assert_allclose(p[0], a[0], atol=1e-6)
    np.testing.assert_allclose(p[-1], c[0], atol=1e-3)
    np.testing.assert_allclose(t[0], ta[0] / np.linalg.norm(ta), atol=1e-6)
    np.testing.assert_allclose(t[-1], tc[0] / np.linalg.norm(tc), atol=1e-3)
    length = np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))
    assert length == pytest.approx(sc.rope_length_mm, rel=2e-3)       # inextensible
    # the clips carry the rope's weight (straight down), and it hangs below both ends
    weight = sc.rope_mass_g * 1e-3 * G0
    np.testing.assert_allclose(rope.end_forces[0].sum(axis=0), [0.0, -weight, 0.0], atol=1e-4)
    assert p[:, 1].min() < min(a[0, 1], c[0, 1]) - 30.0


def test_chain_scene_markers_truth_and_config():
    settings = SimulatorSettings.from_toml("configs/cbha.toml")
    take = simulate_chain(settings, 3, seed=2, noise_mm=0.0)
    assert take.success.all()
    # the rope hangs from the arms' tips (the joints are shared points)
    tip1 = take.arm_world(0, take.arms[0].positions[:, -1])
    tip2 = take.arm_world(1, take.arms[1].positions[:, -1])
    np.testing.assert_allclose(take.rope.positions[:, 0], tip1, atol=1e-6)
    np.testing.assert_allclose(take.rope.positions[:, -1], tip2, atol=1e-2)
    # the rope pulls both tips down by about half its weight each (one-way load on the arms)
    fy = take.rope.end_forces[:, :, 1]
    assert np.all(fy < 0)
    # collar centroids are on the rope's centre line
    j = int(np.argmin(np.abs(take.rope.s - take.rope_level_s[3])))
    centroid = np.mean([take.markers_measured[f"Rope:r3_t{i}"] for i in (1, 2, 3)], axis=0)
    np.testing.assert_allclose(centroid, take.rope.positions[:, j], atol=1e-9)
    cfg = chain_config_from_dict(tomllib.loads(chain_config_text(take)))
    assert cfg.link_names == ("arm1", "rope", "arm2")
    assert cfg.links[2].base.rigid_body == "Tip2" and cfg.links[2].base.tangent_axis == "-z"
    for link in cfg.links:
        for level in link.levels:
            for m in level.markers:
                assert m in take.markers_measured

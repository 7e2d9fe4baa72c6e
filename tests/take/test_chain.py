"""Chain geometry and chain config (phshape.take.chain; thesis 5.3.1 C1 and 5.3.2 C0 joints)."""

from pathlib import Path

import numpy as np
import pytest

from phshape.errors import ConfigError, InputError
from phshape.take.chain import (
    JointConfig,
    LinkEnds,
    build_chain,
    chain_config_from_dict,
    joint_continuity,
    load_chain_config,
    resolve_joints,
)

ROOT = Path(__file__).resolve().parents[2]


def _arc(start, tangent, normal, radius, angle):
    """End point and end tangent of a circular arc, shape (n, 3) each; also a sampler."""
    start, tangent, normal = (np.asarray(a, float) for a in (start, tangent, normal))
    radius, angle = np.asarray(radius, float), np.asarray(angle, float)
    centre = start + radius[:, None] * normal

    def at(frac):
        a = angle[:, None] * frac
        return centre + radius[:, None] * (-np.cos(a) * normal + np.sin(a) * tangent)

    def tan_at(frac):
        a = angle[:, None] * frac
        return np.sin(a) * normal + np.cos(a) * tangent

    return at, tan_at


def _two_arcs(n=5):
    """Two planar arcs joined C1 (an S-shape), batched over n frames with different radii."""
    rng = np.random.default_rng(3)
    r1, r2 = rng.uniform(120, 250, n), rng.uniform(100, 200, n)
    a1, a2 = rng.uniform(0.5, 1.1, n), rng.uniform(0.4, 1.0, n)
    ez, ex = np.tile([0.0, 0.0, 1.0], (n, 1)), np.tile([1.0, 0.0, 0.0], (n, 1))
    at1, tan1 = _arc(np.zeros((n, 3)), ez, ex, r1, a1)
    b, tb = at1(1.0), tan1(1.0)
    # the second arc bends the other way, starting with the first arc's end tangent (C1)
    nb = -(ex - np.einsum("ni,ni->n", ex, tb)[:, None] * tb)
    nb /= np.linalg.norm(nb, axis=1, keepdims=True)
    at2, tan2 = _arc(b, tb, nb, r2, a2)
    return (at1, tan1), (at2, tan2)


def test_c1_arcs_share_point_and_tangent_exactly():
    (at1, tan1), (at2, tan2) = _two_arcs()
    ends = [LinkEnds(at1(0.0), tan1(0.0), at1(1.0), tan1(1.0)),
            LinkEnds(None, None, at2(1.0), tan2(1.0))]
    joints = [JointConfig(0, "a", "b", "C1", "previous")]
    herm = resolve_joints(ends, joints)
    curves = build_chain(herm)
    assert all(np.all(np.asarray(c.status) == "ok") for c in curves)
    e1, e2 = np.asarray(curves[0].evaluate([1.0]))[:, 0], np.asarray(curves[1].evaluate([0.0]))[:, 0]
    np.testing.assert_allclose(e1, at1(1.0), atol=1e-9)
    np.testing.assert_allclose(e2, at1(1.0), atol=1e-9)
    gap, angle = joint_continuity(curves)
    assert np.max(gap) < 1e-9
    assert np.max(angle) < 1e-9
    d1 = np.asarray(curves[0].evaluate([1.0], nu=1))[:, 0]
    d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
    np.testing.assert_allclose(d1, tan1(1.0), atol=1e-9)
    # both chain ends are the arcs' ends, and the curves stay close to the arcs
    np.testing.assert_allclose(np.asarray(curves[1].evaluate([1.0]))[:, 0], at2(1.0), atol=1e-9)
    for (at, _), c in zip(_two_arcs(), curves, strict=True):
        mids = np.stack([at(f) for f in (0.25, 0.5, 0.75)], axis=1)
        assert np.max(c.closest_point(mids).distance) < 0.5


def test_c1_joint_ignores_the_other_sides_tangent_and_next_point_option():
    (at1, tan1), (at2, tan2) = _two_arcs(3)
    wrong = np.tile([0.0, 1.0, 0.0], (3, 1))
    ends = [LinkEnds(at1(0.0), tan1(0.0), at1(1.0), tan1(1.0)),
            LinkEnds(at1(1.0) + 5.0, wrong, at2(1.0), tan2(1.0))]
    herm = resolve_joints(ends, [JointConfig(0, "a", "b", "C1", "previous")])
    np.testing.assert_allclose(herm[1].base, at1(1.0))
    np.testing.assert_allclose(herm[1].base_tangent, tan1(1.0), atol=1e-12)
    herm = resolve_joints(ends, [JointConfig(0, "a", "b", "C1", "next")])
    np.testing.assert_allclose(herm[0].tip, at1(1.0) + 5.0)
    np.testing.assert_allclose(herm[0].tip_tangent, wrong)
    herm = resolve_joints(ends, [JointConfig(0, "a", "b", "C1", "mean")])
    np.testing.assert_allclose(herm[0].tip, at1(1.0) + 2.5)


def test_c0_joint_keeps_each_sides_tangent():
    (at1, tan1), (at2, tan2) = _two_arcs(4)
    own = tan2(0.0) + np.array([0.4, 0.3, -0.2])        # the second link's own tangent
    own_unit = own / np.linalg.norm(own, axis=1, keepdims=True)
    ends = [LinkEnds(at1(0.0), tan1(0.0), at1(1.0), tan1(1.0)),
            LinkEnds(at1(1.0) + 3.0, own, at2(1.0), tan2(1.0))]
    curves = build_chain(resolve_joints(ends, [JointConfig(0, "a", "b", "C0", "previous")]))
    d1 = np.asarray(curves[0].evaluate([1.0], nu=1))[:, 0]
    d2 = np.asarray(curves[1].evaluate([0.0], nu=1))[:, 0]
    np.testing.assert_allclose(d1 / np.linalg.norm(d1, axis=1, keepdims=True), tan1(1.0),
                               atol=1e-9)
    np.testing.assert_allclose(d2 / np.linalg.norm(d2, axis=1, keepdims=True), own_unit,
                               atol=1e-9)
    gap, angle = joint_continuity(curves)
    assert np.max(gap) < 1e-9                       # the point is still shared (from "previous")
    expected = np.arccos(np.clip(np.einsum("ni,ni->n", tan1(1.0), own_unit), -1, 1))
    np.testing.assert_allclose(angle[:, 0], expected, atol=1e-9)
    assert np.min(angle) > 0.1


def test_vectorised_chain_matches_per_frame_oracle():
    (at1, tan1), (at2, tan2) = _two_arcs(4)
    ends = [LinkEnds(at1(0.0), tan1(0.0), at1(1.0), tan1(1.0)),
            LinkEnds(None, None, at2(1.0), tan2(1.0))]
    joints = [JointConfig(0, "a", "b", "C1", "previous")]
    batch = build_chain(resolve_joints(ends, joints))
    for f in range(4):
        one = [LinkEnds(*(None if v is None else v[f:f + 1] for v in
                          (e.base, e.base_tangent, e.tip, e.tip_tangent))) for e in ends]
        single = build_chain(resolve_joints(one, joints))
        for cb, cs in zip(batch, single, strict=True):
            np.testing.assert_allclose(np.asarray(cb.control_points)[f],
                                       np.asarray(cs.control_points)[0], atol=1e-8)


def test_missing_frames_are_recorded_not_raised():
    (at1, tan1), (at2, tan2) = _two_arcs(3)
    tip = at1(1.0)
    tip[1] = np.nan
    ends = [LinkEnds(at1(0.0), tan1(0.0), tip, tan1(1.0)),
            LinkEnds(None, None, at2(1.0), tan2(1.0))]
    curves = build_chain(resolve_joints(ends, [JointConfig(0, "a", "b", "C1", "previous")]))
    for c in curves:
        assert list(np.asarray(c.status) == "ok") == [True, False, True]


def test_resolve_joints_errors():
    (at1, tan1), _ = _two_arcs(2)
    ends = [LinkEnds(at1(0.0), tan1(0.0), at1(1.0), tan1(1.0)),
            LinkEnds(None, None, at1(1.0), tan1(1.0))]
    with pytest.raises(InputError, match="C0"):
        resolve_joints(ends, [JointConfig(0, "a", "b", "C0", "previous")])
    with pytest.raises(InputError, match="joints"):
        resolve_joints(ends, [])


# ---- config ----------------------------------------------------------------------------------

def _doc(**over):
    doc = {
        "links": [
            {"name": "arm1", "base": {"rigid_body": "B1"}, "tip": {"rigid_body": "T1"},
             "levels": [{"name": "m", "markers": ["a", "b", "c"]}]},
            {"name": "rope", "base": {"markers": ["r1", "r2", "r3"]},
             "tip": {"markers": ["s1", "s2", "s3"]}, "length_mm": 400.0,
             "tangent_scale": "length"},
        ],
        "joints": [{"links": ["arm1", "rope"], "continuity": "C0"}],
    }
    doc.update(over)
    return doc


def test_valid_config():
    cfg = chain_config_from_dict(_doc())
    assert cfg.link_names == ("arm1", "rope")
    assert cfg.joints[0].continuity == "C0" and cfg.joints[0].point == "previous"
    assert cfg.links[0].levels[0].markers == ("a", "b", "c")
    assert cfg.links[1].tangent_scale == "length" and cfg.links[1].length_mm == 400.0


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.update(bogus=1), "unknown key.*'bogus'.*valid keys: capture, chain, links"),
    (lambda d: d["links"][0].update(colour="red"), "unknown key.*'colour'.*valid keys: name"),
    (lambda d: d["links"][0]["base"].update(axis="+z"), "unknown key.*'axis'"),
    (lambda d: d["joints"][0].update(continuity="C2"), "must be one of 'C1', 'C0'"),
    (lambda d: d["joints"][0].update(point="left"), "must be one of 'previous', 'next', 'mean'"),
    (lambda d: d["joints"][0].update(links=["rope", "arm1"]), "consecutive links"),
    (lambda d: d.update(joints=[]), "2 links need 1 joints"),
    (lambda d: d["joints"][0].pop("continuity"), "needs continuity"),
    (lambda d: d["links"][1].pop("base"), "needs a pose source for .*'rope' base"),
    (lambda d: d["links"][0].pop("base"), "first link needs a base"),
    (lambda d: d["links"][1].update(name="arm1"), "link names must be unique"),
    (lambda d: d["links"][1].pop("length_mm"), "needs length_mm"),
    (lambda d: d["links"][0].update(length_mm=-3), "positive number"),
    (lambda d: d.update(links=[]), "at least one link"),
])
def test_config_errors(mutate, message):
    doc = _doc()
    mutate(doc)
    with pytest.raises(ConfigError, match=message):
        chain_config_from_dict(doc)


def test_c1_joint_needs_only_the_point_side():
    doc = _doc()
    doc["joints"][0]["continuity"] = "C1"
    del doc["links"][1]["base"]
    assert chain_config_from_dict(doc).links[1].base is None
    doc["joints"][0]["point"] = "next"
    with pytest.raises(ConfigError, match="'rope' base"):
        chain_config_from_dict(doc)


def test_load_chain_config_files(tmp_path):
    cfg = load_chain_config(ROOT / "data" / "two_arm_rope" / "chain.toml")
    assert cfg.link_names == ("arm1", "rope", "arm2")
    assert [j.continuity for j in cfg.joints] == ["C0", "C0"]
    bad = tmp_path / "c.toml"
    bad.write_text("[[links]]\nname = 'a'\nbase = {rigid_body = 'B'}\ntip = 3\n")
    with pytest.raises(ConfigError, match="must be a table"):
        load_chain_config(bad)
    bad.write_text("[[links]\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_chain_config(bad)
    with pytest.raises(ConfigError, match="not found"):
        load_chain_config(tmp_path / "missing.toml")

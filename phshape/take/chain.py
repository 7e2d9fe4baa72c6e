"""Multi-link soft continuum chains (thesis chapter 5): config and chain geometry.

A chain is an ordered list of links (thesis eq. 5.1), each a soft continuum link whose shape is one
minimum-energy quintic PH curve built from its four boundary conditions (Ps, ds, Pf, df), and the
joints between consecutive links:

``C1`` (thesis 5.3.1, eqs. 5.2-5.5)
    The two links share the joint point *and* the tangent: ``r_i(1) = r_{i+1}(0) = B`` and
    ``r_i'(1) || r_{i+1}'(0) = d_m``.
``C0`` (thesis 5.3.2, eqs. 5.6-5.9)
    The two links share the joint point only; each side keeps its own tangent (``d_f`` of link i,
    ``d_ss`` of link i + 1), measured by its own pose source.

The closed loop of the thesis (two CBHA arms holding a rope, section 5.4, Table 5.1) is the chain
``arm1 -(C0)- rope -(C0)- arm2`` with both arm bases fixed: the loop closes through the ground, so
the links themselves form an open chain A-B-C-D.

This module is numpy-only (no pandas, no matplotlib): :func:`load_chain_config` parses the TOML
chain config into frozen dataclasses, :func:`resolve_joints` turns per-link measured end poses into
per-link Hermite data that obey the joints, :func:`build_chain` builds the curves and
:func:`joint_continuity` measures how well the built curves meet at the joints.

Conventions: every array is batch first, ``(n_frames, 3)`` for points and tangents, in millimetres,
in one common frame for all links (the capture's world frame, see ``phshape chain``). Tangents are
directions (any positive length); ``NaN`` rows mark frames where a pose is missing.

Config format (docs/chain.md)
-----------------------------
::

    [capture]                      # as in the single-arm config (length_units, up_axis, ...)
    [chain]                        # optional: name
    [[links]]                      # ordered, base of the chain first
    name = "arm1"
    length_mm = 260.0              # optional: nominal length (tangent_scale "length")
    tangent_scale = "chord"        # optional: "chord" | "length" | "raw" (--tangent-scale wins)
    calibration = "cal.json"       # optional: accepted and recorded, not applied yet
    base = { rigid_body = "Base1" }        # the single-arm [base]/[tip] source kinds
    tip = { rigid_body = "Tip1" }
    [[links.levels]]               # tracked backbone points of this link (single-arm [[levels]])
    name = "mid1"
    markers = ["a", "b", "c"]
    [[joints]]                     # one per pair of consecutive links, in order
    links = ["arm1", "rope"]       # optional check of the order
    continuity = "C0"              # "C1" | "C0"
    point = "previous"             # the joint point: "previous" (link i's tip source), "next"
                                   # (link i+1's base source) or "mean"; C1 also takes the shared
                                   # tangent from the same side(s)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phshape.curves import get_family
from phshape.errors import InputError
from phshape.take.config import (
    EULER_ORDERS,
    LENGTH_UNITS,
    UP_AXES,
    BodyConfig,
    CaptureConfig,
    LevelConfig,
    ParseContext,
    parse_body,
    parse_level,
    read_toml,
)

CONTINUITIES = ("C1", "C0")
JOINT_POINTS = ("previous", "next", "mean")

_SECTIONS = ("capture", "chain", "links", "joints")
_CAPTURE_KEYS = ("length_units", "up_axis", "rotation_type")
_CHAIN_KEYS = ("name",)
_LINK_KEYS = ("name", "base", "tip", "levels", "length_mm", "tangent_scale", "calibration")
TANGENT_SCALES = ("chord", "length", "raw")
_JOINT_KEYS = ("links", "continuity", "point")


@dataclass(frozen=True)
class LinkConfig:
    """One ``[[links]]`` entry.

    ``base`` / ``tip`` are None where a joint supplies the end (a C1 joint whose point comes from
    the other side).
    """

    name: str
    base: BodyConfig | None
    tip: BodyConfig | None
    levels: tuple[LevelConfig, ...] = ()
    length_mm: float | None = None
    calibration: Path | None = None
    tangent_scale: str | None = None

    @property
    def level_names(self) -> tuple[str, ...]:
        return tuple(lv.name for lv in self.levels)


@dataclass(frozen=True)
class JointConfig:
    """One ``[[joints]]`` entry: between ``links[index]`` and ``links[index + 1]``."""

    index: int
    previous: str
    next: str
    continuity: str = "C1"
    point: str = "previous"


@dataclass(frozen=True)
class ChainConfig:
    """A validated chain config (see the module docstring)."""

    path: Path | None
    capture: CaptureConfig
    links: tuple[LinkConfig, ...]
    joints: tuple[JointConfig, ...]
    name: str = "chain"

    @property
    def link_names(self) -> tuple[str, ...]:
        return tuple(link.name for link in self.links)


# ---- parsing ---------------------------------------------------------------------------------

def _capture(ctx: ParseContext, table) -> CaptureConfig:
    c = ctx.keys(table, _CAPTURE_KEYS, "[capture]")
    rot = c.get("rotation_type", "auto")
    if isinstance(rot, str) and rot.upper() in EULER_ORDERS:
        rot = rot.upper()
    return CaptureConfig(
        length_units=ctx.string(c.get("length_units", "auto"), "[capture] length_units",
                                LENGTH_UNITS),
        up_axis=ctx.string(c.get("up_axis", "y"), "[capture] up_axis", UP_AXES),
        rotation_type=ctx.string(rot, "[capture] rotation_type",
                                 ("auto", "Quaternion", *EULER_ORDERS)),
    )


def _link(ctx: ParseContext, table, i: int, root: Path) -> LinkConfig:
    where = f"[[links]] #{i + 1}"
    t = ctx.keys(table, _LINK_KEYS, where)
    if "name" not in t:
        raise ctx.err(where, "needs a name")
    name = ctx.string(t["name"], f"{where} name")
    where = f"[[links]] {name!r}"
    base = parse_body(ctx, t["base"], f"links.{name}.base") if "base" in t else None
    tip = parse_body(ctx, t["tip"], f"links.{name}.tip") if "tip" in t else None
    raw = t.get("levels", [])
    if not isinstance(raw, list):
        raise ctx.err(f"{where} levels", "must be an array of tables ([[links.levels]])")
    levels = tuple(parse_level(ctx, lv, j) for j, lv in enumerate(raw))
    names = [lv.name for lv in levels]
    if len(set(names)) != len(names):
        raise ctx.err(f"{where} levels", f"level names must be unique, got {names}")
    length = t.get("length_mm")
    if length is not None and (isinstance(length, bool) or not isinstance(length, (int, float))
                               or not np.isfinite(length) or length <= 0):
        raise ctx.err(f"{where} length_mm", f"must be a positive number (mm), got {length!r}")
    ts = None
    if "tangent_scale" in t:
        ts = ctx.string(t["tangent_scale"], f"{where} tangent_scale", TANGENT_SCALES)
        if ts == "length" and length is None:
            raise ctx.err(f"{where} tangent_scale", "\"length\" needs length_mm")
    cal = None
    if "calibration" in t:
        cal = Path(ctx.string(t["calibration"], f"{where} calibration")).expanduser()
        if not cal.is_absolute():
            cal = root / cal
    return LinkConfig(name, base, tip, levels, None if length is None else float(length), cal,
                      ts)


def _joint(ctx: ParseContext, table, i: int, links: Sequence[LinkConfig]) -> JointConfig:
    prev, nxt = links[i].name, links[i + 1].name
    where = f"[[joints]] #{i + 1} ({prev} -> {nxt})"
    t = ctx.keys(table, _JOINT_KEYS, where)
    if "links" in t:
        got = ctx.names(t["links"], f"{where} links", 2)
        if got != (prev, nxt):
            raise ctx.err(f"{where} links", f"joint {i + 1} joins consecutive links "
                          f"[{prev!r}, {nxt!r}] (joints are listed in link order), got "
                          f"{list(got)!r}")
    if "continuity" not in t:
        raise ctx.err(where, "needs continuity = \"C1\" (shared point and tangent, thesis "
                      "5.3.1) or \"C0\" (shared point only, thesis 5.3.2)")
    cont = t["continuity"]
    if isinstance(cont, str):
        cont = cont.upper()
    cont = ctx.string(cont, f"{where} continuity", CONTINUITIES)
    point = ctx.string(t.get("point", "previous"), f"{where} point", JOINT_POINTS)
    before, after = links[i].tip, links[i + 1].base
    need = []
    if cont == "C0":
        # each side keeps its own tangent, so each needs its own pose source (thesis eq. 5.7, 5.9)
        if before is None:
            need.append(f"[[links]] {prev!r} tip (its own tangent at a C0 joint)")
        if after is None:
            need.append(f"[[links]] {nxt!r} base (its own tangent at a C0 joint)")
    else:
        if point in ("previous", "mean") and before is None:
            need.append(f"[[links]] {prev!r} tip (point = {point!r})")
        if point in ("next", "mean") and after is None:
            need.append(f"[[links]] {nxt!r} base (point = {point!r})")
    if need:
        raise ctx.err(where, "needs a pose source for " + " and ".join(need))
    return JointConfig(i, prev, nxt, cont, point)


def chain_config_from_dict(data: dict, path: Path | str | None = None) -> ChainConfig:
    """Validate a parsed chain TOML document; ``path`` anchors relative file paths."""
    path = Path(path).resolve() if path is not None else None
    ctx = ParseContext(path)
    root = path.parent if path else Path.cwd()
    ctx.keys(data, _SECTIONS, "top level")
    capture = _capture(ctx, data.get("capture", {}))
    chain = ctx.keys(data.get("chain", {}), _CHAIN_KEYS, "[chain]")
    name = ctx.string(chain.get("name", "chain"), "[chain] name")
    raw_links = data.get("links")
    if not isinstance(raw_links, list) or not raw_links:
        raise ctx.err("[[links]]", "the chain needs at least one link ([[links]] with name, base, "
                      "tip and levels)")
    links = tuple(_link(ctx, t, i, root) for i, t in enumerate(raw_links))
    names = [link.name for link in links]
    if len(set(names)) != len(names):
        raise ctx.err("[[links]]", f"link names must be unique, got {names}")
    if links[0].base is None:
        raise ctx.err(f"[[links]] {names[0]!r}", "the first link needs a base source")
    if links[-1].tip is None:
        raise ctx.err(f"[[links]] {names[-1]!r}", "the last link needs a tip source")
    raw_joints = data.get("joints", [])
    if not isinstance(raw_joints, list):
        raise ctx.err("[[joints]]", "must be an array of tables ([[joints]])")
    if len(raw_joints) != len(links) - 1:
        raise ctx.err("[[joints]]", f"{len(links)} links need {len(links) - 1} joints (one per "
                      f"pair of consecutive links), got {len(raw_joints)}")
    joints = tuple(_joint(ctx, t, i, links) for i, t in enumerate(raw_joints))
    return ChainConfig(path, capture, links, joints, name)


def load_chain_config(path) -> ChainConfig:
    """Read and validate a chain config (TOML).

    Raises
    ------
    ConfigError
        Missing file, TOML syntax errors, unknown keys (listing the valid ones), joints that do not
        match the links, or ends without the pose source a joint needs.
    """
    path = Path(path)
    return chain_config_from_dict(read_toml(path, "chain config"), path)


# ---- geometry --------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class LinkEnds:
    """Measured end poses of one link (world mm); ``None`` where the link has no source there.

    Attributes
    ----------
    base, base_tangent, tip, tip_tangent : ndarray, shape (n_frames, 3), or None
    """

    base: np.ndarray | None = None
    base_tangent: np.ndarray | None = None
    tip: np.ndarray | None = None
    tip_tangent: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class LinkHermite:
    """Boundary conditions of one link after the joints are applied (thesis Table 5.1).

    Attributes
    ----------
    base, base_tangent, tip, tip_tangent : ndarray, shape (n_frames, 3)
        Points in mm; unit tangents. NaN rows where a pose is missing.
    """

    base: np.ndarray
    base_tangent: np.ndarray
    tip: np.ndarray
    tip_tangent: np.ndarray


def _unit(v: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _arr(v, name: str, n: int | None) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[1] != 3 or (n is not None and a.shape[0] != n):
        want = f"({n}, 3)" if n is not None else "(n_frames, 3)"
        raise InputError(f"`{name}` must have shape {want}, got {np.shape(v)}.")
    return a


def resolve_joints(ends: Sequence[LinkEnds], joints: Sequence[JointConfig]) -> list[LinkHermite]:
    """Per-link Hermite data from the measured ends and the joints (vectorised over frames).

    At joint ``j`` between links ``j`` and ``j + 1`` the joint point ``B`` is link ``j``'s tip
    point (``point = "previous"``), link ``j + 1``'s base point (``"next"``) or their mean, and
    both links use it (thesis eqs. 5.2, 5.4, 5.6, 5.8). ``C1`` joints also share one tangent
    ``d_m`` taken from the same side(s) (eqs. 5.3, 5.5); ``C0`` joints keep each side's own
    tangent (eqs. 5.7, 5.9).

    Parameters
    ----------
    ends : sequence of LinkEnds
        One per link, in chain order; arrays of shape (n_frames, 3).
    joints : sequence of JointConfig
        ``len(ends) - 1`` joints in order.

    Returns
    -------
    list of LinkHermite
    """
    if len(joints) != len(ends) - 1:
        raise InputError(f"{len(ends)} links need {len(ends) - 1} joints, got {len(joints)}.")
    n = None
    for e in ends:
        for k in ("base", "base_tangent", "tip", "tip_tangent"):
            v = getattr(e, k)
            if v is not None:
                n = _arr(v, k, None).shape[0]
                break
        if n is not None:
            break
    if n is None:
        raise InputError("no link has a pose.")
    # working copies: [base, base_tangent, tip, tip_tangent] per link (None where absent)
    work = []
    for i, e in enumerate(ends):
        row = []
        for k in ("base", "base_tangent", "tip", "tip_tangent"):
            v = getattr(e, k)
            row.append(None if v is None else _arr(v, f"ends[{i}].{k}", n).copy())
        if (row[0] is None) != (row[1] is None) or (row[2] is None) != (row[3] is None):
            raise InputError(f"ends[{i}]: a point and its tangent come together.")
        for t in (1, 3):
            if row[t] is not None:
                row[t] = _unit(row[t])
        work.append(row)
    for jt in joints:
        i = jt.index
        prev, nxt = work[i], work[i + 1]
        p_prev, t_prev = prev[2], prev[3]
        p_next, t_next = nxt[0], nxt[1]
        if jt.point == "previous" or p_next is None:
            if p_prev is None:
                raise InputError(f"joint {i + 1}: neither side has a pose.")
            point, tangent = p_prev, t_prev
        elif jt.point == "next" or p_prev is None:
            point, tangent = p_next, t_next
        else:
            point = 0.5 * (p_prev + p_next)
            tangent = _unit(t_prev + t_next)
        if jt.continuity == "C1":
            t_prev_new = t_next_new = tangent
        else:
            if t_prev is None or t_next is None:
                raise InputError(f"joint {i + 1} is C0: both sides need their own tangent.")
            t_prev_new, t_next_new = t_prev, t_next
        prev[2], prev[3] = point.copy(), t_prev_new.copy()
        nxt[0], nxt[1] = point.copy(), t_next_new.copy()
    out = []
    for i, row in enumerate(work):
        if any(v is None for v in row):
            raise InputError(f"link {i + 1} has an end without a pose source and no joint that "
                             "supplies it.")
        out.append(LinkHermite(*row))
    return out


def build_chain(hermite: Sequence[LinkHermite], *,
                tangent_scale: str | Sequence[str] = "chord",
                lengths: Sequence[float | np.ndarray | None] | None = None,
                selection: str = "min-energy", energy: str = "bending") -> list:
    """One quintic PH curve per link (thesis 5.4: three quintic PH curves for the closed loop).

    Parameters
    ----------
    hermite : sequence of LinkHermite
        From :func:`resolve_joints`.
    tangent_scale : {"chord", "length", "raw"} or sequence of them (one per link)
        Tangent magnitudes (``length`` needs ``lengths``).
    lengths : sequence of (float or ndarray, shape (n_frames,)) or None, optional
        Per-link backbone length for ``tangent_scale="length"``.
    selection, energy : str
        Free-angle selection of the quintic PH family (default: minimum bending energy, eq. 1.2).

    Returns
    -------
    list of QuinticPHCurve
        One curve object per link over all frames; frames with missing poses have a status other
        than ``"ok"``.
    """

    cls = get_family("quintic-ph")
    curves = []
    scales = [tangent_scale] * len(hermite) if isinstance(tangent_scale, str) \
        else list(tangent_scale)
    for i, h in enumerate(hermite):
        length = None if lengths is None else lengths[i]
        if scales[i] == "length" and length is None:
            raise InputError(f"link {i + 1}: tangent scale 'length' needs the link's length_mm.")
        curves.append(cls.from_hermite(h.base, h.base_tangent, h.tip, h.tip_tangent,
                                       tangent_scale=scales[i], length=length,
                                       selection=selection, energy=energy))
    return curves


def joint_continuity(curves: Sequence) -> tuple[np.ndarray, np.ndarray]:
    """Gap and tangent angle between consecutive curves at each joint.

    Returns
    -------
    gap_mm : ndarray, shape (n_frames, n_joints)
        ``|r_{i+1}(0) - r_i(1)|``.
    angle_rad : ndarray, shape (n_frames, n_joints)
        Angle between ``r_i'(1)`` and ``r_{i+1}'(0)`` (0 at a C1 joint).
    """
    gaps, angles = [], []
    for a, b in zip(curves[:-1], curves[1:], strict=True):
        pa, pb = np.asarray(a.evaluate([1.0]))[:, 0], np.asarray(b.evaluate([0.0]))[:, 0]
        ta = _unit(np.asarray(a.evaluate([1.0], nu=1))[:, 0])
        tb = _unit(np.asarray(b.evaluate([0.0], nu=1))[:, 0])
        gaps.append(np.linalg.norm(pb - pa, axis=1))
        cos = np.clip(np.einsum("ni,ni->n", ta, tb), -1.0, 1.0)
        sin = np.linalg.norm(np.cross(ta, tb), axis=1)
        angles.append(np.arctan2(sin, cos))
    n = np.asarray(curves[0].status).shape[0]
    if not gaps:
        return np.zeros((n, 0)), np.zeros((n, 0))
    return np.stack(gaps, axis=1), np.stack(angles, axis=1)


__all__ = [
    "CONTINUITIES", "JOINT_POINTS", "ChainConfig", "JointConfig", "LinkConfig", "LinkEnds",
    "LinkHermite", "build_chain", "chain_config_from_dict", "joint_continuity",
    "load_chain_config", "resolve_joints",
]

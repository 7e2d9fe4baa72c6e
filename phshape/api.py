"""The Python API for notebooks and scripts: the same functions the commands are built on.

A worked example (docs/api.md runs it in the tests)::

    import phshape

    take = phshape.read_take("data/cbha_trajectory/take.csv")
    cfg = phshape.load_config("data/cbha_trajectory/config.toml")
    poses = phshape.compute_poses(take, cfg)
    shapes = phshape.reconstruct(poses, cfg, family="quintic-ph")
    shapes.sample(50)        # (n_frames, 50, 3) backbone points, mm, base frame
    shapes.length()          # (n_frames,) arc length, mm
    shapes.to_dataframe()    # the rows of shapes.parquet

    cmp = phshape.compare_curves("data/cbha_trajectory")   # errors, summary, ... as DataFrames
    ik = phshape.ik("data/cbha_trajectory", methods="ph,pcc-nr")
    fk = phshape.fk("data/cbha_trajectory", methods="ph,arc")

Arrays are batch first, millimetres and radians, in the robot's base frame, as everywhere in
phshape. ``compare_curves`` computes the command's tables in memory and writes nothing; ``ik``
and ``fk`` run the command's use case (into a temporary run folder, which is removed) and return
the tables the command writes, read back.
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from phshape.errors import InputError
from phshape.io import read_take as _read
from phshape.io.outputs import frame_table, read_table
from phshape.live import stream
from phshape.pipeline import compare as _compare_use_case
from phshape.pipeline import kinematics as _kinematics_use_case
from phshape.pipeline.common import (
    CurveOptions,
    FrameCurves,
    TakeData,
    build_curves,
    read_capture,
    read_lengths,
    resolve_takes,
    take_names,
)
from phshape.pipeline.reconstruct import shape_columns
from phshape.pipeline.run import Run
from phshape.plot.api import backbones_figure
from phshape.take.capture import Capture
from phshape.take.config import Config
from phshape.take.config import load_config as _load_config
from phshape.take.poses import Poses
from phshape.take.poses import compute_poses as _compute_poses

if TYPE_CHECKING:  # types of the results only; the tables are built by io/pipeline
    import matplotlib.figure
    import pandas

__all__ = [
    "Comparison",
    "Kinematics",
    "Shapes",
    "compare_curves",
    "compute_poses",
    "fk",
    "ik",
    "load_config",
    "plot_backbones",
    "read_take",
    "reconstruct",
    "stream",
]


def read_take(path, *, config: Config | str | Path | None = None) -> Capture:
    """Read a take (Motive CSV, C3D or phshape Parquet, detected by content).

    With ``config`` the take is read as the commands read it: the config's length unit is
    checked against the file's (an :class:`~phshape.errors.InputError` names both when they
    disagree) and the header's frame counts and gaps become warnings.
    """
    if config is None:
        return _read(Path(path))
    cfg = config if isinstance(config, Config) else _load_config(Path(config))
    return read_capture(Path(path), cfg)


def load_config(path) -> Config:
    """Read a robot/take config (TOML; docs/config.md lists every key)."""
    return _load_config(Path(path))


def compute_poses(take: Capture, config: Config, *, lengths: bool = True) -> Poses:
    """Per-frame base and tip poses and tracked levels in the base frame (vectorised).

    ``lengths``: join the config's ``[lengths]`` potentiometer table when it has one.
    """
    return _compute_poses(take, config, read_lengths(config) if lengths else None)


@dataclass(frozen=True)
class Shapes:
    """One curve family built on every frame of a take (frames without a pose have no curve).

    Attributes
    ----------
    family : str
    frame : ndarray, shape (n_frames,)
    status, reason : ndarray of str, shape (n_frames,)
        ``"ok"`` where the curve exists; otherwise why not (``no-pose``, ``no-solution``).
    curve : curve object or None
        The family's curve object over the frames that have a pose (``index``).
    index : ndarray of int
        Rows of the take the curve object covers.
    """

    family: str
    frame: np.ndarray
    status: np.ndarray
    reason: np.ndarray
    curve: object
    index: np.ndarray
    _frames: FrameCurves = field(repr=False)
    _take: TakeData = field(repr=False)

    @property
    def ok(self) -> np.ndarray:
        """``status == "ok"``, shape (n_frames,)."""
        return np.asarray(self.status) == "ok"

    def sample(self, n: int = 50) -> np.ndarray:
        """Backbone points at ``n`` equally spaced parameters, shape (n_frames, n, 3), mm.

        NaN for frames without a curve.
        """
        if n < 2:
            raise InputError(f"`n` must be at least 2, got {n}.")
        h = np.linspace(0.0, 1.0, n)
        out = np.full((self.frame.size, n, 3), np.nan)
        if self.curve is not None and self.index.size:
            pts = np.asarray(self.curve.evaluate(h), dtype=float)
            pts[np.asarray(self.curve.status) != "ok"] = np.nan
            out[self.index] = pts
        return out

    def length(self) -> np.ndarray:
        """Arc length of every frame's curve, shape (n_frames,), mm (NaN without a curve)."""
        out = np.full(self.frame.size, np.nan)
        if self.curve is not None and self.index.size:
            with np.errstate(invalid="ignore"):
                ln = np.asarray(self.curve.length(), dtype=float)
            out[self.index] = np.where(np.asarray(self.curve.status) == "ok", ln, np.nan)
        return out

    def to_dataframe(self) -> pandas.DataFrame:
        """The rows ``phshape reconstruct`` writes to shapes.parquet (same columns)."""
        return frame_table(shape_columns(self._frames, self._take, self.frame.size))


def reconstruct(poses: Poses, config: Config, family: str = "quintic-ph", *,
                selection: str | None = None, energy: str = "bending",
                tangent_scale: str = "chord") -> Shapes:
    """Build ``family`` on every frame of ``poses`` (what ``phshape reconstruct`` computes).

    Parameters
    ----------
    poses : Poses
        From :func:`compute_poses`.
    config : Config
        The config the poses were computed with (nominal lengths for ``tangent_scale="length"``).
    family : str
        ``hermite``, ``bezier``, ``cubic-ph``, ``quintic-ph`` or ``arc``.
    selection, energy, tangent_scale
        As the command's ``--selection``, ``--energy`` and ``--tangent-scale``.
    """
    names = list(poses.level_names)
    n = len(poses.frame)
    lv = np.stack([poses.levels[k] for k in names], axis=1) if names else np.zeros((n, 0, 3))
    take = TakeData(Path(""), "", None, poses, lv, names, config)
    opts = CurveOptions(selection=selection, energy=energy, tangent_scale=tangent_scale)
    fc = build_curves(family, take, config, opts)
    return Shapes(family, np.asarray(poses.frame), np.asarray(fc.status, dtype=str),
                  np.asarray(fc.reason, dtype=str), fc.curve, fc.index, fc, take)


@dataclass(frozen=True)
class Comparison:
    """The tables ``phshape compare-curves`` writes, as DataFrames."""

    headline: str
    errors: pandas.DataFrame
    summary: pandas.DataFrame
    summary_levels: pandas.DataFrame
    paired: pandas.DataFrame | None
    #: The whole computed comparison (counts, postures, per-frame store in memory).
    result: object = None
    warnings: list = field(default_factory=list)   # the run's warnings (manifest.json's)


@dataclass(frozen=True)
class Kinematics:
    """The tables ``phshape ik`` (``lengths``) or ``phshape fk`` (``tips``) writes."""

    headline: str
    table: pandas.DataFrame
    summary: pandas.DataFrame
    warnings: list = field(default_factory=list)   # the run's warnings (manifest.json's)


def _curve_options(selection, energy, tangent_scale) -> CurveOptions:
    return CurveOptions(selection=selection, energy=energy, tangent_scale=tangent_scale)


def _one_take(take) -> list[str]:
    if isinstance(take, (str, Path)):
        return [str(take)]
    if isinstance(take, Sequence):
        return [str(t) for t in take]
    raise InputError(f"a take must be a path, a folder or a glob pattern, got {type(take).__name__}.")


@contextlib.contextmanager
def _api_run(command: str) -> Iterator[Run]:
    """A run for one API call: what the command would warn about (the library's warnings and
    logged warnings included) is collected, never printed; the result's ``warnings`` lists it."""
    run = Run(command=command)
    with run.scope():
        yield run


def compare_curves(take, *, config=None, curves: str | None = None,
                   selection: str | None = None, energy: str = "bending",
                   tangent_scale: str = "chord") -> Comparison:
    """Compare curve families on one take (what ``phshape compare-curves TAKE`` computes).

    ``take`` is a take file or a folder holding one (its config.toml is used unless
    ``config`` is given). Returns the tables the command writes, computed in memory: nothing is
    written (no run folder, no scratch files), so the take's per-frame numbers are held in
    memory (about 100 bytes per frame and curve; the command keeps them on disk instead).
    """
    with _api_run("compare-curves") as run:
        paths = resolve_takes(_one_take(take))
        if len(paths) != 1:
            raise InputError(f"compare_curves compares one take; {len(paths)} given "
                             f"({', '.join(str(p) for p in paths[:3])}...): call it per take.")
        names = _compare_use_case.parse_curves(curves)
        with run.take():
            res = _compare_use_case.compute_take(paths[0], take_names(paths)[0], config, names,
                                                 _curve_options(selection, energy, tangent_scale))
        return Comparison(res.headline, res.errors_table(), res.summary_table(),
                          res.levels_table(), res.paired_table(), res, run.current_warnings())


def _kinematics(kind: str, take, config, methods, selection, energy, tangent_scale,
                **extra) -> Kinematics:
    run = _kinematics_use_case.ik if kind == "ik" else _kinematics_use_case.fk
    table = "lengths.parquet" if kind == "ik" else "tips.parquet"
    with tempfile.TemporaryDirectory(prefix="phshape-api-") as tmp, _api_run(kind) as api_run:
        out = Path(tmp) / "run"
        res = run(_one_take(take), config, methods,
                  _curve_options(selection, energy, tangent_scale), out, run=api_run, **extra)
        return Kinematics(res.headline, read_table(out / table),
                          read_table(out / "summary.csv"), api_run.current_warnings())


def ik(take, *, config=None, methods: str | None = None, selection: str | None = None,
       energy: str = "bending", tangent_scale: str = "chord") -> Kinematics:
    """Tube lengths from every tip pose (as ``phshape ik TAKE --methods ...``).

    ``methods`` (comma-separated) defaults to the command's: ``ph,pcc-nr``.
    """
    return _kinematics("ik", take, config, methods, selection, energy, tangent_scale)


def fk(take, *, config=None, methods: str | None = None, selection: str | None = None,
       energy: str = "bending", tangent_scale: str = "chord",
       length_calibration=None) -> Kinematics:
    """Tip positions from the measured tube lengths (as ``phshape fk TAKE --methods ...``).

    ``methods`` defaults to the command's: ``ph,arc`` for the CBHA layout, ``arc`` for an
    N-section robot (the PH-FKM models the CBHA only).

    ``length_calibration``: a ``length_bias.json`` written by ``phshape calibrate-fk``, needed by
    the ``*-cal`` methods (as ``--length-calibration``).
    """
    extra = {} if length_calibration is None else {"length_calibration": Path(length_calibration)}
    return _kinematics("fk", take, config, methods, selection, energy, tangent_scale, **extra)


def plot_backbones(shapes: Shapes, poses: Poses | None = None, *, frames=None,
                   samples: int = 50) -> matplotlib.figure.Figure:
    """A 3-D view of the backbones of some frames (default: up to 6 spread over the take),
    with the tracked levels of ``poses`` as black markers. Returns the matplotlib Figure."""
    pts = shapes.sample(samples)
    rows = np.flatnonzero(shapes.ok)
    if frames is None:
        pick = rows[np.linspace(0, rows.size - 1, min(6, rows.size)).astype(int)] if rows.size else rows
    else:
        lookup = {int(f): i for i, f in enumerate(shapes.frame)}
        missing = [f for f in frames if int(f) not in lookup]
        if missing:
            raise InputError(f"frames not in the take: {missing[:5]}")
        pick = np.array([lookup[int(f)] for f in frames], dtype=int)
    levels = None
    if poses is not None and poses.level_names:
        levels = np.stack([poses.levels[k] for k in poses.level_names], axis=1)[pick]
    return backbones_figure(pts[pick], [int(shapes.frame[i]) for i in pick], shapes.family, levels)

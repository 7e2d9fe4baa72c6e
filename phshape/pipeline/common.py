"""Use cases behind the CLI commands: no printing, an optional progress callback.

``progress(stage, done, total)`` is called as work advances; the CLI turns it into a progress bar.
Every take is processed independently (optionally in worker processes); a frame that cannot be
reconstructed is recorded with its reason and the rest of the batch goes on.
"""

from __future__ import annotations

import contextlib
import dataclasses
import glob
import logging
import os
import platform
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from phshape.curves import get_family, hermite_family
from phshape.errors import ConfigError, InputError, PhshapeError
from phshape.io import iter_blocks, read_take
from phshape.io.motive import export_warnings
from phshape.io.outputs import (
    check_not_input,
    check_output_dir,
    file_sha256,
)
from phshape.io.tables import read_lengths_table
from phshape.kinematics import FK_METHODS, IK_METHODS
from phshape.pipeline.run import (  # noqa: F401 - the use cases' run machinery, re-exported
    CHUNK_FRAMES,
    FailedTake,
    Progress,
    Run,
    TakeJob,
    collect,
    no_progress,
    note_warning,
)
from phshape.take import metrics
from phshape.take.config import load_config
from phshape.take.poses import (
    LengthsRows,
    PoseStream,
    compute_poses,
    config_entities,
    streams_poses,
)
from phshape.version import __version__

log = logging.getLogger(__name__)

#: The IK and FK method registries (re-exported for the CLI's choice lists).
KINEMATICS_REGISTRIES = {"ik": IK_METHODS, "fk": FK_METHODS}

#: Families compared by default by ``compare-curves`` (the thesis's four plus the classical arc).
DEFAULT_COMPARE = ("hermite", "bezier", "cubic-ph", "quintic-ph", "arc")


# ---------------------------------------------------------------------------------------------
# Options and loading
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CurveOptions:
    """How curves are built from the per-frame poses (shared by every capture-based command)."""

    selection: str | None = None          # quintic-ph free-angle selection (default min-energy)
    energy: str = "bending"               # "bending" | "total"
    tangent_scale: str = "chord"          # "chord" | "length" | "raw"
    min_length: float | None = None
    max_length: float | None = None
    samples: int = 50                     # backbone samples per frame in backbone.parquet

    def curve_options(self) -> dict:
        """The options shared by the families (each takes those it declares:
        :meth:`phshape.curves.CurveBase.hermite_options`)."""
        return {"selection": self.selection, "energy": self.energy,
                "min_length": self.min_length, "max_length": self.max_length}


@dataclass
class TakeData:
    """A take with its config-resolved poses."""

    path: Path
    name: str
    capture: object
    poses: object
    level_points: np.ndarray              # (n, m, 3) mm, NaN where missing
    level_names: list
    cfg: object = None                    # the config the poses were computed with


#: File names in a take folder that are never the take itself.
_NOT_TAKES = ("lengths.csv", "truth.parquet", "truth_frames.parquet", "summary.csv",
              "summary_levels.csv", "errors.csv", "errors.parquet")
_TAKE_SUFFIXES = (".csv", ".c3d", ".parquet")


def _folder_takes(folder: Path) -> list[Path]:
    """The take(s) a folder holds: its take.csv / take.c3d / take.parquet, else its other
    CSV/C3D/Parquet files."""
    for nm in ("take.csv", "take.c3d", "take.parquet"):
        if (folder / nm).is_file():
            return [folder / nm]
    return sorted(c for c in folder.iterdir() if c.is_file() and c.suffix.lower() in
                  _TAKE_SUFFIXES and c.name not in _NOT_TAKES and not c.name.startswith("."))


def resolve_takes(takes: Sequence[str | Path]) -> list[Path]:
    """The one resolver of takes for every command.

    Each item is a take file, a folder holding a take (its ``take.csv``), or a glob pattern
    (quoted, so the shell leaves it alone; ``**`` recurses) matching files or folders. Paths
    keep the spelling the user gave (a glob's matches are relative when the pattern was).
    Duplicates are dropped; nothing given, a pattern matching no take or a missing path is an
    :class:`InputError`.
    """
    out: list[Path] = []
    seen: set[Path] = set()

    def add(paths: list[Path]) -> None:
        for q in paths:
            key = Path(os.path.abspath(q))
            if key not in seen:
                seen.add(key)
                out.append(q)

    for t in takes:
        s = str(t)
        if glob.has_magic(s):
            found: list[Path] = []
            for m in sorted(glob.glob(s, recursive=True)):
                mp = Path(m)
                if mp.is_dir():
                    found += _folder_takes(mp)
                elif mp.suffix.lower() in _TAKE_SUFFIXES and mp.name not in _NOT_TAKES:
                    found.append(mp)
            if not found:
                raise InputError(f"{s}: the pattern matches no take (a .csv/.parquet file or a "
                                 "folder holding take.csv).")
            add(found)
            continue
        p = Path(s)
        if p.is_dir():
            cand = _folder_takes(p)
            if not cand:
                raise InputError(f"{p}: folder has no take (take.csv, or a .csv/.c3d/.parquet file).")
            add(cand)
        elif p.exists():
            add([p])
        else:
            raise InputError(f"{p}: no such file or folder.")
    if not out:
        raise InputError("no take given.")
    return out


def take_names(paths: Sequence[Path]) -> list[str]:
    """Unique, readable names for per-take output folders."""
    names = []
    for p in paths:
        stem = p.stem if p.stem not in ("take",) else p.parent.name
        names.append(stem or "take")
    counts = Counter(names)
    seen: Counter = Counter()
    out = []
    for n in names:
        if counts[n] > 1:
            seen[n] += 1
            out.append(f"{n}-{seen[n]}")
        else:
            out.append(n)
    return out


def config_path_for(config: str | Path | None, take: Path) -> Path | None:
    """The config a take is read with: the one given, else the take folder's config.toml."""
    if config is not None:
        return Path(config)
    local = Path(take).parent / "config.toml"
    return local if local.exists() else None


def load_config_for(config: str | Path | None, take: Path, *, lengths_given: bool = False):
    """The config given, or the take folder's config.toml (what ``phshape simulate`` writes).

    Its ``[lengths]`` table becomes the take's own (:func:`take_lengths_file`), so one config
    given for several takes never joins one take's lengths to another; ``lengths_given``: the
    command replaces the table with an explicit ``--lengths FILE`` (no lookup then).
    """
    path = config_path_for(config, take)
    if path is None:
        raise InputError(f"{take}: no --config given and no config.toml beside the take.")
    cfg = load_config_as_given(path)
    if cfg.lengths is None or lengths_given:
        return cfg
    file = take_lengths_file(as_given(cfg.lengths.file, path), path, take)
    return dataclasses.replace(cfg, lengths=dataclasses.replace(cfg.lengths, file=file))


def load_config_as_given(path: str | Path):
    """:func:`phshape.take.config.load_config`, its messages and ``Config.path`` spelling the
    file as the user gave it (``data/x/config.toml``, not ``config.toml`` nor this machine's
    absolute path)."""
    path = Path(path)
    try:
        cfg = load_config(path)
    except ConfigError as exc:
        msg = str(exc)
        if msg.startswith(f"{path.name}: ") and str(path) != path.name:
            raise ConfigError(f"{path}: {msg[len(path.name) + 2:]}") from None
        raise
    return dataclasses.replace(cfg, path=path)


def as_given(file: Path, config: Path) -> Path:
    """A path the config at ``config`` names (resolved against its folder), spelled from the
    config's path as the user gave it (``data/x/lengths.csv``, not this machine's absolute path)."""
    if Path(config).is_absolute() or not Path(file).is_absolute():
        return Path(file)
    try:
        rel = os.path.relpath(file, Path(config).resolve().parent)
    except ValueError:  # another drive
        return Path(file)
    return Path(config).parent / rel


def _same_dir(a: Path, b: Path) -> bool:
    return os.path.abspath(a) == os.path.abspath(b)


def take_lengths_file(file: Path, config: Path, take: Path) -> Path:
    """The lengths table of ``take`` for a config (at ``config``) whose ``[lengths]`` file is ``file``.

    A take's table is the one beside the take: the config's file when it lies in the take's
    folder, or when the config is the take's own (beside it; its table is then where it says);
    else, for a config of another folder, the file of the same name in the take's folder. A
    config of another folder whose table is not beside the take is an error: its table belongs
    to another take.
    """
    folder = Path(take).parent
    if _same_dir(Path(file).parent, folder) or _same_dir(Path(config).parent, folder):
        return Path(file)
    beside = folder / Path(file).name
    if beside.is_file():
        return beside
    raise InputError(
        f"{take}: the config {config} joins the lengths table {file}, which belongs to another "
        f"folder, and the take's folder has no {Path(file).name}: a take's lengths table is the "
        f"one beside it. Put the take's table there as {Path(file).name}, pass --lengths FILE "
        "(ik, fk), or use a config without [lengths].")


#: The median base-to-tip distance must lie in [L / PLAUSIBLE_FACTOR, L * PLAUSIBLE_FACTOR],
#: L = sum(section_lengths_mm). A unit mistake is a factor 10 (cm/mm) or 1000 (m/mm); a real arm's
#: chord is at most about L plus the end offsets and above L/4 unless it curls past 300 degrees.
PLAUSIBLE_FACTOR = 4.0

_UNIT_WORDS = {"m": "Meters", "cm": "Centimeters", "mm": "Millimeters"}


def capture_units(cfg) -> str | None:
    """The length unit the config asks for (None: the file's)."""
    units = cfg.capture.length_units
    return None if units in (None, "auto") else units


def read_blocks(path: Path, cfg, entities=None):
    """The take's rows block by block (:func:`phshape.io.iter_blocks`) in the config's unit;
    once read, :func:`check_capture` its ``capture``."""
    return iter_blocks(path, entities, length_units=capture_units(cfg))


def read_capture(path: Path, cfg, *, entities=None):
    """Read a take whole in the unit the file and the config agree on (:func:`check_capture`).

    ``entities`` go to the Motive reader (:func:`phshape.io.read_take`): only those entities'
    columns.
    """
    capture = read_take(path, length_units=capture_units(cfg), entities=entities)
    return check_capture(path, cfg, capture)


def check_capture(path: Path, cfg, capture):
    """The unit check and the header's warnings of a take read (whole or block by block).

    The config's ``[capture] length_units`` supplies a unit the file does not state; when the
    file states another one it is an error naming both, unless ``force_length_units = true``.
    The header's frame counts and frame-number gaps become warnings (:func:`note_warning`).
    """
    want = capture_units(cfg)
    extra = getattr(capture, "extra", None) or {}
    file_units = extra.get("file_length_units")
    if file_units is None and want is None:
        file_units = capture.length_units
    if want is not None and file_units is not None and file_units != want:
        if not cfg.capture.force_length_units:
            raise InputError(
                f"{path}: the file says Length Units {_UNIT_WORDS.get(file_units, file_units)} "
                f"({file_units}) but the config {getattr(cfg, 'path', '') or ''} says "
                f"length_units = \"{want}\"; fix one of them, or set [capture] "
                "force_length_units = true to use the config's unit.")
        note_warning(f"{path}: the file says {file_units}; using the config's {want} "
                     "(force_length_units = true)")
    expected, found = (extra.get("expected_frames"), extra.get("warnings"))
    if found is None:
        expected, found = export_warnings(capture)
    for w in found:
        note_warning(w)
    return capture


def read_lengths(cfg) -> LengthsRows | None:
    """The config's potentiometer lengths table as arrays (None without ``[lengths]``)."""
    spec = getattr(cfg, "lengths", None)
    if spec is None:
        return None
    cols = list(spec.total) + list(spec.section1 or ())
    frame, values = read_lengths_table(spec.file, spec.frame_column, cols)
    return LengthsRows(frame, values, len(spec.section1) if spec.section1 else 0, str(spec.file))


@dataclass(frozen=True)
class ReachCheck:
    """Median base-to-tip distance of a take against the configured arm length."""

    median_mm: float          # NaN without a frame with a pose
    configured_mm: float      # sum(section_lengths_mm)
    units: str | None         # the unit the positions were read in
    n_frames: int             # frames with a pose

    @property
    def ratio(self) -> float:
        return self.median_mm / self.configured_mm if self.configured_mm > 0 else float("nan")

    @property
    def plausible(self) -> bool:
        r = self.ratio
        return not np.isfinite(r) or 1 / PLAUSIBLE_FACTOR <= r <= PLAUSIBLE_FACTOR


def reach_check(poses, cfg, units: str | None) -> ReachCheck:
    valid = np.asarray(poses.valid, bool)
    d = np.linalg.norm(np.asarray(poses.tip)[valid] - np.asarray(poses.base)[valid], axis=1)
    d = d[np.isfinite(d)]
    med = float(np.median(d)) if d.size else float("nan")
    return ReachCheck(med, float(np.sum(cfg.robot.section_lengths_mm)), units, int(d.size))


def check_reach(path: Path, rc: ReachCheck) -> None:
    """Exit-3 error when the take's scale does not fit the robot (a unit mistake, usually)."""
    if rc.plausible:
        return
    raise InputError(
        f"{path}: median base-to-tip distance {rc.median_mm:.4g} mm, but the configured arm is "
        f"{rc.configured_mm:.4g} mm long (sum of section_lengths_mm; allowed factor "
        f"{PLAUSIBLE_FACTOR:g}); positions read in {rc.units or 'unknown units'}: "
        f"{scale_fix(rc.ratio, rc.units)}.")


_MM_PER_UNIT = {"m": 1000.0, "cm": 10.0, "mm": 1.0}


def scale_fix(r: float, units: str | None = None) -> str:
    """What to set when the median base-to-tip distance is ``r`` times the arm's length and the
    positions were read in ``units`` (None: not known)."""
    if units in _MM_PER_UNIT and 0.01 <= r <= 100:
        # another unit under which the chord becomes one an arm can have (m read as cm, ...)
        for unit, mm in _MM_PER_UNIT.items():
            f = mm / _MM_PER_UNIT[units]
            if unit != units and 1 / PLAUSIBLE_FACTOR <= r * f <= 1.5:
                size = "small" if f > 1 else "large"
                return (f"positions look about {max(f, 1 / f):g}x too {size}: the data are "
                        f"probably {unit} while the file (or the config) says {units}; set "
                        f"[capture] length_units = \"{unit}\" and force_length_units = true in "
                        "the config")
    return ("positions look about 1000x too large: the data are probably mm while the file (or "
            "the config) says m; set [capture] length_units = \"mm\" and force_length_units = "
            "true in the config" if r > 100 else
            "positions look about 1000x too small: the data are probably m while the file (or "
            "the config) says mm; set [capture] length_units = \"m\" and force_length_units = "
            "true in the config" if r < 0.01 else
            "check [capture] length_units (cm vs mm?) and [robot] section_lengths_mm")


def check_posed(path: Path, n_frames: int, reasons: dict) -> None:
    """Exit-3 error for a take in which nothing can be computed.

    ``n_frames`` frames were read and ``reasons`` counts the frames without a base/tip pose per
    reason (:meth:`phshape.take.poses.Poses.invalid_reasons`): a take without frames, or without
    one frame where both the base and the tip exist, is an error naming the take and why, never
    a run whose tables and headline are made of nothing.
    """
    if n_frames <= 0:
        raise InputError(f"{path}: the take has no frames (0 data rows read): nothing to "
                         "compute.")
    if sum(reasons.values()) < n_frames:
        return
    why = "; ".join(f"{r} in {c}" for r, c in sorted(reasons.items(), key=lambda kv: -kv[1]))
    raise InputError(f"{path}: no frame has both a base and a tip pose ({n_frames} frames "
                     f"read; {why}).")


#: A lengths table may miss at most this share of a take's frames with a pose; more, and it is
#: not the take's table (or not the whole of it): the run stops with the numbers.
LENGTHS_MISS_SHARE = 0.05


def check_lengths_cover(path: Path, lengths: LengthsRows | None, frames: np.ndarray,
                        posed: np.ndarray | None = None) -> None:
    """Exit-3 error when the lengths table has no row for more than :data:`LENGTHS_MISS_SHARE`
    of the take's frames with a pose (``posed``; None: every frame)."""
    if lengths is None:
        return
    frames = np.asarray(frames)
    if posed is not None:
        frames = frames[np.asarray(posed, bool)]
    if frames.size == 0:
        return
    _, hit = lengths.join(frames)
    miss = int(np.count_nonzero(~hit))
    if miss <= LENGTHS_MISS_SHARE * frames.size:
        return
    tf = np.asarray(lengths.frame)
    span = f"frames {int(tf.min())}..{int(tf.max())}" if tf.size else "no rows"
    raise InputError(
        f"{path}: the lengths table {lengths.source} has no row for {miss} of the take's "
        f"{frames.size} frames with a pose ({100 * miss / frames.size:.1f} %; at most "
        f"{100 * LENGTHS_MISS_SHARE:g} % may miss): the table ({tf.size} rows, {span}) does not "
        f"belong to this take (frames {int(frames.min())}..{int(frames.max())}).")


def load_take(path: Path, cfg, name: str | None = None) -> TakeData:
    """Read a take, compute its poses in the base frame and check their scale against the robot.

    Only the columns the config's poses read are kept, and, when each frame's pose depends on
    that frame alone (:func:`phshape.take.poses.streams_poses`), a Motive CSV's poses are computed
    block by block during the read: ``TakeData.capture`` then has the take's frames, times and
    header but no data columns.
    """
    entities = config_entities(cfg)
    blocks = read_blocks(path, cfg, entities) if streams_poses(cfg) else None
    stream = PoseStream(cfg) if blocks is not None and blocks.streamed else None
    if stream is not None and stream.accepts(blocks.template):
        for i, block in enumerate(blocks):
            if i == 0:   # the reader counted the take's lines before its first block
                stream.reserve(blocks.rows_hint or 0)
            stream.add(block)
        capture = check_capture(path, cfg, blocks.capture)
        lengths = read_lengths(cfg)
        poses = stream.finish(capture, lengths)
    else:
        capture = read_capture(path, cfg, entities=entities)
        lengths = read_lengths(cfg)
        poses = compute_poses(capture, cfg, lengths)
    check_posed(path, len(poses.frame), poses.invalid_reasons())
    check_lengths_cover(path, lengths, poses.frame, poses.valid)
    check_reach(path, reach_check(poses, cfg, capture.length_units))
    names = list(poses.level_names)
    n = len(poses.frame)
    lv = (np.stack([poses.levels[k] for k in names], axis=1) if names
          else np.zeros((n, 0, 3)))
    return TakeData(Path(path), name or Path(path).stem, capture, poses, lv, names, cfg)


# ---------------------------------------------------------------------------------------------
# Curves on the valid frames of a take
# ---------------------------------------------------------------------------------------------
@dataclass
class FrameCurves:
    """A curve family built on the valid frames of a take, with per-frame status for all frames."""

    family: str
    index: np.ndarray        # (k,) frames (rows of the take) the curve object covers
    curve: object            # curve object over those k frames
    status: np.ndarray       # (n,) str, for every frame of the take
    reason: np.ndarray       # (n,) str
    seconds: float           # wall time to build the curves (Table 3.4)
    selection: str = ""      # free-parameter selection (quintic-ph families)

    @property
    def time_per_posture_us(self) -> float:
        return 1e6 * self.seconds / max(len(self.index), 1)

    def per_frame(self, values: np.ndarray, fill=np.nan) -> np.ndarray:
        """Scatter a per-curve-frame array (k, ...) back to all frames (n, ...)."""
        values = np.asarray(values)
        out = np.full((self.status.shape[0],) + values.shape[1:], fill,
                      dtype=values.dtype if values.dtype.kind not in "iub" else float)
        out[self.index] = values
        return out


def tangent_length(take: TakeData, cfg, opts: CurveOptions,
                   needed: bool = False) -> np.ndarray | None:
    """Per-frame backbone length for ``--tangent-scale length`` or a family that ``needed`` it
    (``needs_length``, e.g. ``quintic-ph-length``): potentiometers, else nominal."""
    if opts.tangent_scale != "length" and not needed:
        return None
    n = len(take.poses.frame)
    lt = getattr(take.poses, "lengths_total", None)
    nominal = float(np.sum(cfg.robot.section_lengths_mm))
    if lt is not None:
        mean = np.nanmean(np.where(np.isfinite(lt), lt, np.nan), axis=1) if np.any(np.isfinite(lt)) else np.full(n, np.nan)
        return np.where(np.isfinite(mean), mean, nominal)
    return np.full(n, nominal)


def build_curves(family: str, take: TakeData, cfg, opts: CurveOptions,
                 calibration=None, *, run: Run | None = None) -> FrameCurves:
    """Build ``family`` on every frame with a pose; others get status ``no-pose``.

    ``run``: one take in this process with ``--jobs N`` splits the curve building into frame
    chunks over ``run.jobs`` processes (:func:`from_hermite_chunked`); without it, serially."""
    p = take.poses
    n = len(p.frame)
    valid = np.asarray(p.valid, dtype=bool)
    idx = np.flatnonzero(valid)
    status = np.full(n, "no-pose", dtype=object)
    reason = np.array([str(r) if not v else "" for r, v in zip(p.reason, valid)], dtype=object)
    # a calibrated family corrects the curves of its base family (without a calibration its
    # from_hermite raises, naming --calibration)
    corrected = calibration is not None and getattr(get_family(family), "needs_calibration",
                                                    False)
    cls = hermite_family(family, corrected)
    length = tangent_length(take, cfg, opts, getattr(cls, "needs_length", False))
    kw = cls.hermite_options(opts.curve_options(), strict=False)
    t0 = time.perf_counter()
    if idx.size:
        lens = None if length is None else length[idx]
        curve = from_hermite_chunked(family, cls, (p.base[idx], p.base_tangent[idx], p.tip[idx],
                                                   p.tip_tangent[idx], lens),
                                     opts.tangent_scale, kw, run)
        if corrected:
            curve = calibration.apply_to_curve(curve, take, idx)
    else:
        curve = None
    seconds = time.perf_counter() - t0
    if curve is not None:
        # one str object per distinct status, not per frame (50 bytes a frame and curve)
        words, inv = np.unique(np.asarray(curve.status, dtype=str), return_inverse=True)
        cs = np.array([str(w) for w in words], dtype=object)[inv.reshape(-1)]
        status[idx] = cs
        for j, s in zip(idx, cs):
            if s != "ok":
                reason[j] = f"{family}: {s}"
    return FrameCurves(family, idx, curve, status, reason, seconds, kw.get("selection", ""))


def _from_hermite(cls, base, base_tangent, tip, tip_tangent, length, tangent_scale, kw):
    return cls.from_hermite(base, base_tangent, tip, tip_tangent, tangent_scale=tangent_scale,
                            length=length, **kw)


def concat_curves(parts: list):
    """One curve batch over the frames of ``parts``: :meth:`phshape.curves.CurveBase.concat`."""
    return type(parts[0]).concat(parts)


def from_hermite_chunked(family: str, cls, data: tuple, tangent_scale: str, kw: dict,
                         run: Run | None = None):
    """``cls.from_hermite`` over fixed chunks of :data:`CHUNK_FRAMES` frames, in processes when
    a single take runs with ``--jobs N``; the result is the same either way, frame by frame.

    Progress is reported in frames, per chunk (stage ``curves: FAMILY (frames)``).
    """
    n = int(data[0].shape[0])
    bounds = [np.arange(i, min(i + CHUNK_FRAMES, n)) for i in range(0, n, CHUNK_FRAMES)]
    chunks = [tuple(None if a is None else a[b] for a in data) for b in bounds]
    if len(chunks) == 1:
        return _from_hermite(cls, *chunks[0], tangent_scale, kw)
    progress = run.progress if run is not None else no_progress
    stage = f"curves: {family} (frames)"
    parts = []
    progress(stage, 0, n)
    executor = run.executor() if run is not None else None
    if executor is None:
        for i, c in enumerate(chunks):
            parts.append(_from_hermite(cls, *c, tangent_scale, kw))
            progress(stage, int(bounds[i][-1]) + 1, n)
        return concat_curves(parts)
    tasks = [(cls, *c, tangent_scale, kw) for c in chunks]
    for i, (part, caught) in enumerate(executor.map(chunk_task, tasks)):
        parts.append(part)
        for m in caught:   # a chunk's warnings come back as data, through the one path
            run.warn(m)
        progress(stage, int(bounds[i][-1]) + 1, n)
    return concat_curves(parts)


def chunk_task(cls, base, base_tangent, tip, tip_tangent, length, tangent_scale, kw):
    """One chunk of a take's curves as a plain task (another process, a cluster worker):
    the curve object and the warnings it raised or logged."""
    with collect() as caught:
        curve = _from_hermite(cls, base, base_tangent, tip, tip_tangent, length, tangent_scale,
                              kw)
    return curve, caught.messages()


def sample_backbones(fc: FrameCurves, n: int, samples: int) -> tuple[np.ndarray, np.ndarray]:
    h = np.linspace(0.0, 1.0, samples)
    out = np.full((n, samples, 3), np.nan)
    if fc.curve is not None and fc.index.size:
        pts = np.asarray(fc.curve.evaluate(h))
        ok = np.asarray(fc.curve.status) == "ok"
        pts[~ok] = np.nan
        out[fc.index] = pts
    return h, out


def level_distances(fc: FrameCurves, take: TakeData) -> np.ndarray:
    n, m = take.level_points.shape[:2]
    d = np.full((n, m), np.nan)
    if fc.curve is not None and fc.index.size and m:
        d[fc.index] = metrics.level_distances(fc.curve, take.level_points[fc.index])
    return d


def make_manifest(command: str, cfg, inputs: list[Path], counts: dict, timings: dict,
                  options: dict, *, warnings: Sequence[str]) -> dict:
    """A run's ``manifest.json`` content; ``warnings``: the run's (or the take's) warning
    lines, :meth:`Run.current_warnings <phshape.pipeline.run.Run.current_warnings>`."""
    return {
        "phshape_version": __version__,
        "command": command,
        "created_unix": time.time(),
        "python": platform.python_version(),
        "options": options,
        "config": {"path": str(getattr(cfg, "path", "")), "resolved": config_dict(cfg)},
        "inputs": [{"path": str(p), "sha256": file_sha256(p)} for p in inputs],
        "frames": counts,
        "timings_s": timings,
        "warnings": list(warnings),
    }


def config_dict(cfg) -> dict:
    def conv(v):
        if dataclasses.is_dataclass(v):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (list, tuple)):
            return [conv(x) for x in v]
        if isinstance(v, dict):
            return {str(k): conv(x) for k, x in v.items()}
        if isinstance(v, Path):
            return str(v)
        if isinstance(v, np.ndarray):
            return v.tolist()
        return v

    try:
        return conv(cfg)
    except Exception:  # pragma: no cover - a config we cannot serialise is still recorded by path
        return {}


@dataclass
class RunResult:
    """What a command did: where it wrote, per-take counts and the headline sentence."""

    out: Path
    takes: list = field(default_factory=list)
    counts: dict = field(default_factory=dict)
    headline: str = ""
    warnings: list = field(default_factory=list)




def output_inputs(takes: Sequence[str | Path], config: str | Path | None = None,
                  files: Sequence[str | Path | None] = ()) -> list[Path]:
    """Every path a command reads: the takes, their configs and lengths tables, other files."""
    found: list[Path] = [Path(f) for f in files if f is not None]
    paths = resolve_takes(takes) if takes else []
    for t in paths:
        found.append(t)
        cpath = config_path_for(config, t)
        if cpath is None:
            continue
        found.append(cpath)
        with contextlib.suppress(PhshapeError, OSError):
            spec = getattr(load_config_for(cpath, t), "lengths", None)
            if spec is not None:
                found.append(Path(spec.file))
    if config is not None:
        found.append(Path(config))
    return found


def guard_output(out: Path, takes: Sequence[str | Path] = (), config: str | Path | None = None,
                 files: Sequence[str | Path | None] = (), overwrite: bool = False) -> None:
    """Refuse ``out`` before anything is written: an input, a folder holding one, or not ours."""
    check_not_input(out, output_inputs(takes, config, files))
    check_output_dir(out, overwrite)

"""Use cases behind the CLI commands: no printing, an optional progress callback.

``progress(stage, done, total)`` is called as work advances; the CLI turns it into a progress bar.
Every take is processed independently (optionally in worker processes); a frame that cannot be
reconstructed is recorded with its reason and the rest of the batch goes on.
"""

from __future__ import annotations

import logging
import os
import platform
import time
from collections import Counter
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from phshape.errors import InputError
from phshape.version import __version__

log = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]

#: Families compared by default by ``compare-curves`` (the thesis's four plus the classical arc).
DEFAULT_COMPARE = ("hermite", "bezier", "cubic-ph", "quintic-ph", "arc")


def no_progress(stage: str, done: int, total: int) -> None:
    return None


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


def resolve_takes(takes: Sequence[str | Path]) -> list[Path]:
    """Expand globs and folders (a folder means its take.csv / *.csv / *.parquet)."""
    import glob

    out: list[Path] = []
    for t in takes:
        s = str(t)
        if any(ch in s for ch in "*?["):
            matches = sorted(glob.glob(s))
            if not matches:
                raise InputError(f"{s}: the pattern matches no file.")
            out += [Path(m) for m in matches]
            continue
        p = Path(s)
        if p.is_dir():
            cand = [p / "take.csv"] if (p / "take.csv").exists() else sorted(
                [*p.glob("*.csv"), *p.glob("*.parquet")]
            )
            cand = [c for c in cand if c.name not in ("lengths.csv",)]
            if not cand:
                raise InputError(f"{p}: folder has no take (.csv or .parquet).")
            out += cand
        elif p.exists():
            out.append(p)
        else:
            raise InputError(f"{p}: no such file.")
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


def load_config_for(config: str | Path | None, take: Path):
    """The config given, or the take folder's config.toml (what ``phshape simulate`` writes)."""
    from phshape.take.config import load_config

    if config is not None:
        return load_config(Path(config))
    local = take.parent / "config.toml"
    if local.exists():
        return load_config(local)
    raise InputError(f"{take}: no --config given and no config.toml beside the take.")


def load_take(path: Path, cfg, name: str | None = None) -> TakeData:
    """Read a take and compute its poses in the base frame."""
    from phshape.io import read_take
    from phshape.take.poses import compute_poses

    units = cfg.capture.length_units
    capture = read_take(path, length_units=None if units in (None, "auto") else units)
    poses = compute_poses(capture, cfg)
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


def family_options(family: str, opts: CurveOptions) -> dict:
    """Keyword options of ``from_hermite`` for a family."""
    if family.startswith("quintic-ph"):
        kw = {"selection": opts.selection or "min-energy", "energy": opts.energy}
        if opts.min_length is not None:
            kw["min_length"] = opts.min_length
        if opts.max_length is not None:
            kw["max_length"] = opts.max_length
        return kw
    return {}


def tangent_length(take: TakeData, cfg, opts: CurveOptions) -> np.ndarray | None:
    """Per-frame backbone length for ``--tangent-scale length``: potentiometers, else nominal."""
    if opts.tangent_scale != "length":
        return None
    n = len(take.poses.frame)
    lt = getattr(take.poses, "lengths_total", None)
    nominal = float(np.sum(cfg.robot.section_lengths_mm))
    if lt is not None:
        mean = np.nanmean(np.where(np.isfinite(lt), lt, np.nan), axis=1) if np.any(np.isfinite(lt)) else np.full(n, np.nan)
        return np.where(np.isfinite(mean), mean, nominal)
    return np.full(n, nominal)


def build_curves(family: str, take: TakeData, cfg, opts: CurveOptions,
                 calibration=None) -> FrameCurves:
    """Build ``family`` on every frame with a pose; others get status ``no-pose``."""
    from phshape.curves import get_family

    p = take.poses
    n = len(p.frame)
    valid = np.asarray(p.valid, dtype=bool)
    idx = np.flatnonzero(valid)
    status = np.full(n, "no-pose", dtype=object)
    reason = np.array([str(r) if not v else "" for r, v in zip(p.reason, valid)], dtype=object)
    cls = get_family(family)
    calibrated = getattr(cls, "needs_calibration", False) and calibration is not None
    # a calibrated family corrects curves of its base family (without a calibration its
    # from_hermite raises, naming --calibration)
    base_family = cls.base_family if calibrated else family
    if calibrated:
        cls = get_family(base_family)
    length = tangent_length(take, cfg, opts)
    kw = family_options(base_family, opts)
    t0 = time.perf_counter()
    if idx.size:
        curve = cls.from_hermite(
            p.base[idx], p.base_tangent[idx], p.tip[idx], p.tip_tangent[idx],
            tangent_scale=opts.tangent_scale,
            length=None if length is None else length[idx], **kw,
        )
        if calibrated:
            curve = calibration.apply_to_curve(curve, take, idx)
    else:
        curve = None
    seconds = time.perf_counter() - t0
    if curve is not None:
        cs = np.asarray(curve.status, dtype=object)
        status[idx] = cs
        for j, s in zip(idx, cs):
            if s != "ok":
                reason[j] = f"{family}: {s}"
    return FrameCurves(family, idx, curve, status, reason, seconds, kw.get("selection", ""))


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
    from phshape.take.metrics import level_distances

    n, m = take.level_points.shape[:2]
    d = np.full((n, m), np.nan)
    if fc.curve is not None and fc.index.size and m:
        d[fc.index] = level_distances(fc.curve, take.level_points[fc.index])
    return d


def make_manifest(command: str, cfg, inputs: list[Path], counts: dict, timings: dict,
              options: dict) -> dict:
    from phshape.io.outputs import file_sha256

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
    }


def config_dict(cfg) -> dict:
    import dataclasses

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


def count_reasons(status: np.ndarray, reason: np.ndarray) -> dict:
    ok = int(np.sum(status == "ok"))
    bad = Counter(str(r) or str(s) for s, r in zip(status, reason) if s != "ok")
    return {"total": int(status.size), "ok": ok, "failed": int(status.size - ok),
            "reasons": dict(bad.most_common())}


@dataclass
class RunResult:
    """What a command did: where it wrote, per-take counts and the headline sentence."""

    out: Path
    takes: list = field(default_factory=list)
    counts: dict = field(default_factory=dict)
    headline: str = ""
    warnings: list = field(default_factory=list)


def run_over_takes(worker, jobs: list[tuple], n_jobs: int, progress: Progress) -> list:
    """Run ``worker(*args)`` for every take, in processes when ``n_jobs > 1``."""
    import inspect

    results = []
    if n_jobs <= 1 or len(jobs) <= 1:
        # in-process, a worker that takes `progress` reports its own stages (curves, figures)
        kw = {"progress": progress} if "progress" in inspect.signature(worker).parameters else {}
        for i, args in enumerate(jobs):
            results.append(worker(*args, **kw))
            progress("takes", i + 1, len(jobs))
        return results
    n_jobs = min(n_jobs, len(jobs), os.cpu_count() or 1)
    with ProcessPoolExecutor(max_workers=n_jobs) as pool:
        futures = [pool.submit(worker, *args) for args in jobs]
        for i, fut in enumerate(futures):
            results.append(fut.result())
            progress("takes", i + 1, len(jobs))
    return results

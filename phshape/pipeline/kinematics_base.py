"""Shared pieces of the ``ik`` and ``fk`` use cases (:mod:`phshape.pipeline.ik`,
:mod:`phshape.pipeline.fk`): method lists and defaults, reading a take with its lengths table, the
simulator's truth, the robot layout (CBHA or N sections), error rows, progress and solve spans."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd

from phshape.errors import InputError, UsageError
from phshape.io.outputs import (
    read_table,
)
from phshape.io.tables import read_lengths_table
from phshape.kinematics import (
    FK_METHODS,
    IK_METHODS,
    as_arm,
    as_robot,
    require_cbha,
    supports_arm,
)
from phshape.kinematics.rod import settings_for
from phshape.pipeline.common import (
    Progress,
    load_config_for,
    load_take,
)
from phshape.pipeline.fk_calibration import load_length_calibration
from phshape.pipeline.hybrid import load_hybrid
from phshape.pipeline.measures import frame_chunks
from phshape.take.config import LengthsConfig
from phshape.take.poses import LengthsRows

TUBES = ("L1", "L2", "L3", "l1", "l2", "l3")
#: Progress stages of ik / fk: frames solved, summed over the methods (one bar per take).
IK_STAGE = "IK: frames solved, all methods"
FK_STAGE = "FK: frames solved, all methods"
IK_SUMMARY = ["method", "tube", "min_err_mm", "max_err_mm", "mean_err_mm", "time_per_sample_us"]
FK_SUMMARY = ["method", "mean_err_mm", "std_err_mm", "max_err_mm", "time_per_sample_us"]

#: The thesis's published rows (another robot: for orientation only). Table 4.1: mean |error| of
#: L1, L2, L3 (mm); Table 4.2: time per sample (ms); Table 4.3: FK mean/std position error (mm).
THESIS_IK = {"ph": (1.9904, 1.9227, 1.9893, 0.27), "pcc-nr": (6.1716, 9.4906, 5.7737, 233.51),
             "hybrid": (1.3250, 9.6253, 4.9394, 12.08), "rod (thesis: FEM)": (3.6400, 3.0150, 3.7750, 50.0)}
THESIS_FK = {"ph": (1.027, 0.6559), "arc": (11.7686, 9.3256), "hybrid": (4.5558, 2.0990)}


#: Default methods: the CBHA layout, and any other (the methods that model N sections).
DEFAULT_METHODS = {"ik": ["ph", "pcc-nr"], "fk": ["ph", "arc"]}
DEFAULT_METHODS_SECTIONS = {"ik": ["ph", "pcc-nr"], "fk": ["arc"]}


def parse_methods(spec: str | None, kind: str) -> list[str]:
    registry = IK_METHODS if kind == "ik" else FK_METHODS
    default = DEFAULT_METHODS[kind]
    names = default if not spec else [s.strip() for s in spec.split(",") if s.strip()]
    for nm in names:
        if nm not in registry:
            raise UsageError(f"--methods: unknown {kind.upper()} method {nm!r}; valid: "
                             f"{', '.join(registry)}.")
    return names


def _with_lengths_file(cfg, lengths_file):
    if lengths_file is None:
        return cfg
    if cfg.lengths is None and arm_layout(cfg) is not None:
        names = arm_layout(cfg)[1]
        cols = cfg.robot.length_columns
        spec = LengthsConfig(file=Path(lengths_file), total=cols[-1],
                             section1=cols[0] if len(cols) > 1 else None, columns=names)
        return dataclasses.replace(cfg, lengths=spec)
    spec = cfg.lengths or LengthsConfig(file=Path(lengths_file), total=("L1", "L2", "L3"),
                                        section1=("l1", "l2", "l3"))
    return dataclasses.replace(cfg, lengths=dataclasses.replace(spec, file=Path(lengths_file)))


def config_with_lengths(config, path: Path, lengths_file):
    """The take's config with its own lengths table: ``--lengths FILE`` when given, else the
    table beside the take (:func:`phshape.pipeline.common.load_config_for`)."""
    return _with_lengths_file(load_config_for(config, path, lengths_given=lengths_file is not None),
                              lengths_file)


def load_with_lengths(path: Path, name: str, config, lengths_file):
    """Config (with ``--lengths`` applied) and the take; refuses a take without tube lengths."""
    cfg = config_with_lengths(config, path, lengths_file)
    take = load_take(path, cfg, name)
    if take.poses.lengths_total is None:
        raise InputError(f"{path}: no measured tube lengths: add a [lengths] table to the config "
                         "or pass --lengths FILE (columns frame, L1..L3, l1..l3).")
    return cfg, take


def truth_columns(path: Path, frames: np.ndarray, names) -> dict | None:
    """The simulator's truth (``truth_frames.parquet`` beside the take) joined on frame.

    ``lengths`` (n, len(names)) when every name is a column, ``tip`` (n, 3) when the tip is;
    None for real takes.
    """
    tf = Path(path).parent / "truth_frames.parquet"
    if not tf.exists():
        return None
    df = read_table(tf, columns=("frame", *names, "tip_x", "tip_y", "tip_z"))
    if "frame" not in df.columns:
        return None
    rows = pd.Index(df["frame"].to_numpy(dtype=np.int64)).get_indexer(
        np.asarray(frames, dtype=np.int64))

    def col(cols):
        v = df[list(cols)].to_numpy(dtype=float)[np.maximum(rows, 0)]
        v[rows < 0] = np.nan
        return v
    out = {}
    if set(names) <= set(df.columns):
        out["lengths"] = col(names)
    if {"tip_x", "tip_y", "tip_z"} <= set(df.columns):
        out["tip"] = col(("tip_x", "tip_y", "tip_z"))
    return out or None


def truth_lengths(path: Path, frames: np.ndarray) -> dict | None:
    """The simulator's true tube lengths and tip, joined on frame (None for real takes)."""
    truth = truth_columns(path, frames, TUBES)
    if truth is None or "lengths" not in truth:
        return None
    out = {"total": truth["lengths"][:, :3], "section1": truth["lengths"][:, 3:]}
    if "tip" in truth:
        out["tip"] = truth["tip"]
    return out


def cbha_robot(cfg):
    return as_robot(cfg.robot)


#: Report label of the rod rows (the thesis's row of that kind is an FEM model).
ROD_LABEL = "rod (phshape's rod-statics model, not the thesis's FEM (Bieze 2018))"
ROD_NOTE = (
    "`rod` is phshape's own rod-statics model (the Kirchhoff rod that `phshape simulate` uses, "
    "phshape/kinematics/rod_statics.py), not the FEM model of the thesis (Bieze 2018). It finds the six "
    "tube inputs (pressures) whose static equilibrium {what}, then reports {out}. Because the "
    "bundled takes were made by that same model, its errors on them are a consistency check of "
    "the inversion (measurement noise, redundancy of the inputs), not a fair comparison with the "
    "geometric models.")


def method_label(m: str) -> str:
    return ROD_LABEL if m == "rod" else m


def length_calibration_file(m: str, length_calibration):
    """``length_calibration``, or the one-line error of a ``*-cal`` method without it."""
    if length_calibration is None:
        raise InputError(f"--methods {m} needs --length-calibration FILE (a length_bias.json "
                         "written by `phshape calibrate-fk`).")
    return length_calibration


def method_kwargs(m: str, cfg, idx, p, rod_options, hybrid_model, kind: str,
                   progress=None, *, length_calibration=None, opts=None) -> dict:
    """Per-method options of the rod and hybrid comparators and the ``*-cal`` PH-FKM methods."""
    if m in CAL_FK:
        path = length_calibration_file(m, length_calibration)
        return {"length_bias": load_length_calibration(path, cfg, opts).bias}
    if m == "rod":
        kw = {"settings": settings_for(cfg.robot, cfg.simulator),
              "mass_g": float(cfg.take.mass_g or 0.0), **(rod_options or {})}
        if progress is not None:
            kw["progress"] = progress
        if kind == "ik":
            kw["tip_x"] = p.tip_x[idx]
        else:
            for key in ("target", "warm_start", "use_junction"):
                kw.pop(key, None)
        return kw
    if m in ("hybrid", "hybrid-lj"):
        if hybrid_model is None:
            raise InputError("--methods hybrid needs --hybrid-model FILE (a model written by "
                             "`phshape train-hybrid`).")
        return {"model": load_hybrid(hybrid_model)}
    return {}


def err_rows(method: str, est: np.ndarray, ref: np.ndarray, t_us: float) -> list[dict]:
    """Per-tube error rows of the CBHA's six lengths (L1..L3, l1..l3)."""
    return col_err_rows(method, est, ref, TUBES, t_us)


class FrameProgress:
    """Progress of one take in frames: the frames every method solved so far, of all methods'
    (one bar with an ETA; ``stage`` e.g. ``"IK: frames solved, all methods"``)."""

    def __init__(self, progress: Progress, stage: str, total: int) -> None:
        self.progress, self.stage, self.total, self.done = progress, stage, int(total), 0
        progress(stage, 0, max(self.total, 1))

    def add(self, frames: int) -> None:
        self.done += int(frames)
        self.progress(self.stage, self.done, max(self.total, 1))


def solve_spans(valid: np.ndarray, idx: np.ndarray, chunk_frames: int | None) -> list[slice]:
    """Ranges of positions in ``idx`` (the frames with a pose) of each chunk of the take."""
    cuts = [int(np.searchsorted(idx, r.start)) for r in frame_chunks(valid, chunk_frames)]
    return [slice(a, b) for a, b in zip(cuts, [*cuts[1:], idx.size])]


def rod_caveat(best: str) -> str:
    return (" (rod is phshape's rod-statics model, the one that simulates the bundled takes: "
            "on them it is a consistency check.)" if best == "rod" else "")


#: FK methods that need the measured lengths only (no tracked tip direction): they run on every
#: frame with lengths, also where the tip or the base is not tracked.
LENGTHS_ONLY_FK = ("arc", "rod", "hybrid")
#: FK methods that are PH-FKM variants (they take the curve options and report diagnostics).
PH_FK = ("ph", "ph6", "ph-traj", "ph6-traj", "ph-cal", "ph6-cal", "ph-traj-cal", "ph6-traj-cal")
#: PH-FKM methods that apply a length-bias calibration (``--length-calibration``).
CAL_FK = ("ph-cal", "ph6-cal", "ph-traj-cal", "ph6-traj-cal")


# --------------------------------------------------------------------------------------------
# N-section arms (any layout but the CBHA's): ph / pcc-nr IK and the arc FK on L{k}_{a} tables
# --------------------------------------------------------------------------------------------


def arm_layout(cfg):
    """``(ArmGeometry, column names)`` of a robot the CBHA code cannot describe, else None.

    The names are the lengths table's (``cfg.robot.length_columns``: ``L{k}_{a}``, or the CBHA's
    l1..l3, L1..L3 for a 2 x 3 layout with a per-section taper) in ``arm.columns`` order.
    """
    arm = as_arm(cfg.robot)
    if arm.cbha() is not None:
        return None
    names = tuple(c for sec in cfg.robot.length_columns for c in sec)
    return arm, names


def check_methods(kind: str, methods: list[str], arm) -> None:
    for m in methods:
        if not supports_arm(kind, m, arm):
            require_cbha(arm, f"--methods {m}: the {m} {kind.upper()}")


def _measured_sections(path: Path, cfg, frames: np.ndarray, names) -> np.ndarray:
    """The ``[lengths]`` table's every actuator column joined on ``frames`` (NaN: no row)."""
    spec = cfg.lengths
    if spec is None or spec.columns is None:
        raise InputError(f"{path}: no measured actuator lengths: add a [lengths] table to the "
                         f"config or pass --lengths FILE (columns frame, {', '.join(names)}).")
    frame, values = read_lengths_table(spec.file, spec.frame_column, spec.columns)
    joined, hit = LengthsRows(frame, values, 0, str(spec.file)).join(frames)
    return joined


def load_sections(path: Path, name: str, config, lengths_file):
    cfg = config_with_lengths(config, path, lengths_file)
    arm, names = arm_layout(cfg)
    take = load_take(path, cfg, name)
    frames = np.asarray(take.poses.frame, dtype=np.int64)
    return cfg, take, arm, names, _measured_sections(path, cfg, frames, names)


def col_err_rows(method: str, est: np.ndarray, ref: np.ndarray, names, t_us: float) -> list[dict]:
    rows = []
    for k, col in enumerate(names):
        e = np.abs(est[:, k] - ref[:, k])
        e = e[np.isfinite(e)]
        rows.append({"method": method, "tube": col,
                     "min_err_mm": float(e.min()) if e.size else np.nan,
                     "max_err_mm": float(e.max()) if e.size else np.nan,
                     "mean_err_mm": float(e.mean()) if e.size else np.nan,
                     "time_per_sample_us": t_us})
    return rows

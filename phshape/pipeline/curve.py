"""``phshape curve``: one pose (or a batch table of poses) through one curve family.

The choice lists the CLI offers come from the registries (:data:`FAMILIES`, :data:`SELECTIONS`,
:data:`ENERGIES`, :data:`TANGENT_SCALES`), never retyped.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from phshape.curves import CURVE_FAMILIES, TANGENT_SCALES, get_family
from phshape.curves.quintic_ph import ENERGIES, SELECTIONS
from phshape.errors import InputError
from phshape.io.outputs import write_table

#: Curve family names (the registry's keys, in its order).
FAMILIES = tuple(CURVE_FAMILIES)

__all__ = ["ENERGIES", "FAMILIES", "SELECTIONS", "TANGENT_SCALES", "BatchResult", "CurveRequest",
           "curve_batch", "curve_single", "parse_vector", "summarise"]

_VECTORS = ("base", "base_tangent", "tip", "tip_tangent")
_COLUMNS = [f"{v}_{c}" for v in _VECTORS for c in "xyz"]


@dataclass(frozen=True)
class CurveRequest:
    """What ``phshape curve`` was asked for (the options shared by the single and batch forms)."""

    family: str = "quintic-ph"
    selection: str = "min-energy"
    energy: str = "bending"
    tangent_scale: str = "chord"
    length: float | None = None
    min_length: float | None = None
    max_length: float | None = None


@dataclass(frozen=True)
class BatchResult:
    """A batch run: the curve object over all poses and where the table was written."""

    curve: object
    out: Path

    @property
    def n_ok(self) -> int:
        return int(np.sum(np.asarray(self.curve.status) == "ok"))


def parse_vector(text: str, option: str) -> np.ndarray:
    """``"x,y,z"`` -> (3,) array; a one-line error naming ``option`` otherwise."""
    parts = [p.strip() for p in text.split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise InputError(f"{option} must be three comma-separated numbers, got {text!r}.") from None
    if len(vals) != 3:
        raise InputError(f"{option} must be three comma-separated numbers, got {text!r}.")
    if not all(math.isfinite(v) for v in vals):
        raise InputError(f"{option} contains NaN or infinite values, got {text!r}.")
    return np.array(vals)


def _build(req: CurveRequest, base, base_tangent, tip, tip_tangent, length):
    kw = {}
    if req.family == "quintic-ph":
        kw = {"selection": req.selection, "energy": req.energy, "min_length": req.min_length,
              "max_length": req.max_length}
    cls = get_family(req.family)
    return cls.from_hermite(base, base_tangent, tip, tip_tangent,
                            tangent_scale=req.tangent_scale, length=length, **kw)


def _num(x):
    x = float(x)
    return x if math.isfinite(x) else None


def summarise(curve, selection) -> list[dict]:
    """One JSON-ready dict per frame: status, control points, length and energies."""
    with np.errstate(invalid="ignore", divide="ignore"):
        lengths = curve.length()
        eb = curve.bending_energy()
        et = curve.total_energy()
    rows = []
    for i in range(curve.n_frames):
        row = {
            "family": curve.family,
            "selection": selection if curve.family == "quintic-ph" else None,
            "status": str(curve.status[i]),
            "reason": str(curve.reason[i]),
            "control_points": [[_num(v) for v in p] for p in curve.control_points[i]],
            "length": _num(lengths[i]),
            "bending_energy": _num(eb[i]),
            "total_energy": _num(et[i]),
        }
        if curve.family == "quintic-ph":
            row["phi0"] = _num(curve.phi0[i])
            row["phi2"] = _num(curve.phi2[i])
        if curve.family == "arc":
            row["weights"] = [_num(v) for v in curve.weights[i]]
            row["tip_tangent_miss_rad"] = _num(curve.tip_tangent_miss_rad[i])
        if curve.family == "cubic-ph":
            row["n_solutions"] = int(curve.n_solutions[i])
        rows.append(row)
    return rows


def curve_single(req: CurveRequest, vectors: dict[str, str]) -> dict:
    """One pose given as ``{"base": "x,y,z", ...}`` (the CLI's option values) -> its summary."""
    vecs = [parse_vector(vectors[k], "--" + k.replace("_", "-")) for k in _VECTORS]
    curve = _build(req, *vecs, req.length)
    if curve.status[0] == "invalid-input":
        msg = curve.reason[0]
        for k in _VECTORS:  # name the CLI option, not the Python argument
            msg = msg.replace(f"`{k}`", f"--{k.replace('_', '-')}")
        raise InputError(msg.replace("tangent_scale=", "--tangent-scale ").replace("`length`",
                                                                                  "--length"))
    return summarise(curve, req.selection)[0]


def _read_batch(path: Path):
    if not path.exists():
        raise InputError(f"{path}: no such file (--batch).")
    try:
        reader = pd.read_parquet if path.suffix.lower() == ".parquet" else pd.read_csv
        df = reader(path)
    except Exception as exc:  # noqa: BLE001 - any reader failure is a bad input file
        raise InputError(f"{path}: cannot be read as a poses table ({exc}).") from None
    missing = [c for c in _COLUMNS if c not in df.columns]
    if missing:
        raise InputError(f"{path}: missing columns {', '.join(missing)} (--batch).")
    values = df[_COLUMNS].apply(pd.to_numeric, errors="coerce").to_numpy(dtype=float)
    return df, values.reshape(-1, 4, 3)


def curve_batch(req: CurveRequest, batch: Path, out: Path, overwrite: bool = False) -> BatchResult:
    """Every pose of a CSV/Parquet table -> RESULTS.parquet (written whole or not at all)."""
    batch, out = Path(batch), Path(out)
    if out.exists() and out.resolve() == batch.resolve():
        raise InputError(f"--out {out}: is the input --batch {batch}; choose another file.")
    if out.exists() and not overwrite:
        raise InputError(f"--out {out}: exists; pass --overwrite to replace it.")
    df, vals = _read_batch(batch)
    length = None
    if req.tangent_scale == "length":
        if "length" in df.columns:
            length = pd.to_numeric(df["length"], errors="coerce").to_numpy(dtype=float)
        elif req.length is not None:
            length = req.length
        else:
            raise InputError("--length or a `length` column is required with "
                             "--tangent-scale length.")
    curve = _build(req, vals[:, 0], vals[:, 1], vals[:, 2], vals[:, 3], length)
    rows = summarise(curve, req.selection)
    table = pd.DataFrame(rows)
    table.insert(0, "pose", np.arange(len(rows)))
    table["control_points"] = [json.dumps(r["control_points"]) for r in rows]
    if "weights" in table.columns:
        table["weights"] = [json.dumps(r["weights"]) for r in rows]
    out.parent.mkdir(parents=True, exist_ok=True)
    write_table(table, parquet=out)
    return BatchResult(curve, out)

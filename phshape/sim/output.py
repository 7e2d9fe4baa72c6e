"""Write a :class:`~phshape.sim.take.SimulatedTake` to a folder (the ``simulate`` outputs).

Files (see data/README.md for the full description):

- ``take.csv``: Motive 1.23 export, metres, Y-up world, 120 Hz (:mod:`phshape.io.motive_writer`).
- ``lengths.csv``: ``frame,L1,L2,L3,l1,l2,l3`` measured tube lengths, mm (3 decimals).
- ``truth.parquet``: dense true backbone, tidy: ``frame, s, h, section, x, y, z`` (base frame, mm;
  ``s`` rest arc length, ``h = s / (L1 + L2)``).
- ``truth_frames.parquet``: one row per frame: inputs ``p1..p6`` (bar), ``mass_g``, section
  stretches, true tube lengths, true tip pose in the base frame, solver status; the simulator
  settings and the base pose in the world are in the file's key/value metadata (``phshape``).
- ``config.toml``: a config in the configs/cbha.toml format that reads this take.

The folder is written under a temporary sibling name and renamed when complete.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from phshape.errors import InputError
from phshape.io.atomic import publish_mode
from phshape.io.motive_writer import (
    MARKER_COLUMNS,
    RIGID_BODY_COLUMNS,
    RIGID_BODY_MARKER_COLUMNS,
    MotiveEntity,
    atomic_write_text,
    write_motive_csv,
)
from phshape.sim.take import LEVELS, SimulatedTake

LENGTH_COLUMNS = ("L1", "L2", "L3", "l1", "l2", "l3")


def _hex_id(name: str, digits: int) -> str:
    return hashlib.md5(name.encode()).hexdigest().upper()[:digits]


def motive_entities(take: SimulatedTake) -> list[MotiveEntity]:
    """The take's Motive columns in file order, in metres."""
    ents: list[MotiveEntity] = []
    rb_names = list(take.rigid_bodies)
    for name in rb_names:
        rb = take.rigid_bodies[name]
        vals = np.column_stack([rb["quat"], rb["position"] / 1000.0, rb["error"] / 1000.0])
        ents.append(MotiveEntity("Rigid Body", name, _hex_id(name, 32), RIGID_BODY_COLUMNS, vals))
    for name in rb_names:
        rb = take.rigid_bodies[name]
        for k in range(rb["markers"].shape[1]):
            vals = np.column_stack([rb["markers"][:, k] / 1000.0, rb["quality"][:, k]])
            ents.append(MotiveEntity("Rigid Body Marker", f"{name}:Marker{k + 1}",
                                     _hex_id(name, 32), RIGID_BODY_MARKER_COLUMNS, vals))
    for name, pts in take.markers_measured.items():
        ents.append(MotiveEntity("Marker", name, _hex_id(name, 5), MARKER_COLUMNS, pts / 1000.0))
    return ents


def config_text(take: SimulatedTake) -> str:
    """A config in the configs/cbha.toml format for this take (payload in ``[take] mass_g``)."""
    s = take.settings
    robot = s.robot_table or {}
    name = robot.get("name", "CBHA")

    def arr(v):
        return "[" + ", ".join(f"{float(x):.1f}" if float(x).is_integer() else repr(float(x))
                               for x in v) + "]"

    levels = []
    for level in LEVELS[1:-1]:
        markers = ", ".join(f'"CBHA:{level}_t{i + 1}"' for i in range(len(s.tube_angles_deg)))
        role = '\nrole = "junction"' if level == "junction" else ""
        levels.append(f'[[levels]]\nname = "{level}"\nmarkers = [{markers}]{role}\n')
    return f"""# Config for a take simulated by `phshape simulate` (mode {take.mode}, seed {take.seed},
# payload {take.mass_g:g} g, marker noise {take.noise_mm:g} mm, occlusion {take.occlusion:g}).
# Same format as configs/cbha.toml. Lengths in mm, angles in degrees.

[capture]
length_units = "auto"        # the CSV says Meters
up_axis = "y"                # Motive exports Y-up
rotation_type = "auto"       # the CSV says Quaternion

[robot]
name = "{name}"
sections = 2
section_lengths_mm = {arr(s.section_lengths_mm)}
tube_radius_mm = {arr(s.tube_radius_mm)}
tube_angles_deg = {arr(s.tube_angles_deg)}

[base]
rigid_body = "Base"
tangent_axis = "+z"
x_axis = "+x"
offset_mm = [0.0, 0.0, 0.0]  # the simulated pivot is the backbone point

[tip]
rigid_body = "Tip"
tangent_axis = "+z"
x_axis = "+x"
offset_mm = [0.0, 0.0, 0.0]

{chr(10).join(levels)}
[lengths]
file = "lengths.csv"
total = ["L1", "L2", "L3"]
section1 = ["l1", "l2", "l3"]

[take]
mass_g = {take.mass_g:.1f}                 # tip payload, g
"""


def _lengths_text(take: SimulatedTake) -> str:
    cells = np.char.mod("%.3f", take.lengths_measured)
    rows = ["frame," + ",".join(LENGTH_COLUMNS)]
    rows += [f"{f}," + ",".join(r) for f, r in zip(take.frame.tolist(), cells, strict=True)]
    return "\n".join(rows) + "\n"


def truth_tables(take: SimulatedTake):
    """(backbone, frames) pandas DataFrames of the truth."""
    import pandas as pd

    eq = take.eq
    n, ns = eq.positions.shape[:2]
    lt = float(sum(take.settings.section_lengths_mm))
    backbone = pd.DataFrame({
        "frame": np.repeat(take.frame, ns).astype(np.int32),
        "s": np.tile(eq.s, n).astype(np.float32),
        "h": np.tile(eq.s / lt, n).astype(np.float32),
        "section": np.tile(eq.section_index + 1, n).astype(np.int8),
        "x": eq.positions[..., 0].reshape(-1).astype(np.float32),
        "y": eq.positions[..., 1].reshape(-1).astype(np.float32),
        "z": eq.positions[..., 2].reshape(-1).astype(np.float32),
    })
    from scipy.spatial.transform import Rotation

    stretch, _, _ = take.settings.rod_inputs(take.pressures)
    frames = {"frame": take.frame.astype(np.int32),
              "time": take.frame / take.settings.frame_rate_hz}
    for j in range(take.pressures.shape[1]):
        frames[f"p{j + 1}"] = take.pressures[:, j]
    frames["mass_g"] = np.full(n, take.mass_g)
    frames["stretch1"], frames["stretch2"] = stretch[:, 0], stretch[:, 1]
    for j, col in enumerate(LENGTH_COLUMNS):
        frames[col] = take.lengths_true[:, j]
    for j, ax in enumerate("xyz"):
        frames[f"tip_{ax}"] = eq.positions[:, -1, j]
    q = Rotation.from_matrix(eq.rotations[:, -1]).as_quat()
    for j, ax in enumerate("xyzw"):
        frames[f"tip_q{ax}"] = q[:, j]
    for j, ax in enumerate("xyz"):
        frames[f"junction_{ax}"] = eq.positions[:, int(np.argmin(np.abs(eq.s - take.level_s[2]))), j]
    frames["converged"] = eq.success
    frames["residual_Nmm"] = eq.residual
    return backbone, pd.DataFrame(frames)


def _metadata(take: SimulatedTake) -> dict:
    s = take.settings
    return {
        "mode": take.mode, "seed": take.seed, "mass_g": take.mass_g, "noise_mm": take.noise_mm,
        "occlusion": take.occlusion, "simulator": s.toml_table,
        "section_lengths_mm": list(s.section_lengths_mm), "tube_radius_mm": list(s.tube_radius_mm),
        "tube_angles_deg": list(s.tube_angles_deg),
        "base_to_world": {"rotation_xyzw": s.base_rotation.as_quat().tolist(),
                          "translation_mm": s.base_position_mm.tolist()},
        "level_s_mm": take.level_s.tolist(), "levels": list(LEVELS),
        "units": "mm, bar, g; base frame (z along the base tangent, x toward tube angle 0)",
    }


def _write_parquet(df, path, meta: dict) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(df, preserve_index=False)
    md = dict(table.schema.metadata or {})
    md[b"phshape"] = json.dumps(meta).encode()
    pq.write_table(table.replace_schema_metadata(md), path, compression="zstd")


def write_take(take: SimulatedTake, out_dir, *, overwrite: bool = False,
               take_name: str | None = None) -> Path:
    """Write all outputs of a simulated take to ``out_dir`` (atomically, as a folder)."""
    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
        raise InputError(f"{out}: output folder exists and is not empty (use --overwrite)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    publish_mode(tmp, is_dir=True)
    os.chmod(tmp, 0o755)  # mkdtemp makes it private; the result is an ordinary folder
    try:
        start = _dt.datetime(2026, 12, 13, 16, 25, 0) + _dt.timedelta(minutes=take.seed % 60)
        write_motive_csv(tmp / "take.csv", take.frame, motive_entities(take),
                         frame_rate=take.settings.frame_rate_hz,
                         take_name=take_name or f"CBHA {take.mode} {take.mass_g:g} g",
                         start_time=start, length_units="m")
        atomic_write_text(tmp / "lengths.csv", _lengths_text(take))
        backbone, frames = truth_tables(take)
        meta = _metadata(take)
        _write_parquet(backbone, tmp / "truth.parquet", meta)
        _write_parquet(frames, tmp / "truth_frames.parquet", meta)
        atomic_write_text(tmp / "config.toml", config_text(take))
        if out.exists():
            old = out.with_name(f".{out.name}.old-{os.getpid()}")
            os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out

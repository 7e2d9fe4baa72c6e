"""``phshape simulate``: simulate a take in memory (phshape.sim) and write its folder (phshape.io).

The simulator makes takes and truth as arrays; this module turns them into the files:

- ``take.csv`` (Motive 1.23 export, metres, CRLF; :mod:`phshape.io.motive_writer`) or, with
  ``take_format="c3d"``, ``take.c3d`` (markers only, mm; :mod:`phshape.io.c3d`). C3D has no rigid
  bodies: the plate markers ``Base:Marker<k>``/``Tip:Marker<k>`` are written as markers and the
  config reads the ends as marker clusters. C3D counts frames from 1, so a C3D take's frames (in
  every file of the folder) are the simulator's frames + 1;
- ``lengths.csv`` (``frame,L1,L2,L3,l1,l2,l3``, mm, 3 decimals; for other layouts
  ``frame,L1_1,...,LN_M``: actuator a of section k, base to the end of section k);
- ``truth.parquet``, ``truth_frames.parquet`` (dense truth; ``phshape`` JSON metadata);
- ``config.toml`` (reads the take);

for the single arm, and ``take.csv``, ``truth.parquet``, ``truth_frames.parquet``, ``chain.toml``
for the two-arm-rope chain scene. The folder is written under a temporary name and renamed when
complete (:func:`phshape.io.outputs.atomic_dir`). See data/README.md for the files' columns.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation

from phshape.errors import InputError
from phshape.io.atomic import atomic_write_text
from phshape.io.c3d import write_c3d
from phshape.io.motive_writer import (
    MARKER_COLUMNS,
    RIGID_BODY_COLUMNS,
    RIGID_BODY_MARKER_COLUMNS,
    MotiveEntity,
    motive_capture,
    write_motive_csv,
)
from phshape.io.outputs import atomic_dir, check_output_dir, write_json
from phshape.io.tables import write_lengths_csv
from phshape.io.truth import write_parquet_with_metadata
from phshape.kinematics.actuation import SimulatorSettings
from phshape.sim.chain import (
    ARMS,
    SimulatedChain,
    chain_config_text,
    chain_metadata,
    simulate_chain,
)
from phshape.sim.describe import TAKE_FORMATS, config_text, input_columns, take_metadata
from phshape.sim.scenes import DEFAULT_FRAMES, MODES
from phshape.sim.take import SimulatedTake, simulate_take
from phshape.version import __version__

SCENES = ("arm", "chain")


@dataclass(frozen=True)
class SimulateOptions:
    """What ``phshape simulate`` was asked for (see ``phshape simulate --help``)."""

    config: Path
    out: Path
    mode: str = "trajectory"
    scene: str = "arm"
    frames: int | None = None
    mass_g: float = 0.0
    seed: int = 0
    noise_seed: int | None = None
    noise_mm: float = 0.3
    occlusion: float = 0.0
    sim_config: Path | None = None
    overwrite: bool = False
    take_format: str = "csv"
    #: Layout of the simulated arm (None: the config's): N sections, M actuators per section.
    sections: int | None = None
    actuators: int | None = None


@dataclass(frozen=True)
class SimulateResult:
    """What was written: the folder, the scene, frame counts."""

    out: Path
    scene: str
    mode: str
    n_frames: int
    n_failed: int
    take_file: str


def hex_id(name: str, digits: int) -> str:
    """A stable Motive-style asset ID from a name (upper-case hex, ``digits`` long)."""
    return hashlib.md5(name.encode()).hexdigest().upper()[:digits]


def motive_entities(rigid_bodies: dict, markers: dict) -> list[MotiveEntity]:
    """Motive columns in file order (rigid bodies, their markers, measured markers), in metres."""
    ents: list[MotiveEntity] = []
    for name, rb in rigid_bodies.items():
        vals = np.column_stack([rb["quat"], rb["position"] / 1000.0, rb["error"] / 1000.0])
        ents.append(MotiveEntity("Rigid Body", name, hex_id(name, 32), RIGID_BODY_COLUMNS, vals))
    for name, rb in rigid_bodies.items():
        for k in range(rb["markers"].shape[1]):
            vals = np.column_stack([rb["markers"][:, k] / 1000.0, rb["quality"][:, k]])
            ents.append(MotiveEntity("Rigid Body Marker", f"{name}:Marker{k + 1}",
                                     hex_id(name, 32), RIGID_BODY_MARKER_COLUMNS, vals))
    for name, pts in markers.items():
        ents.append(MotiveEntity("Marker", name, hex_id(name, 5), MARKER_COLUMNS, pts / 1000.0))
    return ents


def arm_truth_tables(take: SimulatedTake, *, time_origin_frame: int = 0
                     ) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(backbone, frames) truth tables of a single-arm take (base frame, mm).

    ``time`` is ``(frame - time_origin_frame) / rate`` (the take file's own time).
    """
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
    stretch, _, _ = take.settings.rod_inputs(take.pressures)
    frames = {"frame": take.frame.astype(np.int32),
              "time": (take.frame - time_origin_frame) / take.settings.frame_rate_hz}
    for j, col in enumerate(input_columns(take)):
        frames[col] = take.pressures[:, j]
    frames["mass_g"] = np.full(n, take.mass_g)
    for k in range(stretch.shape[1]):
        frames[f"stretch{k + 1}"] = stretch[:, k]
    for j, col in enumerate(take.length_columns):
        frames[col] = take.lengths_true[:, j]
    for j, ax in enumerate("xyz"):
        frames[f"tip_{ax}"] = eq.positions[:, -1, j]
    q = Rotation.from_matrix(eq.rotations[:, -1]).as_quat()
    for j, ax in enumerate("xyzw"):
        frames[f"tip_q{ax}"] = q[:, j]
    junctions = [(name, float(v)) for name, v in zip(take.levels, take.level_s, strict=True)
                 if name.startswith("junction")]
    for name, v in junctions:
        i = int(np.argmin(np.abs(eq.s - v)))
        for j, ax in enumerate("xyz"):
            frames[f"{name}_{ax}"] = eq.positions[:, i, j]
    frames["converged"] = eq.success
    frames["residual_Nmm"] = eq.residual
    return backbone, pd.DataFrame(frames)


def _append(cols, frame, link, s, h, pts):
    n, m = pts.shape[:2]
    cols["frame"].append(np.repeat(frame, m))
    cols["link"].append(np.full(n * m, link))
    cols["s"].append(np.tile(s, n))
    cols["h"].append(np.tile(h, n))
    for j, ax in enumerate("xyz"):
        cols[ax].append(pts[..., j].reshape(-1))


def chain_truth_tables(take: SimulatedChain) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(backbone, frames) truth tables of the two-arm-rope scene (world frame, mm)."""
    cols: dict[str, list] = {k: [] for k in ("frame", "link", "s", "h", "x", "y", "z")}
    step = take.scene.arm_truth_step_mm
    for k, eq in enumerate(take.arms):
        every = max(1, int(round(step / take.settings.sample_step_mm)))
        idx = np.unique(np.r_[np.arange(0, eq.s.size, every), eq.s.size - 1])
        pts = take.arm_world(k, eq.positions[:, idx])
        s_k = eq.s[idx]
        _append(cols, take.frame, ARMS[k], s_k, s_k / eq.s[-1], pts)
    r = take.rope
    _append(cols, take.frame, "rope", r.s, r.s / r.s[-1], r.positions)
    backbone = pd.DataFrame({
        "frame": np.concatenate(cols["frame"]).astype(np.int32),
        "link": pd.Categorical(np.concatenate(cols["link"]), categories=["arm1", "rope", "arm2"]),
        **{k: np.concatenate(cols[k]).astype(np.float32) for k in ("s", "h", "x", "y", "z")},
    })
    frames: dict = {"frame": take.frame.astype(np.int32),
                    "time": take.frame / take.settings.frame_rate_hz}
    for k in range(2):
        for j in range(take.pressures.shape[2]):
            frames[f"arm{k + 1}_p{j + 1}"] = take.pressures[:, k, j]
    for k, eq in enumerate(take.arms):
        tip = take.arm_world(k, eq.positions[:, -1])
        for j, ax in enumerate("xyz"):
            frames[f"arm{k + 1}_tip_{ax}"] = tip[:, j]
        frames[f"arm{k + 1}_converged"] = eq.success
    for e, end in enumerate(("A", "B")):
        for j, ax in enumerate("xyz"):
            frames[f"rope_force{end}_{ax}_N"] = r.end_forces[:, e, j]
    frames["rope_converged"] = r.success
    return backbone, pd.DataFrame(frames)


def _start_time(base: _dt.datetime, seed: int) -> _dt.datetime:
    return base + _dt.timedelta(minutes=seed % 60)


def _robot_name(take: SimulatedTake) -> str:
    """The take name's robot: "CBHA" for the CBHA simulator, else the config's robot name."""
    if take.settings.is_cbha:
        return "CBHA"
    return str((take.settings.robot_table or {}).get("name", "Arm"))


def write_simulated_take(take: SimulatedTake, out, *, overwrite: bool = False,
                         take_format: str = "csv", take_name: str | None = None) -> Path:
    """Write a single-arm take's folder (see the module docstring); returns the folder."""
    if take_format not in TAKE_FORMATS:
        raise InputError(f"--format must be one of {', '.join(TAKE_FORMATS)}, got {take_format!r}")
    origin = 0
    if take_format == "c3d":
        take = replace(take, frame=take.frame + 1)   # C3D frames are 1-based
        origin = 1
    out = Path(out)
    with atomic_dir(out, overwrite) as tmp:
        if take_format == "csv":
            start = _start_time(_dt.datetime(2026, 12, 13, 16, 25, 0), take.seed)
            cap = motive_capture(take.frame, motive_entities(take.rigid_bodies,
                                                             take.markers_measured),
                                 frame_rate=take.settings.frame_rate_hz,
                                 take_name=take_name or f"{_robot_name(take)} {take.mode} "
                                                        f"{take.mass_g:g} g",
                                 start_time=start, length_units="m")
            write_motive_csv(cap, tmp / "take.csv", line_end="\r\n")
        else:
            labels = list(take.markers_measured)
            points = np.stack([take.markers_measured[m] for m in labels], axis=1)
            write_c3d(tmp / "take.c3d", labels, points, frame_rate=take.settings.frame_rate_hz,
                      first_frame=int(take.frame[0]) if take.n_frames else 1,
                      length_units="mm")
        write_lengths_csv(tmp / "lengths.csv", take.frame, take.lengths_measured,
                          take.length_columns)
        backbone, frames = arm_truth_tables(take, time_origin_frame=origin)
        meta = take_metadata(take)
        write_parquet_with_metadata(backbone, tmp / "truth.parquet", meta)
        write_parquet_with_metadata(frames, tmp / "truth_frames.parquet", meta)
        atomic_write_text(tmp / "config.toml", config_text(take, take_format))
        _write_manifest(tmp, meta)
    return out


def _write_manifest(folder: Path, metadata: dict) -> None:
    """manifest.json: what phshape wrote here (its ``files`` list is added on publishing)."""
    write_json(folder / "manifest.json", {"phshape_version": __version__, "command": "simulate",
                                          "simulation": metadata})


def write_simulated_chain(take: SimulatedChain, out, *, overwrite: bool = False) -> Path:
    """Write the chain scene's folder: take.csv, truth.parquet, truth_frames.parquet, chain.toml."""
    out = Path(out)
    with atomic_dir(out, overwrite) as tmp:
        start = _start_time(_dt.datetime(2026, 12, 13, 17, 0, 0), take.seed)
        cap = motive_capture(take.frame, motive_entities(take.rigid_bodies, take.markers_measured),
                             frame_rate=take.settings.frame_rate_hz,
                             take_name="Two CBHA arms and a rope", start_time=start,
                             length_units="m")
        write_motive_csv(cap, tmp / "take.csv", line_end="\r\n")
        backbone, frames = chain_truth_tables(take)
        meta = chain_metadata(take)
        write_parquet_with_metadata(backbone, tmp / "truth.parquet", meta)
        write_parquet_with_metadata(frames, tmp / "truth_frames.parquet", meta)
        atomic_write_text(tmp / "chain.toml", chain_config_text(take))
        _write_manifest(tmp, meta)
    return out


def simulate(opts: SimulateOptions,
             progress: Callable[[int, int], None] | None = None) -> SimulateResult:
    """Validate the options, simulate in memory, write the folder.

    Raises
    ------
    InputError
        On an unknown mode, scene or format, a non-empty output folder without ``overwrite``,
        or options the chain scene does not take.
    ConfigError
        From the robot/simulator config.
    """
    if opts.mode not in MODES:
        raise InputError(f"--mode must be one of {', '.join(MODES)}, got {opts.mode!r}")
    if opts.scene not in SCENES:
        raise InputError(f"--scene must be one of {', '.join(SCENES)}, got {opts.scene!r}")
    if opts.take_format not in TAKE_FORMATS:
        raise InputError(f"--format must be one of {', '.join(TAKE_FORMATS)}, "
                         f"got {opts.take_format!r}")
    if opts.scene == "chain":
        if opts.mode != "trajectory":
            raise InputError("--scene chain supports --mode trajectory only.")
        if opts.mass_g:
            raise InputError("--scene chain has no payload (the rope is the load); drop --mass-g.")
        if opts.take_format != "csv":
            raise InputError("--scene chain writes Motive CSV only (its arms are rigid bodies).")
        if opts.noise_seed is not None:
            raise InputError("--scene chain does not take --noise-seed.")
        if opts.sections is not None or opts.actuators is not None:
            raise InputError("--scene chain simulates two CBHA arms; --sections and --actuators "
                             "apply to --scene arm.")
    for name, value, low in (("--sections", opts.sections, 1), ("--actuators", opts.actuators, 3)):
        if value is not None and value < low:
            raise InputError(f"{name} must be >= {low}, got {value}")
    settings = SimulatorSettings.from_toml(opts.config, opts.sim_config)
    settings = settings.with_layout(opts.sections, opts.actuators)
    if opts.scene == "chain" and not settings.is_cbha:
        raise InputError(f"{opts.config}: --scene chain simulates CBHA arms (2 sections of 3 "
                         "tubes); this config describes another robot.")
    check_output_dir(opts.out, opts.overwrite)
    if opts.scene == "chain":
        chain = simulate_chain(settings, opts.frames or 100, seed=opts.seed,
                               noise_mm=opts.noise_mm, occlusion=opts.occlusion)
        write_simulated_chain(chain, opts.out, overwrite=opts.overwrite)
        return SimulateResult(out=Path(opts.out), scene="chain", mode=opts.mode,
                              n_frames=chain.n_frames, n_failed=int((~chain.success).sum()),
                              take_file="take.csv")
    n = opts.frames if opts.frames is not None else DEFAULT_FRAMES[opts.mode]
    take = simulate_take(settings, opts.mode, n, mass_g=opts.mass_g, seed=opts.seed,
                         noise_seed=opts.noise_seed, noise_mm=opts.noise_mm,
                         occlusion=opts.occlusion, progress=progress)
    write_simulated_take(take, opts.out, overwrite=opts.overwrite, take_format=opts.take_format)
    return SimulateResult(out=Path(opts.out), scene="arm", mode=opts.mode, n_frames=take.n_frames,
                          n_failed=int((~take.eq.success).sum()),
                          take_file=f"take.{opts.take_format}")


__all__ = ["DEFAULT_FRAMES", "MODES", "SCENES", "TAKE_FORMATS", "SimulateOptions", "SimulateResult", "arm_truth_tables",
           "chain_truth_tables", "hex_id", "motive_entities", "simulate", "write_simulated_chain",
           "write_simulated_take"]

"""A synthetic N-section take folder (take.csv, config.toml, lengths.csv) from known arcs.

The arm is the piecewise-constant-curvature model with the given arc parameters per frame: the
tip (and every section end, as junction rigid bodies) placed by :func:`pcc_fk_sections`, the
lengths table from :func:`lengths_from_arcs` (plus optional noise). The arc FKM run on this take
must therefore return the tracked tip up to the CSV's rounding (1e-6 mm) when there is no
noise: an end-to-end check of the ik/fk plumbing for N-section robots before a simulated take
exists.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from phshape.io.motive_writer import write_motive_csv
from phshape.io.tables import write_lengths_csv
from phshape.kinematics import ArmGeometry, lengths_from_arcs, pcc_fk_sections, straight_arcs
from phshape.take.capture import Capture, ColumnKey


def _fmt(values) -> str:
    return "[" + ", ".join(repr(float(v)) for v in values) + "]"


def arm_config_text(arm: ArmGeometry, *, lengths_columns=None) -> str:
    angles = ", ".join(_fmt(np.rad2deg(a)) for a in arm.section_angles)
    radii = ", ".join(_fmt(r) for r in arm.section_radii)
    text = f"""[capture]
length_units = "mm"
up_axis = "z"

[robot]
name = "synthetic"
sections = {arm.n_sections}
section_lengths_mm = {_fmt(arm.section_lengths)}
actuator = "{arm.actuator}"
tube_radius_mm = [{radii}]
tube_angles_deg = [{angles}]
"""
    if arm.length_bounds is not None:
        text += ("actuator_length_bounds_mm = ["
                 + ", ".join(_fmt(b) for b in arm.length_bounds) + "]\n")
    text += """
[base]
rigid_body = "Base"

[tip]
rigid_body = "Tip"
"""
    for k in range(1, arm.n_sections):
        text += f"""
[[levels]]
name = "junction{k}"
rigid_body = "J{k}"
role = "junction"
section = {k}
"""
    text += '\n[lengths]\nfile = "lengths.csv"\n'
    if lengths_columns is not None:
        text += "columns = [" + ", ".join(f'"{c}"' for c in lengths_columns) + "]\n"
    return text


def random_arcs(arm: ArmGeometry, n: int, seed: int, *, bend: float = 0.4, stretch: float = 2.0):
    """Smooth-ish random arc parameters around the straight pose, shape (n, 3N)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n)[:, None]
    x = np.tile(straight_arcs(arm), (n, 1))
    ph = rng.uniform(0, 2 * np.pi, (1, 3 * arm.n_sections))
    amp = np.tile([stretch, bend, bend], arm.n_sections)[None]
    return x + amp * np.sin(2 * np.pi * t * rng.uniform(0.5, 1.5, ph.shape) + ph)


def write_arm_take(folder: Path, arm: ArmGeometry, arcs: np.ndarray, *, noise_mm: float = 0.0,
                   seed: int = 0, lengths_names=None, file_columns=None) -> Path:
    """Write the take folder; ``lengths_names`` renames the table's columns (then listed in
    ``[lengths] columns``). Returns the take.csv path."""
    folder.mkdir(parents=True, exist_ok=True)
    n = arcs.shape[0]
    tip, rot, ends = pcc_fk_sections(arcs, arm)
    cols, data = [], []

    def body(name, pos, r):
        q = Rotation.from_matrix(r).as_quat()  # x, y, z, w
        for ax, v in zip("XYZW", q.T):
            cols.append(ColumnKey("Rigid Body", name, "Rotation", ax))
            data.append(v)
        for ax, v in zip("XYZ", pos.T):
            cols.append(ColumnKey("Rigid Body", name, "Position", ax))
            data.append(v)

    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    body("Base", np.zeros((n, 3)), eye)
    body("Tip", tip, rot)
    for k in range(arm.n_sections - 1):
        body(f"J{k + 1}", ends[:, k], eye)
    frame = np.arange(n, dtype=np.int64)
    cap = Capture(source=str(folder / "take.csv"),
                  metadata={"Format Version": "1.23", "Take Name": "synthetic N-section",
                            "Capture Frame Rate": "100.000000",
                            "Export Frame Rate": "100.000000", "Rotation Type": "Quaternion",
                            "Length Units": "Millimeters"},
                  frame=frame, time=frame / 100.0, columns=tuple(cols),
                  data=np.stack(data, axis=1), length_units="mm")
    path = write_motive_csv(cap, folder / "take.csv", float_format="%.9f")
    lengths = lengths_from_arcs(arcs, arm)
    if noise_mm:
        lengths = lengths + np.random.default_rng(seed).normal(0.0, noise_mm, lengths.shape)
    names = list(lengths_names or arm.columns)
    write_lengths_csv(folder / "lengths.csv", frame, lengths, names, decimals=9)
    (folder / "config.toml").write_text(arm_config_text(arm, lengths_columns=file_columns))
    return path

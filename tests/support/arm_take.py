"""A three-section, four-tendon take made from constant-curvature arcs (not from phshape's
simulator or curves): Motive CSV, lengths table and config, for the calibrate tests.

Base and tip are rigid bodies, every level a rigid body at its backbone point; junction1 and
junction2 are the ends of sections 1 and 2. Tendon lengths are the constant-curvature closed
form ``L_j (1 - kappa_j r_j cos(psi - phi_j))`` summed over the sections a tendon runs through.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from phshape.io.motive_writer import (
    RIGID_BODY_COLUMNS,
    MotiveEntity,
    motive_capture,
    write_motive_csv,
)
from support.arcs import arc_chain, chain_rotation

LENGTHS = (100.0, 90.0, 80.0)
RADII = (9.0, 8.0, 7.0)
ANGLES_DEG = ((0, 90, 180, 270), (30, 120, 210, 300), (60, 150, 240, 330))
LEVELS = ("mid1", "junction1", "mid2", "junction2", "mid3")

CONFIG = """
[capture]
length_units = "auto"
up_axis = "z"

[robot]
name = "TDCR-arcs"
sections = 3
section_lengths_mm = [100.0, 90.0, 80.0]
actuator = "tendon"
tube_radius_mm = [[9.0, 9.0], [8.0, 8.0], [7.0, 7.0]]
tube_angles_deg = [[0.0, 90.0, 180.0, 270.0], [30.0, 120.0, 210.0, 300.0], [60.0, 150.0, 240.0, 330.0]]

[base]
rigid_body = "Base"
tangent_axis = "+z"
x_axis = "+x"

[tip]
rigid_body = "Tip"
tangent_axis = "+z"
x_axis = "+x"

[[levels]]
name = "mid1"
rigid_body = "mid1"

[[levels]]
name = "junction1"
rigid_body = "junction1"
role = "junction"
section = 1

[[levels]]
name = "mid2"
rigid_body = "mid2"

[[levels]]
name = "junction2"
rigid_body = "junction2"
role = "junction"
section = 2

[[levels]]
name = "mid3"
rigid_body = "mid3"

[lengths]
file = "lengths.csv"
"""


def _body(name: str, ident: int, rot: np.ndarray, pos: np.ndarray) -> MotiveEntity:
    quat = Rotation.from_matrix(rot).as_quat()  # x, y, z, w as Motive writes
    values = np.concatenate([quat, pos, np.zeros((len(pos), 1))], axis=1)
    return MotiveEntity("Rigid Body", name, str(ident), RIGID_BODY_COLUMNS, values)


def write_arm_take(folder: Path, n: int, seed: int) -> Path:
    """Write ``take.csv``, ``lengths.csv`` and ``config.toml`` of ``n`` random postures."""
    rng = np.random.default_rng(seed)
    kappa = rng.uniform(0.0, 1 / 180, (n, 3))
    phi = rng.uniform(-np.pi, np.pi, (n, 3))
    pts, _ = arc_chain(kappa, phi, LENGTHS)
    tip_rot = chain_rotation(kappa, phi, LENGTHS)
    eye = np.tile(np.eye(3), (n, 1, 1))
    level_pts = [pts[:, 0, 0], pts[:, 0, 1], pts[:, 1, 0], pts[:, 1, 1], pts[:, 2, 0]]
    entities = [_body("Base", 1, eye, np.zeros((n, 3))), _body("Tip", 2, tip_rot, pts[:, 2, 1])]
    entities += [_body(name, 3 + i, eye, p) for i, (name, p) in enumerate(zip(LEVELS, level_pts))]
    folder.mkdir(parents=True, exist_ok=True)
    frame = np.arange(n)
    write_motive_csv(motive_capture(frame, entities, length_units="mm", take_name="arcs"),
                     folder / "take.csv")
    psi = np.deg2rad(np.array(ANGLES_DEG, dtype=float))
    cols, names = [], []
    for k in range(3):
        for a in range(4):
            cols.append(sum(LENGTHS[j] * (1 - kappa[:, j] * RADII[j] * np.cos(psi[k, a] - phi[:, j]))
                            for j in range(k + 1)))
            names.append(f"L{k + 1}_{a + 1}")
    table = np.column_stack([frame, *cols])
    header = "frame," + ",".join(names)
    rows = [f"{int(r[0])}," + ",".join(f"{v:.6f}" for v in r[1:]) for r in table]
    (folder / "lengths.csv").write_text(header + "\n" + "\n".join(rows) + "\n")
    (folder / "config.toml").write_text(CONFIG)
    return folder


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

LENGTHS = (100.0, 90.0, 80.0, 70.0)  # per section; a take of S sections uses the first S
RADII = (9.0, 8.0, 7.0, 6.0)
ANGLES_DEG = ((0, 90, 180, 270), (30, 120, 210, 300), (60, 150, 240, 330), (15, 105, 195, 285))
LEVELS = ("mid1", "junction1", "mid2", "junction2", "mid3")  # three sections


def levels(sections: int) -> list[str]:
    """Tracked levels of an S-section take: the middle of every section, every section end."""
    names = []
    for k in range(1, sections + 1):
        names.append(f"mid{k}")
        if k < sections:
            names.append(f"junction{k}")
    return names


def config_text(sections: int = 3) -> str:
    """The take's config.toml: tendon arm, base/tip/levels as rigid bodies, lengths table."""
    s = sections
    radii = ", ".join(f"[{r}, {r}]" for r in RADII[:s])
    angles = ", ".join("[" + ", ".join(f"{a:.1f}" for a in ANGLES_DEG[k]) + "]" for k in range(s))
    text = f"""
[capture]
length_units = "auto"
up_axis = "z"

[robot]
name = "TDCR-arcs"
sections = {s}
section_lengths_mm = [{", ".join(f"{v}" for v in LENGTHS[:s])}]
actuator = "tendon"
tube_radius_mm = [{radii}]
tube_angles_deg = [{angles}]

[base]
rigid_body = "Base"
tangent_axis = "+z"
x_axis = "+x"

[tip]
rigid_body = "Tip"
tangent_axis = "+z"
x_axis = "+x"
"""
    for name in levels(s):
        text += f'\n[[levels]]\nname = "{name}"\nrigid_body = "{name}"\n'
        if name.startswith("junction"):
            text += f'role = "junction"\nsection = {name[len("junction"):]}\n'
    return text + '\n[lengths]\nfile = "lengths.csv"\n'


CONFIG = config_text(3)


def _body(name: str, ident: int, rot: np.ndarray, pos: np.ndarray) -> MotiveEntity:
    quat = Rotation.from_matrix(rot).as_quat()  # x, y, z, w as Motive writes
    values = np.concatenate([quat, pos, np.zeros((len(pos), 1))], axis=1)
    return MotiveEntity("Rigid Body", name, str(ident), RIGID_BODY_COLUMNS, values)


def write_arm_take(folder: Path, n: int, seed: int, sections: int = 3) -> Path:
    """Write ``take.csv``, ``lengths.csv`` and ``config.toml`` of ``n`` random postures."""
    s = sections
    rng = np.random.default_rng(seed)
    kappa = rng.uniform(0.0, 1 / 180, (n, s))
    phi = rng.uniform(-np.pi, np.pi, (n, s))
    pts, _ = arc_chain(kappa, phi, LENGTHS[:s])
    tip_rot = chain_rotation(kappa, phi, LENGTHS[:s])
    eye = np.tile(np.eye(3), (n, 1, 1))
    level_pts = [pts[:, int(name[-1]) - 1, 0 if name.startswith("mid") else 1]
                 for name in levels(s)]
    entities = [_body("Base", 1, eye, np.zeros((n, 3))), _body("Tip", 2, tip_rot, pts[:, -1, 1])]
    entities += [_body(name, 3 + i, eye, p) for i, (name, p) in enumerate(zip(levels(s),
                                                                              level_pts))]
    folder.mkdir(parents=True, exist_ok=True)
    frame = np.arange(n)
    write_motive_csv(motive_capture(frame, entities, length_units="mm", take_name="arcs"),
                     folder / "take.csv")
    psi = np.deg2rad(np.array(ANGLES_DEG[:s], dtype=float))
    cols, names = [], []
    for k in range(s):
        for a in range(4):
            cols.append(sum(LENGTHS[j] * (1 - kappa[:, j] * RADII[j] * np.cos(psi[k, a] - phi[:, j]))
                            for j in range(k + 1)))
            names.append(f"L{k + 1}_{a + 1}")
    table = np.column_stack([frame, *cols])
    header = "frame," + ",".join(names)
    rows = [f"{int(r[0])}," + ",".join(f"{v:.6f}" for v in r[1:]) for r in table]
    (folder / "lengths.csv").write_text(header + "\n" + "\n".join(rows) + "\n")
    (folder / "config.toml").write_text(config_text(s))
    return folder

"""Small takes cut from the bundled data, so end-to-end tests stay fast."""

from __future__ import annotations

import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "data"


def cut_take(src: Path, dst: Path, n_frames: int, *, blank_tip_rows: tuple = ()) -> Path:
    """Copy a simulated take folder keeping its first ``n_frames`` data rows.

    ``blank_tip_rows``: data-row indices where the Tip rigid body's cells are emptied (as Motive
    writes an occluded rigid body).
    """
    dst.mkdir(parents=True, exist_ok=True)
    lines = (src / "take.csv").read_bytes().decode("utf-8").splitlines(keepends=True)
    header_end = next(i for i, ln in enumerate(lines) if ln.startswith("Frame,")) + 1
    header, rows = lines[:header_end], lines[header_end:header_end + n_frames]
    if blank_tip_rows:
        types = header[2].rstrip("\r\n").split(",")
        names = header[3].rstrip("\r\n").split(",")
        tip_cols = [i for i, (t, nm) in enumerate(zip(types, names)) if t == "Rigid Body" and nm == "Tip"]
        for r in blank_tip_rows:
            cells = rows[r].rstrip("\r\n").split(",")
            for c in tip_cols:
                cells[c] = ""
            rows[r] = ",".join(cells) + "\r\n"
    (dst / "take.csv").write_bytes("".join(header + rows).encode("utf-8"))
    shutil.copy(src / "config.toml", dst / "config.toml")
    shutil.copy(src / "lengths.csv", dst / "lengths.csv")
    return dst

"""Small takes cut from the bundled data, so end-to-end tests stay fast."""

from __future__ import annotations

import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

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


def tile_take(src: Path, dst: Path, n_frames: int, *, blank_tip_every: int = 0) -> Path:
    """A take of ``n_frames`` frames: the simulated take ``src`` repeated with new frame numbers.

    Frame f is source row ``f % rows`` renumbered ``f`` (time ``f / 120`` s); lengths.csv and
    truth.parquet (when ``src`` has one) are tiled the same way. ``blank_tip_every`` > 0 empties
    the Tip rigid body's cells in every such frame, so the take has frames without a pose.
    """
    dst.mkdir(parents=True, exist_ok=True)
    lines = (src / "take.csv").read_bytes().decode("utf-8").splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("Frame,")) + 1
    header, rows = lines[:k], lines[k:]
    types, names = header[2].split(","), header[3].split(",")
    tip = [i for i, (t, nm) in enumerate(zip(types, names)) if t == "Rigid Body" and nm == "Tip"]
    out = []
    for f in range(n_frames):
        cells = rows[f % len(rows)].split(",")
        cells[0], cells[1] = str(f), f"{f / 120.0:.6f}"
        if blank_tip_every and f % blank_tip_every == blank_tip_every - 1:
            for c in tip:
                cells[c] = ""
        out.append(",".join(cells))
    (dst / "take.csv").write_bytes(("\r\n".join(header + out) + "\r\n").encode("utf-8"))
    lhead, *lbody = (src / "lengths.csv").read_text().splitlines()
    (dst / "lengths.csv").write_text("\n".join(
        [lhead] + [f"{f},{lbody[f % len(lbody)].split(',', 1)[1]}" for f in range(n_frames)])
        + "\n")
    shutil.copy(src / "config.toml", dst / "config.toml")
    if (src / "truth.parquet").is_file():
        t = pq.read_table(src / "truth.parquet")
        src_frames = t.column("frame").to_numpy()
        order = {int(fr): i for i, fr in enumerate(sorted(set(src_frames.tolist())))}
        pos = [order[int(fr)] for fr in src_frames]
        parts = []
        for rep in range(-(-n_frames // len(order))):
            new = [rep * len(order) + p for p in pos]
            keep = [i for i, fr in enumerate(new) if fr < n_frames]
            part = t.take(keep).set_column(0, "frame", pa.array([new[i] for i in keep],
                                                                 type=t.schema.field(0).type))
            parts.append(part)
        pq.write_table(pa.concat_tables(parts).replace_schema_metadata(t.schema.metadata),
                       dst / "truth.parquet")
    return dst

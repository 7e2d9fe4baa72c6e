"""Small takes with a ground truth: the bundled truth.parquet cut to the take's frames."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from support.takes import DATA, cut_take


def cut_take_with_truth(src: Path, dst: Path, n_frames: int, *, shift_mm: float = 0.0,
                        scale: float = 1.0) -> Path:
    """``cut_take`` plus ``truth.parquet`` restricted to the first ``n_frames`` frames.

    ``shift_mm`` / ``scale`` corrupt the truth's x / all coordinates (wrong frame / unit).
    """
    cut_take(src, dst, n_frames)
    table = pq.read_table(src / "truth.parquet")
    frames = sorted(set(table.column("frame").to_pylist()))[:n_frames]
    table = table.filter(pc.is_in(table.column("frame"), value_set=pa.array(frames, table.schema.field("frame").type)))
    if shift_mm or scale != 1.0:
        cols = {name: table.column(name) for name in table.column_names}
        for ax in ("x", "y", "z"):
            v = pc.multiply(cols[ax].cast("float64"), scale)
            if ax == "x":
                v = pc.add(v, shift_mm)
            cols[ax] = v
        table = table.from_pydict(cols)
    pq.write_table(table, dst / "truth.parquet")
    return dst


TRAJ = DATA / "cbha_trajectory"

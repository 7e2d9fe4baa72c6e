"""Read speed of a big Motive CSV take and of its phshape Parquet form.

Builds a synthetic Motive 1.23 export with 100,000 frames and 60 data columns (2 rigid bodies
with quaternion + Mean Marker Error = 16 columns, 2 rigid-body markers with Marker Quality = 8,
12 markers = 36; 5 % of marker samples blank, a block of whole-row blanks), writes it with
phshape's Motive writer, converts it to Parquet, and prints the best of N reads as a markdown
table. Targets (issue 3): CSV <= 5 s; Parquet >= 10x faster than CSV.

Run: ``python benchmarks/io.py [--frames 100000] [--repeat 3]``
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from phshape.io import read_take, write_take_parquet  # noqa: E402
from phshape.io.motive import write_motive_csv  # noqa: E402
from phshape.take.capture import Capture, ColumnKey  # noqa: E402


def synthetic_take(n_frames: int, seed: int = 0) -> Capture:
    rng = np.random.default_rng(seed)
    cols: list[ColumnKey] = []
    blocks = []
    for rb in ("Base", "Tip"):
        q = rng.normal(size=(n_frames, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        cols += [ColumnKey("Rigid Body", rb, "Rotation", a, "1") for a in "XYZW"]
        cols += [ColumnKey("Rigid Body", rb, "Position", a, "1") for a in "XYZ"]
        cols.append(ColumnKey("Rigid Body", rb, "Mean Marker Error", "", "1"))
        blocks += [q, rng.uniform(-1, 1, (n_frames, 3)), rng.uniform(0, 1e-3, (n_frames, 1))]
    for m in ("Base:Marker1", "Tip:Marker1"):
        cols += [ColumnKey("Rigid Body Marker", m, "Position", a, "1") for a in "XYZ"]
        cols.append(ColumnKey("Rigid Body Marker", m, "Marker Quality", "", "1"))
        blocks += [rng.uniform(-1, 1, (n_frames, 3)), rng.uniform(0.9, 1, (n_frames, 1))]
    for i in range(12):
        name = f"CBHA:m{i}"
        cols += [ColumnKey("Marker", name, "Position", a, f"M{i}") for a in "XYZ"]
        xyz = rng.uniform(-1, 1, (n_frames, 3))
        xyz[rng.random(n_frames) < 0.05] = np.nan
        blocks.append(xyz)
    data = np.concatenate(blocks, axis=1)
    data[n_frames // 2: n_frames // 2 + 100] = np.nan     # whole-row blanks
    assert data.shape[1] == 60
    frame = np.arange(n_frames, dtype=np.int64)
    meta = {"Format Version": "1.23", "Take Name": "bench", "Take Notes": "",
            "Capture Frame Rate": "120.000000", "Export Frame Rate": "120.000000",
            "Capture Start Time": "2026-01-01 12.00.00.000 PM",
            "Total Frames in Take": str(n_frames), "Total Exported Frames": str(n_frames),
            "Rotation Type": "Quaternion", "Length Units": "Meters", "Coordinate Space": "Global"}
    return Capture("bench.csv", meta, frame, np.round(frame / 120.0, 6), tuple(cols), data, "m")


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        csv_path = Path(tmp) / "bench.csv"
        pq_path = Path(tmp) / "bench.parquet"
        cap = synthetic_take(args.frames)
        write_motive_csv(cap, csv_path)
        read_take(csv_path)  # warm-up: imports and page cache
        t_csv = best_of(lambda: read_take(csv_path), args.repeat)
        back = read_take(csv_path)
        write_take_parquet(back, pq_path)
        read_take(pq_path)
        t_pq = best_of(lambda: read_take(pq_path), args.repeat)
        same = (np.array_equal(read_take(pq_path).data.view(np.uint64),
                               back.data.view(np.uint64)))
        mb_csv = csv_path.stat().st_size / 1e6
        mb_pq = pq_path.stat().st_size / 1e6
    ok_csv = "yes" if t_csv <= 5.0 else "NO"
    ok_pq = "yes" if t_csv / t_pq >= 10 else "NO"
    print(f"Read {args.frames:,} frames x {back.data.shape[1]} data columns "
          f"(best of {args.repeat}; Parquet round trip bit-equal: {same})\n")
    print("| format | file size (MB) | read time (s) | speed-up vs CSV | target | met |")
    print("|---|---:|---:|---:|---|---|")
    print(f"| Motive CSV 1.23 | {mb_csv:.1f} | {t_csv:.3f} | 1.0x | <= 5 s | {ok_csv} |")
    print(f"| phshape Parquet | {mb_pq:.1f} | {t_pq:.3f} | {t_csv / t_pq:.1f}x | >= 10x | {ok_pq} |")
    return 0 if (ok_csv == "yes" and ok_pq == "yes" and same) else 1


if __name__ == "__main__":
    raise SystemExit(main())

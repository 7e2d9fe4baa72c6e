"""``phshape convert``: a take (Motive CSV or Parquet) to the phshape Parquet schema."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from phshape.errors import InputError
from phshape.io import read_take, write_take_parquet
from phshape.io.parquet import is_take_parquet

__all__ = ["Converted", "convert_take"]


@dataclass(frozen=True)
class Converted:
    out: Path
    n_frames: int
    n_columns: int
    length_units: str | None


def convert_take(take: Path, out: Path, length_units: str | None = None,
                 overwrite: bool = False) -> Converted:
    """Read ``take`` and write it to ``out`` (.parquet), creating the output's folder."""
    take, out = Path(take), Path(out)
    if out.suffix.lower() != ".parquet":
        raise InputError(f"{out}: the output must be a .parquet file.")
    if out.exists() and take.exists() and os.path.samefile(out, take):
        raise InputError(f"{out}: the output would replace the input {take}.")
    if out.exists() and not overwrite:
        raise InputError(f"{out}: exists; pass --overwrite to replace it.")
    if out.is_dir():
        raise InputError(f"{out}: is a folder.")
    if out.exists() and not is_take_parquet(out):
        # --overwrite replaces only what phshape wrote, as for output folders
        raise InputError(f"{out}: exists and is not a phshape take Parquet; refusing to replace it "
                         "even with --overwrite. Choose another output file.")
    cap = read_take(take, length_units=length_units)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_take_parquet(cap, out)
    return Converted(out, int(cap.n_frames), len(cap.columns), cap.length_units)

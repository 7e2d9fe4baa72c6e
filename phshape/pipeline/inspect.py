"""``phshape inspect``: what is in a take (and, with a config, whether its scale fits the robot)."""

from __future__ import annotations

from pathlib import Path

from phshape.errors import InputError
from phshape.io import detect_format, read_take
from phshape.io.motive import export_warnings
from phshape.pipeline.common import (
    PLAUSIBLE_FACTOR,
    load_config_for,
    reach_check,
    read_capture,
    read_lengths,
    resolve_takes,
)
from phshape.pipeline.run import collect, note_warning
from phshape.take.poses import compute_poses

__all__ = ["inspect_take"]


def inspect_take(path: Path, length_units: str | None = None, config: Path | None = None) -> dict:
    """``Capture.describe()`` plus ``format`` ("motive-csv", "c3d" or "parquet"),
    ``expected_frames``, ``warnings`` (list of str) and the analog channels a C3D file holds
    (``analog_channels``, ``analog_rate``; phshape does not read them).

    With ``config``: the take is read as the commands read it (unit check included) and the
    result gains ``reach`` (median base-to-tip distance, configured length, unit, factor).
    ``path`` may be a take folder, as for the other commands (its take.csv / take.c3d /
    take.parquet); a folder holding several takes is an error listing them.
    """
    path = Path(path)
    if path.is_dir():
        found = resolve_takes([path])
        if len(found) > 1:
            raise InputError(f"{path}: the folder holds {len(found)} takes "
                             f"({', '.join(p.name for p in found[:5])}"
                             f"{', ...' if len(found) > 5 else ''}); inspect one file.")
        path = found[0]
    cfg = None if config is None else load_config_for(config, path)
    with collect() as caught:   # what the reader logs or raises is one of the take's warnings
        cap = read_take(path, length_units=length_units) if cfg is None else read_capture(path, cfg)
    expected, warns = export_warnings(cap)
    warns += [w for w in caught.messages() if w not in warns]
    info = cap.describe()
    info["format"] = detect_format(path)
    info["expected_frames"] = expected
    info["warnings"] = warns
    n_zero = int(cap.extra.get("zero_samples_as_missing") or 0)
    if n_zero:
        warns.append(f"{n_zero} marker samples are stored as exactly (0, 0, 0); they are read as "
                     "missing (a writer's way of marking gaps)")
    info["analog_channels"] = int(cap.extra.get("analog_channels") or 0)
    info["analog_rate"] = cap.extra.get("analog_rate")
    if cfg is not None:
        with collect() as caught:
            poses = compute_poses(cap, cfg, read_lengths(cfg))
        warns += [w for w in caught.messages() if w not in warns]
        rc = reach_check(poses, cfg, cap.length_units)
        info["reach"] = {"median_base_tip_mm": rc.median_mm, "configured_length_mm": rc.configured_mm,
                         "length_units": rc.units, "frames_with_pose": rc.n_frames,
                         "allowed_factor": PLAUSIBLE_FACTOR, "plausible": rc.plausible}
    for w in warns:   # the run's one warning path: manifest-less, but stderr and --strict
        note_warning(w)
    return info

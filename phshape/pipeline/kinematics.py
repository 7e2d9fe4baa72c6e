"""``phshape ik`` and ``phshape fk``: PH kinematics against the classical models (thesis ch. 4).

IK: tube lengths L1..L3 (base -> tip) and l1..l3 (base -> junction) from each frame's tip pose,
compared with the measured potentiometer lengths (thesis Tables 4.1, 4.2; Figs. 4.7-4.9). FK: tip
positions from the measured lengths, compared with the tracked tip (Table 4.3, Fig. 4.14). When
the take was made by ``phshape simulate``, the simulator's true lengths (``truth_frames.parquet``
beside the take) are used as a second reference.

The use cases :func:`ik` and :func:`fk` (every take of a run); one take is
:func:`phshape.pipeline.ik.ik_take` / :func:`phshape.pipeline.fk.fk_take`, their shared pieces are
in :mod:`phshape.pipeline.kinematics_base`. The public names of the three are importable from here.
"""

from __future__ import annotations

from pathlib import Path

from phshape.errors import InputError
from phshape.pipeline.common import Run, RunResult, TakeJob, resolve_takes, take_names
from phshape.pipeline.fk import (
    BIAS_RESIDUAL_FACTOR,
    FK_DIAGNOSTICS,
    ILL_CONDITIONED,
    LengthNoise,
    fk_take,
    fk_take_sections,
    length_noise,
)
from phshape.pipeline.fk_calibration import load_length_calibration
from phshape.pipeline.ik import IK_EXTRAS, ik_take, ik_take_sections
from phshape.pipeline.kinematics_base import (
    CAL_FK,
    DEFAULT_METHODS,
    DEFAULT_METHODS_SECTIONS,
    FK_STAGE,
    FK_SUMMARY,
    IK_STAGE,
    IK_SUMMARY,
    LENGTHS_ONLY_FK,
    PH_FK,
    ROD_LABEL,
    ROD_NOTE,
    THESIS_FK,
    THESIS_IK,
    TUBES,
    FrameProgress,
    arm_layout,
    config_with_lengths,
    length_calibration_file,
    parse_methods,
)
from phshape.pipeline.measures import chunk_size
from phshape.plot import FigureOptions

__all__ = [
    "BIAS_RESIDUAL_FACTOR", "CAL_FK", "DEFAULT_METHODS", "DEFAULT_METHODS_SECTIONS",
    "FK_DIAGNOSTICS", "FK_STAGE", "FK_SUMMARY", "IK_EXTRAS", "IK_STAGE", "IK_SUMMARY",
    "ILL_CONDITIONED", "LENGTHS_ONLY_FK", "PH_FK", "ROD_LABEL", "ROD_NOTE", "THESIS_FK",
    "THESIS_IK", "TUBES", "FrameProgress", "LengthNoise", "arm_layout", "config_with_lengths",
    "fk", "fk_take", "fk_take_sections", "ik", "ik_take", "ik_take_sections", "length_noise",
    "parse_methods",
]

def _run(kind: str, takes, config, methods, opts, out, *, run: Run | None, overwrite, lengths_file,
         pcc_options=None, rod_options=None, hybrid_model=None,
         length_calibration=None, chunk_frames=None, length_noise_mm=None,
         figures: FigureOptions | None = None) -> RunResult:
    run = run if run is not None else Run(kind)
    names_m = parse_methods(methods, kind) if methods else None  # None: the robot's defaults
    chunk_size(chunk_frames)  # a bad --chunk-frames is an error before any work
    cal = [m for m in (names_m or []) if m in CAL_FK]
    if cal:  # before any take is read: a missing option or a bad file is one line, exit 3
        load_length_calibration(length_calibration_file(cal[0], length_calibration))
    paths = resolve_takes(takes)
    if lengths_file is not None and len(paths) > 1:
        raise InputError("--lengths FILE applies to one take; give one take, or put [lengths] in the config.")
    names = take_names(paths)
    out = Path(out)
    with run.folder(out, overwrite) as tmp:
        jobs = []
        for pth, nm in zip(paths, names):
            d = tmp if len(paths) == 1 else tmp / nm
            d.mkdir(parents=True, exist_ok=True)
            kw = dict(path=pth, name=nm, config=config, methods=names_m, opts=opts, out=d,
                      lengths_file=lengths_file, rod_options=rod_options,
                      hybrid_model=hybrid_model, chunk_frames=chunk_frames, figures=figures)
            kw.update(dict(pcc_options=pcc_options) if kind == "ik" else
                      dict(length_calibration=length_calibration, length_noise_mm=length_noise_mm))
            jobs.append(TakeJob(pth, d, kw))
        worker = ik_take if kind == "ik" else fk_take
        results = run.over_takes(worker, jobs)
    return RunResult(out=out, takes=[{k: r[k] for k in ("name", "total", "headline")} for r in results],
                     headline=results[0]["headline"] if len(results) == 1 else
                     f"{len(results)} takes; see {out}/<take>/report.md")


def ik(takes, config, methods, opts, out, *, run: Run | None = None, overwrite=False, lengths_file=None,
       pcc_options=None, rod_options=None, hybrid_model=None,
       chunk_frames: int | None = None, figures: FigureOptions | None = None) -> RunResult:
    """IK use case; ``rod_options`` go to the rod IK, ``hybrid_model`` is the hybrid model file,
    ``chunk_frames`` the frames with a pose solved at a time (``--chunk-frames``), ``figures``
    the figures' formats and dpi."""
    return _run("ik", takes, config, methods, opts, out, run=run, overwrite=overwrite,
                lengths_file=lengths_file, pcc_options=pcc_options,
                rod_options=rod_options, hybrid_model=hybrid_model, chunk_frames=chunk_frames,
                figures=figures)


def fk(takes, config, methods, opts, out, *, run: Run | None = None, overwrite=False, lengths_file=None,
       rod_options=None, hybrid_model=None, length_calibration=None,
       chunk_frames: int | None = None, length_noise_mm: float | None = None,
       figures: FigureOptions | None = None) -> RunResult:
    """FK use case; ``rod_options`` go to the rod FK, ``hybrid_model`` is the hybrid model file,
    ``length_calibration`` the ``length_bias.json`` of the ``*-cal`` methods,
    ``length_noise_mm`` the potentiometer noise of the ``-traj`` methods (:func:`length_noise`),
    ``figures`` the figures' formats and dpi."""
    if length_noise_mm is not None:  # a bad value is one line before any take is read
        length_noise(None, length_noise_mm)
    return _run("fk", takes, config, methods, opts, out, run=run, overwrite=overwrite,
                lengths_file=lengths_file, rod_options=rod_options,
                hybrid_model=hybrid_model, length_calibration=length_calibration,
                chunk_frames=chunk_frames, length_noise_mm=length_noise_mm, figures=figures)

"""The per-block work of ``phshape live``: poses, curves and the table rows of a few frames.

A :class:`Block` is a few consecutive frames of a source (one frame for a live source; a replay
may hand over every frame already due) as a :class:`~phshape.take.capture.Capture` holding only
the columns the config reads. :class:`BlockProcessor` turns it into a :class:`BlockShapes`
with the library's own code, vectorised over the block's frames:

- poses: :func:`phshape.take.poses.compute_poses` (each frame's pose depends on that frame
  alone: configs where :func:`~phshape.take.poses.streams_poses` holds);
- curves: :func:`phshape.pipeline.common.build_curves` (tangent scale, family options,
  ``--calibration``), the load model's predicted tip pose with ``--load-model``
  (:func:`phshape.pipeline.load_model.apply_load`, frame by frame);
- rows: :func:`phshape.pipeline.reconstruct.shape_columns` and the backbone rows
  ``reconstruct`` writes, so a recording equals ``phshape reconstruct`` on the same take.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from phshape.errors import InputError
from phshape.pipeline.common import (
    CurveOptions,
    TakeData,
    build_curves,
    level_distances,
    sample_backbones,
)
from phshape.pipeline.reconstruct import shape_columns
from phshape.take.capture import Capture
from phshape.take.poses import compute_poses, streams_poses


@dataclass
class Block:
    """Consecutive frames of a source.

    ``capture``: the rows (config entities' columns, the source's length unit); ``time``: the
    capture time (s) each frame's shapes carry; ``received``: when each frame was received
    (``time.perf_counter()`` seconds; for a replay, when it fell due); ``system_latency``: the
    server's own exposure-to-transmit time (s, NatNet timestamps) or NaN; ``missing``: per frame,
    the configured bodies the source did not have in that frame ("" if none).
    """

    capture: Capture
    time: np.ndarray
    received: np.ndarray
    system_latency: np.ndarray | None = None
    missing: np.ndarray | None = None

    @property
    def n(self) -> int:
        return self.capture.n_frames


@dataclass
class BlockShapes:
    """The results of one block: per-frame arrays, ``k`` frames."""

    frame: np.ndarray            # (k,) int64
    time: np.ndarray             # (k,) s
    status: np.ndarray           # (k,) str: "ok", "no-pose" or the curve's status
    reason: np.ndarray           # (k,) str: why not ok ("" if ok)
    tip: np.ndarray              # (k, 3) mm, base frame
    tip_tangent: np.ndarray      # (k, 3)
    h: np.ndarray                # (N,) curve parameter of the backbone samples
    backbone: np.ndarray         # (k, N, 3) mm, base frame; NaN where no curve
    level_names: list
    level_points: np.ndarray     # (k, m, 3) mm, base frame
    level_errors: np.ndarray     # (k, m) mm: distance of each tracked level to the curve
    shapes: dict                 # shapes.parquet columns (reconstruct's)
    received: np.ndarray         # (k,) perf_counter s
    system_latency: np.ndarray   # (k,) s, NaN without NatNet timestamps
    curve_seconds: float = 0.0

    @property
    def n(self) -> int:
        return int(self.frame.shape[0])

    def backbone_rows(self) -> dict:
        """backbone.parquet rows (frame, h, x, y, z) of the frames with a curve, as reconstruct."""
        ok = np.all(np.isfinite(self.backbone[:, :, 0]), axis=1)
        bb = self.backbone[ok]
        return {"frame": np.repeat(self.frame[ok], self.h.size),
                "h": np.tile(self.h, int(ok.sum())),
                "x": bb[:, :, 0].ravel(), "y": bb[:, :, 1].ravel(), "z": bb[:, :, 2].ravel()}


class _DropPoseLog(logging.Filter):
    """compute_poses logs a whole take's pose summary; per block of a stream it would log every
    occluded frame again: those lines are left out while a live run lasts (the frame's status
    says it)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return False


@contextlib.contextmanager
def quiet_pose_log() -> Iterator[None]:
    lg = logging.getLogger("phshape.take.poses")
    f = _DropPoseLog()
    lg.addFilter(f)
    try:
        yield
    finally:
        lg.removeFilter(f)


def check_streamable(cfg) -> None:
    """An InputError unless every frame's pose depends on that frame alone."""
    if not streams_poses(cfg):
        raise InputError(f"{getattr(cfg, 'path', '') or 'the config'}: its poses need the whole "
                         "take ([reference] offsets, or a marker cluster without "
                         "cluster_layout_mm), which a live stream does not have; give the "
                         "estimated offsets as offset_mm and the cluster layout as "
                         "cluster_layout_mm.")


class BlockProcessor:
    """Poses -> curves -> rows, block by block, with the options ``reconstruct`` takes.

    ``lengths``: the config's potentiometer rows (:func:`phshape.pipeline.common.read_lengths`)
    for a replay; None for a live source (the ``[lengths]`` table is then ignored). ``load``: a
    :class:`phshape.pipeline.load_model.LoadOptions` (``--load-model``, ``--mass-g``).
    """

    def __init__(self, cfg, family: str, opts: CurveOptions | None = None, calibration=None,
                 lengths=None, load=None, config_path: Path | None = None,
                 name: str = "live") -> None:
        check_streamable(cfg)
        if load is not None and calibration is not None:
            raise InputError("--load-model cannot be combined with --calibration.")
        if load is not None and load.compare_take is not None:
            raise InputError("--compare-take is not available with live: it compares with a "
                             "whole tracked take.")
        self.cfg = cfg if lengths is not None else replace(cfg, lengths=None)
        self.family, self.opts = family, opts or CurveOptions()
        self.calibration, self.lengths, self.load = calibration, lengths, load
        self.config_path, self.name = config_path, name
        self.level_names = [lv.name for lv in cfg.levels] if load is None else []
        self.selection = ""

    def take_of(self, block: Block) -> TakeData:
        """The block's poses as a TakeData (what build_curves and the rows read)."""
        poses = compute_poses(block.capture, self.cfg, self.lengths)
        poses = replace(poses, time=np.asarray(block.time, float))
        names = list(poses.level_names)
        k = block.n
        lv = (np.stack([poses.levels[n] for n in names], axis=1) if names
              else np.zeros((k, 0, 3)))
        take = TakeData(Path(block.capture.source), self.name, block.capture, poses, lv, names,
                        self.cfg)
        if self.load is not None:
            from phshape.pipeline.load_model import apply_load

            take, _ = apply_load(take, self.cfg, self.load, self.config_path)
        return take

    def process(self, block: Block) -> BlockShapes:
        take = self.take_of(block)
        p = take.poses
        k = block.n
        fc = build_curves(self.family, take, self.cfg, self.opts, self.calibration)
        self.selection = fc.selection
        h, backbones = sample_backbones(fc, k, self.opts.samples)
        cols = shape_columns(fc, take, k)
        reason = np.asarray(fc.reason, dtype=object).astype(str)
        if block.missing is not None:   # the source's own word on absent bodies
            gone = (np.asarray(block.missing) != "") & (np.asarray(fc.status) == "no-pose")
            reason = np.where(gone, np.asarray(block.missing, dtype=object).astype(str), reason)
        m = len(take.level_names)
        errs = level_distances(fc, take) if m else np.zeros((k, 0))
        sl = (np.full(k, np.nan) if block.system_latency is None
              else np.asarray(block.system_latency, float))
        return BlockShapes(
            frame=np.asarray(p.frame, np.int64), time=np.asarray(p.time, float),
            status=np.asarray(fc.status, dtype=object).astype(str), reason=reason,
            tip=np.asarray(p.tip, float), tip_tangent=np.asarray(p.tip_tangent, float),
            h=h, backbone=backbones, level_names=list(take.level_names),
            level_points=np.asarray(take.level_points, float).reshape(k, m, 3),
            level_errors=np.asarray(errs, float), shapes=cols,
            received=np.asarray(block.received, float), system_latency=sl,
            curve_seconds=fc.seconds)


def rows_of(cap: Capture, lo: int, hi: int) -> Capture:
    """Rows ``lo:hi`` of a capture (the same columns and header)."""
    return replace(cap, frame=cap.frame[lo:hi], time=cap.time[lo:hi], data=cap.data[lo:hi],
                   timecode=None if cap.timecode is None else cap.timecode[lo:hi])

"""``--record DIR``: a take folder written while the run lasts, kept when it is killed.

Layout of ``DIR`` (see docs/live.md):

- ``config.toml`` (a copy of the run's config; its ``[lengths]`` file copied beside it);
- ``parts/NNNNNN.take.parquet``, ``parts/NNNNNN.shapes.parquet``,
  ``parts/NNNNNN.backbone.parquet``: one flush each (every ``flush_frames`` frames or
  ``flush_seconds`` seconds; written by a thread, so the run never waits on the disk), each
  file written whole and renamed into place, so a killed run
  (Ctrl-C, SIGTERM, SIGKILL) leaves only complete parts, every frame computed before the last
  flush in them;
- ``manifest.json``: rewritten (atomically) after every flush: the parts, frames, counters and
  latency so far, ``"complete": false`` until the run ends.

At the end of the run (or later, :func:`assemble` / ``phshape live --assemble DIR`` after a
kill) the parts are joined into ``take.parquet`` (the phshape Parquet take: ``phshape
reconstruct DIR`` and ``compare-curves DIR`` read it), ``shapes.parquet`` and
``backbone.parquet`` (the columns ``reconstruct`` writes), and ``parts/`` is removed.
"""

from __future__ import annotations

import os
import platform
import queue
import re
import shutil
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from phshape.errors import InputError
from phshape.io import read_take_parquet, write_take_parquet
from phshape.io.outputs import (
    MANIFEST,
    check_not_input,
    check_output_dir,
    read_table,
    table_writer,
    write_json,
    write_table,
)
from phshape.live.blocks import BlockShapes
from phshape.take.capture import Capture
from phshape.version import __version__

PARTS = "parts"
_PART = re.compile(r"^(\d{6})\.(take|shapes|backbone)\.parquet$")
KINDS = ("take", "shapes", "backbone")


def _read_manifest(folder: Path) -> dict:
    import json

    try:
        data = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


class Recorder:
    """Writes the blocks of a run into ``out`` part by part (see the module docstring)."""

    def __init__(self, out, cfg, *, inputs=(), overwrite: bool = False,
                 flush_frames: int = 360, flush_seconds: float = 1.0, info: dict | None = None,
                 clock=time.monotonic) -> None:
        out = Path(out)
        check_not_input(out, list(inputs))
        check_output_dir(out, overwrite)
        if out.is_dir() and any(out.iterdir()):     # --overwrite of a phshape folder (checked)
            shutil.rmtree(out)
        (out / PARTS).mkdir(parents=True, exist_ok=True)
        self.out, self.cfg = out, cfg
        self.flush_frames, self.flush_seconds = max(int(flush_frames), 1), float(flush_seconds)
        self.clock = clock
        self.info = dict(info or {})
        self.parts: list[str] = []
        self.frames = 0
        self._caps: list[Capture] = []
        self._shapes: list[dict] = []
        self._bb: list[dict] = []
        self._pending = 0
        self._last = clock()
        self._thread: threading.Thread | None = None
        self._jobs: queue.Queue | None = None
        self._error: BaseException | None = None
        self._copy_config()
        self.manifest({}, complete=False)

    def _copy_config(self) -> None:
        path = getattr(self.cfg, "path", None)
        if path is None or not Path(path).is_file():
            return
        path = Path(path)
        (self.out / "config.toml").write_bytes(path.read_bytes())
        spec = getattr(self.cfg, "lengths", None)
        if spec is not None and Path(spec.file).is_file():
            try:
                rel = Path(spec.file).resolve().relative_to(path.parent.resolve())
            except ValueError:
                return
            dest = self.out / rel
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(spec.file, dest)

    def add(self, cap: Capture, shapes: BlockShapes, counters=None, latency=None) -> None:
        self._caps.append(cap)
        self._shapes.append(shapes.shapes)
        self._bb.append(shapes.backbone_rows())
        self._pending += shapes.n
        if (self._pending >= self.flush_frames
                or self.clock() - self._last >= self.flush_seconds):
            self.flush(counters, latency)

    def flush(self, counters=None, latency=None) -> None:
        """Hand the frames since the last flush to the writer thread (never waits on the disk)."""
        self._last = self.clock()
        if not self._pending:
            return
        self._check_writer()
        job = (self._caps, self._shapes, self._bb, self._pending,
               self._extra(counters, latency))
        self._caps, self._shapes, self._bb, self._pending = [], [], [], 0
        self._jobs.put(job)

    def _check_writer(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            raise err
        if self._thread is None:
            self._jobs = queue.Queue()
            self._thread = threading.Thread(target=self._writer, name="phshape-record",
                                            daemon=True)
            self._thread.start()

    def _writer(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            try:
                self._write(*job)
            except BaseException as exc:   # noqa: BLE001 - raised in the run's thread
                self._error = exc
                return

    def _write(self, caps, shapes, bb, pending, extra) -> None:
        stem = f"{len(self.parts) + 1:06d}"
        parts = self.out / PARTS
        write_take_parquet(_concat_captures(caps), parts / f"{stem}.take.parquet")
        write_table(_concat_cols(shapes), parquet=parts / f"{stem}.shapes.parquet")
        write_table(_concat_cols(bb), parquet=parts / f"{stem}.backbone.parquet")
        self.parts.append(stem)
        self.frames += pending
        self.manifest(extra, complete=False)

    def drain(self) -> None:
        """Wait until every flushed part is on disk (raises the writer's error, if any)."""
        if self._thread is not None:
            self._jobs.put(None)
            self._thread.join()
            self._thread = None
        if self._error is not None:
            err, self._error = self._error, None
            raise err

    def _extra(self, counters, latency) -> dict:
        extra = {}
        if counters is not None:
            extra["counters"] = counters.as_dict()
        if latency is not None:
            extra["latency"] = latency
        return extra

    def manifest(self, extra: dict, complete: bool) -> None:
        data = {"phshape_version": __version__, "command": "live", "created_unix": time.time(),
                "python": platform.python_version(), "complete": complete,
                "frames_recorded": self.frames, "parts": list(self.parts), **self.info, **extra}
        write_json(self.out / MANIFEST, data)

    def finish(self, counters=None, latency=None) -> dict:
        """The last flush, then the parts joined into take/shapes/backbone.parquet."""
        self.flush(counters, latency)
        self.drain()
        return assemble(self.out, extra=self._extra(counters, latency))


def _concat_captures(caps: list[Capture]) -> Capture:
    first = caps[0]
    if len(caps) == 1:
        return first
    tc = None
    if all(c.timecode is not None for c in caps):
        tc = np.concatenate([c.timecode for c in caps])
    return replace(first, frame=np.concatenate([c.frame for c in caps]),
                   time=np.concatenate([c.time for c in caps]),
                   data=np.concatenate([c.data for c in caps]), timecode=tc)


def _concat_cols(blocks: list[dict]) -> dict:
    """One table of blocks; a block without a curve (no frame with a pose) lacks the control
    point columns: NaN there, the columns in the order of the widest block."""
    keys = list(max(blocks, key=len))
    out = {}
    for k in keys:
        parts = [np.asarray(b[k]) if k in b else np.full(len(b["frame"]), np.nan) for b in blocks]
        out[k] = np.concatenate(parts)
    return out


def complete_parts(folder: Path) -> list[str]:
    """The stems of the parts in ``folder/parts`` whose three files are all there, in order."""
    found: dict[str, set] = {}
    pdir = Path(folder) / PARTS
    if not pdir.is_dir():
        return []
    for p in pdir.iterdir():
        m = _PART.match(p.name)
        if m:
            found.setdefault(m.group(1), set()).add(m.group(2))
    return sorted(s for s, kinds in found.items() if kinds == set(KINDS))


def assemble(folder, extra: dict | None = None) -> dict:
    """Join a recording's complete parts into take.parquet, shapes.parquet, backbone.parquet.

    For a run that ended (called by the run itself) and for one that was killed (the parts a
    flush completed; a part whose files are not all there is left out and named in the
    manifest). Returns the manifest. Raises InputError when ``folder`` is no live recording.
    """
    folder = Path(folder)
    man = _read_manifest(folder)
    if man.get("command") != "live":
        raise InputError(f"{folder}: not a `phshape live --record` folder (no live manifest.json).")
    stems = complete_parts(folder)
    pdir = folder / PARTS
    if stems:
        caps = [read_take_parquet(pdir / f"{s}.take.parquet") for s in stems]
        write_take_parquet(_concat_captures(caps), folder / "take.parquet")
        for kind in ("shapes", "backbone"):
            tables = [read_table(pdir / f"{s}.{kind}.parquet") for s in stems]
            cols = list(max(tables, key=lambda t: len(t.columns)).columns)
            with table_writer(parquet=folder / f"{kind}.parquet") as tw:
                for t in tables:
                    tw.write(t.reindex(columns=cols))
        frames = int(sum(c.n_frames for c in caps))
    else:
        frames = 0
    leftover = sorted(p.name for p in pdir.iterdir()) if pdir.is_dir() else []
    incomplete = sorted({n[:6] for n in leftover} - set(stems))
    man.update(extra or {})
    man.update({"complete": True, "frames_recorded": frames, "parts": [],
                "assembled_parts": len(stems), "incomplete_parts_dropped": incomplete,
                "assembled_unix": time.time()})
    write_json(folder / MANIFEST, man)
    if pdir.is_dir():
        for s in stems:
            for kind in KINDS:
                os.remove(pdir / f"{s}.{kind}.parquet")
        if not any(pdir.iterdir()):
            pdir.rmdir()
    return man

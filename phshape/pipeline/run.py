"""The run of one command: its output folder, warnings and ``--strict``, failed takes, executor.

Shared machinery of the use cases (docs/architecture.md). The CLI (and the API) creates a
:class:`Run` and the use cases work inside it:

- **One warning path.** :meth:`Run.warn` is the only way a warning is recorded: it feeds the
  manifest's ``warnings`` (the use case passes :meth:`Run.current_warnings` to
  ``make_manifest``), the report's "Warnings" section (``Report.warnings(run.report_notes())``
  just before the report is rendered), the CLI's stderr (printed once, at the end) and
  ``--strict`` (a warning is an error, exit 3). The run is passed explicitly: there is no
  "current run" to look up. Warnings raised deep in the library with
  :func:`warnings.warn` (numpy, scipy, phshape's own :class:`~phshape.errors.DataWarning` from
  :func:`note_warning`) and WARNING records of the ``phshape`` loggers (the readers' "frame
  numbers are not strictly increasing", the poses' "N frames have no base/tip pose", ...) are
  caught in the run's scope and in each take's (:func:`collect`) and routed through it, so the
  library stays free of any run state.
- **Takes as tasks.** :meth:`Run.over_takes` runs one plain function per take (a
  :class:`TakeJob`: path, name, output folder, keyword arguments) in this process, in local
  processes (``--jobs N``) or on a Dask cluster (``--scheduler ADDRESS``); results and warnings
  come back as data.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import platform
import shutil
import time
import warnings
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from phshape.errors import ConfigError, DataWarning, InputError, PhshapeError
from phshape.io.outputs import MANIFEST, atomic_dir, write_json
from phshape.version import __version__

log = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]


def no_progress(stage: str, done: int, total: int) -> None:
    return None


#: Curves are built in chunks of this many frames, whatever ``--jobs`` is: some families' searches
#: are vectorised over the batch (round-off depends on its size), so fixed chunks make ``--jobs N``
#: give the same bits as ``--jobs 1``; the chunks are also the unit of progress. Large enough that
#: the per-call cost of the quintic search is negligible (64 frames cost 3x) and that the bundled
#: takes (<= 668 frames) are one batch, as before chunking.
CHUNK_FRAMES = 1024


# ---------------------------------------------------------------------------------------------
# Catching what the library raises or logs
# ---------------------------------------------------------------------------------------------
@dataclass
class Caught:
    """Warnings raised (``warnings.warn``) and logged (``phshape.*`` loggers, WARNING and up)
    inside a :func:`collect` block."""

    raised: list = field(default_factory=list)       # warnings.WarningMessage
    logged: list = field(default_factory=list)       # str

    def messages(self) -> list[str]:
        """One line per distinct warning: a :class:`DataWarning` or a logged record as its text,
        a library warning as ``Category: text (N times)``."""
        out: list[str] = []
        for m in self.logged:
            if m not in out:
                out.append(m)
        lib: Counter = Counter()
        for w in self.raised:
            if issubclass(w.category, DataWarning):
                text = str(w.message)
                if text not in out:
                    out.append(text)
            else:
                lib[f"{w.category.__name__}: {w.message}"] += 1
        out += [f"{text} ({c} time{'s' if c != 1 else ''})" for text, c in lib.items()]
        return out


class _Collector(logging.Handler):
    """Takes the ``phshape`` loggers' warnings for a :func:`collect` block; lower levels go on
    to the root logger's handlers (``--verbose``) as they would without it."""

    def __init__(self, caught: Caught) -> None:
        super().__init__(logging.NOTSET)
        self.caught = caught

    def emit(self, record: logging.LogRecord) -> None:
        if record.levelno >= logging.WARNING:
            self.caught.logged.append(record.getMessage())
            return
        for h in logging.getLogger().handlers:
            if record.levelno >= h.level:
                h.handle(record)


@contextlib.contextmanager
def collect() -> Iterator[Caught]:
    """Catch the warnings raised and logged inside the block (none is printed); the innermost
    block takes them."""
    caught = Caught()
    lg = logging.getLogger("phshape")
    outer = [h for h in lg.handlers if isinstance(h, _Collector)]
    handler = _Collector(caught)
    propagate = lg.propagate
    for h in outer:
        lg.removeHandler(h)
    lg.addHandler(handler)
    lg.propagate = False
    try:
        with warnings.catch_warnings(record=True) as raised:
            warnings.simplefilter("always")
            caught.raised = raised
            yield caught
    finally:
        lg.removeHandler(handler)
        for h in outer:
            lg.addHandler(h)
        lg.propagate = propagate


def note_warning(message: str) -> None:
    """Raise a data warning from anywhere in the library: the run catches it (:func:`collect`)
    and routes it through :meth:`Run.warn`; outside a run it is an ordinary Python warning."""
    warnings.warn(message, DataWarning, stacklevel=2)


# ---------------------------------------------------------------------------------------------
# The run
# ---------------------------------------------------------------------------------------------
@dataclass
class FailedTake:
    """A take that could not be processed: the path as given and the one-line message."""

    path: str
    message: str


@dataclass
class TakeJob:
    """One take's task: ``worker(**job.kwargs, run=...)``; ``path`` and ``out`` (the take's
    folder inside the run folder) are what the run needs to know of it."""

    path: Path
    out: Path
    kwargs: dict = field(default_factory=dict)


@dataclass
class _TakeScope:
    notes: list = field(default_factory=list)        # this take's warnings routed so far
    caught: Caught = field(default_factory=Caught)


@dataclass
class Run:
    """One command's run (see the module docstring).

    ``strict``: a warning is an error (exit 3). ``jobs``/``scheduler``: where the tasks run.
    ``progress(stage, done, total)``: the CLI's progress bar.
    """

    command: str = ""
    strict: bool = False
    jobs: int = 1
    scheduler: str | None = None
    progress: Progress = no_progress
    warnings: list = field(default_factory=list)       # run-wide warning lines, in order
    failed: list = field(default_factory=list)         # FailedTake
    n_takes: int = 0                                   # takes attempted in a batch
    notes: list = field(default_factory=list)          # informational lines (not warnings)
    tmp_root: Path | None = None                       # the run folder being written
    take_scope: _TakeScope | None = field(default=None, repr=False)
    _executor: object = field(default=None, repr=False)
    _caught: Caught | None = field(default=None, repr=False)     # the run scope's, live

    # ---- the one warning path ----------------------------------------------------------
    def warn(self, message: str) -> None:
        """Record a warning on the current take and the run; under ``--strict`` raise it."""
        if self.take_scope is not None and message not in self.take_scope.notes:
            self.take_scope.notes.append(message)
        if message not in self.warnings:
            self.warnings.append(message)
        if self.strict:
            raise InputError(f"{message} (--strict makes warnings errors)")

    def current_warnings(self) -> list[str]:
        """Warnings of the current take (inside :meth:`take`), else of the whole run."""
        s = self.take_scope
        if s is not None:
            return s.notes + [m for m in s.caught.messages() if m not in s.notes]
        live = self._caught.messages() if self._caught is not None else []
        return self.warnings + [m for m in live if m not in self.warnings]

    def report_notes(self) -> list[str]:
        """Lines of a report's "Warnings" section: this take's, or the batch's."""
        if self.take_scope is not None:
            return self.current_warnings()
        lines = []
        if self.n_takes > 1:
            ok = self.n_takes - len(self.failed)
            lines.append(f"{ok} of {self.n_takes} takes processed"
                         + (f"; failed: {len(self.failed)}" if self.failed else "") + ".")
            lines += [f"failed: {f.message}" for f in self.failed]
        return lines + self.current_warnings()

    @contextlib.contextmanager
    def scope(self) -> Iterator[Run]:
        """The whole command: what the library raises or logs outside a take goes to
        :meth:`warn`; the executor is shut down at the end."""
        try:
            with collect() as caught:
                self._caught = caught
                yield self
            self._caught = None
            for m in caught.messages():
                self.warn(m)
        finally:
            self._caught = None
            self.close()

    def executor(self) -> LocalExecutor | DaskExecutor | None:
        """The run's executor (``--jobs N`` processes, or the ``--scheduler`` cluster), opened on
        first use and kept until :meth:`close`; None when everything runs in this process."""
        if self.scheduler is None and self.jobs <= 1:
            return None
        if self._executor is None:
            ex = (DaskExecutor(self.scheduler) if self.scheduler is not None else
                  LocalExecutor(min(int(self.jobs), os.cpu_count() or 1)))
            self._executor = ex.__enter__()
        return self._executor

    def close(self) -> None:
        """Shut the executor down (a new one opens if the run needs one again)."""
        if self._executor is not None:
            ex, self._executor = self._executor, None
            ex.__exit__(None, None, None)

    @contextlib.contextmanager
    def take(self) -> Iterator[_TakeScope]:
        """One take: its warnings (raised, logged or :meth:`warn`) are its own and the run's."""
        prev = self.take_scope
        scope = _TakeScope()
        self.take_scope = scope
        try:
            with collect() as caught:
                scope.caught = caught
                yield scope
            for m in caught.messages():
                self.warn(m)
        finally:
            self.take_scope = prev

    # ---- the output folder ----------------------------------------------------------------
    @contextlib.contextmanager
    def folder(self, out: Path, overwrite: bool = False,
               inputs: Sequence[Path] = ()) -> Iterator[Path]:
        """The run's output folder, written atomically and owned (:func:`~phshape.io.outputs.atomic_dir`).

        Before publishing, what the run's scope caught so far goes through :meth:`warn` (under
        ``--strict`` the first one is the error and nothing is published) and the top-level
        ``manifest.json`` gets the run's ``warnings`` and ``failed_takes`` (a multi-take run
        without one gets a short one listing the takes).
        """
        with atomic_dir(out, overwrite, inputs, command=self.command) as tmp:
            self.tmp_root = tmp
            try:
                yield tmp
                if self._caught is not None:
                    for m in self._caught.messages():
                        self.warn(m)
                self._finish_manifest(tmp)
            finally:
                self.tmp_root = None

    def _finish_manifest(self, tmp: Path) -> None:
        path = tmp / MANIFEST
        data: dict = {}
        if path.exists():
            with contextlib.suppress(OSError, ValueError):
                data = json.loads(path.read_text(encoding="utf-8"))
        if not data:
            data = {"phshape_version": __version__, "command": self.command,
                    "created_unix": time.time(), "python": platform.python_version(),
                    "takes": sorted(p.name for p in tmp.iterdir() if (p / MANIFEST).exists())}
        merged = list(data.get("warnings", []))
        merged += [w for w in self.current_warnings() if w not in merged]
        data["warnings"] = merged
        data["failed_takes"] = [dataclasses.asdict(f) for f in self.failed]
        if self.n_takes:
            data["n_takes"] = self.n_takes
            data["n_takes_ok"] = self.n_takes - len(self.failed)
        write_json(path, data)

    # ---- tasks ------------------------------------------------------------------------------
    def over_takes(self, worker: Callable, jobs: list[TakeJob]) -> list:
        """``worker(**job.kwargs, run=...)`` for every take.

        In this process when ``jobs == 1`` (or one take: its curve building is then split into
        frame chunks over ``--jobs`` processes), else one task per take in local processes or on
        the Dask cluster. A take whose worker raises a phshape error is recorded
        (``failed_takes``), its folder removed, and the others go on; only when every take fails
        is it an error. The results of the takes that worked are returned in order.
        """
        self.n_takes = len(jobs)
        outcomes = []
        if self.scheduler is not None:
            self.executor()   # connect first: a missing Dask or a bad address fails here
        executor = self.executor() if len(jobs) > 1 else None
        if executor is None:
            # one take with --jobs N or --scheduler: it runs here, and build_curves(run=...)
            # sends its curve chunks to the executor
            if self.scheduler is not None:
                self.notes.append(SCHEDULER_SPLIT_NOTE)
            elif self.jobs > 1:
                self.notes.append(FRAME_SPLIT_NOTE.format(n=self.jobs))
            for i, job in enumerate(jobs):
                outcomes.append(self._call_here(worker, job))
                if len(jobs) > 1:   # one take: its own stages count its frames
                    self.progress("takes", i + 1, len(jobs))
        else:
            tasks = [(worker, job, self.strict) for job in jobs]
            for i, out in enumerate(executor.map(take_task, tasks)):
                outcomes.append(out)
                self.progress("takes", i + 1, len(jobs))
        results = []
        for job, out in zip(jobs, outcomes):
            if out.ok:
                results.append(out.value)
                for w in out.warnings:
                    if w not in self.warnings:
                        self.warnings.append(w)
                continue
            msg = (out.value if out.config_error or str(job.path) in out.value
                   else f"{job.path}: {out.value}")
            self.failed.append(FailedTake(str(job.path), msg))
            _drop_take_outputs(job, self.tmp_root)
        if not results:
            if len(jobs) == 1:
                raise InputError(self.failed[0].message)
            raise InputError(f"none of the {len(jobs)} takes could be processed; first: "
                             f"{self.failed[0].message}")
        return results

    def _call_here(self, worker: Callable, job: TakeJob) -> TaskOutcome:
        try:
            with self.take() as scope:
                value = worker(**job.kwargs, run=self)
            return TaskOutcome(True, value, scope.notes)
        except PhshapeError as exc:
            return TaskOutcome(False, str(exc), [], isinstance(exc, ConfigError))


@dataclass
class TaskOutcome:
    """What a take's task sends back: ok, the worker's result (or the error line), warnings."""

    ok: bool
    value: object
    warnings: list
    config_error: bool = False     # the error names the config, not the take it was read for


def take_task(worker: Callable, job: TakeJob, strict: bool) -> TaskOutcome:
    """One take as a plain task (another process, a cluster worker): a run of its own whose
    warnings come back as data."""
    run = Run(strict=strict)
    try:
        with run.scope():
            return run._call_here(worker, job)
    except PhshapeError as exc:  # a warning outside the take, under --strict
        return TaskOutcome(False, str(exc), [])


def _drop_take_outputs(job: TakeJob, root: Path | None) -> None:
    """Remove a failed take's folder (inside the run folder, never the run folder itself)."""
    if root is None:
        return
    d = Path(job.out)
    if d.is_dir() and d != root and root in d.parents:
        shutil.rmtree(d, ignore_errors=True)


FRAME_SPLIT_NOTE = ("--jobs {n} on one take: curve building is split into frame chunks of "
                    f"{CHUNK_FRAMES} across processes (a shorter take stays in one); the other "
                    "stages (tables, figures, IK/FK solvers) run in one process")
SCHEDULER_SPLIT_NOTE = ("--scheduler on one take: curve building is split into frame chunks of "
                        f"{CHUNK_FRAMES} across the cluster's workers (a shorter take stays in "
                        "one); the other stages run in this process")


# ---------------------------------------------------------------------------------------------
# Executors: local processes or a Dask cluster, one interface
# ---------------------------------------------------------------------------------------------
class LocalExecutor:
    """``--jobs N``: a pool of local processes."""

    def __init__(self, jobs: int) -> None:
        self.jobs = max(int(jobs), 1)
        self._pool: ProcessPoolExecutor | None = None

    def __enter__(self) -> LocalExecutor:
        self._pool = ProcessPoolExecutor(max_workers=self.jobs)
        return self

    def __exit__(self, *exc) -> None:
        assert self._pool is not None
        self._pool.shutdown(wait=True, cancel_futures=exc[0] is not None)
        self._pool = None

    def map(self, fn: Callable, tasks: list[tuple]):
        """``fn(*args)`` for every ``args`` of ``tasks``; the results in order, as they come."""
        assert self._pool is not None
        futures = [self._pool.submit(fn, *args) for args in tasks]
        for fut in futures:
            yield fut.result()


class DaskExecutor:
    """``--scheduler ADDRESS``: tasks on a Dask distributed cluster (``pip install 'phshape[cluster]'``)."""

    def __init__(self, address: str) -> None:
        try:
            from dask.distributed import Client
        except ImportError as exc:
            raise InputError("--scheduler needs Dask distributed: pip install "
                             "'phshape[cluster]'") from exc
        self.address = address
        self._client_cls = Client
        self._client = None

    def __enter__(self) -> DaskExecutor:
        try:
            self._client = self._client_cls(self.address, timeout="20s",
                                            set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise InputError(f"--scheduler {self.address}: cannot connect to the Dask "
                             f"scheduler ({exc}).") from exc
        return self

    def __exit__(self, *exc) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None

    def map(self, fn: Callable, tasks: list[tuple]):
        assert self._client is not None
        futures = [self._client.submit(fn, *args, pure=False) for args in tasks]
        for fut in futures:
            yield fut.result()

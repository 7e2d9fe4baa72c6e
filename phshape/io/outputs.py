"""Run folders and tables on disk: atomic output, manifests, Parquet/CSV tables.

Ownership of output folders (docs/outputs.md)
---------------------------------------------
A run writes into a temporary sibling folder ``.DIR.tmp-XXXX`` that records its owner (host,
PID, process start time) in ``.phshape-run.json``. On success the folder's top-level
``manifest.json`` gets ``files``: every file the run wrote, with its size and SHA-256, and the
folder is published with an atomic *no-replace* rename (``renameat2(RENAME_NOREPLACE)`` on Linux):
whatever appeared at ``DIR`` after the start (a folder, a file, another run's output) is never
replaced; the run then keeps its outputs in a visible sibling ``DIR.unpublished-PID`` and says so
(:class:`OutputRaceError`, exit 3).

``--overwrite`` replaces ``DIR`` only when its content is exactly its manifest's ``files`` list
(:func:`foreign_files`): any other file or folder, a changed or missing file, or no manifest is
refused with the list. The verified folder is moved aside atomically, checked again, the new one
published, and only then are the files of the old list deleted. A temporary folder of a dead run
(same host, its process gone) is removed by the next run beside it; a live one is left alone.
A ``DIR`` that is or holds one of the run's inputs is always refused.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import json
import logging
import os
import shutil
import socket
import sys
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from phshape.errors import InputError
from phshape.io.atomic import (  # noqa: F401 - the run-folder API re-exports the file writers
    atomic_path,
    atomic_write_bytes,
    atomic_write_text,
    file_sha256,
    publish_mode,
)
from phshape.version import __version__

log = logging.getLogger(__name__)

#: The file that marks a folder as written by phshape (``--overwrite`` replaces only those).
MANIFEST = "manifest.json"
#: Inside a temporary run folder only: who is writing it (removed before publishing).
OWNER = ".phshape-run.json"
#: How many entries an ownership refusal lists before "... and N more".
LIST_LIMIT = 12


class OutputRaceError(InputError):
    """Something appeared at ``--out`` while the run was writing: the run's outputs were kept
    beside it (``kept``) instead of replacing what is there."""

    def __init__(self, message: str, kept: Path | None) -> None:
        super().__init__(message)
        self.kept = kept


# ---------------------------------------------------------------------------------------------
# What phshape wrote: the manifest's file list
# ---------------------------------------------------------------------------------------------
def _walk(folder: Path) -> tuple[list[str], list[str], list[str]]:
    """Regular files, folders and other entries (symlinks, pipes...) under ``folder``, as
    POSIX paths relative to it, sorted; symlinks are never followed."""
    files, dirs, other = [], [], []
    for root, dnames, fnames in os.walk(folder, followlinks=False):
        rel = Path(root).relative_to(folder)
        for d in list(dnames):
            full = Path(root) / d
            if full.is_symlink():
                other.append((rel / d).as_posix())
                dnames.remove(d)
            else:
                dirs.append((rel / d).as_posix())
        for f in fnames:
            full = Path(root) / f
            if full.is_symlink() or not full.is_file():
                other.append((rel / f).as_posix())
            else:
                files.append((rel / f).as_posix())
    return sorted(files), sorted(dirs), sorted(other)


def file_list(folder: Path) -> list[dict]:
    """Every file under ``folder`` except its top-level manifest: path, size, SHA-256."""
    folder = Path(folder)
    files, _dirs, other = _walk(folder)
    if other:
        raise InputError(f"{folder}: holds {other[0]}, which is not a regular file; phshape "
                         "writes only regular files.")
    return [{"path": f, "size": (folder / f).stat().st_size, "sha256": file_sha256(folder / f)}
            for f in files if f != MANIFEST]


def read_manifest(folder: Path) -> dict | None:
    """The top-level manifest of ``folder`` as a dict (None when missing or not phshape's)."""
    try:
        data = json.loads((Path(folder) / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and "phshape_version" in data else None


def seal(folder: Path, command: str = "") -> None:
    """Write the list of every file in ``folder`` into its manifest (created if missing)."""
    folder = Path(folder)
    data = read_manifest(folder) or {"phshape_version": __version__, "command": command}
    data["files"] = file_list(folder)
    write_json(folder / MANIFEST, data)


def foreign_files(folder: Path) -> list[str]:
    """What in ``folder`` phshape cannot prove it wrote: empty when its content is exactly its
    manifest's ``files`` list (same paths, sizes and SHA-256), else one line per offender."""
    folder = Path(folder)
    files, dirs, other = _walk(folder)
    data = read_manifest(folder)
    listed = data.get("files") if data else None
    if not isinstance(listed, list) or not all(
            isinstance(e, dict) and isinstance(e.get("path"), str) for e in listed):
        why = ("no phshape manifest.json" if data is None else
               "its manifest.json has no list of the files phshape wrote")
        return [f"{f} ({why})" for f in files + [d + "/" for d in dirs] + other]
    want = {e["path"]: e for e in listed}
    out = [f"{o} (not a regular file)" for o in other]
    for f in files:
        if f in (MANIFEST, OWNER):
            continue
        e = want.get(f)
        if e is None:
            out.append(f"{f} (not written by phshape)")
            continue
        p = folder / f
        if p.stat().st_size != e.get("size") or file_sha256(p) != e.get("sha256"):
            out.append(f"{f} (changed since phshape wrote it)")
    have = set(files)
    out += [f"{f} (in manifest.json, missing)" for f in sorted(want) if f not in have]
    holders = {Path(f).parent.as_posix() for f in want}
    parents = {q.as_posix() for h in holders for q in [Path(h), *Path(h).parents]}
    out += [f"{d}/ (not written by phshape)" for d in dirs if d not in parents]
    return out


def _listing(folder: Path, limit: int = 4) -> str:
    names = sorted(p.name + ("/" if p.is_dir() else "") for p in folder.iterdir())
    more = f", ... ({len(names)} entries)" if len(names) > limit else ""
    return ", ".join(names[:limit]) + more


def _list_lines(lines: list[str], limit: int = LIST_LIMIT) -> str:
    more = f"; ... and {len(lines) - limit} more" if len(lines) > limit else ""
    return "; ".join(lines[:limit]) + more


def _is_within(inner: Path, outer: Path) -> bool:
    return inner == outer or outer in inner.parents


def check_not_input(out: Path, inputs) -> None:
    """Refuse an output folder that is an input or holds one (at any depth)."""
    ro = Path(os.path.abspath(out)).resolve()
    for p in inputs:
        if p is None:
            continue
        rp = Path(os.path.abspath(p)).resolve()
        if rp == ro:
            raise InputError(f"--out {out}: is the input {p}; choose another output folder.")
        if ro in rp.parents:
            raise InputError(f"--out {out}: holds the input {p}; phshape never replaces its "
                             "inputs, choose another output folder.")


def check_output_dir(out: Path, overwrite: bool) -> None:
    """Refuse a file in place of ``out``, the current folder, and a non-empty folder.

    ``overwrite`` allows replacing a non-empty folder only when its content is exactly what its
    manifest lists (:func:`foreign_files`); anything else is refused with the offending files.
    """
    out = Path(out)
    ab = Path(os.path.abspath(out))
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise InputError(f"--out {out}: exists and is not a folder.")
    if _is_within(Path.cwd().resolve(), ab.resolve() if ab.exists() else ab):
        raise InputError(f"--out {out}: is the current folder (or holds it); name a new folder, "
                         "e.g. --out results.")
    if not out.is_dir() or not any(out.iterdir()):
        return
    if not overwrite:
        raise InputError(f"--out {out}: folder is not empty ({_listing(out)}); pass --overwrite "
                         "to replace an earlier phshape run, or choose another folder.")
    bad = foreign_files(out)
    if bad:
        raise InputError(f"--out {out}: holds files phshape did not write (or that changed since):"
                         f" {_list_lines(bad)}; refusing to replace it even with --overwrite.")


# ---------------------------------------------------------------------------------------------
# Atomic no-replace renames
# ---------------------------------------------------------------------------------------------
_AT_FDCWD = -100
_RENAME_NOREPLACE = 1
_RENAME_EXCL = 0x4          # macOS renamex_np


def _libc_rename_call():
    try:
        libc = ctypes.CDLL(None, use_errno=True)
    except OSError:  # pragma: no cover - no C library to load
        return None
    fn = getattr(libc, "renameat2", None)
    if fn is not None:
        return lambda a, b: fn(_AT_FDCWD, a, _AT_FDCWD, b, _RENAME_NOREPLACE)
    fn = getattr(libc, "renamex_np", None) if sys.platform == "darwin" else None
    if fn is not None:  # pragma: no cover - macOS
        return lambda a, b: fn(a, b, _RENAME_EXCL)
    return None  # pragma: no cover - other systems use the mkdir fallback


def rename_noreplace(src: Path, dst: Path) -> bool:
    """Rename the folder ``src`` to ``dst`` unless ``dst`` exists (as anything, even an empty
    folder): True when renamed, False when ``dst`` was there. Atomic where the system has a
    no-replace rename; elsewhere ``os.mkdir(dst)`` is the lock and ``src``'s entries move in."""
    call = _libc_rename_call()
    if call is not None:
        if call(os.fsencode(src), os.fsencode(dst)) == 0:
            return True
        err = ctypes.get_errno()
        if err in (errno.EEXIST, errno.ENOTEMPTY):
            return False
        if err not in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
            raise OSError(err, os.strerror(err), str(dst))
    return _rename_by_mkdir(Path(src), Path(dst))


def _rename_by_mkdir(src: Path, dst: Path) -> bool:
    try:
        os.mkdir(dst)
    except FileExistsError:
        return False
    publish_mode(dst, is_dir=True)
    for entry in sorted(os.listdir(src)):
        os.rename(src / entry, dst / entry)   # dst is ours: created empty just above
    os.rmdir(src)
    return True


# ---------------------------------------------------------------------------------------------
# Temporary folders and their owners
# ---------------------------------------------------------------------------------------------
def _start_ticks(pid: int) -> str | None:
    """The process's start time in clock ticks since boot (Linux), to tell a reused PID apart."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text.rsplit(")", 1)[1].split()[19]


def owner_record() -> dict:
    pid = os.getpid()
    return {"host": socket.gethostname(), "pid": pid, "start": _start_ticks(pid)}


def _alive(owner: dict) -> bool:
    pid = owner.get("pid")
    if not isinstance(pid, int) or pid <= 0:
        return True          # not ours to judge
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    start = owner.get("start")
    return start is None or _start_ticks(pid) in (None, start)


def remove_stale(parent: Path, name: str) -> list[Path]:
    """Remove ``.NAME.tmp-*`` folders beside ``NAME`` whose run is dead (same host, process
    gone); returns what was removed. A folder without an owner record, of another host or of a
    live process is left alone."""
    removed = []
    for d in sorted(Path(parent).glob(f".{name}.tmp-*")):
        try:
            owner = json.loads((d / OWNER).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if not isinstance(owner, dict) or owner.get("host") != socket.gethostname():
            continue
        if _alive(owner):
            continue
        shutil.rmtree(d, ignore_errors=True)
        log.info("removed %s: the temporary folder of a dead run (pid %s)", d, owner.get("pid"))
        removed.append(d)
        # killed between moving the earlier run aside and publishing: put the earlier run back
        old = d.with_name(f".{name}.old-{d.name.rsplit('-', 1)[-1]}")
        target = Path(parent) / name
        if old.is_dir() and _ident(target) is None and rename_noreplace(old, target):
            log.info("%s: put back the earlier run a dead run had moved aside", target)
    return removed


@dataclass(frozen=True)
class _Seen:
    """What was at ``--out`` when the run started."""

    kind: str                       # "absent" | "empty" | "ours"
    ident: tuple | None = None      # (st_dev, st_ino)


def _seen(out: Path) -> _Seen:
    try:
        st = os.lstat(out)
    except FileNotFoundError:
        return _Seen("absent")
    kind = "ours" if any(out.iterdir()) else "empty"
    return _Seen(kind, (st.st_dev, st.st_ino))


def _ident(path: Path) -> tuple | None:
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return None
    return (st.st_dev, st.st_ino)


def _visible_sibling(src: Path, out: Path, what: str) -> Path:
    """Rename ``src`` to ``OUT.WHAT-PID`` (or ``-PID-k``) beside ``out``; returns the new path."""
    for k in range(1000):
        dst = out.with_name(f"{out.name}.{what}-{os.getpid()}" + (f"-{k}" if k else ""))
        if rename_noreplace(src, dst):
            return dst
    raise InputError(f"{out}: could not find a free name beside it to keep {src}.")  # pragma: no cover


@contextlib.contextmanager
def atomic_dir(out: Path, overwrite: bool = False, inputs=(), command: str = "") -> Iterator[Path]:
    """Yield a temporary folder that becomes ``out`` on success and is removed on failure.

    ``inputs``: paths the run reads; ``out`` may be none of them nor a folder holding one.
    ``command`` names the run in a manifest this writes when the block wrote none. Publishing
    never replaces what appeared at ``out`` after the start (:class:`OutputRaceError`, the outputs
    kept in a visible sibling); no ``.tmp-*`` or ``.old-*`` folder survives any other exit
    (success, error, Ctrl-C); a SIGKILLed run's is removed by the next run beside it.
    """
    out = Path(out)
    check_not_input(out, inputs)
    check_output_dir(out, overwrite)
    ab = Path(os.path.abspath(out))
    ab.parent.mkdir(parents=True, exist_ok=True)
    remove_stale(ab.parent, ab.name)
    seen = _seen(ab)
    tmp = Path(tempfile.mkdtemp(prefix=f".{ab.name}.tmp-", dir=ab.parent))
    keep = False
    try:
        publish_mode(tmp, is_dir=True)
        write_json(tmp / OWNER, owner_record())
        yield tmp
        (tmp / OWNER).unlink()
        seal(tmp, command)
        keep = True
        _publish(tmp, ab, out, seen)
        keep = False
    finally:
        if not keep:
            shutil.rmtree(tmp, ignore_errors=True)


def _lost(tmp: Path, out: Path, what: str) -> None:
    kept = _visible_sibling(tmp, out, "unpublished")
    raise OutputRaceError(
        f"--out {out}: {what} while this run was writing; phshape never replaces what it did "
        f"not write, so this run's outputs are in {kept} (move them where you want them).", kept)


def _publish(tmp: Path, ab: Path, out: Path, seen: _Seen) -> None:
    """Move ``tmp`` to ``ab`` (``out`` as the user spelled it) without replacing anything that
    was not there, verified, at the start."""
    if seen.kind == "empty" and _ident(ab) == seen.ident:
        try:
            os.rmdir(ab)             # fails when anything appeared inside it
        except OSError:
            _lost(tmp, out, "files appeared in the empty output folder")
    if seen.kind in ("absent", "empty") or _ident(ab) is None:
        if not rename_noreplace(tmp, ab):
            _lost(tmp, out, "a file or folder appeared at the output path")
        return
    if _ident(ab) != seen.ident:
        _lost(tmp, out, "the output folder was replaced by another one")
    aside = ab.with_name(f".{ab.name}.old-{tmp.name.rsplit('-', 1)[-1]}")
    if not rename_noreplace(ab, aside):
        _lost(tmp, out, "the earlier run's folder could not be moved aside")  # pragma: no cover
    bad = foreign_files(aside)
    if bad:
        back = rename_noreplace(aside, ab)
        where = "" if back else f" (the earlier folder is now {_visible_sibling(aside, out, 'previous')})"
        kept = _visible_sibling(tmp, out, "unpublished")
        raise OutputRaceError(
            f"--out {out}: changed while this run was writing: {_list_lines(bad)}; nothing was "
            f"replaced{where}; this run's outputs are in {kept}.", kept)
    if not rename_noreplace(tmp, ab):
        prev = _visible_sibling(aside, out, "previous")
        _lost(tmp, out, f"a file or folder appeared at the output path (the earlier run's "
                        f"folder is now {prev})")
    delete_owned(aside)


def delete_owned(folder: Path) -> None:
    """Delete the files ``folder``'s manifest lists, then its manifest and the folders left
    empty; anything else stays (and is logged)."""
    folder = Path(folder)
    data = read_manifest(folder) or {}
    for e in data.get("files", []):
        with contextlib.suppress(OSError):
            (folder / e["path"]).unlink()
    with contextlib.suppress(OSError):
        (folder / MANIFEST).unlink()
    for root, _d, _f in sorted(os.walk(folder), key=lambda t: -len(t[0])):
        with contextlib.suppress(OSError):
            os.rmdir(root)
    if folder.exists():
        log.warning("%s: left in place, it holds files the old manifest did not list", folder)


def write_json(path: Path, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, default=_json_default) + "\n")


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def frame_table(columns: Mapping[str, np.ndarray]) -> pd.DataFrame:
    """Build a DataFrame from equal-length columns (keeps the given order)."""
    return pd.DataFrame({k: np.asarray(v) for k, v in columns.items()})


def write_table(columns: Mapping[str, np.ndarray] | pd.DataFrame, parquet: Path | None = None,
                csv: Path | None = None) -> pd.DataFrame:
    """Write a table as Parquet and/or CSV (atomically each) and return it."""
    df = columns if isinstance(columns, pd.DataFrame) else frame_table(columns)
    if parquet is not None:
        parquet = Path(parquet)
        parquet.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(parquet) as tmp:
            df.to_parquet(tmp, index=False)
    if csv is not None:
        atomic_write_text(Path(csv), df.to_csv(index=False))
    return df


class TableWriter:
    """One table written block by block as Parquet row groups and/or CSV lines (issue 16).

    The file equals what :func:`write_table` writes for the concatenated blocks: the same
    columns, dtypes and values (the Parquet schema is the first block's, later blocks are cast to
    it; the CSV has one header line). Use it through :func:`table_writer`, which publishes the
    files atomically when the block succeeds and removes them on error, so at most one block of
    rows is in memory.
    """

    def __init__(self, parquet: Path | None, csv: Path | None,
                 types: Mapping[str, pa.DataType] | None = None) -> None:
        self._pq_path, self._csv_path = parquet, csv
        self._types = dict(types or {})
        self._writer: pq.ParquetWriter | None = None
        self._csv = None
        self.rows = 0

    def write(self, columns: Mapping[str, np.ndarray] | pd.DataFrame) -> None:
        """Append a block of rows (equal-length columns, the same names every time)."""
        df = columns if isinstance(columns, pd.DataFrame) else frame_table(columns)
        if self._pq_path is not None:
            table = pa.Table.from_pandas(df, preserve_index=False)
            if self._writer is None:
                schema = table.schema
                for name, typ in self._types.items():
                    # a first block with only nulls (None) in a column would fix its type to null
                    i = schema.get_field_index(name)
                    if i >= 0:
                        schema = schema.set(i, schema.field(i).with_type(typ))
                if schema != table.schema:   # converted again: the pandas metadata follows
                    table = pa.Table.from_pandas(df, schema=schema, preserve_index=False)
                    schema = table.schema
                self._writer = pq.ParquetWriter(self._pq_path, schema)
            elif table.schema != self._writer.schema:
                table = table.cast(self._writer.schema)
            self._writer.write_table(table)
        if self._csv_path is not None:
            if self._csv is None:
                self._csv = open(self._csv_path, "w", encoding="utf-8", newline="")  # noqa: SIM115
                df.to_csv(self._csv, index=False)
            else:
                df.to_csv(self._csv, index=False, header=False)
        self.rows += len(df)

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self._csv is not None:
            self._csv.flush()
            os.fsync(self._csv.fileno())
            self._csv.close()
            self._csv = None


@contextlib.contextmanager
def table_writer(parquet: Path | None = None, csv: Path | None = None,
                 types: Mapping[str, pa.DataType] | None = None) -> Iterator[TableWriter]:
    """A :class:`TableWriter` whose files appear (atomically each) when the block succeeds.

    A table that received no block is written as :func:`write_table` would write an empty
    table only if the caller writes one; callers always write at least one block. ``types``
    gives the Parquet type of columns whose first block may hold only nulls (e.g. a nullable
    bool column that is None for the first method's rows).
    """
    with contextlib.ExitStack() as stack:
        tmp_pq = stack.enter_context(atomic_path(Path(parquet))) if parquet is not None else None
        tmp_csv = stack.enter_context(atomic_path(Path(csv))) if csv is not None else None
        writer = TableWriter(tmp_pq, tmp_csv, types)
        try:
            yield writer
        finally:
            writer.close()


def read_parquet_rows(path: Path, rows: np.ndarray, columns: list[str]) -> dict[str, np.ndarray]:
    """``columns`` at the (sorted) row numbers ``rows`` of a Parquet file, one row group at a time."""
    pf = pq.ParquetFile(path)
    rows = np.asarray(rows, dtype=np.int64)
    out: dict[str, list] = {c: [] for c in columns}
    start = 0
    for g in range(pf.metadata.num_row_groups):
        k = pf.metadata.row_group(g).num_rows
        sel = rows[(rows >= start) & (rows < start + k)] - start
        if sel.size:
            t = pf.read_row_group(g, columns=columns)
            for c in columns:
                out[c].append(t.column(c).to_numpy()[sel])
        start += k
    return {c: np.concatenate(v) if v else np.empty(0) for c, v in out.items()}


def read_table(path: Path, columns=None) -> pd.DataFrame:
    """Read a Parquet or CSV table written by phshape (or a user's table).

    ``columns``: read only those of them the table has (in the table's order); None: all.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file.")
    with open(path, "rb") as fh:
        magic = fh.read(4)
    wanted = None if columns is None else set(columns)
    if magic == b"PAR1":
        if wanted is None:
            return pd.read_parquet(path)
        return pd.read_parquet(path, columns=[c for c in pq.read_schema(path).names
                                              if c in wanted])
    return pd.read_csv(path, usecols=None if wanted is None else (lambda c: c in wanted))

"""The one atomic file writer: every file phshape writes goes through a temporary sibling and a rename.

``tempfile.mkstemp``/``mkdtemp`` create 0600 files and 0700 folders; an output renamed from them
would stay private to its owner, which on a shared lab server hides results from the group. Every
temporary path here gets the mode a plain ``open()``/``mkdir()`` would have had
(:func:`publish_mode`), so an atomically written file looks like an ordinary one.

API
---
atomic_path(path, suffix=".tmp")
    Context manager yielding a temporary sibling path for a writer that takes a path (Parquet,
    C3D); on success it is renamed onto ``path``, on failure removed.
atomic_write_bytes(path, data), atomic_write_text(path, text)
    Whole-file writes (text is UTF-8, written as given: no newline translation).
file_sha256(path)
    SHA-256 of a file's bytes (manifests, model provenance).
publish_mode(path, is_dir=False)
    The umask-respecting mode for a temporary file or folder.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def publish_mode(path, *, is_dir: bool = False) -> None:
    """chmod ``path`` to 0666 (files) or 0777 (folders) minus the process umask."""
    os.chmod(path, (0o777 if is_dir else 0o666) & ~_umask())


@contextlib.contextmanager
def atomic_path(path, *, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` when the block succeeds.

    The folder of ``path`` is created if needed. On any exception the temporary file is removed
    and ``path`` is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    publish_mode(tmp)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns ``path``."""
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    return path


def atomic_write_text(path, text: str) -> Path:
    """Write ``text`` (UTF-8, line ends as given) to ``path`` atomically; returns ``path``."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def file_sha256(path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "file_sha256",
           "publish_mode"]

"""Permissions for atomically written outputs (standard library only).

``tempfile.mkstemp``/``mkdtemp`` create 0600 files and 0700 folders; an output renamed from them
would stay private to its owner, which on a shared lab server hides results from the group. Every
atomic writer gives the temporary path the mode a plain ``open()``/``mkdir()`` would have had.
"""

from __future__ import annotations

import os


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def publish_mode(path, *, is_dir: bool = False) -> None:
    """chmod ``path`` to 0666 (files) or 0777 (folders) minus the process umask."""
    os.chmod(path, (0o777 if is_dir else 0o666) & ~_umask())

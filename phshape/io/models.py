"""Strict JSON model files: the one reader and the one atomic writer for calibration, load and
hybrid models.

NaN and infinities are refused both ways (they are not JSON); every read failure is a
:class:`~phshape.errors.ModelFileError` naming the path, line and column.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from phshape.errors import ModelFileError
from phshape.io.atomic import atomic_write_text


def write_json_atomic(path, obj: Any) -> None:
    """Write ``obj`` as JSON to ``path`` via a temporary sibling file and ``os.replace``.

    NaN/inf are refused (``allow_nan=False``): they are not JSON and would not round-trip.
    """
    text = json.dumps(obj, indent=1, allow_nan=False)
    atomic_write_text(path, text + "\n")


def read_json(path) -> Any:
    """Read a JSON file, mapping every failure to :class:`ModelFileError` naming the path."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise ModelFileError(f"{path}: file not found.") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"{path}: cannot read the file ({exc}).") from exc

    def _no_constants(name):
        raise ValueError(f"non-finite number {name} is not allowed")

    try:
        return json.loads(text, parse_constant=_no_constants)
    except json.JSONDecodeError as exc:
        raise ModelFileError(
            f"{path}, line {exc.lineno}, column {exc.colno}: not valid JSON ({exc.msg})."
        ) from exc
    except ValueError as exc:
        raise ModelFileError(f"{path}: {exc}.") from exc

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
            f"{path}, line {exc.lineno}, column {exc.colno}: not valid JSON ({exc.msg}); give "
            "the model file a phshape command wrote (calibration.json, load_model.json, "
            "hybrid_model.json or length_bias.json), or write it again with that command."
        ) from exc
    except ValueError as exc:
        raise ModelFileError(f"{path}: {exc}.") from exc


#: Schema name and version of ``length_bias.json`` (``phshape calibrate-fk``).
LENGTH_CALIBRATION_SCHEMA = "phshape.fk-length-calibration"
LENGTH_CALIBRATION_VERSION = 1
#: Top-level entries of ``length_bias.json``, all required, no others.
LENGTH_CALIBRATION_KEYS = ("schema", "version", "robot", "curve_options", "takes",
                           "lambda_search", "feature_range", "model")


def write_length_calibration(path, doc: dict) -> None:
    """Write a PH-FKM length-bias calibration (``length_bias.json``) atomically, strict JSON.

    ``doc`` must carry exactly :data:`LENGTH_CALIBRATION_KEYS` with this schema and version
    (what :func:`read_length_calibration` accepts): a file the reader would refuse is never
    written.
    """
    _check_length_calibration(doc, str(path))
    write_json_atomic(path, doc)


def read_length_calibration(path) -> dict:
    """Read ``length_bias.json`` and check its envelope (schema, version, entries and types).

    The model body (``model``) is checked by its owner,
    :meth:`phshape.kinematics.length_bias.LengthBias.from_dict`. Every failure is a
    :class:`ModelFileError` naming the path.
    """
    doc = read_json(path)
    _check_length_calibration(doc, str(Path(path)))
    return doc


def _check_length_calibration(doc: Any, where: str) -> None:
    if not isinstance(doc, dict) or doc.get("schema") != LENGTH_CALIBRATION_SCHEMA:
        raise ModelFileError(f"{where}: not a PH-FKM length calibration (`schema` must be "
                             f"{LENGTH_CALIBRATION_SCHEMA!r}; write one with `phshape "
                             "calibrate-fk`).")
    if doc.get("version") != LENGTH_CALIBRATION_VERSION:
        raise ModelFileError(f"{where}: unsupported length-calibration version "
                             f"{doc.get('version')!r} (this phshape reads "
                             f"{LENGTH_CALIBRATION_VERSION}).")
    missing = sorted(set(LENGTH_CALIBRATION_KEYS) - set(doc))
    extra = sorted(set(doc) - set(LENGTH_CALIBRATION_KEYS))
    if missing or extra:
        raise ModelFileError(f"{where}: length calibration entries: missing {missing}, "
                             f"unknown {extra}.")
    for key, kind in (("robot", dict), ("curve_options", dict), ("takes", list),
                      ("lambda_search", list), ("feature_range", dict), ("model", dict)):
        if not isinstance(doc[key], kind):
            raise ModelFileError(f"{where}: `{key}` must be a JSON "
                                 f"{'object' if kind is dict else 'array'}.")

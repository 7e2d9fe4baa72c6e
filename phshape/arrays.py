"""Boundary coercion of array arguments: the one place shapes are checked.

Conventions: points ``(n_frames, 3)``, sampled curves ``(n_frames, n_h, 3)``, control points
``(n_frames, k + 1, 3)``, per-frame scalars ``(n_frames,)``. A single point ``(3,)`` is promoted
to ``(1, 3)``; outputs never squeeze the batch axis.
"""

from __future__ import annotations

import numpy as np

from phshape.errors import InputError


def as_points(value, name: str, *, n_frames: int | None = None, allow_nan: bool = False) -> np.ndarray:
    """Return ``value`` as a float array of shape (n_frames, 3).

    Raises ``InputError`` naming ``name`` if the shape is wrong or values are not finite.
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"`{name}` must be numeric, got {value!r}") from exc
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"`{name}` must have shape (n_frames, 3), got {np.shape(value)}.")
    if n_frames is not None and arr.shape[0] != n_frames:
        if arr.shape[0] == 1:
            arr = np.broadcast_to(arr, (n_frames, 3))
        else:
            raise InputError(
                f"`{name}` must have shape ({n_frames}, 3), got {arr.shape}."
            )
    if not allow_nan and not np.all(np.isfinite(arr)):
        raise InputError(f"`{name}` contains NaN or infinite values.")
    return np.ascontiguousarray(arr)


def as_params(value, name: str, *, n_frames: int | None = None) -> np.ndarray:
    """Return ``value`` as a float array of shape (n_frames,) (a scalar is broadcast)."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"`{name}` must be numeric, got {value!r}") from exc
    if arr.ndim == 0:
        arr = arr[None]
    if arr.ndim != 1:
        raise InputError(f"`{name}` must have shape (n_frames,), got {arr.shape}.")
    if n_frames is not None and arr.shape[0] != n_frames:
        if arr.shape[0] == 1:
            arr = np.broadcast_to(arr, (n_frames,))
        else:
            raise InputError(f"`{name}` must have shape ({n_frames},), got {arr.shape}.")
    return np.ascontiguousarray(arr)


def as_h(value, name: str = "h") -> np.ndarray:
    """Return curve parameters as a 1-D float array (shared by all frames)."""
    arr = np.atleast_1d(np.asarray(value, dtype=float))
    if arr.ndim != 1:
        raise InputError(f"`{name}` must be a 1-D array of parameters, got shape {arr.shape}.")
    return arr

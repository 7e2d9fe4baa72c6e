"""Rigid-body fit of a marker layout to measured markers (Kabsch / SVD), vectorised over frames.

The one implementation used by the simulator (to solve its plate rigid bodies as Motive does) and
by the marker-cluster pose source of a config (C3D takes have no rigid bodies). Shapes: layout
``(k, 3)`` in the body frame; measured markers ``(n_frames, k, 3)``; visibility ``(n_frames, k)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class RigidFit:
    """A per-frame rigid-body fit.

    Attributes
    ----------
    rotation : ndarray, shape (n_frames, 3, 3)
        Body -> world; NaN where not tracked.
    position : ndarray, shape (n_frames, 3)
        World position of the body origin; NaN where not tracked.
    tracked : ndarray of bool, shape (n_frames,)
        At least 3 markers seen.
    mean_error : ndarray, shape (n_frames,)
        Mean distance of the seen markers from their fitted positions (as Motive's Mean Marker
        Error); NaN where not tracked.
    """

    rotation: np.ndarray
    position: np.ndarray
    tracked: np.ndarray
    mean_error: np.ndarray


def fit_rigid_body(local, measured, visible):
    """Weighted Kabsch fit of a marker layout to measured points (vectorised over frames).

    Parameters
    ----------
    local : ndarray, shape (k, 3)
        Marker layout in the body frame.
    measured : ndarray, shape (n_frames, k, 3)
    visible : ndarray of bool, shape (n_frames, k)

    Returns
    -------
    rot : ndarray, shape (n_frames, 3, 3)
    pos : ndarray, shape (n_frames, 3)
    tracked : ndarray of bool, shape (n_frames,)
        At least 3 markers seen (elsewhere rot/pos are NaN).
    """
    w = visible.astype(float)
    tracked = visible.sum(axis=1) >= 3
    wsum = np.maximum(w.sum(axis=1), 1.0)
    meas = np.where(visible[..., None], measured, 0.0)
    cl = np.einsum("fk,kj->fj", w, local) / wsum[:, None]
    cm = np.einsum("fk,fkj->fj", w, meas) / wsum[:, None]
    a = local[None] - cl[:, None]
    b = meas - cm[:, None]
    h = np.einsum("fk,fki,fkj->fij", w, a, b)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("fji,fkj->fik", vt, u)))
    dm = np.ones((len(d), 3))
    dm[:, 2] = d
    rot = np.einsum("fji,fj,fkj->fik", vt, dm, u)  # V diag(1,1,d) U^T
    pos = cm - np.einsum("fij,fj->fi", rot, cl)
    rot[~tracked] = np.nan
    pos[~tracked] = np.nan
    return rot, pos, tracked


def fit_cluster(local, measured) -> RigidFit:
    """Fit ``local`` to ``measured`` (NaN = marker not seen) and report the mean marker error.

    Parameters
    ----------
    local : array_like, shape (k, 3), k >= 3
    measured : array_like, shape (n_frames, k, 3)

    Returns
    -------
    RigidFit
    """
    local = np.asarray(local, dtype=float)
    measured = np.asarray(measured, dtype=float)
    visible = np.all(np.isfinite(measured), axis=2)
    rot, pos, tracked = fit_rigid_body(local, measured, visible)
    solved = np.einsum("fij,kj->fki", rot, local) + pos[:, None]
    resid = np.linalg.norm(np.where(visible[..., None], measured - solved, 0.0), axis=2)
    err = resid.sum(axis=1) / np.maximum(visible.sum(axis=1), 1)
    err[~tracked] = np.nan
    return RigidFit(rotation=rot, position=pos, tracked=tracked, mean_error=err)


def layout_from_frames(measured) -> np.ndarray:
    """A body layout from the first frame in which every marker is seen.

    The body frame has the world's axes at that frame and its origin at the markers' centroid
    (what Motive does when a rigid body is created from selected markers).

    Parameters
    ----------
    measured : array_like, shape (n_frames, k, 3)

    Returns
    -------
    ndarray, shape (k, 3)

    Raises
    ------
    ValueError
        If no frame has every marker.
    """
    measured = np.asarray(measured, dtype=float)
    full = np.flatnonzero(np.all(np.isfinite(measured), axis=(1, 2)))
    if full.size == 0:
        raise ValueError("no frame has every marker of the cluster")
    first = measured[full[0]]
    return first - first.mean(axis=0)


__all__ = ["RigidFit", "fit_cluster", "fit_rigid_body", "layout_from_frames"]

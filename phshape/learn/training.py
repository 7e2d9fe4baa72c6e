"""Training the small networks: Levenberg-Marquardt with validation early stopping.

The training half of the numpy counterpart of MATLAB's ``fitnet`` + ``trainlm`` (the model is
:mod:`phshape.learn.mlp`).

Levenberg-Marquardt on the flattened weights with the analytic Jacobian of the per-sample
residuals (vectorised backpropagation). Residuals are taken in the *scaled* output space, so
every output counts equally whatever its unit. The default solver is MATLAB's ``trainlm``
iteration written out in numpy (``mu`` damping carried over between iterations, one iteration
per epoch); ``solver="scipy-lm"`` runs ``scipy.optimize.least_squares(method="lm")`` (MINPACK)
in short chunks instead. Early stopping emulates MATLAB's ``max_fail = 6``: the validation MSE
is measured after each epoch (chunk), the best-validation weights are kept, and training stops
after ``patience`` epochs without improvement.

Why not MINPACK by default: every ``least_squares`` call restarts MINPACK's trust region at
``100 |x|``; the first steps of each chunk are then rejected and the radius shrinks again, so
short chunks (needed for a per-epoch validation check) hardly move, and on small training sets
an accepted step can throw the weights far away. ``trainlm`` keeps ``mu`` across epochs and works
with fewer residuals than weights.

Initial weights follow Nguyen-Widrow (MATLAB's ``initnw``) for the tanh layers and a small
uniform draw for the linear output layer, from ``numpy.random.default_rng`` seeded by ``seed``:
a fit is deterministic for a given seed.

Shapes: inputs ``X`` ``(n_samples, n_inputs)``, outputs ``Y`` ``(n_samples, n_outputs)``. Reported
MSEs are in output units (mean over samples and output columns).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from phshape.errors import InputError
from phshape.learn.mlp import (
    MLP,
    as_matrix,
    forward,
    init_params,
    jacobian,
    mapminmax,
    n_params,
    unpack,
)

__all__ = ["SOLVERS", "FitOptions", "FitResult", "fit", "group_split_indices", "split_indices"]

#: The training solvers of :func:`fit`.
SOLVERS = ("trainlm", "scipy-lm")
_RIDGE = 1e-8


def group_split_indices(groups, fractions=(0.70, 0.15, 0.15), seed: int = 0):
    """A train/validation/test split that keeps every group whole (:func:`split_indices` over
    the groups, then their samples).

    Why: when many samples share one input (a pressure grid, where the section-1 lengths take
    4^3 = 64 values over 668 postures), a random split puts copies of every input in all three
    sets, so the validation error never sees an input the fit has not, and early stopping and
    the size search cannot detect a network that is wild between the inputs. Splitting by group
    makes the validation and test samples inputs the network has not seen.

    Parameters
    ----------
    groups : array_like, shape (n,)
        A label per sample (any hashable values; e.g. the row index of the distinct inputs).
    fractions, seed
        As for :func:`split_indices`, over the distinct groups.

    Returns
    -------
    train, val, test : ndarray of int, sorted
        Disjoint sample indices covering ``range(n)``; no group is in two of them.
    """
    g = np.asarray(groups)
    if g.ndim != 1:
        raise InputError(f"`groups` must be one label per sample, got shape {g.shape}.")
    _, label = np.unique(g, return_inverse=True)
    parts = split_indices(int(label.max()) + 1 if label.size else 0, fractions, seed)
    return tuple(np.flatnonzero(np.isin(label, part)) for part in parts)


def split_indices(n: int, fractions=(0.70, 0.15, 0.15), seed: int = 0):
    """Deterministic random train/validation/test split (MATLAB's ``dividerand``).

    Parameters
    ----------
    n : int
        Number of samples.
    fractions : (float, float, float)
        Train, validation and test fractions; non-negative, summing to 1.
    seed : int

    Returns
    -------
    train, val, test : ndarray of int, sorted
        Disjoint indices covering ``range(n)``; ``len(val) = round(n * fractions[1])``,
        ``len(test) = round(n * fractions[2])``, the rest is training (at least one sample when
        ``n >= 1``).
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise InputError(f"`n` must be a non-negative integer, got {n!r}.")
    fr = np.asarray(fractions, dtype=float)
    if fr.shape != (3,) or np.any(fr < 0) or not np.isclose(fr.sum(), 1.0, atol=1e-9):
        raise InputError(
            f"`fractions` must be three non-negative numbers summing to 1, got {fractions!r}."
        )
    n_val = int(round(n * fr[1]))
    n_test = int(round(n * fr[2]))
    while n > 0 and n - n_val - n_test < 1:
        if n_val >= n_test and n_val > 0:
            n_val -= 1
        else:
            n_test -= 1
    perm = np.random.default_rng(seed).permutation(n)
    n_train = n - n_val - n_test
    return (
        np.sort(perm[:n_train]),
        np.sort(perm[n_train:n_train + n_val]),
        np.sort(perm[n_train + n_val:]),
    )


@dataclass(frozen=True)
class FitOptions:
    """How :func:`fit` trains (everything but the data, the architecture and the split).

    Attributes
    ----------
    n_init : int
        Independent restarts (different initial weights); the best validation MSE wins.
    solver : {"trainlm", "scipy-lm"}
        ``"trainlm"`` (default): MATLAB's ``trainlm`` iteration, ``dx = -(J'J + mu I)^-1 J'e``
        with ``mu`` starting at 1e-3, divided by 10 after a successful step and multiplied by 10
        until a step succeeds; one epoch is one iteration and ``mu`` carries over, so the
        validation check runs after every iteration exactly as in MATLAB.
        ``"scipy-lm"``: ``scipy.optimize.least_squares(method="lm")`` (MINPACK) in chunks of
        ``chunk_nfev`` evaluations with the check after each chunk. MINPACK restarts its trust
        region at ``100 |x|`` on every call, so chunks shorter than ~10 evaluations barely move
        and the early stop is coarser; kept for cross-checking.
    patience : int
        Epochs without a better validation MSE before stopping (MATLAB ``max_fail = 6``).
    max_epochs : int
        Upper bound on epochs per restart (MATLAB ``epochs = 1000``).
    min_grad : float
        ``"trainlm"`` stops when the gradient of the scaled sum of squares falls below this.
    chunk_nfev : int
        Function evaluations per chunk for ``"scipy-lm"``.
    """

    n_init: int = 1
    solver: str = "trainlm"
    patience: int = 6
    max_epochs: int = 1000
    min_grad: float = 1e-10
    chunk_nfev: int = 10

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise InputError(f"`solver` must be one of {list(SOLVERS)}, got {self.solver!r}.")
        for name in ("n_init", "chunk_nfev", "patience", "max_epochs"):
            val = getattr(self, name)
            if int(val) < 1:
                raise InputError(f"`{name}` must be >= 1, got {val!r}.")


@dataclass(frozen=True, eq=False)
class FitResult:
    """Outcome of :func:`fit`.

    Attributes
    ----------
    model : MLP
        The best-validation weights of the best restart (the last weights if there is no
        validation set).
    mse : dict
        ``{"train": float, "val": float, "test": float}`` in output units (NaN for an empty set).
    learning_curve : ndarray, shape (n_epochs + 1, 2)
        Train and validation MSE (output units) of the chosen restart, before training (row 0)
        and after each epoch (one LM iteration for ``"trainlm"``, one chunk for ``"scipy-lm"``).
    best_epoch : int
        Row of ``learning_curve`` whose weights were kept.
    stop_reason : str
        ``"validation"`` (``patience`` epochs without a better validation MSE, MATLAB's
        ``max_fail``), ``"converged"`` (gradient below ``min_grad``, or the scipy solver's own
        tolerances), ``"mu_max"`` (no step lowers the error any more) or ``"max_epochs"``.
    split : tuple of ndarray
        ``(train, val, test)`` sample indices.
    solver : str
        ``"trainlm"`` or ``"scipy-lm"`` (``"scipy-lm+ridge"`` when ridge rows were needed).
    restarts_val_mse : ndarray, shape (n_init,)
        Best validation MSE (train MSE without a validation set) of every restart.
    chosen_restart : int
    """

    model: MLP
    mse: dict
    learning_curve: np.ndarray
    best_epoch: int
    stop_reason: str
    split: tuple
    solver: str
    restarts_val_mse: np.ndarray
    chosen_restart: int

    def summary(self) -> dict:
        """JSON-compatible summary (MSEs, stop reason, sizes) for reports and calibration files."""
        return {
            "mse": {k: (None if not np.isfinite(v) else float(v)) for k, v in self.mse.items()},
            "n_samples": {k: int(len(s)) for k, s in zip(("train", "val", "test"), self.split,
                                                        strict=True)},
            "stop_reason": self.stop_reason,
            "best_epoch": int(self.best_epoch),
            "n_epochs": int(len(self.learning_curve) - 1),
            "solver": self.solver,
            "hidden": list(self.model.hidden),
        }


class _Problem:
    """The scaled training data of one fit and its residuals / Jacobian (no state besides)."""

    def __init__(self, X: np.ndarray, Y: np.ndarray, split: tuple, sizes: tuple) -> None:
        tr = split[0]
        self.sizes = sizes
        self.x_off, self.x_gain = mapminmax(X[tr])
        self.y_off, self.y_gain = mapminmax(Y[tr])
        self.Xs = (X - self.x_off) * self.x_gain
        self.Ys = (Y - self.y_off) * self.y_gain
        self.unit = 1.0 / self.y_gain**2  # scaled squared error -> output units, per column
        self.Xtr, self.Ytr = self.Xs[tr], self.Ys[tr]
        self.n_par = n_params(sizes)
        self.n_res = len(tr) * Y.shape[1]

    def mse_units(self, theta: np.ndarray, idx) -> float:
        if len(idx) == 0:
            return math.nan
        ws, bs = unpack(theta, self.sizes)
        e = forward(ws, bs, self.Xs[idx])[-1] - self.Ys[idx]
        return float(np.mean(e**2 * self.unit))

    def residuals(self, theta: np.ndarray) -> np.ndarray:
        ws, bs = unpack(theta, self.sizes)
        return (forward(ws, bs, self.Xtr)[-1] - self.Ytr).ravel()

    def res_jac(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ws, bs = unpack(theta, self.sizes)
        acts = forward(ws, bs, self.Xtr)
        return (acts[-1] - self.Ytr).ravel(), jacobian(ws, acts)

    def model(self, theta: np.ndarray, metadata: dict | None) -> MLP:
        ws, bs = unpack(theta, self.sizes)
        return MLP(ws, bs, self.x_off, self.x_gain, self.y_off, self.y_gain, dict(metadata or {}))


@dataclass
class _TrainlmState:
    theta: np.ndarray
    mu: float = 1e-3


def _trainlm_epoch(prob: _Problem, st: _TrainlmState, eye: np.ndarray,
                   min_grad: float) -> str | None:
    """One MATLAB ``trainlm`` iteration in place; a stop reason, or None to go on."""
    e, jac = prob.res_jac(st.theta)
    sse = float(e @ e)
    grad = jac.T @ e
    if np.max(np.abs(grad)) < min_grad:
        return "converged"
    jtj = jac.T @ jac
    while st.mu <= 1e10:
        try:
            step = np.linalg.solve(jtj + st.mu * eye, grad)
        except np.linalg.LinAlgError:
            st.mu *= 10.0
            continue
        trial = st.theta - step
        r_trial = prob.residuals(trial)
        if float(r_trial @ r_trial) < sse:
            st.theta = trial
            st.mu = max(st.mu * 0.1, 1e-20)
            return None
        st.mu *= 10.0
    return "mu_max"


class _ScipyChunk:
    """``scipy.optimize.least_squares(method="lm")`` chunks, with ridge rows if needed."""

    def __init__(self, prob: _Problem, chunk_nfev: int) -> None:
        self.prob = prob
        self.chunk_nfev = int(chunk_nfev)
        # MINPACK refuses fewer residuals than unknowns; negligible ridge rows fill the gap
        # (trainlm's mu I plays that role in MATLAB).
        self.ridge = math.sqrt(_RIDGE) if prob.n_res < prob.n_par else 0.0
        self.ridge_jac = self.ridge * np.eye(prob.n_par)

    def _res(self, theta):
        r = self.prob.residuals(theta)
        return np.concatenate([r, self.ridge * theta]) if self.ridge else r

    def _jac(self, theta):
        j = self.prob.res_jac(theta)[1]
        return np.concatenate([j, self.ridge_jac]) if self.ridge else j

    def run(self, theta: np.ndarray) -> tuple[np.ndarray, int]:
        with np.errstate(over="ignore", invalid="ignore"):
            sol = least_squares(self._res, theta, jac=self._jac, method="lm",
                                max_nfev=self.chunk_nfev)
        return sol.x, sol.status


@dataclass(frozen=True, eq=False)
class _Restart:
    score: float
    theta: np.ndarray
    best_epoch: int
    curve: np.ndarray
    reason: str


def _train_restart(prob: _Problem, theta: np.ndarray, split: tuple,
                   opts: FitOptions) -> _Restart:
    """Train from ``theta`` with early stopping; keep the best-validation weights."""
    tr, va = split[0], split[1]
    has_val = len(va) > 0
    curve = [(prob.mse_units(theta, tr), prob.mse_units(theta, va))]
    best = (curve[0][1] if has_val else curve[0][0], theta.copy(), 0)
    fails = 0
    reason = "max_epochs"
    lm = _TrainlmState(theta)
    eye = np.eye(prob.n_par)
    chunk = _ScipyChunk(prob, opts.chunk_nfev) if opts.solver == "scipy-lm" else None
    for _epoch in range(int(opts.max_epochs)):
        sol_status = 0
        if chunk is None:
            stop = _trainlm_epoch(prob, lm, eye, opts.min_grad)
            if stop is not None:
                reason = stop
                break
            theta = lm.theta
        else:
            theta, sol_status = chunk.run(theta)
        curve.append((prob.mse_units(theta, tr), prob.mse_units(theta, va)))
        score = curve[-1][1] if has_val else curve[-1][0]
        if score < best[0]:
            best = (score, theta.copy(), len(curve) - 1)
            fails = 0
        else:
            fails += 1
        if has_val and fails >= opts.patience:
            reason = "validation"
            break
        if sol_status > 0:
            reason = "converged"
            break
    return _Restart(best[0], best[1], best[2], np.array(curve), reason)


def _check_split(split, n: int, fractions, seed: int) -> tuple:
    if split is None:
        return split_indices(n, fractions, seed)
    split = tuple(np.asarray(s, dtype=int) for s in split)
    if len(split) != 3:
        raise InputError("`split` must be (train, val, test) index arrays.")
    return split


def fit(
    X,
    Y,
    hidden=(10,),
    *,
    seed: int = 0,
    fractions=(0.70, 0.15, 0.15),
    split=None,
    metadata: dict | None = None,
    options: FitOptions | None = None,
    **option_values,
) -> FitResult:
    """Train an :class:`MLP` with Levenberg-Marquardt and validation early stopping.

    Parameters
    ----------
    X : array_like, shape (n_samples, n_inputs)
    Y : array_like, shape (n_samples, n_outputs)
        Finite values only (drop incomplete samples before calling).
    hidden : sequence of int
        Hidden layer sizes, e.g. ``(10,)`` (calibration) or ``(11, 11)`` (load model).
    seed : int
        Seeds the split and the initial weights; same seed, same result.
    fractions : (float, float, float)
        Train/validation/test fractions for :func:`split_indices` (ignored if ``split`` given).
    split : (train, val, test) index arrays, optional
        An explicit split (e.g. by take) instead of a random one.
    metadata : dict, optional
        Stored in the model (JSON-compatible).
    options : FitOptions, optional
        How to train; the fields of :class:`FitOptions` (``n_init``, ``solver``, ``patience``,
        ``max_epochs``, ``min_grad``, ``chunk_nfev``) may also be given as keywords, which
        override ``options``.

    Returns
    -------
    FitResult
    """
    unknown = sorted(set(option_values) - set(FitOptions.__dataclass_fields__))
    if unknown:
        raise TypeError(f"fit() got unexpected keyword argument(s) {', '.join(unknown)}")
    opts = FitOptions(**{**(vars(options) if options is not None else {}), **option_values})
    X = as_matrix(X, "X")
    Y = as_matrix(Y, "Y")
    if X.shape[0] != Y.shape[0]:
        raise InputError(
            f"`X` and `Y` must have the same number of rows, got {X.shape[0]} and {Y.shape[0]}."
        )
    hidden = tuple(int(h) for h in np.atleast_1d(hidden))
    if any(h < 1 for h in hidden):
        raise InputError(f"`hidden` sizes must be positive, got {hidden}.")
    split = _check_split(split, X.shape[0], fractions, seed)
    tr, va, te = split
    if len(tr) == 0:
        raise InputError("the training set is empty.")

    sizes = (X.shape[1],) + hidden + (Y.shape[1],)
    prob = _Problem(X, Y, split, sizes)
    used = opts.solver
    if opts.solver == "scipy-lm" and prob.n_res < prob.n_par:
        used = "scipy-lm+ridge"
    rng = np.random.default_rng(seed)
    best: _Restart | None = None
    chosen = 0
    restarts = []
    for i_init in range(int(opts.n_init)):
        run = _train_restart(prob, init_params(sizes, rng), split, opts)
        restarts.append(run.score)
        if best is None or run.score < best.score:
            best, chosen = run, i_init

    theta = best.theta
    mse = {"train": prob.mse_units(theta, tr), "val": prob.mse_units(theta, va),
           "test": prob.mse_units(theta, te)}
    return FitResult(
        model=prob.model(theta, metadata), mse=mse, learning_curve=best.curve,
        best_epoch=int(best.best_epoch), stop_reason=best.reason, split=(tr, va, te),
        solver=used, restarts_val_mse=np.array(restarts), chosen_restart=int(chosen),
    )

"""A small fully connected feed-forward network trained with Levenberg-Marquardt.

This is the numpy counterpart of MATLAB's ``fitnet`` + ``trainlm`` that the thesis uses for the
junction calibration (section 3.8.2), the loaded-arm model (section 4.3) and the hybrid model's
learned parts (section 2.4.3). It is deliberately small: numpy and scipy only, no pickle.

Model
-----
``tanh`` hidden layers of arbitrary sizes and a linear output layer. Inputs and outputs are
scaled as MATLAB's default ``mapminmax`` does: each column is mapped linearly so that its
training-set minimum and maximum go to -1 and +1 (``x_scaled = (x - offset) * gain`` with
``offset = (min + max) / 2`` and ``gain = 2 / (max - min)``). A constant column gets
``gain = 1`` (MATLAB passes such rows through unchanged instead of dividing by zero). The scaling
is part of the model and is stored with the weights.

Training
--------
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

JSON
----
:meth:`MLP.to_dict` / :meth:`MLP.from_dict` round-trip exactly (floats are written with ``repr``
precision), with a schema name and version; anything malformed raises
:class:`phshape.errors.ModelFileError`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from phshape.errors import InputError, ModelFileError
from phshape.io.models import read_json, write_json_atomic

__all__ = [
    "MLP",
    "MLP_SCHEMA",
    "MLP_SCHEMA_VERSION",
    "FitResult",
    "fit",
    "split_indices",
    "load_json",
]

logger = logging.getLogger(__name__)

MLP_SCHEMA = "phshape.mlp"
MLP_SCHEMA_VERSION = 1
_RIDGE = 1e-8


# --------------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class MLP:
    """Feed-forward network: tanh hidden layers, linear output, mapminmax scaling.

    Attributes
    ----------
    weights : tuple of ndarray
        ``weights[l]`` has shape ``(layer_sizes[l + 1], layer_sizes[l])``.
    biases : tuple of ndarray
        ``biases[l]`` has shape ``(layer_sizes[l + 1],)``.
    x_offset, x_gain : ndarray, shape (n_inputs,)
        Input scaling ``x_scaled = (x - x_offset) * x_gain``.
    y_offset, y_gain : ndarray, shape (n_outputs,)
        Output scaling; predictions are ``y_scaled / y_gain + y_offset``.
    metadata : dict
        Free-form JSON-compatible information (input/output names, units, ...).
    """

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    x_offset: np.ndarray
    x_gain: np.ndarray
    y_offset: np.ndarray
    y_gain: np.ndarray
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        # Read-only arrays: the model is a value object.
        for name in ("x_offset", "x_gain", "y_offset", "y_gain"):
            arr = np.array(getattr(self, name), dtype=float)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        ws, bs = [], []
        for w, b in zip(self.weights, self.biases, strict=True):
            w = np.array(w, dtype=float)
            b = np.array(b, dtype=float)
            w.setflags(write=False)
            b.setflags(write=False)
            ws.append(w)
            bs.append(b)
        object.__setattr__(self, "weights", tuple(ws))
        object.__setattr__(self, "biases", tuple(bs))

    # -- structure ---------------------------------------------------------------------------
    @property
    def layer_sizes(self) -> tuple[int, ...]:
        """``(n_inputs, hidden..., n_outputs)``."""
        return (self.weights[0].shape[1],) + tuple(w.shape[0] for w in self.weights)

    @property
    def n_inputs(self) -> int:
        """Number of input columns."""
        return self.layer_sizes[0]

    @property
    def n_outputs(self) -> int:
        """Number of output columns."""
        return self.layer_sizes[-1]

    @property
    def hidden(self) -> tuple[int, ...]:
        """Hidden layer sizes."""
        return self.layer_sizes[1:-1]

    @property
    def n_params(self) -> int:
        """Number of weights and biases."""
        return _n_params(self.layer_sizes)

    def params(self) -> np.ndarray:
        """Flattened weights, shape (n_params,): per layer ``W.ravel()`` then ``b``."""
        return _pack(self.weights, self.biases)

    # -- prediction --------------------------------------------------------------------------
    def predict(self, X) -> np.ndarray:
        """Evaluate the network.

        Parameters
        ----------
        X : array_like, shape (n_samples, n_inputs)

        Returns
        -------
        Y : ndarray, shape (n_samples, n_outputs)
            NaN rows of ``X`` give NaN rows of ``Y``.
        """
        X = _as_matrix(X, "X", self.n_inputs, allow_nan=True)
        Xs = (X - self.x_offset) * self.x_gain
        Ys = _forward(self.weights, self.biases, Xs)[-1]
        return Ys / self.y_gain + self.y_offset

    # -- JSON --------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """JSON-compatible dict (schema ``phshape.mlp``, version 1)."""
        return {
            "schema": MLP_SCHEMA,
            "version": MLP_SCHEMA_VERSION,
            "activation": "tanh",
            "output_activation": "linear",
            "layer_sizes": list(self.layer_sizes),
            "input_scaling": {
                "method": "mapminmax",
                "offset": self.x_offset.tolist(),
                "gain": self.x_gain.tolist(),
            },
            "output_scaling": {
                "method": "mapminmax",
                "offset": self.y_offset.tolist(),
                "gain": self.y_gain.tolist(),
            },
            "layers": [
                {"weight": w.tolist(), "bias": b.tolist()}
                for w, b in zip(self.weights, self.biases, strict=True)
            ],
            "metadata": self.metadata,
        }

    @classmethod
    def from_dict(cls, d: Any, *, where: str = "model") -> MLP:
        """Build a model from :meth:`to_dict` output, validating everything.

        Parameters
        ----------
        d : dict
        where : str
            Prefix for error messages (e.g. ``"calibration.json, networks.nn1"``).

        Raises
        ------
        ModelFileError
            Wrong schema or version, missing or unknown keys, inconsistent shapes, non-finite
            numbers.
        """
        expect_keys(
            d,
            required={"schema", "version", "activation", "output_activation", "layer_sizes",
                      "input_scaling", "output_scaling", "layers"},
            optional={"metadata"},
            where=where,
        )
        if d["schema"] != MLP_SCHEMA:
            raise ModelFileError(f"{where}: expected schema {MLP_SCHEMA!r}, got {d['schema']!r}.")
        if d["version"] != MLP_SCHEMA_VERSION or isinstance(d["version"], bool):
            raise ModelFileError(
                f"{where}: unsupported {MLP_SCHEMA} version {d['version']!r} "
                f"(this phshape reads version {MLP_SCHEMA_VERSION})."
            )
        if d["activation"] != "tanh" or d["output_activation"] != "linear":
            raise ModelFileError(
                f"{where}: only tanh hidden layers with a linear output are supported, got "
                f"activation={d['activation']!r}, output_activation={d['output_activation']!r}."
            )
        sizes = d["layer_sizes"]
        if (not isinstance(sizes, list) or len(sizes) < 2
                or not all(isinstance(s, int) and not isinstance(s, bool) and s > 0
                           for s in sizes)):
            raise ModelFileError(
                f"{where}: `layer_sizes` must be a list of at least two positive integers, "
                f"got {sizes!r}."
            )
        scal = {}
        for key, n in (("input_scaling", sizes[0]), ("output_scaling", sizes[-1])):
            sd = d[key]
            expect_keys(sd, required={"method", "offset", "gain"}, optional=set(),
                         where=f"{where}.{key}")
            if sd["method"] != "mapminmax":
                raise ModelFileError(
                    f"{where}.{key}: expected method 'mapminmax', got {sd['method']!r}."
                )
            scal[key] = (
                _finite_array(sd["offset"], (n,), f"{where}.{key}.offset"),
                _finite_array(sd["gain"], (n,), f"{where}.{key}.gain"),
            )
            if np.any(scal[key][1] == 0):
                raise ModelFileError(f"{where}.{key}.gain: gains must be non-zero.")
        layers = d["layers"]
        if not isinstance(layers, list) or len(layers) != len(sizes) - 1:
            raise ModelFileError(
                f"{where}: `layers` must be a list of {len(sizes) - 1} layers for layer_sizes "
                f"{sizes}, got {type(layers).__name__} of length "
                f"{len(layers) if isinstance(layers, list) else 'n/a'}."
            )
        ws, bs = [], []
        for i, layer in enumerate(layers):
            lw = f"{where}.layers[{i}]"
            expect_keys(layer, required={"weight", "bias"}, optional=set(), where=lw)
            ws.append(_finite_array(layer["weight"], (sizes[i + 1], sizes[i]), f"{lw}.weight"))
            bs.append(_finite_array(layer["bias"], (sizes[i + 1],), f"{lw}.bias"))
        metadata = d.get("metadata", {})
        if not isinstance(metadata, dict):
            raise ModelFileError(f"{where}.metadata: must be an object, got {metadata!r}.")
        return cls(
            weights=tuple(ws), biases=tuple(bs),
            x_offset=scal["input_scaling"][0], x_gain=scal["input_scaling"][1],
            y_offset=scal["output_scaling"][0], y_gain=scal["output_scaling"][1],
            metadata=metadata,
        )

    def save_json(self, path) -> None:
        """Write :meth:`to_dict` to ``path`` atomically (temporary sibling file + rename)."""
        write_json_atomic(path, self.to_dict())

    @classmethod
    def load_json(cls, path) -> MLP:
        """Read a model written by :meth:`save_json` (raises ModelFileError if invalid)."""
        return cls.from_dict(read_json(path), where=str(path))

    def with_params(self, theta) -> MLP:
        """Same architecture and scaling with flattened weights ``theta`` (n_params,)."""
        ws, bs = _unpack(np.asarray(theta, dtype=float), self.layer_sizes)
        return MLP(ws, bs, self.x_offset, self.x_gain, self.y_offset, self.y_gain,
                   dict(self.metadata))


def load_json(path) -> MLP:
    """Read an :class:`MLP` JSON file (same as :meth:`MLP.load_json`)."""
    return MLP.load_json(path)


def expect_keys(d: Any, *, required: set, optional: set, where: str) -> None:
    if not isinstance(d, dict):
        raise ModelFileError(f"{where}: expected a JSON object, got {type(d).__name__}.")
    missing = sorted(required - d.keys())
    if missing:
        raise ModelFileError(f"{where}: missing key(s) {', '.join(map(repr, missing))}.")
    unknown = sorted(d.keys() - required - optional)
    if unknown:
        raise ModelFileError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))}.")


def _finite_array(value: Any, shape: tuple, where: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ModelFileError(f"{where}: expected numbers with shape {shape}, got {value!r:.60}.") from exc
    if arr.shape != shape:
        raise ModelFileError(f"{where}: expected shape {shape}, got {arr.shape}.")
    if not np.all(np.isfinite(arr)):
        raise ModelFileError(f"{where}: contains NaN or infinite values.")
    return arr


# --------------------------------------------------------------------------------------------
# Network algebra: forward pass, packing, Jacobian
# --------------------------------------------------------------------------------------------


def _n_params(sizes) -> int:
    return sum(sizes[i + 1] * (sizes[i] + 1) for i in range(len(sizes) - 1))


def _pack(weights, biases) -> np.ndarray:
    return np.concatenate([np.concatenate([w.ravel(), b]) for w, b in zip(weights, biases, strict=True)])


def _unpack(theta: np.ndarray, sizes) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    ws, bs, k = [], [], 0
    for i in range(len(sizes) - 1):
        n_in, n_out = sizes[i], sizes[i + 1]
        ws.append(theta[k:k + n_out * n_in].reshape(n_out, n_in))
        k += n_out * n_in
        bs.append(theta[k:k + n_out])
        k += n_out
    return tuple(ws), tuple(bs)


def _forward(weights, biases, Xs: np.ndarray) -> list[np.ndarray]:
    """Activations ``[a0 = Xs, a1, ..., aL]`` (last is the linear output), scaled units."""
    acts = [Xs]
    last = len(weights) - 1
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        z = acts[-1] @ w.T + b
        acts.append(z if i == last else np.tanh(z))
    return acts


def _jacobian(weights, acts: list[np.ndarray]) -> np.ndarray:
    """d(outputs)/d(params) by backpropagation, shape (n_samples * n_outputs, n_params).

    Row ``s * n_outputs + o`` is the gradient of output ``o`` of sample ``s``; columns follow
    :func:`_pack`.
    """
    n = acts[0].shape[0]
    n_out = weights[-1].shape[0]
    # delta[s, o, i] = d y_o / d z_i for the current layer's pre-activations z.
    delta = np.broadcast_to(np.eye(n_out), (n, n_out, n_out))
    blocks = []
    for layer in range(len(weights) - 1, -1, -1):
        a_prev = acts[layer]
        n_units = weights[layer].shape[0]
        d_w = np.einsum("soi,sj->soij", delta, a_prev).reshape(n * n_out, -1)
        d_b = delta.reshape(n * n_out, n_units)
        blocks.append((d_w, d_b))
        if layer > 0:
            delta = np.einsum("soi,ij->soj", delta, weights[layer]) * (1.0 - a_prev**2)[:, None, :]
    cols = []
    for d_w, d_b in reversed(blocks):
        cols.extend((d_w, d_b))
    return np.concatenate(cols, axis=1)


def _mapminmax(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = A.min(axis=0), A.max(axis=0)
    span = hi - lo
    # A constant column is passed through (gain 1) as MATLAB's mapminmax does.
    tiny = span <= 1e-12 * np.maximum(1.0, np.abs(hi))
    gain = np.where(tiny, 1.0, 2.0 / np.where(tiny, 1.0, span))
    return (lo + hi) / 2.0, gain


def _init_params(sizes, rng: np.random.Generator) -> np.ndarray:
    """Nguyen-Widrow for tanh layers (inputs scaled to [-1, 1]); small uniform output layer."""
    ws, bs = [], []
    for i in range(len(sizes) - 1):
        n_in, n_out = sizes[i], sizes[i + 1]
        if i < len(sizes) - 2:
            beta = 0.7 * n_out ** (1.0 / n_in)
            w = rng.uniform(-1.0, 1.0, (n_out, n_in))
            w *= beta / np.linalg.norm(w, axis=1, keepdims=True)
            b = rng.uniform(-beta, beta, n_out)
        else:
            lim = 1.0 / math.sqrt(n_in)
            w = rng.uniform(-lim, lim, (n_out, n_in))
            b = np.zeros(n_out)
        ws.append(w)
        bs.append(b)
    return _pack(ws, bs)


def _as_matrix(value, name: str, n_cols: int | None = None, *, allow_nan: bool = False) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"`{name}` must be numeric, got {type(value).__name__}.") from exc
    if arr.ndim != 2:
        expected = f"(n_samples, {n_cols})" if n_cols is not None else "(n_samples, n_columns)"
        raise InputError(f"`{name}` must have shape {expected}, got {arr.shape}.")
    if n_cols is not None and arr.shape[1] != n_cols:
        raise InputError(f"`{name}` must have shape (n_samples, {n_cols}), got {arr.shape}.")
    if not allow_nan and not np.all(np.isfinite(arr)):
        raise InputError(f"`{name}` contains NaN or infinite values; drop those samples first.")
    return arr


# --------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------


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


_SOLVERS = ("trainlm", "scipy-lm")


def fit(
    X,
    Y,
    hidden=(10,),
    *,
    seed: int = 0,
    fractions=(0.70, 0.15, 0.15),
    split=None,
    n_init: int = 1,
    solver: str = "trainlm",
    patience: int = 6,
    max_epochs: int = 1000,
    min_grad: float = 1e-10,
    chunk_nfev: int = 10,
    metadata: dict | None = None,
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
    metadata : dict, optional
        Stored in the model (JSON-compatible).

    Returns
    -------
    FitResult
    """
    X = _as_matrix(X, "X")
    Y = _as_matrix(Y, "Y")
    if X.shape[0] != Y.shape[0]:
        raise InputError(
            f"`X` and `Y` must have the same number of rows, got {X.shape[0]} and {Y.shape[0]}."
        )
    hidden = tuple(int(h) for h in np.atleast_1d(hidden))
    if any(h < 1 for h in hidden):
        raise InputError(f"`hidden` sizes must be positive, got {hidden}.")
    if solver not in _SOLVERS:
        raise InputError(f"`solver` must be one of {list(_SOLVERS)}, got {solver!r}.")
    for name, val in (("n_init", n_init), ("chunk_nfev", chunk_nfev), ("patience", patience),
                      ("max_epochs", max_epochs)):
        if int(val) < 1:
            raise InputError(f"`{name}` must be >= 1, got {val!r}.")

    if split is None:
        split = split_indices(X.shape[0], fractions, seed)
    else:
        split = tuple(np.asarray(s, dtype=int) for s in split)
        if len(split) != 3:
            raise InputError("`split` must be (train, val, test) index arrays.")
    tr, va, te = split
    if len(tr) == 0:
        raise InputError("the training set is empty.")

    sizes = (X.shape[1],) + hidden + (Y.shape[1],)
    x_off, x_gain = _mapminmax(X[tr])
    y_off, y_gain = _mapminmax(Y[tr])
    Xs = (X - x_off) * x_gain
    Ys = (Y - y_off) * y_gain
    n_out = Y.shape[1]
    unit = 1.0 / y_gain**2  # scaled squared error -> output units, per column

    def mse_units(theta, idx):
        if len(idx) == 0:
            return math.nan
        ws, bs = _unpack(theta, sizes)
        e = _forward(ws, bs, Xs[idx])[-1] - Ys[idx]
        return float(np.mean(e**2 * unit))

    Xtr, Ytr = Xs[tr], Ys[tr]
    n_par = _n_params(sizes)

    def residuals(theta):
        ws, bs = _unpack(theta, sizes)
        return (_forward(ws, bs, Xtr)[-1] - Ytr).ravel()

    def res_jac(theta):
        ws, bs = _unpack(theta, sizes)
        acts = _forward(ws, bs, Xtr)
        return (acts[-1] - Ytr).ravel(), _jacobian(ws, acts)

    used = solver
    ridge = 0.0
    if solver == "scipy-lm" and len(tr) * n_out < n_par:
        # MINPACK refuses fewer residuals than unknowns; negligible ridge rows fill the gap
        # (trainlm's mu I plays that role in MATLAB).
        ridge = math.sqrt(_RIDGE)
        used = "scipy-lm+ridge"
    ridge_jac = ridge * np.eye(n_par)

    def sp_res(theta):
        r = residuals(theta)
        return np.concatenate([r, ridge * theta]) if ridge else r

    def sp_jac(theta):
        j = res_jac(theta)[1]
        return np.concatenate([j, ridge_jac]) if ridge else j

    rng = np.random.default_rng(seed)
    has_val = len(va) > 0
    best_overall = None
    restarts = []
    for i_init in range(int(n_init)):
        theta = _init_params(sizes, rng)
        curve = [(mse_units(theta, tr), mse_units(theta, va))]
        best = (curve[0][1] if has_val else curve[0][0], theta.copy(), 0)
        fails = 0
        reason = "max_epochs"
        mu = 1e-3
        eye = np.eye(n_par)
        for _epoch in range(int(max_epochs)):
            if solver == "trainlm":
                e, jac = res_jac(theta)
                sse = float(e @ e)
                grad = jac.T @ e
                if np.max(np.abs(grad)) < min_grad:
                    reason = "converged"
                    break
                jtj = jac.T @ jac
                while mu <= 1e10:
                    try:
                        step = np.linalg.solve(jtj + mu * eye, grad)
                    except np.linalg.LinAlgError:
                        mu *= 10.0
                        continue
                    trial = theta - step
                    r_trial = residuals(trial)
                    if float(r_trial @ r_trial) < sse:
                        theta = trial
                        mu = max(mu * 0.1, 1e-20)
                        break
                    mu *= 10.0
                else:
                    reason = "mu_max"
                    break
                sol_status = 0
            else:
                with np.errstate(over="ignore", invalid="ignore"):
                    sol = least_squares(sp_res, theta, jac=sp_jac, method="lm",
                                        max_nfev=int(chunk_nfev))
                theta = sol.x
                sol_status = sol.status
            curve.append((mse_units(theta, tr), mse_units(theta, va)))
            score = curve[-1][1] if has_val else curve[-1][0]
            if score < best[0]:
                best = (score, theta.copy(), len(curve) - 1)
                fails = 0
            else:
                fails += 1
            if has_val and fails >= patience:
                reason = "validation"
                break
            if sol_status > 0:
                reason = "converged"
                break
        restarts.append(best[0])
        if best_overall is None or best[0] < best_overall[0]:
            best_overall = (best[0], best[1], best[2], np.array(curve), reason, i_init)

    _, theta, best_epoch, curve, reason, chosen = best_overall
    ws, bs = _unpack(theta, sizes)
    model = MLP(ws, bs, x_off, x_gain, y_off, y_gain, dict(metadata or {}))
    mse = {"train": mse_units(theta, tr), "val": mse_units(theta, va), "test": mse_units(theta, te)}
    return FitResult(
        model=model, mse=mse, learning_curve=curve, best_epoch=int(best_epoch),
        stop_reason=reason, split=(tr, va, te), solver=used,
        restarts_val_mse=np.array(restarts), chosen_restart=int(chosen),
    )

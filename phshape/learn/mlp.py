"""The small feed-forward network: tanh hidden layers, a linear output, mapminmax scaling.

This is the model half of the numpy counterpart of MATLAB's ``fitnet`` that the thesis uses for
the junction calibration (section 3.8.2), the loaded-arm model (section 4.3) and the hybrid
model's learned parts (section 2.4.3); training is :mod:`phshape.learn.training`.

Model
-----
``tanh`` hidden layers of arbitrary sizes and a linear output layer. Inputs and outputs are
scaled as MATLAB's default ``mapminmax`` does: each column is mapped linearly so that its
training-set minimum and maximum go to -1 and +1 (``x_scaled = (x - offset) * gain`` with
``offset = (min + max) / 2`` and ``gain = 2 / (max - min)``). A constant column gets
``gain = 1`` (MATLAB passes such rows through unchanged instead of dividing by zero). The scaling
is part of the model and is stored with the weights.

The network algebra (:func:`forward`, :func:`jacobian`, :func:`pack` / :func:`unpack` of the
flattened weights, :func:`init_params`, :func:`mapminmax`) is public: the trainer uses it.

Dicts, not files
----------------
:meth:`MLP.to_dict` / :meth:`MLP.from_dict` round-trip exactly (floats are written with ``repr``
precision), with a schema name and version; anything malformed raises
:class:`phshape.errors.ModelFileError`. Reading and writing files is :mod:`phshape.io.models`
(``read_json``, ``write_json_atomic``): this part does no file IO.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from phshape.errors import InputError, ModelFileError

__all__ = [
    "MLP",
    "MLP_SCHEMA",
    "MLP_SCHEMA_VERSION",
    "as_matrix",
    "expect_keys",
    "forward",
    "init_params",
    "jacobian",
    "mapminmax",
    "n_params",
    "pack",
    "unpack",
]

MLP_SCHEMA = "phshape.mlp"
MLP_SCHEMA_VERSION = 1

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
        return n_params(self.layer_sizes)

    def params(self) -> np.ndarray:
        """Flattened weights, shape (n_params,): per layer ``W.ravel()`` then ``b``."""
        return pack(self.weights, self.biases)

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
        X = as_matrix(X, "X", self.n_inputs, allow_nan=True)
        Xs = (X - self.x_offset) * self.x_gain
        Ys = forward(self.weights, self.biases, Xs)[-1]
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


    def with_params(self, theta) -> MLP:
        """Same architecture and scaling with flattened weights ``theta`` (n_params,)."""
        ws, bs = unpack(np.asarray(theta, dtype=float), self.layer_sizes)
        return MLP(ws, bs, self.x_offset, self.x_gain, self.y_offset, self.y_gain,
                   dict(self.metadata))



def expect_keys(d: Any, *, required: set, optional: set, where: str) -> None:
    """Raise ModelFileError unless ``d`` is a dict with all ``required`` keys and no others
    than ``required | optional`` (the strict schema check of every model dict)."""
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


def n_params(sizes) -> int:
    """Number of weights and biases of a network with layer sizes ``sizes``."""
    return sum(sizes[i + 1] * (sizes[i] + 1) for i in range(len(sizes) - 1))


def pack(weights, biases) -> np.ndarray:
    """Flatten per-layer weights and biases: per layer ``W.ravel()`` then ``b``."""
    return np.concatenate([np.concatenate([w.ravel(), b]) for w, b in zip(weights, biases, strict=True)])


def unpack(theta: np.ndarray, sizes) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """Inverse of :func:`pack` for layer sizes ``sizes`` (views into ``theta``)."""
    ws, bs, k = [], [], 0
    for i in range(len(sizes) - 1):
        n_in, n_out = sizes[i], sizes[i + 1]
        ws.append(theta[k:k + n_out * n_in].reshape(n_out, n_in))
        k += n_out * n_in
        bs.append(theta[k:k + n_out])
        k += n_out
    return tuple(ws), tuple(bs)


def forward(weights, biases, Xs: np.ndarray) -> list[np.ndarray]:
    """Activations ``[a0 = Xs, a1, ..., aL]`` (last is the linear output), scaled units."""
    acts = [Xs]
    last = len(weights) - 1
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        z = acts[-1] @ w.T + b
        acts.append(z if i == last else np.tanh(z))
    return acts


def jacobian(weights, acts: list[np.ndarray]) -> np.ndarray:
    """d(outputs)/d(params) by backpropagation, shape (n_samples * n_outputs, n_params).

    Row ``s * n_outputs + o`` is the gradient of output ``o`` of sample ``s``; columns follow
    :func:`pack`.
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


def mapminmax(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """MATLAB ``mapminmax`` settings of the columns of ``A``: ``(offset, gain)``."""
    lo, hi = A.min(axis=0), A.max(axis=0)
    span = hi - lo
    # A constant column is passed through (gain 1) as MATLAB's mapminmax does.
    tiny = span <= 1e-12 * np.maximum(1.0, np.abs(hi))
    gain = np.where(tiny, 1.0, 2.0 / np.where(tiny, 1.0, span))
    return (lo + hi) / 2.0, gain


def init_params(sizes, rng: np.random.Generator) -> np.ndarray:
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
    return pack(ws, bs)


def as_matrix(value, name: str, n_cols: int | None = None, *, allow_nan: bool = False) -> np.ndarray:
    """Coerce a 2-D numeric sample matrix at the boundary (InputError naming ``name``)."""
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

"""The small networks in one name: the model (:mod:`phshape.learn.mlp`) and its training
(:mod:`phshape.learn.training`), the numpy counterpart of MATLAB's ``fitnet`` + ``trainlm``.

The thesis uses them for the junction calibration (section 3.8.2), the loaded-arm model (section
4.3) and the hybrid model's learned parts (section 2.4.3); :mod:`phshape.learn.sizing` chooses
their hidden size by validation error. numpy and scipy only, no pickle, no file IO (model files
are :mod:`phshape.io.models`).
"""

from __future__ import annotations

from phshape.learn.mlp import MLP, MLP_SCHEMA, MLP_SCHEMA_VERSION, expect_keys
from phshape.learn.training import SOLVERS, FitOptions, FitResult, fit, split_indices

__all__ = [
    "MLP",
    "MLP_SCHEMA",
    "MLP_SCHEMA_VERSION",
    "SOLVERS",
    "FitOptions",
    "FitResult",
    "expect_keys",
    "fit",
    "split_indices",
]

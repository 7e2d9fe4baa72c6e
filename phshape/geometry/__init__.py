"""phshape.geometry: numpy/scipy kernels shared by the curve families.

quaternion   scalar-first (w, x, y, z) algebra for PH preimages (``qmul``, ``sandwich``,
             ``hopf_preimage``)
quadrature   Gauss-Legendre rules on [0, 1]
frames       perpendiculars, rotation to a standard frame, double-reflection RMF
"""

from phshape.geometry.frames import any_perpendicular, double_reflection, rotation_to_x
from phshape.geometry.quadrature import gauss_legendre
from phshape.geometry.quaternion import (
    exp_i,
    hopf_preimage,
    qconj,
    qdot,
    qmul,
    quat_from_matrix,
    sandwich,
    sym_sandwich,
)

__all__ = [
    "any_perpendicular",
    "double_reflection",
    "exp_i",
    "gauss_legendre",
    "hopf_preimage",
    "qconj",
    "qdot",
    "qmul",
    "quat_from_matrix",
    "rotation_to_x",
    "sandwich",
    "sym_sandwich",
]

"""Energies of the spatial PH quintic and the min-energy search over its free angles: the
public names, from where they live.

=================================  =============================================================
:mod:`~phshape.curves.quintic_bending`  the bending energy (Gauss-Legendre), its exact jets in
                                   the free angles, the analytic Newton and the coarse grid
:mod:`~phshape.curves.quintic_total`    the total energy in closed form (principal parts at the
                                   roots of z and of sigma, docs/energy.md)
:mod:`~phshape.curves.quintic_search`   ``EnergyProblem`` and the min-energy searches (bending,
                                   total, length bounds)
:mod:`~phshape.curves.quintic_tuning`   every tuning constant, documented (what it controls,
                                   whether it is safe to change)
=================================  =============================================================
"""

from __future__ import annotations

from phshape.curves.quintic_bending import (
    Pairs,
    bending_energy,
    bending_jets,
    bending_rule,
    fast_bending,
    grid_bending,
    newton_jets,
)
from phshape.curves.quintic_search import (
    EnergyProblem,
    min_energy_angles,
    min_energy_total,
    valley_points,
)
from phshape.curves.quintic_total import closed_total_energy, total_energy
from phshape.curves.quintic_tuning import (
    CHUNK,
    FD_CHUNK,
    FINAL_NODES,
    GRID,
    POLISH_NODES,
    TOTAL_NODES,
)

__all__ = [
    "EnergyProblem",
    "Pairs",
    "bending_energy",
    "bending_jets",
    "bending_rule",
    "closed_total_energy",
    "fast_bending",
    "grid_bending",
    "min_energy_angles",
    "min_energy_total",
    "newton_jets",
    "total_energy",
    "valley_points",
    "CHUNK",
    "FD_CHUNK",
    "FINAL_NODES",
    "GRID",
    "POLISH_NODES",
    "TOTAL_NODES",
]

"""Tuning constants of the quintic PH energies and the min-energy search, in one place.

Each constant says what it controls and how safe it is to change:

``safe``     layout only (block sizes): speed and memory change, the results do not, except at
             rounding level where a matrix product is blocked differently.
``tested``   an accuracy/speed trade-off: the values here are the ones the oracle tests
             (``tests/curves/test_minenergy.py``, ``test_total_energy*.py``) pass with; a
             change alters results (digits, or which local minimum wins on hard poses) and must
             be re-checked against the oracles (``benchmarks/curves.py --oracle``).
``fixed``    part of the numerics' correctness (rounding thresholds of the total energy's
             closed form, finite-difference resolution): do not change without a new analysis
             (docs/energy.md) and the degenerate-curve tests.

The modules read these as module attributes (``quintic_tuning.NAME``) where tests or benchmarks
vary them; the rest import them by name.
"""

from __future__ import annotations

import numpy as np

# -- bending-energy search (quintic_search._min_energy_bending, quintic_bending) ---------------
GRID = 8           # tested: coarse grid GRID x GRID over (phi0, phi2)
GRID_NODES = 6     # tested: Gauss-Legendre nodes on the coarse grid
GRID_DTYPE = np.float32  # tested: precision of the coarse grid (ranking only, ~1e-6 relative)
BENDING_SEARCH_NODES = 8   # tested: Gauss-Legendre nodes of the Newton search
SEARCH_ITERS = 12          # tested: iteration cap of the search (per pair; converged pairs drop)
SEARCH_TOL = 1e-3          # tested: search stops after a Newton step shorter than this (rad)
SAME_BASIN = 0.75          # tested: grid best within this many grid spacings of the CC minimum
                           # is the same basin (not refined again)
QUAD_CHECK = 1e-4          # tested: search energy vs POLISH_NODES energy beyond this (relative):
                           # the frame's search is redone more accurately
ACCURATE_SEARCH_NODES = 20  # tested: nodes of the repeated search ...
ACCURATE_GRID_NODES = 12    # tested: ... and of its grid
ACCURATE_GRID_SEEDS = 4     # tested: best grid points refined (besides CC) in the repeated search
POLISH_NODES = 20          # tested: nodes of the final polish of the winner (also the FK jets)
POLISH_ITERS = 10          # tested: iteration cap of the polish
POLISH_TOL = 1e-6          # tested: polish stops after a Newton step shorter than this (rad)
SEARCH_NODES = 12  # tested: nodes of the 1-D Newton on the length-bound lines
FINAL_NODES = 64   # tested: nodes of the reported energies (bending rule; total remainder rule)

# -- total-energy search (quintic_search.min_energy_total) -------------------------------------
TOTAL_NODES = 6    # tested: nodes of the remainder rule of the total energy in the search
TOTAL_GRID = 8     # tested: grid TOTAL_GRID x TOTAL_GRID (8 and 6 found the same minima on
                   # 1,000 CBHA-like poses checked by the quad oracle; was 12)
TOTAL_GRID_SEEDS = 3  # tested: best grid points refined (besides CC)
VALLEY_BETAS = 12  # tested: beta lines on which the valleys (inflection just outside [0, 1])
                   # are located
VALLEY_REACH = 0.5  # tested: ... with the inflection parameter t within this of [0, 1]
VALLEY_STEP = 0.02  # tested: ... sampled at this step, then refined by regula falsi
VALLEY_SEEDS = 2   # tested: best valley points refined
CHECK_NODES = 20   # tested: the refined candidates are compared at this rule
NEWTON_ITERS = 12  # tested: finite-difference Newton iterations
PRUNE_AFTER = 3    # tested: iterations before seeds far above their frame's best ...
PRUNE_RATIO = 1.5  # tested: ... (this factor) are dropped
DEDUPE_AFTER = 2   # tested: iterations before a pair next to a lower pair of its frame ...
DEDUPE_DIST = 1e-3  # tested: ... (this close, rad) with nearly its energy ...
DEDUPE_REL = 1e-3  # tested: ... (this relative difference) is dropped
SEARCH_FD_TOL = 1e-8  # tested: predicted relative decrease at which a seed is done
FD_CONVERGED = 1e-11  # tested: ... and the winner
FD_STEP = 1e-4     # fixed: finite-difference step (rad; 6-point stencil)
FD_TINY = 1e-7     # fixed: a step shorter than this (rad) is at the finite-difference resolution

# -- the total energy's closed form (quintic_total) --------------------------------------------
SIGMA_NEWTON = 4   # tested: Newton steps for the nearest root pair of the speed quartic
SIGMA_MORE = 5     # tested: ... more steps for the frames not converged after those
SIGMA_POLISH = 2   # tested: ... then Newton steps on both roots (the deflated one is polished)
SIGMA_STEP_TOL = 1e-9  # fixed: last relative correction of a converged root (node-free energy)
REAL_TOL = 1e-14   # fixed: a root p of z with |Im p| <= REAL_TOL (1 + |p|) is real (its term of
                   # theta' vanishes; inside [0, 1] on a curve that is not plane: E = inf)
PLANAR_TOL = 1e-12  # fixed: torsion numerator below PLANAR_TOL |hodograph|^3: a plane curve
                    # (no torsion)
RULE_RESOLVES = 1e-20  # fixed: rule path: a sigma root pair with rho^(-2 nodes) below this is
                       # left to the rule (not subtracted)
CLOSED_COND = 1e3  # fixed: node-free total energy trusted where the parts' magnitudes sum to
                   # <= this times |E| (else the rule path)

# -- layout (blocks) ---------------------------------------------------------------------------
CHUNK = 4096       # safe: frames per block of the search (overhead-bound below ~2000)
FD_CHUNK = 512     # safe: frames per block of the total-energy search
TOTAL_BLOCK = 2048  # safe: curves per block of the total-energy evaluation (cache-sized)
GRID_BLOCK = 512   # safe: frames per block of the coarse grid (memory-bound: stay in cache)
BENDING_BLOCK = 65536   # safe: node values per block of ``fast_bending``
JET_BLOCK = 8192        # safe: node values per block of ``bending_jets``

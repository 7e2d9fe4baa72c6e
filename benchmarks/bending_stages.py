"""Per-stage CPU time of the bending min-energy search (issue 16), on random CBHA-like poses.

Run: ``OPENBLAS_NUM_THREADS=1 python benchmarks/bending_stages.py [--n 10000] [--repeat 3]``.
Builds ``QuinticPHCurve.from_hermite(..., selection="min-energy")`` on the poses of
``benchmarks/curves.py`` and times, in this process only, the stages of
``phshape.curves.quintic_search`` by wrapping its functions: the coarse grid, the CC angles, the
Newton searches (per rule: calls, pairs, jet evaluations per pair), the polish, the energies at
the final rule, and the rest of ``from_hermite`` (standard frame, curve). Prints a markdown
table of the best of ``--repeat`` runs (CPU time, ``time.process_time``), and the page faults
(``ru_minflt``) per posture of that run: the kernel time of faulting in fresh memory counts in
the CPU time too.
"""

from __future__ import annotations

import argparse
import collections
import resource
import sys
import time
from pathlib import Path

import numpy as np

import phshape.curves.quintic_energy as qe
import phshape.curves.quintic_search as qs
from phshape.curves import QuinticPHCurve

sys.path.insert(0, str(Path(__file__).resolve().parent))
from curves import cbha_poses  # noqa: E402


class Stages:
    """Accumulated CPU time per wrapped function (nested calls are charged to both)."""

    def __init__(self):
        self.time = collections.defaultdict(float)
        self.calls = collections.Counter()
        self.newton = collections.defaultdict(lambda: [0, 0, 0])  # nodes -> calls, pairs, evals

    def wrap(self, owner, name, label):
        fn = getattr(owner, name)

        def timed(*args, **kwargs):
            t = time.process_time()
            out = fn(*args, **kwargs)
            self.time[label] += time.process_time() - t
            self.calls[label] += 1
            return out

        setattr(owner, name, timed)

    def wrap_newton(self):
        fn = qs.newton_jets

        def counted(pairs, phi0, phi2, n_nodes, *args, **kwargs):
            jets = pairs.jets
            evals = [0]

            def counting(p0, *a, **k):
                evals[0] += np.size(p0)
                return jets(p0, *a, **k)

            pairs.jets = counting
            t = time.process_time()
            out = fn(pairs, phi0, phi2, n_nodes, *args, **kwargs)
            self.time[f"Newton, {n_nodes}-node rule"] += time.process_time() - t
            rec = self.newton[n_nodes]
            rec[0] += 1
            rec[1] += np.size(phi0)
            rec[2] += evals[0]
            return out

        qs.newton_jets = counted


def run(pose, repeat):
    best = None
    for _ in range(repeat):
        st = Stages()
        # the search's module globals (quintic_search looks them up at call time)
        originals = {name: getattr(qs, name) for name in
                     ("grid_bending", "newton_jets", "_min_energy_bending", "_search_bending")}
        orig_call, orig_cc = qe.EnergyProblem.__call__, qe.EnergyProblem.cc_angles
        orig_jets = qe.Pairs.jets
        st.wrap(qs, "grid_bending", "coarse grid (grid_bending)")
        st.wrap(qs, "_search_bending", "search (grid, CC, Newton, repeat frames)")
        st.wrap(qs, "_min_energy_bending", "min-energy search, total")
        st.wrap(qe.EnergyProblem, "__call__", f"energies at the {qe.FINAL_NODES}-node rule")
        st.wrap(qe.EnergyProblem, "cc_angles", "CC angles")
        st.wrap(qe.Pairs, "jets", "jets (all rules)")
        st.wrap_newton()
        try:
            f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
            t = time.process_time()
            QuinticPHCurve.from_hermite(*pose, tangent_scale="chord", selection="min-energy")
            st.time["from_hermite, total"] = time.process_time() - t
            st.faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0
        finally:
            for name, fn in originals.items():
                setattr(qs, name, fn)
            qe.EnergyProblem.__call__, qe.EnergyProblem.cc_angles = orig_call, orig_cc
            qe.Pairs.jets = orig_jets
        if best is None or st.time["from_hermite, total"] < best.time["from_hermite, total"]:
            best = st
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    pose = cbha_poses(args.n)
    QuinticPHCurve.from_hermite(*(x[:64] for x in pose), tangent_scale="chord",
                                selection="min-energy")  # warm-up (rules, imports)
    st = run(pose, args.repeat)
    n = args.n
    print(f"## Bending min-energy search by stage, {n} CBHA-like poses, best of {args.repeat} "
          f"(CPU us per posture; nested stages are included in their parents)\n")
    print("| stage | calls | us per posture |")
    print("|---|---:|---:|")
    for label, t in st.time.items():
        print(f"| {label} | {st.calls.get(label, '')} | {1e6 * t / n:.2f} |")
    st_rest = st.time["from_hermite, total"] - st.time["min-energy search, total"]
    print(f"| from_hermite outside the search (frame, CC, curve) | | {1e6 * st_rest / n:.2f} |")
    print(f"\npage faults per posture: {st.faults / n:.2f}\n")
    print("(the polish starts from jets evaluated before it, for the QUAD_CHECK: not counted "
          "below)\n")
    print("| Newton rule | calls | pairs | jet evaluations per pair |")
    print("|---|---:|---:|---:|")
    for nodes, (calls, pairs, evals) in sorted(st.newton.items()):
        print(f"| {nodes} nodes | {calls} | {pairs} | {evals / max(pairs, 1):.2f} |")


if __name__ == "__main__":
    main()

"""Speed and optimality of the curve families on random CBHA-like poses (issue 2).

Run: ``OPENBLAS_NUM_THREADS=1 python benchmarks/curves.py [--n 10000] [--oracle 300] [--naive 50]
[--before REV]``. Prints markdown tables. ``--before REV`` exports the git revision REV to a
temporary folder and runs *its* copy of this script there first, then this tree's, one after the
other in one run (each in its own process, one BLAS thread, the same options), and prints both
outputs: before and after on the same machine load. Poses: base at the origin, base tangent +z, tip 120-220 mm away, tip tangent within 60 deg
of +z, ``tangent_scale="chord"``. Times are the best of ``--repeat`` runs in one process.

The min-energy oracle runs on a subsample: a dense 64 x 64 grid over (phi0, phi2) (32-node rule)
then scipy.optimize.minimize (Nelder-Mead, tight tolerances, 64-node rule) from the 4 best grid
points, per pose. The total-energy oracle (``--oracle-total`` poses, tests/support/quintic_oracle.py)
shares no numerics with the library: scipy.integrate.quad of the textbook integrand with
``points=`` at the near-roots of |r' x r''|^2, and a 32 x 32 grid (composite 768-node rule) plus
Nelder-Mead polish verified by quad; the returned curves are re-evaluated by the same quad. The naive baseline is a per-frame loop of scipy.optimize.minimize (BFGS from CC
and from 8 coarse starts) on the per-pose energy, as a thesis-style implementation would do.
"""

from __future__ import annotations

import argparse
import collections
import inspect
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from phshape.curves import QuinticPHCurve, get_family
from phshape.curves import quintic_energy as qe
from phshape.curves.quintic_energy import EnergyProblem
from phshape.geometry.frames import rotation_to_x

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from support.quintic_oracle import oracle_min_total, quad_total_energy  # noqa: E402


def cbha_poses(n, seed=0):
    """Random CBHA-like poses (base at origin, base tangent +z)."""
    rng = np.random.default_rng(seed)
    ang = np.arccos(rng.uniform(np.cos(np.pi / 3), 1.0, n))
    az = rng.uniform(0, 2 * np.pi, n)
    tt = np.stack([np.sin(ang) * np.cos(az), np.sin(ang) * np.sin(az), np.cos(ang)], axis=1)
    # tip direction between the base and tip tangent (a bending arm), with scatter
    d = 0.5 * (tt + [0, 0, 1]) + 0.2 * rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    tip = d * rng.uniform(120, 220, n)[:, None]
    return np.zeros((n, 3)), np.tile([0.0, 0.0, 1.0], (n, 1)), tip, tt


def _timeit(fn, repeat):
    """Best wall-clock and best process (CPU) time of ``repeat`` runs."""
    best, best_cpu = np.inf, np.inf
    out = None
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        best = min(best, time.perf_counter() - t)
        best_cpu = min(best_cpu, time.process_time() - c)
    return best, best_cpu, out


def _single_problem(pose, i, energy="bending"):
    ps, ds, pf, df = (x[i:i + 1] for x in pose)
    chord = np.linalg.norm(pf - ps)
    ds = ds / np.linalg.norm(ds) * chord
    df = df / np.linalg.norm(df) * chord
    rot = rotation_to_x(ds + df)
    tr = lambda v: np.einsum("nij,nj->ni", rot, v)  # noqa: E731
    return EnergyProblem(tr(ds), tr(df), tr(pf - ps), energy, np.array([-np.inf]),
                         np.array([np.inf]))


def oracle_energy(pose, i):
    """Dense grid plus Nelder-Mead polish, one pose."""
    prob = _single_problem(pose, i)
    g = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    a, b = np.meshgrid(g, g, indexing="ij")
    e = prob(a.reshape(1, -1), b.reshape(1, -1), 32)[0]
    f = lambda x: prob(np.array([[x[0]]]), np.array([[x[1]]]), 64)[0, 0]  # noqa: E731
    best = np.inf
    for k in np.argsort(e)[:4]:
        r = minimize(f, [a.ravel()[k], b.ravel()[k]], method="Nelder-Mead",
                     options={"xatol": 1e-10, "fatol": 1e-16, "maxiter": 4000})
        best = min(best, r.fun)
    return best


def naive_energy(pose, i):
    """Per-frame scipy BFGS loop from CC and 8 starts (the baseline)."""
    prob = _single_problem(pose, i)
    f = lambda x: prob(np.array([[x[0]]]), np.array([[x[1]]]), 64)[0, 0]  # noqa: E731
    cc0, cc2 = prob.cc_angles()
    starts = [[cc0[0], cc2[0]]] + [[a, b] for a in (0.5, 2.0, 3.5, 5.0) for b in (1.0, 4.0)]
    return min(minimize(f, s, method="BFGS").fun for s in starts)


ROOT = Path(__file__).resolve().parents[1]


def run_tree(tree: Path, argv: list[str]) -> str:
    """Output of ``tree``'s copy of this script, run with ``tree`` first on the import path."""
    env = {**os.environ, "PYTHONPATH": str(tree), "OPENBLAS_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, str(tree / "benchmarks" / "curves.py"), *argv],
                         env=env, check=True, capture_output=True, text=True, cwd=tree)
    return out.stdout


def compare(rev: str, argv: list[str]) -> None:
    """Before (git revision ``rev``) then after (this tree), in one run."""
    with tempfile.TemporaryDirectory() as tmp:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], check=True,
                                 capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        before = run_tree(Path(tmp), argv)
        after = run_tree(ROOT, argv)
    print(f"# before ({rev})\n\n{before}\n# after (this tree)\n\n{after}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--oracle", type=int, default=300)
    ap.add_argument("--naive", type=int, default=30)
    ap.add_argument("--oracle-total", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--before", default=None, help="git revision to benchmark first")
    args = ap.parse_args(argv)
    if args.before:
        opts = ["--n", str(args.n), "--oracle", str(args.oracle), "--naive", str(args.naive),
                "--oracle-total", str(args.oracle_total), "--repeat", str(args.repeat)]
        compare(args.before, opts)
        return
    pose = cbha_poses(args.n)
    QuinticPHCurve.from_hermite(*(x[:4] for x in pose), tangent_scale="chord")  # warm-up
    rows = []
    results = {}
    runs = [("hermite", {}), ("bezier", {}), ("arc", {}), ("cubic-ph", {}),
            ("quintic-ph", {"selection": "zero"}), ("quintic-ph", {"selection": "cc"}),
            ("quintic-ph", {"selection": "min-energy"}),
            ("quintic-ph", {"selection": "min-energy", "energy": "total"})]
    for family, opts in runs:
        cls = get_family(family)
        n = args.n if opts.get("energy") != "total" else min(args.n, 2000)
        sub = tuple(x[:n] for x in pose)
        dt, dcpu, curve = _timeit(lambda cls=cls, sub=sub, opts=opts: cls.from_hermite(
            *sub, tangent_scale="chord", **opts), args.repeat)
        label = family + (f" {opts['selection']}" if "selection" in opts else "")
        label += f" ({opts['energy']})" if "energy" in opts else ""
        results[label] = curve
        ok = float(np.mean(curve.status == "ok"))
        rows.append((label, n, 1e6 * dt / n, 1e6 * dcpu / n, ok))
    print(f"## Curve families, {args.n} CBHA-like poses (tangent_scale=chord), best of "
          f"{args.repeat}\n")
    print("| family / selection | poses | us per posture (wall) | us per posture (CPU) | status ok |")
    print("|---|---:|---:|---:|---:|")
    for label, n, us, cpu, ok in rows:
        print(f"| {label} | {n} | {us:.2f} | {cpu:.2f} | {100 * ok:.1f} % |")

    me = results["quintic-ph min-energy"].bending_energy()
    cc = results["quintic-ph cc"].bending_energy()
    m = min(args.oracle, args.n)
    t = time.perf_counter()
    ref = np.array([oracle_energy(pose, i) for i in range(m)])
    t_oracle = (time.perf_counter() - t) / m
    rel = (me[:m] - ref) / ref
    print(f"\n## quintic-ph min-energy optimality (oracle on the first {m} poses: dense 64x64 "
          "grid + Nelder-Mead polish from the 4 best grid points)\n")
    print("| measure | value |")
    print("|---|---:|")
    print(f"| within 1e-6 relative of the oracle | {100 * np.mean(rel <= 1e-6):.2f} % |")
    print(f"| worst relative excess over the oracle | {rel.max():.2e} |")
    print(f"| lower than the oracle by > 1e-9 (relative) | {100 * np.mean(rel < -1e-9):.2f} % |")
    print(f"| poses above cc (all {args.n}) | {int(np.sum(me > cc * (1 + 1e-12)))} |")
    print(f"| mean cc excess over min-energy | {100 * np.mean(cc / me - 1):.3f} % |")
    print(f"| max cc excess over min-energy | {100 * np.max(cc / me - 1):.2f} % |")
    total_optimality(pose, results["quintic-ph min-energy (total)"],
                     results["quintic-ph cc"], min(args.oracle_total, args.n))
    total_breakdown(pose, min(1000, args.n), args.repeat)
    k = min(args.naive, args.n)
    t = time.perf_counter()
    naive = np.array([naive_energy(pose, i) for i in range(k)])
    t_naive = (time.perf_counter() - t) / k
    us_me = [r[3] for r in rows if r[0] == "quintic-ph min-energy"][0]
    print(f"\n## Against a naive per-frame scipy.optimize loop (first {k} poses)\n")
    print("| method | us per posture (CPU for the vectorised row) | ratio |")
    print("|---|---:|---:|")
    print(f"| vectorised min-energy | {us_me:.1f} | 1 |")
    print(f"| naive per-frame BFGS loop (9 starts) | {1e6 * t_naive:.0f} | "
          f"{1e6 * t_naive / us_me:.0f} |")
    print(f"| oracle (dense grid + Nelder-Mead) | {1e6 * t_oracle:.0f} | "
          f"{1e6 * t_oracle / us_me:.0f} |")
    print(f"\nnaive loop energy within 1e-6 of the oracle: "
          f"{100 * np.mean((naive - ref[:k]) / ref[:k] <= 1e-6):.1f} % of {k} poses")


def total_breakdown(pose, m, repeat):
    """Where the total-energy search's time goes: energy evaluations per frame by stage (first
    ``m`` poses) times the cost of one evaluation on the curves the search visits."""
    counts = collections.Counter()
    visited = []
    call = EnergyProblem.__call__

    def counting(self, phi0, phi2, n_nodes):
        caller = inspect.stack()[1].function
        k = np.size(np.broadcast_arrays(phi0, phi2)[0])
        counts[caller] += k
        a0, a1, a2, _ = self.preimage(phi0, phi2)
        visited.append(np.stack([a0, a1, a2], axis=-2).reshape(-1, 3, 4)[::10])
        return call(self, phi0, phi2, n_nodes)

    EnergyProblem.__call__ = counting
    try:
        sub = tuple(x[:m] for x in pose)
        QuinticPHCurve.from_hermite(*sub, tangent_scale="chord", selection="min-energy",
                                    energy="total")
    finally:
        EnergyProblem.__call__ = call
    a = np.concatenate(visited)
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    _, trusted = qe.closed_total_energy(a0, a1, a2)
    cost = {}
    for label, fn in (("as the search evaluates it (node-free where trusted)",
                       lambda: qe.total_energy(a0, a1, a2, qe.TOTAL_NODES)),
                      ("node-free sum alone", lambda: qe.closed_total_energy(a0, a1, a2)),
                      (f"rule path ({qe.TOTAL_NODES} nodes)",
                       lambda: qe.total_energy(a0, a1, a2, qe.TOTAL_NODES, closed=False))):
        cost[label] = 1e6 * _timeit(fn, repeat)[1] / a.shape[0]
    names = {"_newton": "Newton stencil and trial steps", "min_energy_total": "grid, valleys, "
             "candidate check and winner", "_finish": "CC at the final rule"}
    total = sum(counts.values()) / m
    print(f"\n## quintic-ph min-energy (total): where the time goes (first {m} poses)\n")
    print("| stage | energy evaluations per frame |")
    print("|---|---:|")
    for key, v in sorted(counts.items(), key=lambda kv: -kv[1]):
        print(f"| {names.get(key, key)} | {v / m:.1f} |")
    print(f"| total | {total:.1f} |")
    print(f"\nnode-free energy trusted on {100 * np.mean(trusted):.2f} % of {a.shape[0]} sampled "
          "visited curves (the rest: the rule path)\n")
    print("| one energy evaluation (CPU) | us per curve |")
    print("|---|---:|")
    for label, us in cost.items():
        print(f"| {label} | {us:.2f} |")
    first = next(iter(cost.values()))
    print(f"\nevaluations x cost: {total:.0f} x {first:.2f} us = {total * first:.0f} us per frame "
          "(the rest of the measured time: preimages, Newton algebra, valley location)")


def total_optimality(pose, curve, cc, m):
    """Total-energy selection against the adaptive-quadrature oracle, first ``m`` poses."""
    ours = np.array([quad_total_energy(*curve.preimage[i]) for i in range(m)])
    reported = curve.total_energy()[:m]
    t = time.perf_counter()
    ref = np.array([oracle_min_total(_single_problem(pose, i, "total"))[0] for i in range(m)])
    t_oracle = (time.perf_counter() - t) / m
    rel = ours / ref - 1
    e_cc = cc.total_energy()[:curve.n_frames]
    print(f"\n## quintic-ph min-energy (total) optimality (first {m} poses; energies re-evaluated "
          "by scipy quad; oracle: grid-and-polish on quad)\n")
    print("| measure | value |")
    print("|---|---:|")
    print(f"| reported energy vs quad, worst relative error | "
          f"{np.max(np.abs(reported / ours - 1)):.1e} |")
    print(f"| within 1e-6 relative of the oracle | {100 * np.mean(rel <= 1e-6):.1f} % |")
    print(f"| within 1 % of the oracle | {100 * np.mean(rel <= 1e-2):.1f} % |")
    print(f"| worst relative excess over the oracle | {rel.max():.2e} |")
    print(f"| poses above cc in total energy (all {curve.n_frames}) | "
          f"{int(np.sum(curve.total_energy() > e_cc * (1 + 1e-12)))} |")
    print(f"| oracle time per pose | {t_oracle:.1f} s |")


if __name__ == "__main__":
    main()

"""PH-FKM accuracy on the bundled simulated takes, and what limits it (issue 16).

Run ``OPENBLAS_NUM_THREADS=1 python benchmarks/fk_accuracy.py [--fresh]``; prints markdown tables.

For each take (``data/cbha_trajectory``, ``data/cbha_workspace``) and each length source
(the potentiometers, 0.2 mm noise; the simulator's exact lengths from ``truth_frames.parquet``):

* the mean tip error of ``ph``, ``ph-traj`` (trajectory take only: the workspace is a set of
  postures, not a time series) and the arc FKM against the tracked tip (as ``phshape fk``);
* the **model error at the true tip**: ``e = L_PH-IKM(tracked tip, tracked direction) - L``
  (mm, mean |e|), i.e. how far the min-energy quintic's tube lengths are from the arm's when the
  tip is right, and its linearised effect on the tip, ``|J^+ e|`` with ``J`` the analytic length
  Jacobian at the tracked tip (this is what ``ph`` turns the model error into; the smallest
  singular value ``cond_sv_min`` shows the amplification);
* ``ph6`` / ``ph6-traj`` / ``ph`` with a **length-bias calibration fitted on the other take**
  (``+cal``, :mod:`phshape.kinematics.length_bias`): a ridge model of the six-length model
  error in quadratic features of the measured lengths and the tip direction, its penalty chosen
  by cross-validation on the calibration take; fitted on the workspace take's potentiometers
  and tracked tips and applied to the trajectory, and the reverse. Nothing is tuned to the take
  it is applied to.

``--length-model`` prints only what is left of the model error when the backbone's length is known
(issue 25 part 3): the tube lengths at the tracked tip pose of the min-energy quintic (chord
tangents, as ``ph``/``ph6``), of the quintic with tangents scaled to the length, and of
``quintic-ph-length`` (the PH quintic of prescribed arc length = the mean measured ``L``),
against the simulator's exact lengths, and the same tube model on the simulator's true backbone
(``truth.parquet``); and a six-length FK prototype (Gauss-Newton with
finite-difference Jacobians, the section-1 lengths at the arc-length fraction
``mean(l)/mean(L)``) on each backbone model, on the first ``--frames`` frames (potentiometers).

``--fresh`` adds takes no test or tuning has seen, made and measured through the command line as
a user would: ``phshape simulate`` makes a calibration take (random postures, seed 21, 800
frames) and trajectories (seed 7: 300 frames, and the same path driven in 1 s, 120 frames, also
with 5 % occlusion and 0.5 mm marker noise); ``phshape calibrate-fk`` fits on the first and
``phshape fk`` runs on the others (its ``summary.csv`` is read).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.interpolate import CubicSpline

from phshape.api import compute_poses, load_config, read_take
from phshape.curves import get_family
from phshape.geometry.frames import double_reflection
from phshape.kinematics import RobotGeometry, get_fk_method, ph_fk, ph_ik
from phshape.kinematics.length_bias import LengthBias, fit_length_bias
from phshape.kinematics.ph import h_at_arc_fraction
from phshape.kinematics.ph_forward import length_model_error
from phshape.kinematics.ph_forward_model import LengthModel  # the length model, its Jacobian
from phshape.kinematics.tubes import tube_lengths_many

ROOT = Path(__file__).resolve().parents[1]
TAKES = ("cbha_trajectory", "cbha_workspace")


def load(name: str) -> dict:
    folder = ROOT / "data" / name
    cfg = load_config(folder / "config.toml")
    p = compute_poses(read_take(folder / "take.csv", config=cfg), cfg)
    idx = np.flatnonzero(np.asarray(p.valid, bool) & np.all(np.isfinite(p.lengths_total), axis=1))
    truth = pd.read_parquet(folder / "truth_frames.parquet").set_index("frame")
    frames = np.asarray(p.frame)[idx]
    exact = truth.loc[frames]
    robot = RobotGeometry.from_config(cfg.robot)
    return {
        "robot": robot, "time": np.asarray(p.time, float)[idx], "tip": p.tip[idx],
        "tangent": p.tip_tangent[idx],
        "pot": (p.lengths_total[idx], p.lengths_section1[idx]),
        "exact": (exact[["L1", "L2", "L3"]].to_numpy(float),
                  exact[["l1", "l2", "l3"]].to_numpy(float)),
    }


def model_error(d, total):
    """PH-IKM lengths at the tracked tip minus ``total`` (n, 3), and its tip effect |J^+ e|."""
    n = len(total)
    ik = ph_ik(np.zeros((n, 3)), np.tile([0.0, 0.0, 1.0], (n, 1)), d["tip"], d["tangent"],
               d["robot"], with_section1=False)
    e = ik.total - total
    model = LengthModel(d["robot"], np.zeros((n, 3)), np.tile([0.0, 0.0, 1.0], (n, 1)),
                        np.tile([1.0, 0.0, 0.0], (n, 1)), d["tangent"], None, None, "min-energy",
                        "bending", "chord", 32)
    idx = np.arange(n)
    phi = np.stack([ik.curve.phi0, ik.curve.phi2], axis=1)
    jac, _ = model.jacobian(idx, d["tip"], phi, ik.total)
    dp = np.einsum("nij,nj->ni", np.linalg.pinv(jac), e)
    sv = np.linalg.svd(jac, compute_uv=False)[:, -1]
    return e, np.linalg.norm(dp, axis=1), sv


def err(tips, d):
    return float(np.nanmean(np.linalg.norm(tips - d["tip"], axis=1)))


def fit(d) -> LengthBias:
    total, sec1 = d["pot"]
    e = length_model_error(d["tip"], d["tangent"], total, sec1, d["robot"])
    return fit_length_bias(e, total, sec1, d["tangent"])


FRESH = {  # name: simulate options (config: configs/cbha.toml)
    "random-800 (calibration)": ["--mode", "random", "--frames", "800", "--seed", "21"],
    "trajectory-300": ["--frames", "300", "--seed", "7"],
    "trajectory-120 (1 s)": ["--frames", "120", "--seed", "7"],
    "trajectory-120, occlusion 5 %, noise 0.5 mm": ["--frames", "120", "--seed", "8",
                                                   "--occlusion", "0.05", "--noise-mm", "0.5"],
}
FRESH_METHODS = ("arc", "ph", "ph-traj", "ph6-cal", "ph6-traj-cal")


def _cli(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "phshape", *args, "--quiet"], check=True)


def fresh() -> None:
    """The ``--fresh`` table (module docstring)."""
    with tempfile.TemporaryDirectory(prefix="phshape-fk-") as tmp:
        work = Path(tmp)
        folders = {}
        for i, (name, opts) in enumerate(FRESH.items()):
            folders[name] = work / f"take{i}"
            _cli("simulate", "--config", str(ROOT / "configs" / "cbha.toml"), "--out",
                 str(folders[name]), *opts)
        cal_take = next(iter(folders.values()))
        _cli("calibrate-fk", str(cal_take / "take.csv"), "--out", str(work / "cal"))
        print("\n### Fresh simulated takes through the CLI (calibration: random-800)\n")
        print("| take | " + " | ".join(FRESH_METHODS) + " |")
        print("|---|" + "---:|" * len(FRESH_METHODS))
        for name, folder in list(folders.items())[1:]:
            out = work / f"fk-{folder.name}"
            _cli("fk", str(folder / "take.csv"), "--methods", ",".join(FRESH_METHODS),
                 "--length-calibration", str(work / "cal" / "length_bias.json"),
                 "--out", str(out))
            mean = pd.read_csv(out / "summary.csv").set_index("method")["mean_err_mm"]
            print(f"| {name} | " + " | ".join(f"{mean[m]:.2f}" for m in FRESH_METHODS) + " |")


def _six_lengths(d, tips, sel, family, total, sec1):
    """Six-length residual (n, 6) of the backbone ``family`` through ``tips`` (base frame)."""
    n = sel.size
    z, ez = np.zeros((n, 3)), np.tile([0.0, 0.0, 1.0], (n, 1))
    kw = (dict(length=total[sel].mean(1)) if family == "quintic-ph-length"
          else dict(tangent_scale="length", length=total[sel].mean(1)) if family == "scaled"
          else dict(tangent_scale="chord"))
    c = get_family("quintic-ph" if family == "scaled" else family).from_hermite(
        z, ez, tips, d["tangent"][sel], **kw)
    hj = h_at_arc_fraction(c, sec1[sel].mean(1) / total[sel].mean(1))
    rb = d["robot"]
    out = tube_lengths_many(c, rb.radius_base, rb.radius_tip, rb.angles, [None, hj], n_nodes=16)
    return np.concatenate([out[0] - total[sel], out[1] - sec1[sel]], axis=1)


def _six_fk(d, family, sel, start, total, sec1, iters=12, h=1e-3):
    """Prototype six-length FK: Gauss-Newton, forward differences, step halving."""
    tips = start.copy()
    n = sel.size

    def cost(r):
        return np.sum(np.nan_to_num(r, nan=1e6) ** 2, axis=1)

    for _ in range(iters):
        r = _six_lengths(d, tips, sel, family, total, sec1)
        jac = np.stack([(_six_lengths(d, tips + h * np.eye(3)[k], sel, family, total, sec1) - r)
                        / h for k in range(3)], axis=-1)
        good = np.all(np.isfinite(jac), axis=(1, 2)) & np.all(np.isfinite(r), axis=1)
        dp = np.zeros((n, 3))
        for i in np.flatnonzero(good):
            dp[i] = np.linalg.lstsq(jac[i], -r[i], rcond=None)[0]
        dp *= np.minimum(1.0, 20.0 / np.maximum(np.linalg.norm(dp, axis=1), 1e-12))[:, None]
        c0, alpha = np.where(good, cost(r), np.inf), np.ones(n)
        for _ in range(6):
            ct = cost(_six_lengths(d, tips + alpha[:, None] * dp, sel, family, total, sec1))
            worse = ~(ct < c0)
            if not np.any(worse):
                break
            alpha = np.where(worse, 0.5 * alpha, alpha)
        tips = tips + np.where(ct < c0, alpha, 0.0)[:, None] * dp
    return tips


def true_backbone_error(name: str) -> tuple[float, float]:
    """Mean abs error (L, l) of the tube-offset model on the simulator's true backbone.

    The backbone of ``truth.parquet`` (2 mm samples) through a cubic spline in arc length,
    sampled 4x finer; its RMF by double reflection from base x; every tube the polyline of
    ``r + rho(s) (cos psi n1 + sin psi n2)`` with the linear taper; l1..l3 up to the last sample
    of section 1.
    """
    folder = ROOT / "data" / name
    rb = RobotGeometry.from_config(load_config(folder / "config.toml").robot)
    bb = pd.read_parquet(folder / "truth.parquet")
    tf = pd.read_parquet(folder / "truth_frames.parquet").set_index("frame")
    e_l, e_s = [], []
    for frame, g in bb.groupby("frame"):
        s0, x0 = g["s"].to_numpy(), g[["x", "y", "z"]].to_numpy()
        cs = CubicSpline(s0, x0, axis=0)
        s = np.linspace(0.0, s0[-1], 4 * (s0.size - 1) + 1)
        x, t = cs(s), cs(s, 1)
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        r0 = np.array([1.0, 0.0, 0.0]) - t[0, 0] * t[0]
        n1 = double_reflection(x[None], t[None], (r0 / np.linalg.norm(r0))[None])[0]
        n2 = np.cross(t, n1)
        rho = rb.radius_base + (rb.radius_tip - rb.radius_base) * s / s[-1]
        j = np.searchsorted(s, s0[g["section"].to_numpy() == 1].max())
        seg = [np.linalg.norm(np.diff(x + rho[:, None] * (np.cos(a) * n1 + np.sin(a) * n2),
                                      axis=0), axis=1) for a in rb.angles]
        row = tf.loc[frame]
        e_l.append([sg.sum() for sg in seg] - row[["L1", "L2", "L3"]].to_numpy(float))
        e_s.append([sg[:j].sum() for sg in seg] - row[["l1", "l2", "l3"]].to_numpy(float))
    return float(np.mean(np.abs(e_l))), float(np.mean(np.abs(e_s)))


def length_model(n_frames: int) -> None:
    """The ``--length-model`` tables (module docstring)."""
    print("\n### Model error at the tracked tip pose, exact lengths (mean abs, mm)\n")
    print("| take | backbone | L1..L3 | l1..l3 | mean of L_model - L (L1..L3) |")
    print("|---|---|---:|---:|---:|")
    fams = {"quintic-ph, chord tangents (ph, ph6)": "quintic-ph",
            "quintic-ph, tangents = mean(L)": "scaled",
            "quintic-ph-length, length = mean(L)": "quintic-ph-length"}
    for name in TAKES:
        d = load(name)
        total, sec1 = d["exact"]
        sel = np.arange(len(total))
        for label, fam in fams.items():
            r = _six_lengths(d, d["tip"], sel, fam, total, sec1)
            print(f"| {name} | {label} | {np.nanmean(np.abs(r[:, :3])):.3f} | "
                  f"{np.nanmean(np.abs(r[:, 3:])):.3f} | "
                  f"{np.nanmean(r[:, :3].mean(1)):+.3f} |")
        e_l, e_s = true_backbone_error(name)
        print(f"| {name} | the simulator's true backbone (same tube model) | {e_l:.3f} | "
              f"{e_s:.3f} | |")
    print(f"\n### Six-length FK prototype, potentiometers, first {n_frames} frames (mean tip "
          "error, mm; us per sample)\n")
    print("| take | arc | ph6 | prototype, quintic-ph chord | prototype, quintic-ph-length |")
    print("|---|---:|---:|---:|---:|")
    for name in TAKES:
        d = load(name)
        total, sec1 = (a[:n_frames] for a in d["pot"])
        sel = np.arange(len(total))
        sub = dict(d, tip=d["tip"][:n_frames], tangent=d["tangent"][:n_frames])
        arc = get_fk_method("arc").solve(total, sub["tangent"], d["robot"], section1=sec1).tip
        ph6 = ph_fk(total, sub["tangent"], d["robot"], lengths="six", section1=sec1).tip
        cells = [f"{err(arc, sub):.2f}", f"{err(ph6, sub):.2f}"]
        for fam in ("quintic-ph", "quintic-ph-length"):
            t0 = time.perf_counter()
            tips = _six_fk(sub, fam, sel, arc, total, sec1)
            us = 1e6 * (time.perf_counter() - t0) / len(sel)
            cells.append(f"{err(tips, sub):.2f} ({us:.0f} us)")
        print(f"| {name} | " + " | ".join(cells) + " |")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--fresh", action="store_true", help="also the fresh simulated takes")
    ap.add_argument("--length-model", action="store_true",
                    help="only the prescribed-length backbone tables (issue 25 part 3)")
    ap.add_argument("--frames", type=int, default=60,
                    help="frames per take of the --length-model FK prototype")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    if args.length_model:
        length_model(args.frames)
        return
    data = {name: load(name) for name in TAKES}
    bias = {name: fit(d) for name, d in data.items()}
    rows, lim, cal = [], [], []
    for name, b in bias.items():
        cal.append(f"| {name} | {b.n_postures} | {b.raw_error_mm:.2f} | {b.ridge:g} | "
                   f"{b.cv_error_mm:.2f} |")
    for name, d in data.items():
        other = [t for t in TAKES if t != name][0]
        for source in ("pot", "exact"):
            total, sec1 = d[source]
            e, dtip, sv = model_error(d, total)
            e6 = length_model_error(d["tip"], d["tangent"], total, sec1, d["robot"])
            e_hat, inside = bias[other].predict(total, sec1, d["tangent"])
            lim.append(f"| {name} | {source} | {np.abs(e).mean():.2f} | {np.abs(e).max():.2f} | "
                       f"{dtip.mean():.2f} | {np.median(sv):.3f} | "
                       f"{np.abs(e6[:, 3:]).mean():.2f} | "
                       f"{np.abs(e6 - e_hat).mean():.2f} | {inside.mean():.0%} |")
            kw = dict(section1=sec1)
            cells = [get_fk_method("arc").solve(total, d["tangent"], d["robot"], **kw).tip,
                     ph_fk(total, d["tangent"], d["robot"], **kw).tip,
                     ph_fk(total, d["tangent"], d["robot"], length_bias=bias[other], **kw).tip,
                     ph_fk(total, d["tangent"], d["robot"], lengths="six", **kw).tip,
                     ph_fk(total, d["tangent"], d["robot"], lengths="six",
                           length_bias=bias[other], **kw).tip]
            if name == "cbha_trajectory":
                kw.update(trajectory=True, time=d["time"])
                cells += [ph_fk(total, d["tangent"], d["robot"], **kw).tip,
                          ph_fk(total, d["tangent"], d["robot"], lengths="six",
                                length_bias=bias[other], **kw).tip]
            errs = [err(c, d) for c in cells] + [np.nan] * (7 - len(cells))
            rows.append(f"| {name} | {source} | {other} | "
                        + " | ".join("-" if np.isnan(c) else f"{c:.2f}" for c in errs) + " |")
    print("### Mean tip error (mm) against the tracked tip (+cal: calibration fitted on the "
          "other take)\n")
    print("| take | lengths | calibration take | arc | ph | ph+cal | ph6 | ph6+cal | ph-traj | "
          "ph6-traj+cal |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|---:|")
    print("\n".join(rows))
    print("\n### The min-energy backbone's length error at the tracked tip\n")
    print("| take | lengths | mean abs e, L (mm) | max abs e, L (mm) | mean abs J^+ e (mm) | "
          "median cond_sv_min (mm/mm) | mean abs e, l (mm) | mean abs (e - e_hat), six (mm) | "
          "inside the calibration range |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    print("\n".join(lim))
    print("\n### The calibrations (fitted on the take's potentiometers and tracked tips)\n")
    print("| take | postures | mean abs e before (mm) | ridge (5-fold CV) | "
          "CV mean abs residual (mm) |")
    print("|---|---:|---:|---:|---:|")
    print("\n".join(cal))
    if args.fresh:
        fresh()


if __name__ == "__main__":
    main()

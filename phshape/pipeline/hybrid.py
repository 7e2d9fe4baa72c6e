"""``phshape train-hybrid``: train the hybrid vertebra-chain model on simulated takes.

Thesis §2.4.3 (Lakhal 2016). For every training take (made by ``phshape simulate``: the true
backbone ``truth.parquet`` and ``truth_frames.parquet`` beside it) the module parameters
``(Z_k, theta_k, psi_k)`` of the vertebra chain are fitted to the true backbone
(:func:`phshape.kinematics.hybrid.fit_modules`), and the five networks of the model are trained
on them (:mod:`phshape.learn.nn`, Levenberg-Marquardt, 70/15/15 split, early stopping):

* ``junction``: true tip → true junction (section-1 end);
* ``ik_section1``: junction → section-1 module parameters;
* ``ik_section2``: tip in the fitted section-1 end frame → section-2 module parameters;
* ``fk_section1`` / ``fk_section2``: true section tube lengths (``l``, ``L - l``) → the
  section's module parameters.

Writes ``OUT/hybrid_model.json`` (the model, JSON), ``training.csv`` (one row per network),
``report.md`` / ``report.html`` and ``manifest.json``. Use the model with ``phshape ik`` /
``phshape fk --methods hybrid --hybrid-model OUT/hybrid_model.json``.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation

from phshape.errors import InputError
from phshape.io.models import read_json, write_json_atomic
from phshape.io.outputs import atomic_write_text, write_json, write_table
from phshape.io.report import Report
from phshape.kinematics.hybrid import (
    HybridModel,
    chain_frames,
    fit_modules,
    hybrid_fk,
    hybrid_ik,
    tube_lengths_from_modules,
    vertebra_layout,
)
from phshape.kinematics.tubes import as_robot
from phshape.learn.nn import fit
from phshape.learn.training import group_split_indices
from phshape.pipeline.common import (
    Progress,
    Run,
    RunResult,
    load_config_for,
    make_manifest,
    no_progress,
    resolve_takes,
    take_names,
)
from phshape.pipeline.sizing import FIT_STAGE

MODEL_FILE = "hybrid_model.json"
#: Hidden-layer sizes searched per network when ``hidden`` is None: the one with the lowest
#: validation MSE (postures held out from training, the 15 % validation split) is kept.
HIDDEN_SEARCH = (5, 10, 20, 40)


def load_hybrid(path) -> HybridModel:
    """Read a hybrid model file (strict JSON; ``ModelFileError`` naming the file if corrupt)."""
    path = Path(path)
    return HybridModel.from_dict(read_json(path), where=str(path))


def save_hybrid(model: HybridModel, path) -> None:
    """Write ``model`` as JSON, atomically (:func:`phshape.io.models.write_json_atomic`)."""
    write_json_atomic(path, model.to_dict())


def read_truth(path: Path):
    """True backbones of a simulated take: ``s`` (n_s,), points (n, n_s, 3), frames table.

    Raises ``InputError`` when the take has no simulator truth beside it.
    """
    folder = Path(path).parent
    tf, tb = folder / "truth_frames.parquet", folder / "truth.parquet"
    if not (tf.exists() and tb.exists()):
        raise InputError(f"{path}: the hybrid model is trained on takes made by `phshape "
                         f"simulate` (truth.parquet and truth_frames.parquet beside the take).")
    frames = pd.read_parquet(tf)
    back = pd.read_parquet(tb, columns=["frame", "s", "x", "y", "z"])
    need = {"frame", "L1", "L2", "L3", "l1", "l2", "l3", "tip_x", "tip_y", "tip_z", "tip_qx",
            "tip_qy", "tip_qz", "tip_qw", "junction_x", "junction_y", "junction_z"}
    if not need <= set(frames.columns):
        raise InputError(f"{tf}: missing columns {sorted(need - set(frames.columns))}.")
    if "converged" in frames.columns:
        frames = frames[frames["converged"].to_numpy(bool)]
    back = back[back["frame"].isin(frames["frame"])].sort_values(["frame", "s"])
    counts = back.groupby("frame").size()
    if counts.nunique() != 1 or len(counts) != len(frames):
        raise InputError(f"{tb}: every frame must have the same backbone samples.")
    n_s = int(counts.iloc[0])
    frames = frames.set_index("frame").loc[counts.index].reset_index()
    pts = back[["x", "y", "z"]].to_numpy(float).reshape(len(frames), n_s, 3)
    s = back["s"].to_numpy(float)[:n_s]
    return s, pts, frames


#: Truth-table columns of the simulator's inputs: p1..p6 (CBHA tubes, bar) or p{k}_{a} / T{k}_{a}
#: (tube pressures / tendon tensions of actuator a of section k).
_INPUT_COLUMN = re.compile(r"p\d+|[pT]\d+_\d+")


def input_groups(frames: pd.DataFrame, actuator: str = "tube") -> dict[str, np.ndarray] | None:
    """Group labels for the validation split of each network: postures with the same inputs
    acting on that network's part of the arm share a label (:func:`group_split_indices`).

    Section 1's networks are grouped by section 1's tube pressures (a tendon arm: by every
    tension, as section 2's tendons pull on section 1 too), section 2's by section 2's, the
    junction network by all inputs. None when the truth table has no input columns.
    """
    cols = [c for c in frames.columns if _INPUT_COLUMN.fullmatch(str(c))]
    if len(cols) != 6:
        return None
    x = frames[cols].to_numpy(float)

    def label(a):
        return np.unique(np.round(a, 9), axis=0, return_inverse=True)[1].ravel()
    first = x if actuator == "tendon" else x[:, :3]
    return {"junction": label(x), "ik_section1": label(first), "fk_section1": label(first),
            "ik_section2": label(x[:, 3:]), "fk_section2": label(x[:, 3:])}


def _blocks(params):
    """(n, m, 3) module parameters -> (n, 3 m) network targets: Z block, theta block, psi block."""
    return np.concatenate([params[..., 0], params[..., 1], params[..., 2]], axis=1)


def train_hybrid(takes, config, out, *, modules=(8, 8), hidden=None, seed: int = 0,
                 max_epochs: int = 300, overwrite: bool = False,
                 progress: Progress = no_progress, run: Run | None = None) -> RunResult:
    """Fit the module parameters to the true backbones and train the five networks.

    Parameters
    ----------
    takes : list of str or Path
        Simulated takes (folders or take files with the simulator truth beside them).
    config : Path, optional
        Robot config (default: the config.toml beside the first take); every take must have
        the same robot geometry.
    out : Path
        Model folder.
    modules : (int, int)
        Vertebra modules per section (default 8 + 8: 16 modules, thesis §4.2.1).
    hidden : tuple of int, optional
        Hidden-layer sizes of every network; default None: chosen per network by validation
        error among :data:`HIDDEN_SEARCH` (one hidden layer; table in the report and
        ``hidden_search.csv``).
    seed, max_epochs : int
        Split / initial-weight seed and LM epoch limit of :func:`phshape.learn.nn.fit`.
    run : Run, optional
        The command's run (its output folder and warnings; a new one by default).

    Returns
    -------
    RunResult
    """
    run = run if run is not None else Run("train-hybrid")
    t0 = time.perf_counter()
    paths = resolve_takes(takes)
    names = take_names(paths)
    cfg = load_config_for(config, paths[0])
    robot = as_robot(cfg.robot)
    lay = vertebra_layout(robot, modules)
    m1, m2 = lay.modules
    parts = {k: [] for k in ("tip", "junction", "params", "total", "section1")}
    tables = []
    for i, pth in enumerate(paths):
        c = load_config_for(config, pth)
        g = as_robot(c.robot)
        if g != robot:
            raise InputError(f"{pth}: robot geometry differs from {paths[0]}'s; train one model "
                             "per robot.")
        s, pts, frames = read_truth(pth)
        quat = frames[["tip_qx", "tip_qy", "tip_qz", "tip_qw"]].to_numpy(float)
        tangent = Rotation.from_quat(quat).as_matrix()[:, :, 2]
        parts["params"].append(fit_modules(s, pts, tangent, lay))
        parts["tip"].append(frames[["tip_x", "tip_y", "tip_z"]].to_numpy(float))
        parts["junction"].append(frames[["junction_x", "junction_y", "junction_z"]].to_numpy(float))
        parts["total"].append(frames[["L1", "L2", "L3"]].to_numpy(float))
        parts["section1"].append(frames[["l1", "l2", "l3"]].to_numpy(float))
        tables.append(frames)
        progress("truth", i + 1, len(paths))
    data = {k: np.concatenate(v) for k, v in parts.items()}
    groups = input_groups(pd.concat(tables, ignore_index=True), str(cfg.robot.actuator))
    n = data["tip"].shape[0]
    if n < 20:
        raise InputError(f"only {n} training frames; the hybrid model needs at least 20.")
    params = data["params"]
    f1 = chain_frames(params[:, :m1])[:, -1]
    tip_rel = np.einsum("nji,nj->ni", f1[:, :3, :3], data["tip"] - f1[:, :3, 3])
    chain_total, chain_sec1 = tube_lengths_from_modules(params, lay)
    sets = {
        "junction": (data["tip"], data["junction"]),
        "ik_section1": (data["junction"], _blocks(params[:, :m1])),
        "ik_section2": (tip_rel, _blocks(params[:, m1:])),
        "fk_section1": (data["section1"], _blocks(params[:, :m1])),
        "fk_section2": (data["total"] - data["section1"], _blocks(params[:, m1:])),
    }
    nets, fits, search = {}, {}, []
    sizes = [tuple(hidden)] if hidden is not None else [(h,) for h in HIDDEN_SEARCH]
    progress(FIT_STAGE, 0, len(sets) * len(sizes))
    for key, (x, y) in sets.items():
        best = None
        split = None if groups is None else group_split_indices(groups[key], seed=seed)
        for size in sizes:
            r = fit(x, y, hidden=size, seed=seed, max_epochs=max_epochs, split=split)
            progress(FIT_STAGE, len(search) + 1, len(sets) * len(sizes))
            val = r.mse["val"]
            search.append({"network": key, "hidden": ",".join(map(str, size)),
                           "mse_train": r.mse["train"], "mse_val": val, "mse_test": r.mse["test"]})
            if best is None or (np.isfinite(val) and val < best.mse["val"]):
                best = r
        nets[key], fits[key] = best.model, best.summary()
        for row in search[-len(sizes):]:
            row["chosen"] = row["hidden"] == ",".join(map(str, best.model.hidden))
    chain_err_l = np.abs(np.concatenate([chain_total - data["total"],
                                         chain_sec1 - data["section1"]], axis=1))
    training = {
        "takes": [str(p) for p in paths], "n_frames": int(n), "seed": int(seed),
        "split": "random" if groups is None else "by input (simulator inputs of each network's "
                                                 "section held out whole)",
        "hidden": None if hidden is None else list(hidden),
        "hidden_search": None if hidden is not None else list(HIDDEN_SEARCH),
        "modules_per_section": [m1, m2],
        "networks": fits,
        "chain_fit": {"mean_abs_length_error_mm": float(chain_err_l.mean()),
                      "max_abs_length_error_mm": float(chain_err_l.max())},
    }
    model = HybridModel(
        robot={"section_lengths_mm": list(robot.section_lengths),
               "tube_radius_mm": [robot.radius_base, robot.radius_tip],
               "tube_angles_deg": np.rad2deg(robot.angles).tolist()},
        modules=(m1, m2), networks=nets, training=training)
    # whole-model errors on the training frames (in-sample)
    z = np.zeros((n, 3))
    e3 = np.tile([0.0, 0.0, 1.0], (n, 1))
    ik = hybrid_ik(z, e3, data["tip"], robot, model=model)
    fk = hybrid_fk(data["total"], data["section1"], robot, model=model)
    ik_err = np.abs(np.concatenate([ik.total - data["total"], ik.section1 - data["section1"]], 1))
    fk_err = np.linalg.norm(fk.tip - data["tip"], axis=1)
    training["in_sample"] = {"ik_mean_abs_length_error_mm": float(ik_err.mean()),
                             "ik_max_abs_length_error_mm": float(ik_err.max()),
                             "fk_mean_tip_error_mm": float(fk_err.mean()),
                             "fk_max_tip_error_mm": float(fk_err.max())}
    out = Path(out)
    with run.folder(out, overwrite) as tmp:
        save_hybrid(model, tmp / MODEL_FILE)
        rows = [{"network": k, "inputs": v[0].shape[1], "outputs": v[1].shape[1],
                 "mse_train": fits[k]["mse"]["train"], "mse_val": fits[k]["mse"]["val"],
                 "mse_test": fits[k]["mse"]["test"], "epochs": fits[k]["n_epochs"],
                 "stop_reason": fits[k]["stop_reason"]} for k, v in sets.items()]
        write_table({k: [r[k] for r in rows] for k in rows[0]}, csv=tmp / "training.csv")
        headline = (f"hybrid model on {n} frames ({m1}+{m2} modules): in-sample IK mean |length "
                    f"error| {ik_err.mean():.2f} mm, FK mean tip error {fk_err.mean():.2f} mm.")
        rep = Report("phshape train-hybrid")
        rep.paragraph(f"**{headline}**")
        rep.paragraph(
            f"Takes: {', '.join(names)}. The arm is a chain of {m1}+{m2} 3UPS-1UP vertebra modules "
            "(Lakhal 2016, thesis §2.4.3, eqs. 2.9-2.10); the module parameters were fitted to "
            "the simulator's true backbones, and the networks trained on them (docs/hybrid.md). "
            "The chain itself (fitted modules, leg lengths summed) reproduces the true tube "
            f"lengths to {chain_err_l.mean():.3f} mm mean, {chain_err_l.max():.3f} mm max.")
        rep.table(["network", "in", "out", "MSE train", "MSE val", "MSE test", "epochs", "stop"],
                  [[r["network"], r["inputs"], r["outputs"], r["mse_train"], r["mse_val"],
                    r["mse_test"], r["epochs"], r["stop_reason"]] for r in rows],
                  digits=[0, 0, 0, 5, 5, 5, 0, 0])
        if hidden is None:
            write_table({k: [r[k] for r in search] for k in search[0]},
                        csv=tmp / "hidden_search.csv")
            rep.heading("Hidden-layer size chosen by validation error")
            rep.paragraph(
                f"Each network was trained with {', '.join(map(str, HIDDEN_SEARCH))} hidden "
                "neurons; the size with the lowest MSE on the validation postures (15 %, held "
                "out from training) is kept; the test postures (15 %) were used by neither "
                "choice nor training (hidden_search.csv). Pass --hidden N to fix the size. "
                + ("The split is by input: postures sharing the simulator inputs of a "
                   "network's section are held out together, so the validation and test "
                   "postures are inputs the network has not seen (docs/hybrid.md)."
                   if groups is not None else "The split is random (the truth tables have no "
                   "input columns)."))
            rep.table(["network", "hidden", "MSE train", "MSE val", "MSE test", "chosen"],
                      [[r["network"], r["hidden"], r["mse_train"], r["mse_val"], r["mse_test"],
                        "yes" if r["chosen"] else ""] for r in search],
                      digits=[0, 0, 5, 5, 5, 0])
        rep.paragraph("Use it with `phshape ik --methods hybrid --hybrid-model "
                      f"{out / MODEL_FILE}` (and the same for `phshape fk`).")
        # the manifest first: the report's provenance block is read from it
        write_json(tmp / "manifest.json", make_manifest(
            "train-hybrid", cfg, paths, {"total": int(n)}, {"total": time.perf_counter() - t0},
            {"modules": [m1, m2], "hidden": None if hidden is None else list(hidden),
             "hidden_search": list(HIDDEN_SEARCH) if hidden is None else None, "seed": seed,
             "max_epochs": max_epochs}, warnings=run.current_warnings()))
        rep.provenance_file(tmp / "manifest.json")
        rep.warnings(run.report_notes())
        atomic_write_text(tmp / "report.md", rep.to_markdown())
        atomic_write_text(tmp / "report.html", rep.to_html())
    return RunResult(out=out, takes=[{"name": nm, "total": None, "headline": headline}
                                     for nm in names], headline=headline)

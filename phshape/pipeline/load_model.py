"""``phshape load-model`` and the ``--load-model`` part of ``phshape reconstruct`` (thesis 4.3).

Training (:func:`train_load_model`)
    Takes of the same inputs at several payload masses -> training pairs (free-load tip pose of
    frame f in the 0 g take, mass M) -> (tip pose of frame f in the M take), paired by frame
    number (:func:`phshape.learn.load_model.pair_by_frame`); a 70/15/15 random split, Levenberg-Marquardt
    with validation early stopping (:func:`phshape.learn.nn.fit`); ``load_model.json`` and a fit report.

    The mass of a take is, in this order: the ``masses`` argument (CLI ``--masses``, one per take
    in the order given); ``[take] mass_g`` of the ``config.toml`` beside the take (what ``phshape
    simulate --mass-g`` writes); ``[take] mass_g`` of ``--config``. Each mass may appear once and
    one take must carry 0 g.

Applying (:func:`apply_load`, :func:`load_outputs`, :func:`load_report`)
    Used by :mod:`phshape.pipeline.reconstruct`: the take's tip pose is the free-load pose; the
    model predicts the loaded pose for ``mass_g`` and the curves are built from the base pose and
    that predicted tip pose. With a loaded comparison take (same inputs, frames matched by
    number) the report compares the shapes from the predicted and the tracked poses (thesis
    Fig. 4.13): tip error (mm, deg) and the marker distances of both shapes to the loaded take's
    tracked levels.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from phshape.errors import InputError, ModelFileError
from phshape.io.models import read_json, write_json_atomic
from phshape.io.outputs import atomic_write_text, file_sha256, write_json, write_table
from phshape.io.report import Report
from phshape.io.truth import read_parquet_metadata
from phshape.learn.load_model import (
    INPUT_NAMES,
    LoadModel,
    Pairs,
    TipPoses,
    check_config,
    config_signature,
    features,
    pair_by_frame,
    pose_errors,
)
from phshape.learn.nn import FitResult
from phshape.learn.sizing import (
    LOAD_MODEL_CANDIDATES,
    SizeSearch,
    StepTally,
    fit_sized,
    learning_curve,
)
from phshape.pipeline.common import (
    Progress,
    Run,
    RunResult,
    TakeData,
    build_curves,
    level_distances,
    load_config_as_given,
    load_config_for,
    load_take,
    make_manifest,
    no_progress,
    note_warning,
    resolve_takes,
    sample_backbones,
    take_names,
)
from phshape.pipeline.sizing import FIT_STAGE, sizing_report, write_sizing
from phshape.plot import FigureOptions
from phshape.plot import load as pload
from phshape.take.metrics import posture_means

log = logging.getLogger(__name__)

SETS = ("train", "val", "test")
#: The thesis's hidden sizes (section 4.3), always in the learning curve for comparison.
THESIS_HIDDEN = (11, 11)


# ---------------------------------------------------------------------------------------------
# Masses and takes
# ---------------------------------------------------------------------------------------------
def declared_mass(path: Path, cfg) -> float | None:
    """``[take] mass_g`` of the config.toml beside ``path``, else of ``cfg``; None if neither."""
    local = Path(path).parent / "config.toml"
    if local.exists():
        lc = cfg if getattr(cfg, "path", None) and Path(cfg.path).resolve() == local.resolve() \
            else load_config_as_given(local)
        if lc.take.mass_g is not None:
            return float(lc.take.mass_g)
    return None if cfg.take.mass_g is None else float(cfg.take.mass_g)


def read_tip_poses(path: Path, name: str, config, mass_g: float | None = None):
    """Read a take; returns ``(TipPoses, TakeData, cfg)``. ``mass_g`` overrides the config's."""
    cfg = load_config_for(config, path)
    mass = mass_g if mass_g is not None else declared_mass(path, cfg)
    if mass is None:
        raise InputError(
            f"{path}: no payload mass: set `[take] mass_g` in its config.toml (or --config), or "
            f"give --masses (one per take)."
        )
    take = load_take(path, cfg, name)
    p = take.poses
    tp = TipPoses(name=name, mass_g=float(mass), frame=np.asarray(p.frame), tip=p.tip,
                  tip_tangent=p.tip_tangent, valid=np.asarray(p.valid, dtype=bool),
                  sha256=file_sha256(path), path=str(path))
    return tp, take, cfg


# ---------------------------------------------------------------------------------------------
# Training
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LoadModelOptions:
    """Options of :func:`train_load_model` (CLI flags of ``phshape load-model``)."""

    hidden: tuple | None = (11, 11)       # thesis: two hidden layers of 11; None: by validation
    seed: int = 0
    holdout_masses: tuple = ()
    masses: tuple | None = None           # one per take, overrides the configs
    max_epochs: int = 1000                # MATLAB trainlm default
    n_init: int = 1
    learning: bool = True                 # learning curve against the number of pairs


def _summ(v: np.ndarray) -> tuple[float, float, float, float]:
    v = np.asarray(v, dtype=float)
    v = v[np.isfinite(v)]
    if not v.size:
        return (np.nan,) * 4
    return float(v.mean()), float(np.median(v)), float(np.sqrt(np.mean(v**2))), float(v.max())


def evaluate(model: LoadModel, pairs: Pairs) -> dict:
    """Errors of the model and of the free-load baseline on some pairs (per-pair arrays)."""
    pt, pd_ = model.predict_features(pairs.X)
    ep, ea = pose_errors(pt, pd_, pairs.Y[:, :3], pairs.Y[:, 3:])
    bp, ba = pose_errors(pairs.X[:, :3], pairs.X[:, 3:6], pairs.Y[:, :3], pairs.Y[:, 3:])
    return {"pred_tip": pt, "pred_dir": pd_, "pos_mm": ep, "dir_deg": np.degrees(ea),
            "base_pos_mm": bp, "base_dir_deg": np.degrees(ba)}


def _error_row(label: str, mass, ev: dict, idx) -> dict:
    m_mean, m_med, m_rms, m_max = _summ(ev["pos_mm"][idx])
    b_mean, _, b_rms, b_max = _summ(ev["base_pos_mm"][idx])
    a_mean, _, _, a_max = _summ(ev["dir_deg"][idx])
    ba_mean, _, _, _ = _summ(ev["base_dir_deg"][idx])
    return {"set": label, "mass_g": mass, "n": int(np.sum(np.isfinite(ev["pos_mm"][idx]))),
            "tip_mean_mm": m_mean, "tip_median_mm": m_med, "tip_rms_mm": m_rms,
            "tip_max_mm": m_max, "dir_mean_deg": a_mean, "dir_max_deg": a_max,
            "baseline_tip_mean_mm": b_mean, "baseline_tip_rms_mm": b_rms,
            "baseline_tip_max_mm": b_max, "baseline_dir_mean_deg": ba_mean}


@dataclass(frozen=True, eq=False)
class MassTakes:
    """The takes of a load-model fit, one per mass, validated (:func:`read_mass_takes`)."""

    paths: list
    takes: list            # TipPoses, in the order given
    cfgs: list
    by_mass: dict          # mass (g) -> TipPoses
    signature: dict        # config_signature shared by every take
    holdout: tuple         # held-out masses (g), sorted

    @property
    def free(self) -> TipPoses:
        """The 0 g take (the model's inputs)."""
        return self.by_mass[0.0]

    @property
    def ordered(self) -> list:
        """The takes sorted by mass."""
        return [self.by_mass[m] for m in sorted(self.by_mass)]


def _check_masses(tps: list, holdout: tuple) -> dict:
    by_mass: dict = {}
    for tp in tps:
        if tp.mass_g in by_mass:
            raise InputError(f"takes {by_mass[tp.mass_g].name} and {tp.name} both carry "
                             f"{tp.mass_g:g} g; give each mass once.")
        by_mass[tp.mass_g] = tp
    if 0.0 not in by_mass:
        raise InputError(
            "no free-load take: none of the takes carries 0 g ("
            + ", ".join(f"{t.name}: {t.mass_g:g} g" for t in tps)
            + "). The inputs of the load model are the 0 g poses (thesis eq. 4.7)."
        )
    for m in holdout:
        if m == 0.0:
            raise InputError("--holdout-mass 0: the 0 g take is the model's input and cannot be "
                             "held out.")
        if m not in by_mass:
            raise InputError(f"--holdout-mass {m:g}: no take carries {m:g} g (masses: "
                             + ", ".join(f"{k:g}" for k in sorted(by_mass)) + ").")
    return by_mass


def read_mass_takes(takes, config, opts: LoadModelOptions,
                    progress: Progress = no_progress) -> MassTakes:
    """Read and check the takes of a load-model fit (one per mass, one at 0 g, one geometry)."""
    paths = resolve_takes(takes)
    names = take_names(paths)
    if opts.masses is not None and len(opts.masses) != len(paths):
        raise InputError(f"--masses gives {len(opts.masses)} mass(es) for {len(paths)} take(s); "
                         f"give one per take, in the order of the takes.")
    if len(paths) < 2:
        raise InputError("the load model needs at least two takes: the free-load (0 g) take and "
                         "one or more takes of the same inputs under a payload.")
    tps, cfgs = [], []
    for i, (pth, nm) in enumerate(zip(paths, names, strict=True)):
        tp, _, cfg = read_tip_poses(pth, nm, config,
                                    None if opts.masses is None else float(opts.masses[i]))
        tps.append(tp)
        cfgs.append(cfg)
        progress("read", i + 1, len(paths))
    holdout = tuple(sorted(float(m) for m in opts.holdout_masses))
    by_mass = _check_masses(tps, holdout)
    sig = config_signature(cfgs[0])
    for tp, cfg in zip(tps[1:], cfgs[1:], strict=True):
        if config_signature(cfg) != sig:
            raise InputError(f"take {tp.name}: its config describes other robot/base/tip "
                             f"geometry than the first take's; read every take with one config "
                             f"(--config).")
    return MassTakes(paths, tps, cfgs, by_mass, sig, holdout)


@dataclass(frozen=True, eq=False)
class LoadFit:
    """A fitted load model and what the report and files need (:func:`fit_load_model`)."""

    model: LoadModel
    result: FitResult
    search: SizeSearch | None
    pairs: Pairs
    fit_pairs: Pairs
    holdout_pairs: Pairs
    fit_masses: list
    set_of: np.ndarray     # "train" / "val" / "test" per fit pair
    rows: list             # error rows (see _error_row)
    ev: dict
    ev_holdout: dict | None


def fit_load_model(mt: MassTakes, opts: LoadModelOptions, on_step=None) -> LoadFit:
    """Pair the takes by frame, fit the network (size fixed or chosen), evaluate every set.

    ``on_step(done, total)``: networks trained out of the size search's (observes only)."""
    pairs = pair_by_frame(mt.free, mt.ordered)
    is_hold = np.isin(pairs.mass_g, mt.holdout)
    fitp, holdp = pairs.subset(~is_hold), pairs.subset(is_hold)
    fit_masses = sorted(set(fitp.mass_g.tolist()))
    if len(fit_masses) < 2:
        raise InputError("after the held-out masses, the fit needs at least two masses (the 0 g "
                         "take and one loaded take).")
    res, search = fit_sized(
        fitp.X, fitp.Y, opts.hidden, candidates=LOAD_MODEL_CANDIDATES, grow=0, seed=opts.seed,
        max_epochs=opts.max_epochs, n_init=opts.n_init,
        metadata={"inputs": list(INPUT_NAMES), "thesis": "section 4.3, Fig. 4.10"},
        on_step=on_step)
    set_of = np.empty(len(fitp), dtype=object)
    for name, idx in zip(SETS, res.split, strict=True):
        set_of[idx] = name
    takes_info = [{"name": tp.name, "path": tp.path, "sha256": tp.sha256, "mass_g": tp.mass_g,
                   "frames": int(tp.frame.size), "pairs": int(np.sum(pairs.mass_g == tp.mass_g))}
                  for tp in mt.ordered]
    lo = fitp.X[res.split[0]].min(axis=0)
    hi = fitp.X[res.split[0]].max(axis=0)
    model = LoadModel(network=res.model, masses_g=tuple(fit_masses), holdout_masses_g=mt.holdout,
                      takes=tuple(takes_info), config=mt.signature,
                      input_range={"min": tuple(lo.tolist()), "max": tuple(hi.tolist())})
    ev = evaluate(model, fitp)
    evh = evaluate(model, holdp) if len(holdp) else None
    rows = [_error_row(s, "all", ev, set_of == s) for s in SETS]
    for m in fit_masses:
        rows.append(_error_row("test", m, ev, (set_of == "test") & (fitp.mass_g == m)))
    for m in mt.holdout:
        rows.append(_error_row("holdout", m, evh, holdp.mass_g == m))
    summary = res.summary()
    summary["errors"] = [{k: (None if isinstance(v, float) and not np.isfinite(v) else v)
                          for k, v in r.items()} for r in rows]
    summary["seed"] = int(opts.seed)
    if search is not None:
        summary["size_search"] = search.to_dict()
    model = replace(model, fit=summary)
    return LoadFit(model, res, search, pairs, fitp, holdp, fit_masses, set_of, rows, ev, evh)


#: Fewer distinct masses than this in the fit (the 0 g take included) leave the network no
#: evidence of how the loaded pose varies between them.
MIN_FIT_MASSES = 3


def fit_warnings(fit_masses, rows) -> list[str]:
    """What makes a fitted load model unfit for masses it was not trained on (one line each).

    ``fit_masses``: the masses of the fit (g); ``rows``: the error rows (:func:`_error_row`). With
    two masses (0 g and one load) the mass input takes two values, so any function of it between
    them fits: on simulated 250 mm and 550 mm arms fitted at 0 and 300 g, the held-out 150 g was
    28.2 and 21.4 mm off, against 14.8 and 13.8 mm for the free-load pose used unchanged. A
    held-out mass whose error is not below that trivial baseline is named as well.
    """
    out = []
    if len(fit_masses) < MIN_FIT_MASSES:
        out.append(f"the load model is fitted on {len(fit_masses)} masses only "
                   f"({', '.join(f'{m:g}' for m in fit_masses)} g): it has no evidence of how the "
                   "loaded pose varies between them; record at least "
                   f"{MIN_FIT_MASSES} masses, one between the others.")
    for r in rows:
        if r["set"] == "holdout" and not r["tip_mean_mm"] < r["baseline_tip_mean_mm"]:
            out.append(f"held-out {r['mass_g']:g} g: the model's mean tip error "
                       f"{r['tip_mean_mm']:.2f} mm is not below the {r['baseline_tip_mean_mm']:.2f}"
                       " mm of the free-load pose used unchanged: the model does not carry over "
                       "to this mass.")
    return out


def _learning_curves(lf: LoadFit, opts: LoadModelOptions, tally: StepTally | None = None) -> list:
    """Learning curves of the fitted size, and of the thesis's 11-11 if that is other (their
    refits counted by ``tally``)."""
    tally = tally or StepTally(None)
    known = dict(lf.search.fits) if lf.search is not None else {}
    known[tuple(lf.model.network.hidden)] = lf.result
    sizes = [tuple(lf.model.network.hidden)]
    if THESIS_HIDDEN not in sizes:
        sizes.append(THESIS_HIDDEN)
    return [learning_curve(lf.fit_pairs.X, lf.fit_pairs.Y, h, seed=opts.seed, full=known.get(h),
                           max_epochs=opts.max_epochs, n_init=opts.n_init,
                           on_step=tally.sub()) for h in sizes]


def write_load_model(path, model: LoadModel) -> None:
    """Write ``load_model.json`` atomically (temporary sibling file + rename)."""
    write_json_atomic(path, model.to_dict())


def _figures(figs: Path, lf: LoadFit, figures: FigureOptions) -> dict:
    res, fitp, holdp, ev = lf.result, lf.fit_pairs, lf.holdout_pairs, lf.ev
    te = lf.set_of == "test"
    fig_paths = {
        "learning": pload.learning_curve(figs / "learning_curve.png", res.learning_curve,
                                         res.best_epoch, res.stop_reason, options=figures),
        "pvt": pload.predicted_vs_tracked(
            figs / "predicted_vs_tracked.png", fitp.X[te, :3], fitp.Y[te, :3],
            ev["pred_tip"][te], fitp.mass_g[te], "test set", options=figures),
        "by_mass": pload.error_by_mass(figs / "error_by_mass.png", lf.rows, options=figures),
    }
    if lf.ev_holdout is not None:
        fig_paths["pvt_hold"] = pload.predicted_vs_tracked(
            figs / "predicted_vs_tracked_holdout.png", holdp.X[:, :3], holdp.Y[:, :3],
            lf.ev_holdout["pred_tip"], holdp.mass_g,
            "held-out mass " + ", ".join(f"{m:g} g" for m in lf.model.holdout_masses_g),
            options=figures)
    return fig_paths


def _headline(opts: LoadModelOptions, lf: LoadFit) -> str:
    test_row = lf.rows[2]
    hidden = lf.model.network.hidden
    how = "" if lf.search is None else " (chosen by validation)"
    head = (f"load model {hidden}{how} on {len(lf.fit_pairs)} pairs "
            f"({', '.join(f'{m:g}' for m in lf.fit_masses)} g): "
            f"test tip error {test_row['tip_mean_mm']:.2f} mm (free-load pose "
            f"{test_row['baseline_tip_mean_mm']:.2f} mm)")
    for r in lf.rows:
        if r["set"] == "holdout":
            head += (f"; held-out {r['mass_g']:g} g: {r['tip_mean_mm']:.2f} mm (free-load pose "
                     f"{r['baseline_tip_mean_mm']:.2f} mm)")
    return head


def train_load_model(takes, config, out: Path, opts: LoadModelOptions = LoadModelOptions(), *,
                     overwrite: bool = False, progress: Progress = no_progress,
                     figures: FigureOptions | None = None, run: Run | None = None) -> RunResult:
    """Fit the load model of thesis Fig. 4.10 on takes of the same inputs at several masses.

    Parameters
    ----------
    takes : sequence of path-like
        Take files/folders/globs (:func:`phshape.pipeline.common.resolve_takes`), one per mass, one at
        0 g (the free-load take whose poses are the inputs).
    config : path-like or None
        Config used to read every take (default: the config.toml beside each take).
    out : Path
        Model folder: ``load_model.json``, ``pairs.parquet``, ``errors.csv``,
        ``learning_curve.csv``, ``figures/``, ``report.md``, ``report.html``, ``manifest.json``.
    opts : LoadModelOptions
    figures : FigureOptions, optional
        Formats and dpi of the figures (``--figure-format``, ``--dpi``; default PNG at 200 dpi).
    run : Run, optional
        The command's run (its output folder and warnings; a new one by default).

    Returns
    -------
    RunResult
        ``counts`` holds the pair counts and the headline errors.
    """
    run = run if run is not None else Run("load-model")
    t0 = time.perf_counter()
    mt = read_mass_takes(takes, config, opts, progress)
    t_read = time.perf_counter() - t0
    tally = StepTally(lambda done, total: progress(FIT_STAGE, done, total))
    lf = fit_load_model(mt, opts, tally.sub())
    t_fit = time.perf_counter() - t0 - t_read
    curves = _learning_curves(lf, opts, tally) if opts.learning else []
    for w in fit_warnings(lf.fit_masses, lf.rows):
        note_warning(w)

    out = Path(out)
    with run.folder(out, overwrite) as tmp:
        write_load_model(tmp / "load_model.json", lf.model)
        _write_pairs(tmp / "pairs.parquet", lf.fit_pairs, lf.set_of, lf.ev, lf.holdout_pairs,
                     lf.ev_holdout, mt.ordered)
        write_table({k: [r[k] for r in lf.rows] for k in lf.rows[0]}, csv=tmp / "errors.csv")
        lc = lf.result.learning_curve
        write_table({"epoch": np.arange(len(lc)), "train_mse": lc[:, 0], "val_mse": lc[:, 1]},
                    csv=tmp / "learning_curve.csv")
        figures = figures or FigureOptions()
        fig_paths = _figures(tmp / "figures", lf, figures)
        sizing = write_sizing(tmp, "load model", {} if lf.search is None
                              else {"load model": lf.search}, curves,
                              "load model: held-out (validation) error vs training pairs",
                              figures=figures)
        t_total = time.perf_counter() - t0
        counts = {"pairs": len(lf.pairs), "fit_pairs": len(lf.fit_pairs),
                  "holdout_pairs": len(lf.holdout_pairs), "dropped_frames": lf.pairs.dropped,
                  "sets": {s: int(np.sum(lf.set_of == s)) for s in SETS}}
        manifest = make_manifest("load-model", mt.cfgs[0], mt.paths, counts,
                                 {"read": t_read, "fit": t_fit, "total": t_total},
                                 {"hidden": "validation" if opts.hidden is None
                                  else list(opts.hidden),
                                  "seed": opts.seed,
                                  "holdout_masses_g": list(mt.holdout),
                                  "max_epochs": opts.max_epochs, "n_init": opts.n_init,
                                  "masses_g": {t.name: t.mass_g for t in mt.takes}},
                                 warnings=run.current_warnings())
        write_json(tmp / "manifest.json", manifest)
        _write_fit_report(tmp, lf.model, lf.result, lf.rows, fig_paths, counts, mt.free,
                          mt.ordered, t_total, sizing, run)
    return RunResult(out=out, counts={"rows": lf.rows, **counts}, headline=_headline(opts, lf))


def _write_pairs(path, fitp, set_of, ev, holdp, evh, ordered) -> None:
    parts = [(fitp, set_of.astype(str), ev)]
    if evh is not None:
        parts.append((holdp, np.full(len(holdp), "holdout"), evh))
    cols: dict = {k: [] for k in ("frame", "mass_g", "take", "set")}
    names = [t.name for t in ordered]
    for p, s, e in parts:
        cols["frame"].append(p.frame)
        cols["mass_g"].append(p.mass_g)
        cols["take"].append(np.array([names[i] for i in p.take], dtype=object))
        cols["set"].append(s)
        for j, a in enumerate("xyz"):
            cols.setdefault(f"free_tip_{a}", []).append(p.X[:, j])
        for j, a in enumerate("xyz"):
            cols.setdefault(f"free_dir_{a}", []).append(p.X[:, 3 + j])
        for j, a in enumerate("xyz"):
            cols.setdefault(f"tracked_tip_{a}", []).append(p.Y[:, j])
        for j, a in enumerate("xyz"):
            cols.setdefault(f"tracked_dir_{a}", []).append(p.Y[:, 3 + j])
        for j, a in enumerate("xyz"):
            cols.setdefault(f"pred_tip_{a}", []).append(e["pred_tip"][:, j])
        for j, a in enumerate("xyz"):
            cols.setdefault(f"pred_dir_{a}", []).append(e["pred_dir"][:, j])
        for k in ("pos_mm", "dir_deg", "base_pos_mm", "base_dir_deg"):
            cols.setdefault({"pos_mm": "tip_error_mm", "dir_deg": "dir_error_deg",
                             "base_pos_mm": "baseline_tip_error_mm",
                             "base_dir_deg": "baseline_dir_error_deg"}[k], []).append(e[k])
    write_table({k: np.concatenate(v) for k, v in cols.items()}, parquet=path)


def noise_note(takes) -> str:
    """The report's statement of the noise assumptions, from the takes' simulator metadata.

    A take made by ``phshape simulate`` has ``truth_frames.parquet`` beside it with its seeds and
    marker noise; takes that share a noise seed share one noise realisation, so the free-load and
    loaded poses' noise cancels in the pairs and errors can fall below the marker noise.
    """
    metas = []
    for t in takes:
        truth = Path(t["path"]).parent / "truth_frames.parquet"
        metas.append(read_parquet_metadata(truth) if truth.exists() else {})
    if not all(metas):
        return ("Noise: the takes are (at least partly) real recordings; their tracking noise is "
                "in the errors above, whatever it is. No noise model is assumed.")
    seeds = [m.get("noise_seed", m.get("seed")) for m in metas]
    noise = sorted({float(m.get("noise_mm", float("nan"))) for m in metas})
    pot = sorted({float((m.get("simulator") or {}).get("potentiometer_noise_mm", 0.2))
                  for m in metas})
    text = (f"Noise (simulated takes): i.i.d. Gaussian marker noise of "
            f"{', '.join(f'{v:g}' for v in noise)} mm per axis on every marker (the rigid bodies "
            f"are fitted to their noisy plate markers, as Motive does), "
            f"{100 * float(metas[0].get('occlusion', 0)):g} % of marker samples occluded, "
            f"potentiometer noise {', '.join(f'{v:g}' for v in pot)} mm (not used here). ")
    if len(set(seeds)) == len(seeds):
        return text + ("Every take has its own noise realisation (noise seeds "
                       f"{', '.join(map(str, seeds))}; same pressure inputs), so a pair's free-load "
                       "and loaded poses carry independent noise and the errors cannot fall below "
                       "the tracking noise.")
    return text + ("Some takes share one noise realisation (the same noise seed), so the noise of "
                   "the free-load and loaded tip poses is correlated and errors can fall below the "
                   "marker noise; on real recordings expect at least the tracking noise.")


def _write_fit_report(out, model, res, rows, figs, counts, free, ordered, seconds,
                      sizing, run: Run) -> None:
    rep = Report("phshape load-model: loaded tip pose from the free-load pose and the mass")
    hidden = ", ".join(str(h) for h in model.network.hidden)
    rep.paragraph(
        f"Feed-forward network (thesis section 4.3, eq. 4.7, Fig. 4.10): inputs the free-load tip "
        f"position P_fl (mm), direction d_fl and the mass m (g); outputs the loaded tip position "
        f"P_f and direction d_f (renormalised). Hidden layers ({hidden}), tanh, linear output, "
        f"mapminmax scaling; Levenberg-Marquardt (`trainlm`) with validation early stopping "
        f"(the thesis used gradient descent with momentum on 98,304 samples). "
        f"{counts['fit_pairs']} pairs fitted, random split 70/15/15 "
        f"(train {counts['sets']['train']}, validation {counts['sets']['val']}, test "
        f"{counts['sets']['test']}), seed {model.fit.get('seed')}; stopped by "
        f"`{res.stop_reason}` after {len(res.learning_curve) - 1} epochs, weights of epoch "
        f"{res.best_epoch} kept; {seconds:.1f} s."
    )
    rep.heading("Training takes")
    rep.paragraph(
        f"Pairs: frame f of the free-load take `{free.name}` (0 g) with frame f of each take, "
        f"matched by frame number (same inputs, same frame numbers in every take). Frames where "
        f"either take has no tip pose are left out."
    )
    rep.table(["take", "mass (g)", "frames", "pairs", "frames left out", "use"],
              [[t["name"], t["mass_g"], t["frames"], t["pairs"],
                counts["dropped_frames"].get(t["name"], 0),
                "held out" if t["mass_g"] in model.holdout_masses_g else "fit"]
               for t in model.takes], digits=[0, 0, 0, 0, 0, 0])
    rep.heading("Mean squared error per set")
    mse = res.mse
    rep.table(["set", "MSE (output units)"], [[k, mse[k]] for k in ("train", "val", "test")],
              caption="Mean over samples and the six outputs (mm² for positions, direction "
                      "components unitless; positions dominate).", digits=[0, 5])
    rep.heading("Tip errors: model vs. the free-load pose unchanged")
    hdr = ["set", "mass (g)", "n", "tip mean (mm)", "tip max (mm)", "dir mean (°)",
           "dir max (°)", "free-load tip mean (mm)", "free-load tip max (mm)",
           "free-load dir mean (°)"]
    table_rows = [[r["set"], r["mass_g"], r["n"], r["tip_mean_mm"], r["tip_max_mm"],
                   r["dir_mean_deg"], r["dir_max_deg"], r["baseline_tip_mean_mm"],
                   r["baseline_tip_max_mm"], r["baseline_dir_mean_deg"]] for r in rows]
    rep.table(hdr, table_rows, digits=[0, 0, 0, 2, 2, 2, 2, 2, 2, 2],
              caption="Distances from the tracked loaded tip pose. The baseline is the free-load "
                      "pose used as is (what the free-load model would give).")
    te = rows[2]
    rep.paragraph(
        f"**Test set: {te['tip_mean_mm']:.2f} mm mean tip error ({te['dir_mean_deg']:.2f}°) "
        f"vs. {te['baseline_tip_mean_mm']:.2f} mm ({te['baseline_dir_mean_deg']:.2f}°) with the "
        f"free-load pose.** The test pairs share their frames (inputs) with training pairs at "
        f"other masses; a held-out mass (`--holdout-mass`) is the stricter check."
    )
    for r in rows:
        if r["set"] == "holdout":
            rep.paragraph(
                f"**Held-out {r['mass_g']:g} g (not used in the fit): {r['tip_mean_mm']:.2f} mm "
                f"mean tip error ({r['dir_mean_deg']:.2f}°) vs. {r['baseline_tip_mean_mm']:.2f} "
                f"mm ({r['baseline_dir_mean_deg']:.2f}°) with the free-load pose.**"
            )
    rep.paragraph(noise_note(model.takes))
    rep.heading("Figures")
    rep.figure(figs["learning"], "figures/learning_curve.png",
               "Learning curves (train and validation MSE per epoch; early stopping)")
    rep.figure(figs["pvt"], "figures/predicted_vs_tracked.png",
               "Predicted vs. tracked loaded tip (test set), with the free-load tip")
    if "pvt_hold" in figs:
        rep.figure(figs["pvt_hold"], "figures/predicted_vs_tracked_holdout.png",
                   "Predicted vs. tracked loaded tip for the held-out mass")
    rep.figure(figs["by_mass"], "figures/error_by_mass.png",
               "Mean tip error per mass: model vs. the free-load pose")
    sizing_report(rep, sizing, "`--hidden 11,11`")
    rep.heading("Files")
    rep.bullets([
        "`load_model.json`: the network (weights, scaling), inputs/outputs, training takes "
        "(hashes, masses), per-set MSE and errors, the config geometry it expects (no pickle)",
        "`pairs.parquet`: one row per pair: frame, mass, set, free/tracked/predicted pose, errors",
        "`errors.csv`: the error table above; `learning_curve.csv`: MSE per epoch",
        "`manifest.json`: version, resolved config, input hashes, counts, timings",
        "Use: `phshape reconstruct FREE_TAKE --load-model load_model.json --mass-g M --out DIR`",
    ])
    rep.provenance_file(out / "manifest.json")
    rep.warnings(run.report_notes())
    atomic_write_text(out / "report.md", rep.to_markdown())
    atomic_write_text(out / "report.html", rep.to_html())


# ---------------------------------------------------------------------------------------------
# Applying the model in `phshape reconstruct`
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LoadOptions:
    """``phshape reconstruct --load-model FILE --mass-g M [--compare-take LOADED]``."""

    model: LoadModel
    model_path: Path
    mass_g: float | None = None
    compare_take: Path | None = None


def read_load_model(path) -> LoadModel:
    """Read ``load_model.json`` (ModelFileError with the path if it is corrupt or mismatched)."""
    return LoadModel.from_dict(read_json(path), where=str(path))


@dataclass
class LoadContext:
    """What :func:`apply_load` computed for one take (used for outputs and the report)."""

    options: LoadOptions
    mass_g: float
    frame: np.ndarray
    free_tip: np.ndarray
    free_dir: np.ndarray
    pred_tip: np.ndarray
    pred_dir: np.ndarray
    out_of_range: np.ndarray
    extrapolated_mass: bool
    free_take: TakeData
    tracked: TakeData | None = None      # the loaded take, rows aligned to the free take's
    tracked_name: str = ""
    tracked_mass: float | None = None
    tracked_missing: int = 0
    #: The compared take is one the model was fitted on (same SHA-256, its mass not held out).
    tracked_in_fit: bool = False


def fitted_on(model: LoadModel, sha256: str) -> bool:
    """Whether the take with this SHA-256 is one of the model's fit takes (not a held-out one)."""
    held = set(model.holdout_masses_g)
    return any(t.get("sha256") == sha256 and float(t.get("mass_g", -1.0)) not in held
               for t in model.takes)


def _align(poses, frames: np.ndarray):
    """Rows of ``poses`` matching ``frames`` (index array, -1 where the frame is absent)."""
    f = np.asarray(poses.frame)
    order = np.argsort(f)
    pos = np.searchsorted(f[order], frames)
    pos = np.clip(pos, 0, max(len(f) - 1, 0))
    hit = f[order][pos] == frames if len(f) else np.zeros(frames.shape, dtype=bool)
    return np.where(hit, order[pos], -1)


def _take_rows(take: TakeData, rows: np.ndarray, frames: np.ndarray) -> TakeData:
    """A TakeData with its per-frame arrays re-indexed to ``rows`` (-1 -> missing frame)."""
    p = take.poses
    ok = rows >= 0
    r = np.where(ok, rows, 0)

    def pick(a, fill=np.nan):
        a = np.asarray(a)
        out = a[r].astype(float) if a.dtype.kind == "f" else a[r].copy()
        if a.dtype.kind == "f":
            out[~ok] = fill
        return out

    valid = np.asarray(p.valid, dtype=bool)[r] & ok
    reason = np.where(ok, np.asarray(p.reason, dtype=object)[r], "frame not in the loaded take")
    new = replace(
        p, frame=np.asarray(frames, dtype=np.int64), time=pick(p.time), time_file=pick(p.time_file),
        base=pick(p.base), base_tangent=pick(p.base_tangent), tip=pick(p.tip),
        tip_tangent=pick(p.tip_tangent), tip_x=pick(p.tip_x),
        levels={k: pick(v) for k, v in p.levels.items()},
        level_missing={k: np.where(ok, np.asarray(v, dtype=bool)[r], True)
                       for k, v in p.level_missing.items()},
        valid=valid, reason=reason, world_to_base=pick(p.world_to_base),
        lengths_total=None if p.lengths_total is None else pick(p.lengths_total),
        lengths_section1=(None if getattr(p, "lengths_section1", None) is None
                          else pick(p.lengths_section1)),
    )
    lv = take.level_points[r].astype(float)
    lv[~ok] = np.nan
    return TakeData(take.path, take.name, take.capture, new, lv, list(take.level_names))


def apply_load(take: TakeData, cfg, load: LoadOptions, config) -> tuple[TakeData, LoadContext]:
    """Replace the take's (free-load) tip pose by the model's loaded pose for ``mass_g``.

    The returned take has the predicted tip pose (``valid`` where a free-load pose exists) and,
    when a comparison take is given, the *loaded* take's tracked levels (rows matched by frame
    number), so that marker distances and figures refer to the loaded arm; without a comparison
    take it has no tracked levels (the free-load markers do not lie on the loaded shape).

    Raises
    ------
    ModelFileError
        The config's geometry differs from the one the model was trained with.
    InputError
        No mass; the take declares a payload (it is not a free-load take); ``--mass-g``
        disagrees with the comparison take's declared mass; no common frame.
    """
    model = load.model
    check_config(model.config, cfg, str(load.model_path))
    own = declared_mass(take.path, cfg)
    if own not in (None, 0.0):
        raise InputError(
            f"{take.path}: its config declares a {own:g} g payload, but --load-model predicts the "
            f"loaded pose from the *free-load* pose: give the 0 g take as TAKE and the loaded "
            f"take as --compare-take."
        )
    tracked = None
    tracked_mass = None
    tracked_name = ""
    in_fit = False
    if load.compare_take is not None:
        cpath = resolve_takes([load.compare_take])
        if len(cpath) != 1:
            raise InputError(f"--compare-take {load.compare_take}: expected one take, got "
                             f"{len(cpath)}.")
        ccfg = load_config_for(config, cpath[0])
        tracked_mass = declared_mass(cpath[0], ccfg)
        tracked_name = take_names(cpath)[0]
        tracked = load_take(cpath[0], ccfg, tracked_name)
        in_fit = fitted_on(model, file_sha256(cpath[0]))
    mass = load.mass_g
    if mass is None:
        if tracked_mass is None:
            raise InputError("--load-model needs --mass-g M (or a --compare-take whose config "
                             "declares `[take] mass_g`).")
        mass = tracked_mass
    if tracked_mass is not None and not np.isclose(tracked_mass, mass):
        raise InputError(f"--mass-g {mass:g} but the --compare-take config declares "
                         f"{tracked_mass:g} g.")
    lo, hi = model.mass_range_g
    extrap = not (lo - 1e-9 <= mass <= hi + 1e-9)
    if extrap:
        note_warning(f"--mass-g {mass:g} is outside the masses the load model was trained on "
                     f"({lo:g}-{hi:g} g): the prediction is an extrapolation")
    p = take.poses
    X = features(p.tip, p.tip_tangent, mass)
    X[~np.asarray(p.valid, dtype=bool)] = np.nan
    pt, pdir = model.predict_features(X)
    oor = model.out_of_range(X, pose_only=True) & np.all(np.isfinite(X), axis=1)
    frames = np.asarray(p.frame, dtype=np.int64)
    ok = np.all(np.isfinite(pt), axis=1) & np.all(np.isfinite(pdir), axis=1)
    reason = np.where(ok, "", np.where(np.asarray(p.valid, dtype=bool), "load model: no prediction",
                                       np.asarray(p.reason, dtype=object)))
    aligned = None
    missing = 0
    if tracked is not None:
        rows = _align(tracked.poses, frames)
        if not np.any(rows >= 0):
            raise InputError(f"--compare-take {load.compare_take}: no frame number in common with "
                             f"{take.path}.")
        missing = int(np.sum(rows < 0))
        aligned = _take_rows(tracked, rows, frames)
        levels, names = aligned.poses.levels, aligned.poses.level_names
        lmiss = aligned.poses.level_missing
        lpts = aligned.level_points
        lnames = list(aligned.level_names)
    else:
        levels, names, lmiss = {}, (), {}
        lpts = np.zeros((frames.size, 0, 3))
        lnames = []
    new_p = replace(p, tip=pt, tip_tangent=pdir, tip_x=np.full_like(pt, np.nan),
                    valid=np.asarray(p.valid, dtype=bool) & ok, reason=reason,
                    levels=levels, level_names=tuple(names), level_missing=lmiss)
    pred_take = TakeData(take.path, take.name, take.capture, new_p, lpts, lnames)
    ctx = LoadContext(options=load, mass_g=float(mass), frame=frames, free_tip=p.tip,
                      free_dir=p.tip_tangent, pred_tip=pt, pred_dir=pdir, out_of_range=oor,
                      extrapolated_mass=extrap, free_take=take, tracked=aligned,
                      tracked_name=tracked_name, tracked_mass=tracked_mass,
                      tracked_missing=missing, tracked_in_fit=in_fit)
    return pred_take, ctx


def load_outputs(out: Path, ctx: LoadContext, fc, take_pred: TakeData, cfg, opts,
                 family: str, *, figures: FigureOptions = FigureOptions()) -> dict:
    """Write ``load_pose.parquet`` (+ the comparison figures); return the report's numbers."""
    n = ctx.frame.size
    cols: dict = {"frame": ctx.frame, "mass_g": np.full(n, ctx.mass_g)}
    for name, arr in (("free_tip", ctx.free_tip), ("free_dir", ctx.free_dir),
                      ("pred_tip", ctx.pred_tip), ("pred_dir", ctx.pred_dir)):
        for j, a in enumerate("xyz"):
            cols[f"{name}_{a}"] = arr[:, j]
    cols["input_out_of_range"] = ctx.out_of_range
    info: dict = {"mass_g": ctx.mass_g, "n_predicted": int(np.sum(take_pred.poses.valid)),
                  "n_out_of_range": int(ctx.out_of_range.sum()),
                  "extrapolated_mass": ctx.extrapolated_mass, "figures": {}}
    h, pred_bb = sample_backbones(fc, n, opts.samples)
    figs = out / "figures"
    if ctx.tracked is not None:
        tp = ctx.tracked.poses
        fc_t = build_curves(family, ctx.tracked, cfg, opts)
        _, trk_bb = sample_backbones(fc_t, n, opts.samples)
        fc_f = build_curves(family, ctx.free_take, cfg, opts)
        _, free_bb = sample_backbones(fc_f, n, opts.samples)
        d_pred = level_distances(fc, take_pred)
        d_trk = level_distances(fc_t, ctx.tracked)
        # The free-load shape against the loaded markers: what ignoring the load would give.
        d_free = level_distances(fc_f, replace(ctx.free_take,
                                                level_points=ctx.tracked.level_points))
        e_mm, e_rad = pose_errors(ctx.pred_tip, ctx.pred_dir, tp.tip, tp.tip_tangent)
        b_mm, b_rad = pose_errors(ctx.free_tip, ctx.free_dir, tp.tip, tp.tip_tangent)
        shape_dev = np.max(np.linalg.norm(pred_bb - trk_bb, axis=2), axis=1)
        for j, a in enumerate("xyz"):
            cols[f"tracked_tip_{a}"] = tp.tip[:, j]
        for j, a in enumerate("xyz"):
            cols[f"tracked_dir_{a}"] = tp.tip_tangent[:, j]
        cols["tip_error_mm"] = e_mm
        cols["dir_error_deg"] = np.degrees(e_rad)
        cols["free_tip_error_mm"] = b_mm
        cols["free_dir_error_deg"] = np.degrees(b_rad)
        cols["shape_deviation_mm"] = shape_dev
        for j, lvl in enumerate(ctx.tracked.level_names):
            cols[f"dist_pred_{lvl}_mm"] = d_pred[:, j]
            cols[f"dist_tracked_{lvl}_mm"] = d_trk[:, j]
        mp, mt, mf = posture_means(d_pred), posture_means(d_trk), posture_means(d_free)
        cols["dist_pred_mean_mm"] = mp
        cols["dist_tracked_mean_mm"] = mt
        cols["dist_free_mean_mm"] = mf
        info.update({
            "compare_take": ctx.tracked_name, "compare_path": str(ctx.options.compare_take),
            "n_compared": int(np.sum(np.isfinite(e_mm))), "frames_missing": ctx.tracked_missing,
            "tip": _summ(e_mm), "dir": _summ(np.degrees(e_rad)),
            "free_tip": _summ(b_mm), "free_dir": _summ(np.degrees(b_rad)),
            "shape_dev": _summ(shape_dev),
            "levels": [[lvl, *_summ(d_pred[:, j])[:1], _summ(d_pred[:, j])[3],
                        *_summ(d_trk[:, j])[:1], _summ(d_trk[:, j])[3]]
                       for j, lvl in enumerate(ctx.tracked.level_names)],
            "dist_pred": _summ(mp), "dist_tracked": _summ(mt), "dist_free": _summ(mf),
        })
        info["figures"]["shapes"] = pload.loaded_shapes(
            figs / "loaded_shapes.png", pred_bb, trk_bb, free_bb, ctx.tracked.level_points,
            ctx.frame, ctx.mass_g, options=figures)
        info["figures"]["tip_error"] = pload.tip_error_over_frames(
            figs / "tip_error.png", ctx.frame, e_mm, b_mm, mp, mt, mf, options=figures)
    write_table(cols, parquet=out / "load_pose.parquet")
    return info


def load_report(rep, info: dict, ctx: LoadContext) -> None:
    """Add the load-model section to a reconstruct :class:`~phshape.io.report.Report`."""
    m = ctx.options.model
    lo, hi = m.mass_range_g
    rep.heading("Loaded manipulation (load model, thesis 4.3)")
    rep.paragraph(
        f"The take's tip pose is taken as the **free-load** pose; the load model "
        f"`{ctx.options.model_path}` (trained on {', '.join(f'{x:g}' for x in m.masses_g)} g) "
        f"predicts the tip pose under **{ctx.mass_g:g} g** (thesis Fig. 4.10) and the shapes "
        f"above are built from the base pose and that predicted tip pose. "
        f"{info['n_predicted']} frames predicted."
    )
    if ctx.extrapolated_mass:
        rep.paragraph(f"**Warning: {ctx.mass_g:g} g is outside the trained masses ({lo:g}-{hi:g} "
                      f"g); the prediction is an extrapolation.**")
    if info["n_out_of_range"]:
        rep.paragraph(f"{info['n_out_of_range']} frames have a free-load pose outside the range "
                      f"of the training inputs (extrapolation; flagged in `load_pose.parquet`).")
    if "compare_take" not in info:
        rep.paragraph("No loaded take to compare with (`--compare-take`): no tracked levels are "
                      "shown, since the free-load take's markers do not lie on the loaded arm.")
        return
    rep.paragraph(
        f"Compared with the tracked loaded take `{info['compare_take']}` "
        f"({info['n_compared']} frames matched by frame number"
        + (f", {info['frames_missing']} frames absent from it" if info["frames_missing"] else "")
        + "): the same curve family is built from its tracked tip pose (thesis Fig. 4.13)."
    )
    if ctx.tracked_in_fit:
        rep.paragraph(
            f"**In sample: `{info['compare_take']}` is one of the takes the load model was fitted "
            "on (same SHA-256), so the errors below are fit errors, not a test; compare with a "
            "take the model has not seen (e.g. a mass left out with `load-model "
            "--holdout-mass`).**")
    t, f = info["tip"], info["free_tip"]
    rep.table(
        ["quantity", "mean", "median", "max"],
        [["tip position error, predicted pose (mm)", t[0], t[1], t[3]],
         ["tip position error, free-load pose (mm)", f[0], f[1], f[3]],
         ["tip direction error, predicted pose (°)", info["dir"][0], info["dir"][1],
          info["dir"][3]],
         ["tip direction error, free-load pose (°)", info["free_dir"][0], info["free_dir"][1],
          info["free_dir"][3]],
         ["max distance between the two shapes (mm)", info["shape_dev"][0],
          info["shape_dev"][1], info["shape_dev"][3]],
         ["marker distance, shape from predicted pose (mm)", info["dist_pred"][0],
          info["dist_pred"][1], info["dist_pred"][3]],
         ["marker distance, shape from tracked pose (mm)", info["dist_tracked"][0],
          info["dist_tracked"][1], info["dist_tracked"][3]],
         ["marker distance, free-load shape (mm)", info["dist_free"][0],
          info["dist_free"][1], info["dist_free"][3]]],
        caption="Errors against the tracked loaded take; marker distances are per-posture means "
                "over the loaded take's tracked levels.", digits=[0, 2, 2, 2])
    rep.table(["level", "predicted: mean (mm)", "predicted: max (mm)", "tracked: mean (mm)",
               "tracked: max (mm)"], info["levels"], digits=[0, 2, 2, 2, 2],
              caption="Marker distances per tracked level of the loaded take")
    rep.paragraph(f"**Tip error {t[0]:.2f} mm mean (free-load pose: {f[0]:.2f} mm); marker "
                  f"distances {info['dist_pred'][0]:.2f} mm (predicted pose) vs. "
                  f"{info['dist_tracked'][0]:.2f} mm (tracked pose) and "
                  f"{info['dist_free'][0]:.2f} mm (free-load shape).**")
    figs = info["figures"]
    rep.figure(figs["shapes"], "figures/loaded_shapes.png",
               "Shapes from the predicted and the tracked loaded pose, with the free-load shape "
               "and the loaded take's markers (thesis Fig. 4.13)")
    rep.figure(figs["tip_error"], "figures/tip_error.png",
               "Tip error and marker distances over the take")


def ensure_model_path(path) -> Path:
    """``--load-model`` accepts the model folder too (its load_model.json)."""
    p = Path(path)
    if p.is_dir():
        p = p / "load_model.json"
    if not p.exists():
        raise ModelFileError(f"{p}: file not found.")
    return p

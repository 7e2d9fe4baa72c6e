"""``phshape compare-curves``: marker-distance comparison of curve families (thesis ch. 3).

Statistics (issue 12): the main table is over the postures where every compared curve exists;
ties split a posture's win equally; the headline compares the winner with the best *different*
curve; ``paired.csv`` has a Wilcoxon signed-rank test per pair. With a ``truth.parquet`` beside
the take, each curve is also measured against the true backbone (``truth_errors.parquet``).
"""

from __future__ import annotations

import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from phshape.curves import CURVE_FAMILIES, DERIVED_FAMILIES
from phshape.errors import InputError
from phshape.io.outputs import (
    atomic_write_text,
    file_sha256,
    write_json,
    write_table,
)
from phshape.io.report import Report, command_line
from phshape.io.truth import read_truth, truth_path_for
from phshape.pipeline.common import (
    DEFAULT_COMPARE,
    CurveOptions,
    Run,
    RunResult,
    TakeJob,
    build_curves,
    load_config_for,
    make_manifest,
    resolve_takes,
    sample_backbones,
    take_names,
)
from phshape.pipeline.measures import (
    FIGURE_FRAMES,
    LEVEL_COLUMNS,
    MM,
    SUMMARY_COLUMNS,
    chunk_size,
    headline,
    marker_distances,
    measure_truth,
    rows_in,
    summary_sections,
    write_latex,
    write_summary,
)
from phshape.pipeline.streaming import (
    READ_FRAMES,
    FrameStore,
    Moments,
    status_codes,
)
from phshape.pipeline.takestream import (
    read_stream,
    summary_stats,
    truth_columns,
    whole_take_checks,
    write_store_errors,
    write_store_truth_errors,
)
from phshape.plot import FigureOptions, current_output, figure_output
from phshape.plot import compare as pc
from phshape.plot.animation import MAX_FRAMES as ANIMATION_FRAMES
from phshape.plot.animation import animate_take, decimate
from phshape.take.metrics import PAIRED_COLUMNS, best_curves, posture_means
from phshape.version import __version__

__all__ = ["SUMMARY_COLUMNS", "LEVEL_COLUMNS", "SCRATCH", "compare_curves", "compare_take",
           "parse_curves"]

#: The folder (in a take's output folder) of its frame store while the run lasts.
SCRATCH = ".phshape-scratch"

METHOD = (
    "Each frame's base and tip poses (base frame: origin at the base backbone point, z along "
    "the base tangent) give G1 Hermite data; every compared curve family interpolates them "
    "(thesis ch. 3: cubic Hermite/Bezier, the PH cubic, the PH quintic with its free angles "
    "chosen by `{selection}`, the circular arc). A tracked level's error is its distance to the "
    "closest point of the curve (safeguarded Newton on a sampled bracket, not the nearest "
    "sample); a posture's error is the mean over the levels tracked in it. The PH quintic "
    "Hermite interpolants follow Farouki et al. (2008); lengths and energies of PH curves are "
    "exact polynomial integrals.")


def parse_curves(spec: str | None, calibration=None) -> list[str]:
    """``hermite,bezier,...`` -> validated list (``quintic-ph-cal`` needs a calibration)."""
    names = list(DEFAULT_COMPARE) if not spec else [s.strip() for s in spec.split(",") if s.strip()]
    valid = list(CURVE_FAMILIES) + list(DERIVED_FAMILIES)
    for nm in names:
        if nm not in valid:
            raise InputError(f"--curves: unknown curve {nm!r}; valid: {', '.join(valid)}.")
    calibrated = [nm for nm, cls in DERIVED_FAMILIES.items() if cls.needs_calibration]
    if calibration is not None:
        names += [nm for nm in calibrated if nm not in names]
    for nm in names:
        if nm in calibrated and calibration is None:
            raise InputError(f"--curves {nm} needs --calibration FILE.")
    if len(set(names)) != len(names):
        raise InputError(f"--curves: a curve is listed twice: {spec}.")
    return names


def compare_take(path: Path, name: str, config, curves: list[str], opts: CurveOptions,
                 out: Path, calibration=None, figures: FigureOptions | None = None,
                 animate: bool = False, chunk_frames: int | None = None,
                 run: Run | None = None) -> dict:
    """Compare the curves on one take, writing tables, figures and a report into ``out``.

    Frames are processed in chunks of ``chunk_frames`` frames with a pose (default
    :data:`~phshape.pipeline.measures.DEFAULT_CHUNK_FRAMES`); a Motive CSV whose poses depend on
    each frame alone is read block by block while the chunks are processed (issue 16), so memory
    does not grow with the take: what is needed of every frame afterwards goes to a frame store
    in ``out/.phshape-scratch`` (left for the caller: :func:`compare_curves` removes it), the
    summaries are made from it block by block (exact medians and percentiles), the outputs
    equal a one-chunk run.
    """
    with figure_output(figures):
        return _compare_take(path, name, config, curves, opts, out, calibration, animate,
                             chunk_frames, run if run is not None else Run())


def _posture_picks(curves, means, wins, common) -> tuple[str, np.ndarray, list[int]]:
    """The postures the posture figure shows, chosen among the common postures.

    The best and worst of the first PH curve compared (else the first curve), and where it
    loses by the largest margin (thesis Fig. 3.27). Each is an arg-min/max over the rows with the
    first one on ties, so a take's picks are among its chunks' picks.
    """
    ref = next((c for c in ("quintic-ph", "quintic-ph-cal", "cubic-ph") if c in curves), curves[0])
    mm = np.where(common, means[ref], np.nan)
    pick = [int(np.nanargmin(mm)), int(np.nanargmax(mm))]
    loses = np.flatnonzero(common & ~wins[curves.index(ref)])
    if loses.size:
        others = np.stack([means[c] for c in curves])[:, loses]
        pick.append(int(loses[np.argmax(mm[loses] - others.min(axis=0))]))
    return ref, mm, pick


#: Curve statuses counted in the manifest (a curve's other statuses count as none of them).
_COUNTED = {"ok": "ok", "no-solution": "no_solution", "no-pose": "no_pose"}


@dataclass
class _Pick:
    """A posture the posture figure shows (running arg-min / arg-max over the chunks)."""

    row: int
    value: float
    frame: int
    samples: dict          # curve -> (80, 3) backbone samples
    deviation: dict        # curve -> (h, d, kind)
    levels: np.ndarray     # (m, 3)
    tip: np.ndarray        # (3,)
    rival: str = ""        # the largest loss: "<ref> x mm; <closest curve> y mm"


class _TakeStream:
    """What the chunk loop of one take keeps: a frame store on disk and a few running numbers.

    Per frame (in the store, read back in blocks): frame, pose flag, file time, tip, base-tip
    distance, missing levels, each curve's level distances and status code and, with a truth,
    its per-frame mean / max and the truth's frame check distances. In memory: per-reason
    counters, curve seconds, the posture picks with their samples, and the (evenly spread) rows
    the animation and the truth figure draw.
    """

    def __init__(self, cfg, curves, opts, calibration, truth, animate, scratch: Path,
                 run: Run) -> None:
        self.cfg, self.curves, self.opts = cfg, curves, opts
        self.calibration, self.truth, self.animate = calibration, truth, animate
        self.scratch, self.run, self.progress = scratch, run, run.progress
        self.rows_hint: int | None = None
        self.reset()

    def reset(self) -> None:
        if getattr(self, "store", None) is not None:
            self.store.close()
        if self.scratch.exists():
            shutil.rmtree(self.scratch)
        self.store = FrameStore(self.scratch)
        self.words: list[str] = []                       # status code -> status
        self.no_pose: dict[str, int] = {}
        self.seconds = {fam: 0.0 for fam in self.curves}
        self.posed = {fam: 0 for fam in self.curves}
        self.picks: dict[str, _Pick] = {}
        self.anim: dict = {"rows": [], "frame": [], "time": [], "levels": [], "tip": [],
                           **{fam: [] for fam in self.curves}}
        self.tfig: dict = {"h": [], **{fam: [] for fam in self.curves}}
        self.pieces = 0
        self.busy = 0.0                                  # seconds in process()

    def process(self, sub, start: int) -> None:
        """One piece of the take (a :class:`~phshape.pipeline.measures.ChunkFeeder` callback)."""
        t0 = time.perf_counter()
        self._process(sub, start)
        self.busy += time.perf_counter() - t0

    def _process(self, sub, start: int) -> None:
        p = sub.poses
        n = len(p.frame)
        built = {}
        # in frames of the take (the reader counted its lines first), so the ETA means something
        total = max(self.rows_hint or 0, start + n)
        for i, fam in enumerate(self.curves):
            self.progress("curves and distances", start + n * i // len(self.curves), total)
            built[fam] = build_curves(fam, sub, self.cfg, self.opts, self.calibration, run=self.run)
        md = marker_distances(built, sub)
        tm = measure_truth(built, sub, self.truth) if self.truth is not None else None
        valid = np.asarray(p.valid, bool)
        tip = np.asarray(p.tip, float)
        reach = np.full(n, np.nan)
        reach[valid] = np.linalg.norm(tip[valid] - np.asarray(p.base, float)[valid], axis=1)
        cols = {"frame": np.asarray(p.frame, np.int64), "valid": valid,
                "tfile": np.asarray(p.time_file, float), "tip": tip, "reach": reach,
                "lmiss": ~np.all(np.isfinite(sub.level_points), axis=2)}
        for i, fam in enumerate(self.curves):
            cols[f"d{i}"] = md.dists[fam]
            cols[f"s{i}"] = status_codes(built[fam].status, self.words)
            self.seconds[fam] += built[fam].seconds
            self.posed[fam] += len(built[fam].index)
        if tm is not None:
            cols.update(truth_columns(self.truth, sub, tm, self.curves))
        self.store.append(cols)
        for r, c in zip(*np.unique(np.asarray(p.reason)[~valid].astype(str), return_counts=True)):
            self.no_pose[str(r)] = self.no_pose.get(str(r), 0) + int(c)
        self._update_picks(sub, built, md, tm, start)
        self._keep_samples(sub, built, tm, start)
        self.pieces += 1

    def _update_picks(self, sub, built, md, tm, start: int) -> None:
        """Best, worst and largest-loss postures so far: strict improvements only, so the
        first of equal postures in take order wins, as an arg-min / arg-max over the take."""
        wins, common = best_curves(md.means)
        if not common.any():
            return
        _, mm, pick = _posture_picks(self.curves, md.means, wins, common)
        cand = {"best": float(mm[pick[0]]), "worst": float(mm[pick[1]])}
        rival = ""
        if len(pick) == 3:
            errs = {c: float(md.means[c][pick[2]]) for c in self.curves}
            closest = min(errs, key=errs.get)
            cand["lose"] = float(mm[pick[2]]) - errs[closest]
            rival = f"{mm[pick[2]]:.3g} mm; {closest} {errs[closest]:.3g} mm"
        rows = dict(zip(("best", "worst", "lose"), pick))
        better = [k for k, v in cand.items() if k not in self.picks
                  or (v < self.picks[k].value if k == "best" else v > self.picks[k].value)]
        if not better:
            return
        local = sorted({rows[k] for k in better})
        n = len(sub.poses.frame)
        samples = {fam: sample_backbones(built[fam], n, 80)[1][local] for fam in self.curves}
        devs = _deviations(sub, self.curves, built, tm, local)
        for k in better:
            j = local.index(rows[k])
            i = rows[k]
            self.picks[k] = _Pick(start + i, cand[k], int(sub.poses.frame[i]),
                                  {fam: samples[fam][j] for fam in self.curves}, devs[j],
                                  np.array(sub.level_points[i]), np.array(sub.poses.tip[i]),
                                  rival if k == "lose" else "")

    def _keep_samples(self, sub, built, tm, start: int) -> None:
        n = len(sub.poses.frame)
        chunk = slice(start, start + n)
        hint = max(self.rows_hint or 0, start + n)
        if tm is not None:
            local = rows_in(decimate(hint, FIGURE_FRAMES), chunk)
            self.tfig["h"].append(tm.h[local])
            for fam in self.curves:
                self.tfig[fam].append(tm.dists[fam][local])
        if self.animate:
            local = rows_in(decimate(hint, ANIMATION_FRAMES), chunk)
            a = self.anim
            a["rows"].append(local + start)
            a["frame"].append(np.asarray(sub.poses.frame)[local])
            a["time"].append(np.asarray(sub.poses.time, float)[local])
            a["levels"].append(sub.level_points[local])
            a["tip"].append(np.asarray(sub.poses.tip, float)[local])
            for fam in self.curves:
                a[fam].append(sample_backbones(built[fam], n, min(self.opts.samples, 40))[1][local])


def _level_rows(store: FrameStore, curves: list[str], level_names: list[str]) -> list[dict]:
    """summary_levels.csv (:func:`~phshape.take.metrics.level_rows`) from the store."""
    m = len(level_names)
    acc = {(c, j): Moments() for c in range(len(curves)) for j in range(m)}
    for _, cols in store.blocks([f"d{i}" for i in range(len(curves))]):
        for i in range(len(curves)):
            d = cols[f"d{i}"]
            for j in range(m):
                col = d[:, j]
                acc[(i, j)].add(col[np.isfinite(col)])
    return [{"curve": c, "level": lv, "n": int(acc[(i, j)].n),
             "mean_mm": acc[(i, j)].stats()["mean"], "max_mm": acc[(i, j)].stats()["max"]}
            for i, c in enumerate(curves) for j, lv in enumerate(level_names)]


def _status_counts(store: FrameStore, curves: list[str], words: list[str]) -> dict:
    counts = {fam: dict.fromkeys(_COUNTED.values(), 0) for fam in curves}
    for _, c in store.blocks([f"s{i}" for i in range(len(curves))]):
        for i, fam in enumerate(curves):
            codes, cnt = np.unique(c[f"s{i}"], return_counts=True)
            for code, v in zip(codes, cnt):
                key = _COUNTED.get(words[int(code)])
                if key is not None:
                    counts[fam][key] += int(v)
    return counts


def _compare_take(path, name, config, curves, opts, out, calibration, animate, chunk_frames,
                  run: Run) -> dict:
    t0 = time.perf_counter()
    progress = run.progress
    cfg = load_config_for(config, path)
    if not cfg.levels:
        raise InputError(f"{path}: the config has no [[levels]]; compare-curves needs tracked "
                         "levels between base and tip to measure distances.")
    level_names = [lv.name for lv in cfg.levels]
    tpath = truth_path_for(Path(path))
    truth = read_truth(tpath) if tpath is not None else None
    ts = _TakeStream(cfg, curves, opts, calibration, truth, animate, Path(out) / SCRATCH, run)
    capture, streamed = read_stream(Path(path), name, cfg, ts, chunk_frames)
    store = ts.store
    n = store.n
    anim = _anim_arrays(ts) if animate else None
    whole_take_checks(Path(path), cfg, capture, store, truth, streamed, anim)
    progress("curves and distances", max(n, 1), max(n, 1))
    times = {fam: 1e6 * ts.seconds[fam] / max(ts.posed[fam], 1) for fam in curves}
    # the take is read while its curves are built: "read" is the rest of that pass
    t_curves = ts.busy
    t_read = time.perf_counter() - t0 - t_curves

    write_store_errors(out, store, curves, ts.words, level_names)
    st = summary_stats([store], curves, times, truth is not None)
    rows, prows = st.rows, st.prows
    write_summary(out, rows)
    lrows = _level_rows(store, curves, level_names)
    write_table({k: [r[k] for r in lrows] for k in LEVEL_COLUMNS}, csv=out / "summary_levels.csv")
    write_table({k: [r[k] for r in prows] for k in PAIRED_COLUMNS}, csv=out / "paired.csv")
    if truth is not None:
        write_store_truth_errors(out, store, curves, ts.words)
    counts = _status_counts(store, curves, ts.words)
    figs = _figures(out / "figures", store, ts, curves, level_names, lrows, rows, truth)
    if animate:
        progress("animation", 0, 1)
        figs["animation"] = animate_take(out / "figures" / "animation.gif", anim["frame"],
                                         anim["time"], anim["bbs"], anim["levels"], anim["tip"])
        progress("animation", 1, 1)
    t_total = time.perf_counter() - t0

    lm = dict.fromkeys(level_names, 0)
    has_truth = 0
    for _, c in store.blocks(["lmiss"] + (["has"] if truth is not None else [])):
        for j, lv in enumerate(level_names):
            lm[lv] += int(c["lmiss"][:, j].sum())
        if truth is not None:
            has_truth += int(c["has"].sum())
    no_pose = dict(sorted(ts.no_pose.items()))
    n_common = rows[0]["n_common"] if rows else 0
    inputs = [path] + ([truth.path] if truth is not None else [])
    manifest = make_manifest("compare-curves", cfg, inputs,
                             {"total": n, "with_pose": n - sum(no_pose.values()),
                              "no_pose_reasons": no_pose, "per_curve": counts,
                              "levels_missing": lm, "common_postures": n_common,
                              "with_truth": has_truth},
                             {"read": t_read, "curves_and_distances": t_curves, "total": t_total,
                              "time_per_posture_us": times},
                             {"curves": curves, **asdict(opts),
                              "chunk_frames": chunk_size(chunk_frames),
                              "figure_formats": list(current_output().formats),
                              "dpi": current_output().dpi, "animate": animate})
    manifest["command_line"] = command_line()
    # the posture figure's frames; how the take was read (streamed: block by block, in pieces)
    manifest["postures"] = {k: q.frame for k, q in ts.picks.items()} if n_common else {}
    manifest["stream"] = {"streamed": streamed, "pieces": ts.pieces}
    write_json(out / "manifest.json", manifest)
    head = headline(rows, groups=st.groups)
    tm_info = None if truth is None else (truth.path, has_truth)
    _report(out, name, head, rows, prows, lrows, counts, lm, no_pose, n, figs, curves,
            opts, manifest, tm_info)
    return {"name": name, "path": str(path), "total": n, "ok": n_common,
            "store": str(store.folder), "times": times, "level_names": level_names,
            "headline": head, "counts": counts, "with_truth": truth is not None}


def _anim_arrays(ts) -> dict:
    a = ts.anim
    cat = {k: np.concatenate(v) if v else np.zeros(0) for k, v in a.items()}
    return {"frame": cat["frame"], "time": cat["time"], "levels": cat["levels"],
            "tip": cat["tip"], "bbs": {fam: cat[fam] for fam in ts.curves}}


def _per_posture(path: Path, store: FrameStore, ts, curves: list[str],
                 rows: list[dict]) -> Path:
    """error_per_posture.png from the store: every posture up to LINE_POINTS, else each bin's
    min / max / first gap (:func:`~phshape.plot.compare.minmax_decimate`) block by block."""
    n = store.n
    big = n > pc.LINE_POINTS
    w = max(-(-n // pc.LINE_BINS), 1) if big else 1
    size = w * max(READ_FRAMES // w, 1)
    ns_code = ts.words.index("no-solution") if "no-solution" in ts.words else -1
    xs = {c: [] for c in curves}
    ys = {c: [] for c in curves}
    cross = {c: [] for c in curves}
    last_bin = dict.fromkeys(curves, -1)
    names = ["valid"] + [f"d{i}" for i in range(len(curves))] + [f"s{i}" for i in range(len(curves))]
    for lo, cols in store.blocks(names, size):
        for i, c in enumerate(curves):
            m = posture_means(cols[f"d{i}"])
            keep = pc.minmax_decimate(m, width=w) if big else np.arange(m.size)
            xs[c].append(keep + lo)
            ys[c].append(m[keep])
            x = np.flatnonzero(cols["valid"] & (cols[f"s{i}"] == ns_code)) + lo
            if big and x.size:     # the first of each of LINE_BINS bins (plot._one_per_bin)
                b = (x * pc.LINE_BINS) // max(n, 1)
                first = np.r_[b[0] != last_bin[c], b[1:] != b[:-1]]
                last_bin[c] = int(b[-1])
                x = x[first]
            cross[c].append(x)
    lines = []
    for r in rows:
        c = r["curve"]
        lab = (f"{c} (mean {r['mean_mm']:.3g} mm over {r['n_postures']})" if r["n_postures"]
               else c)
        cx = _cat(cross[c])
        nsol = _count_no_solution(store, curves.index(c), ns_code)
        if nsol:
            lab += f"; × no solution: {nsol}"
        lines.append(pc.PostureLine(c, _cat(xs[c]), _cat(ys[c]), cx if nsol else None, lab))
    return pc.draw_error_per_posture(path, lines)


def _cat(parts: list) -> np.ndarray:
    return np.concatenate(parts) if parts else np.zeros(0)


def _count_no_solution(store: FrameStore, i: int, code: int) -> int:
    return sum(int(np.sum(c["valid"] & (c[f"s{i}"] == code)))
               for _, c in store.blocks(["valid", f"s{i}"]))


def _figures(figdir: Path, store: FrameStore, ts, curves, level_names, lrows,
             rows, truth) -> dict:
    n = store.n
    figs = {"per_posture": _per_posture(figdir / "error_per_posture.png", store, ts, curves,
                                        rows)}
    n_common = rows[0]["n_common"] if rows else 0
    figs["wins"] = pc.win_share(figdir / "best_share.png", curves,
                                [r["best_count"] for r in rows], n_common)
    # one row of per-level means: the figure's nanmean over postures is that mean
    lmeans = {c: np.array([[r["mean_mm"] for r in lrows if r["curve"] == c]]).reshape(
        1, len(level_names)) for c in curves}
    figs["levels"] = pc.error_per_level(figdir / "error_per_level.png", level_names, lmeans)
    if truth is not None:
        h = np.concatenate(ts.tfig["h"])
        figs["truth_h"] = pc.truth_error_vs_h(figdir / "truth_error_vs_h.png", h,
                                              {fam: np.concatenate(ts.tfig[fam])
                                               for fam in curves})
    if n_common and "best" in ts.picks:
        ref = next((c for c in ("quintic-ph", "quintic-ph-cal", "cubic-ph") if c in curves),
                   curves[0])
        pk = [ts.picks["best"], ts.picks["worst"]] + (
            [ts.picks["lose"]] if "lose" in ts.picks else [])
        titles = [f"best {ref} posture: frame {pk[0].frame} ({pk[0].value:.3g} mm)",
                  f"worst {ref} posture: frame {pk[1].frame} ({pk[1].value:.3g} mm)"]
        if len(pk) == 3:
            titles.append(f"{ref} not closest: frame {pk[2].frame} ({pk[2].rival})")
        figs["postures"] = pc.best_worst_postures(
            figdir / "best_worst_postures.png", [q.frame for q in pk], titles,
            [q.samples for q in pk], [q.levels for q in pk], [q.tip for q in pk],
            level_names=level_names, deviations=[q.deviation for q in pk],
            suptitle=f"postures chosen among the {n_common} common postures (the main table's "
                     f"set); below: distance to the {'truth' if truth is not None else 'tracked levels'}"
                     " against h")
        # the map draws the common postures among at most FIGURE_FRAMES evenly spread ones
        drawn = decimate(n, FIGURE_FRAMES)
        tips = store.read_rows("tip", drawn)
        means = {c: posture_means(store.read_rows(f"d{i}", drawn)) for i, c in enumerate(curves)}
        wins, common = best_curves(means)
        winners = [tuple(c for c, w in zip(curves, wins[:, f]) if w) if common[f] else ()
                   for f in range(drawn.size)]
        figs["winner_map"] = pc.winner_map(figdir / "winner_map.png",
                                           np.where(common[:, None], tips, np.nan),
                                           winners, curves)
    return figs


def _closest_h(fc, take, pick: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """``(h, d)`` (len(pick), m): the curve parameter of each level's closest point and its distance."""
    m = len(take.level_names)
    h = np.full((len(pick), m), np.nan)
    d = np.full((len(pick), m), np.nan)
    if fc.curve is None:
        return h, d
    pos = {int(f): j for j, f in enumerate(fc.index)}
    q = np.full((len(fc.index), m, 3), np.nan)
    for i in pick:
        if i in pos:
            q[pos[i]] = take.level_points[i]
    with np.errstate(invalid="ignore"):
        res = fc.curve.closest_point(q)
    ok = np.asarray(fc.curve.status) == "ok"
    for r, i in enumerate(pick):
        if i in pos and ok[pos[i]]:
            h[r], d[r] = np.asarray(res.h)[pos[i]], np.asarray(res.distance)[pos[i]]
    return h, d


def _deviations(take, curves, built, tm, pick) -> list[dict]:
    """Per picked posture: each curve's distance to the truth (or to the levels) against h."""
    out = [dict() for _ in pick]
    for fam in curves:
        hl, dl = _closest_h(built[fam], take, pick)
        for r, i in enumerate(pick):
            if tm is not None and tm.has[i] and np.isfinite(tm.dists[fam][i]).any():
                ok = np.isfinite(tm.h[i]) & np.isfinite(tm.dists[fam][i])
                out[r][fam] = (tm.h[i][ok], tm.dists[fam][i][ok], "truth")
            elif np.isfinite(dl[r]).any():
                ok = np.isfinite(dl[r])
                # the curve interpolates base and tip: zero deviation at h = 0 and h = 1
                h = np.concatenate([[0.0], hl[r][ok], [1.0]])
                d = np.concatenate([[0.0], dl[r][ok], [0.0]])
                o = np.argsort(h)
                out[r][fam] = (h[o], d[o], "levels")
    return out


CAPTIONS = {
    "per_posture": ("error_per_posture", "Mean marker distance per posture (cf. Fig. 3.26); "
                    "crosses on the axis: no solution"),
    "wins": ("best_share", "Share of the common postures where each curve is closest (ties split)"),
    "levels": ("error_per_level", "Mean distance per tracked level"),
    "truth_h": ("truth_error_vs_h", "Distance of the true backbone to each curve against h"),
    "postures": ("best_worst_postures", "Best and worst postures with every curve, with their "
                 "deviation views (cf. Figs. 3.19, 3.27)"),
    "winner_map": ("winner_map", "Where in the workspace each curve is closest (ties as ties)"),
    "animation": ("animation", "The take animated: every curve and the tracked points"),
}


def _report(out, name, head, rows, prows, lrows, counts, lm, no_pose, n, figs, curves, opts,
            manifest, tm):
    rep = Report(f"phshape compare-curves: {name}")
    rep.paragraph(f"**{head}**")
    n_common = rows[0]["n_common"] if rows else 0
    rep.paragraph(
        f"{n} frames; distances are from each tracked level to the closest point of the curve; a "
        f"posture's error is the mean over the levels tracked in that frame. The main table and "
        f"the best counts use the {n_common} postures where every compared curve exists. "
        f"Tangents scaled by `{opts.tangent_scale}`.")
    summary_sections(rep, rows, prows)
    if tm is not None:
        rep.paragraph(f"Ground truth: `{tm[0]}`, {tm[1]} of {n} frames "
                      "(`truth_errors.parquet`).")
    unsolved = {c: v["no_solution"] for c, v in counts.items() if v["no_solution"]}
    if unsolved:
        rep.paragraph("Frames where a curve has no solution: " + ", ".join(
            f"`{c}` {v} of {n} ({100 * v / n:.1f} %)" for c, v in unsolved.items())
            + ". The genuine PH cubic interpolates G1 data only when a quadratic has an admissible root.")
    if no_pose:
        rep.paragraph("Frames without a pose (not compared): " + "; ".join(
            f"{r}: {c}" for r, c in no_pose.items()) + ".")
    if any(lm.values()):
        rep.paragraph("Levels missing (left out of that frame's mean): " + ", ".join(
            f"{k} in {v} frames" for k, v in lm.items()) + ".")
    rep.heading("Per tracked level")
    rep.table(["curve", "level", "n", "mean (mm)", "max (mm)"],
              [[r["curve"], r["level"], r["n"], r["mean_mm"], r["max_mm"]] for r in lrows],
              digits=[0, 0, 0, MM, MM])
    if "quintic-ph" in curves and "quintic-ph-cal" in curves:
        by = {(r["curve"], r["level"]): r["mean_mm"] for r in lrows}
        levels = [r["level"] for r in lrows if r["curve"] == "quintic-ph"]
        rep.heading("Calibration before/after (cf. thesis Table 3.5)")
        rep.table(["distance", "PH based shape (mm)", "corrected shape (mm)"],
                  [[lv, by["quintic-ph", lv], by["quintic-ph-cal", lv]] for lv in levels],
                  digits=[0, MM, MM])
        rep.paragraph("Valid as a test only if this take was not used to train the calibration. "
                      "The corrected curve is not PH (length and energy by quadrature).")
    rep.heading("Figures")
    for key, (_stem, cap) in CAPTIONS.items():
        if key in figs:
            rep.figure(figs[key], f"figures/{Path(figs[key]).name}", cap)
    rep.heading("Files")
    files = ["`errors.parquet`, `errors.csv`: frame, curve, level, distance_mm, status",
             "`summary.csv`: per curve, Table 3.3 columns, win counts (ties split), time per "
             "posture, n_common, mean_common_mm, median_mm, std_mm, p95_mm (and the *_common_mm "
             "statistics)" + (", truth_mean_mm, truth_max_mm" if tm is not None else ""),
             "`summary.tex`, `paired.tex`, `summary_levels.tex`: the tables as booktabs LaTeX",
             "`paired.csv`: curve_a, curve_b, n, mean_diff_mm, median_diff_mm, wins_a, wins_b, "
             "ties, wilcoxon_p",
             "`summary_levels.csv`: per curve and level", "`manifest.json`: provenance and counts"]
    if tm is not None:
        files.append("`truth_errors.parquet`: frame, curve, mean_mm, max_mm (distance of the "
                     "true backbone samples to the curve), status")
    rep.bullets(files)
    rep.method(METHOD.format(selection=opts.selection or "min-energy"))
    rep.provenance(manifest)
    write_latex(out, rep, rows, prows, lrows)
    atomic_write_text(out / "report.md", rep.to_markdown())
    atomic_write_text(out / "report.html", rep.to_html())


def compare_curves(takes, config, curves: str | None, opts: CurveOptions, out: Path, *,
                   run: Run | None = None, overwrite: bool = False, calibration=None,
                   figures: FigureOptions | None = None,
                   animate: bool = False, chunk_frames: int | None = None) -> RunResult:
    """Compare curve families on every take; a combined summary when several takes are given.

    ``chunk_frames``: frames with a pose per chunk (``--chunk-frames``; rounded up to a
    multiple of 1024, see :func:`phshape.pipeline.measures.chunk_size`).
    """
    run = run if run is not None else Run("compare-curves")
    names_curves = parse_curves(curves, calibration)
    chunk_size(chunk_frames)  # a bad --chunk-frames is an error before any work
    paths = resolve_takes(takes)
    names = take_names(paths)
    out = Path(out)
    with run.folder(out, overwrite) as tmp:
        single = len(paths) == 1
        jobs = []
        for pth, nm in zip(paths, names):
            d = tmp if single else tmp / nm
            d.mkdir(parents=True, exist_ok=True)
            jobs.append(TakeJob(pth, d, dict(
                path=pth, name=nm, config=config, curves=names_curves, opts=opts, out=d,
                calibration=calibration, figures=figures, animate=animate,
                chunk_frames=chunk_frames)))
        try:
            results = run.over_takes(compare_take, jobs)
            if single:
                head = results[0]["headline"]
            else:
                head = _combined(tmp, results, names_curves, paths, figures)
        finally:   # the takes' frame stores are this run's scratch, never an output
            for job in jobs:
                shutil.rmtree(job.out / SCRATCH, ignore_errors=True)
    total = sum(r["total"] for r in results)
    return RunResult(out=out, takes=[{k: r[k] for k in ("name", "path", "total", "ok", "headline")}
                                     for r in results],
                     counts={"total": total}, headline=head)


def _combined(tmp: Path, results: list[dict], curves: list[str], paths, figures) -> str:
    """Combined summary.csv/.tex, paired.csv and index.html/report.md over several takes."""
    times = {c: float(np.mean([r["times"][c] for r in results])) for c in curves}
    with_truth = all(r["with_truth"] for r in results)
    stores = [FrameStore.open(Path(r["store"])) for r in results]
    st = summary_stats(stores, curves, times, with_truth)
    rows, prows = st.rows, st.prows
    write_summary(tmp, rows)
    write_table({k: [r[k] for r in prows] for k in PAIRED_COLUMNS}, csv=tmp / "paired.csv")
    head = headline(rows, groups=st.groups)
    rep = Report("phshape compare-curves: all takes")
    rep.paragraph(f"**{head}**")
    rep.paragraph(f"{len(results)} takes, {sum(r['total'] for r in results)} frames; postures "
                  "of all takes pooled.")
    summary_sections(rep, rows, prows, " of all takes")
    rep.heading("Takes")
    rep.bullets([f"[{r['name']}]({r['name']}/report.html) ([md]({r['name']}/report.md)): "
                 f"{r['headline']}" for r in results])
    rep.method(METHOD.format(selection="see each take's report") + " Per-posture values of all "
               "takes are pooled into one set before the statistics.")
    manifest = {"phshape_version": __version__,
                "command": "compare-curves", "command_line": command_line(),
                "config": {"path": "per take (see each take's report)", "resolved": {}},
                "inputs": [{"path": str(p), "sha256": file_sha256(p)} for p in paths]}
    rep.provenance(manifest)
    write_latex(tmp, rep, rows, prows)
    md = rep.to_markdown()
    html = rep.to_html()
    atomic_write_text(tmp / "report.md", md)
    atomic_write_text(tmp / "report.html", html)
    atomic_write_text(tmp / "index.html", html)
    return head

"""Tables, figure and report section of the network sizing (``calibrate``, ``load-model``).

``size_search.csv``: every candidate hidden size of every searched network (same split; MSE in
output units on the training and validation postures); ``learning_vs_postures.csv``: the
learning curves against the number of training postures (:mod:`phshape.learn.sizing`).
"""

from __future__ import annotations

from pathlib import Path

from phshape.io.outputs import write_table
from phshape.plot import FigureOptions
from phshape.plot import learning as plearning

SEARCH_COLUMNS = ("network", "hidden", "n_params", "mse_train", "mse_val", "best_epoch",
                  "seconds", "chosen")
CURVE_COLUMNS = ("network", "hidden", "n_train", "mse_train", "mse_val")
#: The progress stage of the network trainings of ``calibrate``, ``train-hybrid`` and
#: ``load-model``, in networks (every size-search candidate and learning-curve refit counts).
FIT_STAGE = "fit: networks"


def _size(hidden) -> str:
    return "-".join(str(int(h)) for h in hidden)


def write_sizing(out: Path, network: str, searches: dict, curves, title: str, *,
                 figures: FigureOptions = FigureOptions()) -> dict:
    """Write the sizing tables and figure (formats and dpi of ``figures``) into ``out``; return
    what :func:`sizing_report` needs.

    ``searches``: network name -> :class:`phshape.learn.sizing.SizeSearch` (may be empty);
    ``curves``: :class:`phshape.learn.sizing.LearningCurve` of ``network`` (may be empty).
    """
    out = Path(out)
    if searches:
        cols: dict = {k: [] for k in SEARCH_COLUMNS}
        for net, srch in searches.items():
            for t in srch.trials:
                row = (net, _size(t.hidden), t.n_params, t.mse_train, t.mse_val, t.best_epoch,
                       t.seconds, t.hidden == srch.chosen)
                for k, v in zip(SEARCH_COLUMNS, row, strict=True):
                    cols[k].append(v)
        write_table(cols, csv=out / "size_search.csv")
    fig = None
    if curves:
        cols = {k: [] for k in CURVE_COLUMNS}
        for lc in curves:
            for i in range(len(lc.n_train)):
                row = (network, _size(lc.hidden), int(lc.n_train[i]), float(lc.mse_train[i]),
                       float(lc.mse_val[i]))
                for k, v in zip(CURVE_COLUMNS, row, strict=True):
                    cols[k].append(v)
        write_table(cols, csv=out / "learning_vs_postures.csv")
        fig = plearning.learning_vs_postures(out / "figures" / "learning_vs_postures.png",
                                             curves, searches.get(network), title=title,
                                             options=figures)
    return {"network": network, "searches": searches, "curves": list(curves or []),
            "figure": fig}


def sizing_report(rep, sizing: dict, fixed_flag: str) -> None:
    """The report section: the search table per network, the rule, the learning curve."""
    rep.heading("Network size: chosen by validation error")
    searches = sizing["searches"]
    if not searches:
        rep.paragraph(f"The hidden size was fixed ({fixed_flag}); leave the option out to "
                      "choose it by validation error.")
    for net, srch in searches.items():
        rep.table(["hidden", "weights", "MSE train", "MSE validation", "best epoch", "s", ""],
                  [[_size(t.hidden), t.n_params, t.mse_train, t.mse_val, t.best_epoch,
                    t.seconds, "chosen" if t.hidden == srch.chosen else ""]
                   for t in srch.trials],
                  caption=f"{net}: every size on the same 70/15/15 split; the validation "
                          "postures are held out from the weight fit, the test postures unused",
                  digits=[0, 0, 5, 5, 0, 1, 0])
    if searches:
        rule = next(iter(searches.values())).to_dict()["rule"]
        rep.paragraph(f"Rule: {rule} (a bigger network must be clearly better to be chosen).")
    curves = sizing["curves"]
    if curves:
        lines = []
        for lc in curves:
            verdict = ("still falling at the full training set: recording more postures should "
                       "help" if lc.still_improving() else "flat at the end: more postures of "
                       "the same kind will help little")
            lines.append(f"hidden {_size(lc.hidden)}: validation MSE {lc.mse_val[0]:.4g} at "
                         f"{lc.n_train[0]} training postures -> {lc.mse_val[-1]:.4g} at "
                         f"{lc.n_train[-1]} ({verdict})")
        rep.bullets(lines)
        rep.figure(sizing["figure"], "figures/learning_vs_postures.png",
                   f"Learning curve of `{sizing['network']}` against the number of training "
                   "postures (validation set fixed)")

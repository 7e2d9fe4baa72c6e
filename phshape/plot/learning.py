"""Figures of the network sizing: learning curves against the number of training postures, and
the validation search over hidden sizes (``phshape calibrate``, ``phshape load-model``).

Duck-typed inputs (this part imports no phshape model types): a *learning curve* has ``hidden``,
``n_train``, ``mse_train``, ``mse_val``; a *size search* has ``trials`` (each with ``hidden``,
``n_params``, ``mse_train``, ``mse_val``) and ``chosen``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from phshape.plot import FigureOptions, new_figure, save, style_axes

#: Colour-blind-safe (Okabe-Ito): (validation, training) pairs for up to two learning curves,
#: then the size search's pair; every series of a figure has its own colour.
_CURVE_PAIRS = [("#0072B2", "#56B4E9"), ("#D55E00", "#E69F00")]
_SEARCH_PAIR = ("#009E73", "#CC79A7")


def _label(hidden) -> str:
    return "-".join(str(int(h)) for h in hidden)


def learning_vs_postures(path: Path, curves, search=None, *, title: str = "",
                         unit: str = "output units²", options: FigureOptions = FigureOptions()) -> Path:
    """Validation (solid) and training (dashed) MSE against training postures, per hidden size;
    with a size search, a second panel of MSE against hidden size (the chosen one marked)."""
    k = 2 if search is not None else 1
    fig = new_figure(5.2 * k, 3.9)
    ax = fig.add_subplot(1, k, 1)
    for i, lc in enumerate(curves):
        c_val, c_train = _CURVE_PAIRS[i % len(_CURVE_PAIRS)]
        n = np.asarray(lc.n_train, dtype=float)
        ax.loglog(n, np.asarray(lc.mse_val, dtype=float), "o-", color=c_val,
                  label=f"hidden {_label(lc.hidden)}: validation")
        ax.loglog(n, np.asarray(lc.mse_train, dtype=float), "s--", color=c_train,
                  label=f"hidden {_label(lc.hidden)}: training")
    ax.set_xlabel("training postures")
    ax.set_ylabel(f"MSE ({unit})")
    ax.set_title(title or "Learning curve", fontsize=10)
    ax.legend(fontsize=7, frameon=False)
    style_axes(ax)
    if search is not None:
        ax2 = fig.add_subplot(1, k, 2)
        trials = list(search.trials)
        x = np.arange(len(trials))
        ax2.semilogy(x, [t.mse_val for t in trials], "o-", color=_SEARCH_PAIR[0],
                     label="size search: validation")
        ax2.semilogy(x, [t.mse_train for t in trials], "s--", color=_SEARCH_PAIR[1],
                     label="size search: training")
        j = [tuple(t.hidden) for t in trials].index(tuple(search.chosen))
        ax2.semilogy([j], [trials[j].mse_val], "*", ms=14, color="#000000", label="chosen")
        ax2.set_xticks(x, [f"{_label(t.hidden)}\n({t.n_params} w)" for t in trials], fontsize=8)
        ax2.set_xlabel("hidden size (weights)")
        ax2.set_title("Size search (same split)", fontsize=10)
        ax2.legend(fontsize=7, frameon=False)
        style_axes(ax2)
    return save(fig, path, options)

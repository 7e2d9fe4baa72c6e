"""Network sizes chosen by evidence: a validation search over hidden sizes, and learning curves.

The thesis fixes the sizes (10 hidden neurons for the calibration, two layers of 11 for the load
model). On takes of thousands of postures these underfit; on a few hundred a large network
overfits. :func:`fit_sized` trains every candidate size on the **same** train/validation/test
split and keeps the one with the lowest error on the validation postures, which are held out
from the weight fit (they only steer early stopping); the test postures are never looked at.

Selection rule (stated, not tuned): the smallest candidate whose validation MSE is within
:data:`SIZE_TOLERANCE` (2 %) of the best candidate's. A bigger network must therefore be
clearly better to be chosen; between near-ties the cheaper, less variable one wins. When the
largest candidate wins, the search doubles it once more (``grow``) rather than stop at its edge.
A candidate with more weights than training residuals (training postures x outputs) is not
tried: the data cannot determine it (if no candidate qualifies, the smallest is used).

:func:`learning_curve` refits one size on growing, nested subsets of the training postures (the
validation and test sets fixed) so a user sees whether more postures would still help: if the
validation error still falls at the full training set, recording more pays off.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from phshape.errors import InputError
from phshape.learn.mlp import n_params
from phshape.learn.training import FitResult, fit, split_indices

__all__ = [
    "CALIBRATION_CANDIDATES",
    "LOAD_MODEL_CANDIDATES",
    "SIZE_TOLERANCE",
    "LearningCurve",
    "SizeSearch",
    "SizeTrial",
    "StepTally",
    "choose_size",
    "fit_sized",
    "learning_curve",
    "planned_fits",
]

#: ``on_step(done, total)``: networks trained so far out of those expected (observes only).
OnStep = Callable[[int, int], None]


class StepTally:
    """One count of trained networks over successive sub-tasks, for a single ``on_step``.

    :meth:`sub` gives the ``on_step`` of the next sub-task (a size search, a learning curve):
    its ``(done, total)`` are added after the steps of the sub-tasks before it. The total grows
    when a sub-task announces more steps than counted for it; ``done`` never decreases and never
    exceeds the total. Each sub-task must end before the next one's :meth:`sub` is called.
    """

    def __init__(self, on_step: OnStep | None) -> None:
        self.on_step = on_step
        self.done = 0
        self.total = 0

    def sub(self, planned: int = 0) -> OnStep | None:
        """The ``on_step`` of the next sub-task (None when nobody observes); ``planned``: the
        steps already counted for it in :attr:`total`."""
        if self.on_step is None:
            return None
        base, counted = self.done, [int(planned)]

        def step(done: int, total: int) -> None:
            if total > counted[0]:
                self.total += total - counted[0]
                counted[0] = total
            self.done = base + min(done, counted[0])
            self.on_step(self.done, self.total)

        return step


#: Hidden sizes tried for the calibration networks (one hidden layer; the thesis's is 10).
CALIBRATION_CANDIDATES = ((5,), (10,), (20,), (40,))
#: Hidden sizes tried for the load model (two hidden layers; the thesis's is 11-11). Kept to
#: three, without growth: a 20-20 network already costs ~1.5 GFLOP per LM epoch on the bundled
#: takes' 3,000 residuals, and LM's J'J grows with the square of the weights.
LOAD_MODEL_CANDIDATES = ((5, 5), (11, 11), (20, 20))
#: A larger candidate is chosen only if its validation MSE is more than 2 % below every smaller
#: one's (the smallest candidate within 2 % of the best wins).
SIZE_TOLERANCE = 0.02


@dataclass(frozen=True)
class SizeTrial:
    """One candidate of a size search (MSEs in output units, NaN for an empty set)."""

    hidden: tuple
    n_params: int
    mse_train: float
    mse_val: float
    best_epoch: int
    stop_reason: str
    seconds: float


@dataclass(frozen=True)
class SizeSearch:
    """The candidates tried by :func:`fit_sized`, and the chosen hidden size."""

    trials: tuple
    chosen: tuple
    tolerance: float = SIZE_TOLERANCE
    #: hidden size -> its FitResult (not serialised; lets learning curves reuse the full fit)
    fits: dict = field(default_factory=dict, repr=False, compare=False)

    def to_dict(self) -> dict:
        """JSON-compatible summary (stored in model files and manifests)."""
        def num(v):
            return None if not np.isfinite(v) else float(v)

        return {
            "rule": f"smallest hidden size with validation MSE within {self.tolerance:.0%} of "
                    "the best",
            "chosen": list(self.chosen),
            "trials": [{"hidden": list(t.hidden), "n_params": t.n_params,
                        "mse_train": num(t.mse_train), "mse_val": num(t.mse_val),
                        "best_epoch": t.best_epoch, "stop_reason": t.stop_reason,
                        "seconds": round(t.seconds, 3)} for t in self.trials],
        }


def choose_size(trials: list[SizeTrial], tolerance: float = SIZE_TOLERANCE) -> SizeTrial:
    """The selection rule: the smallest trial (by weights) whose validation MSE is within
    ``tolerance`` of the best (training MSE where there is no validation set)."""
    scores = np.array([t.mse_val if np.isfinite(t.mse_val) else t.mse_train for t in trials])
    best = float(np.nanmin(scores))
    by_size = sorted(range(len(trials)), key=lambda i: trials[i].n_params)
    for i in by_size:
        if scores[i] <= best * (1.0 + tolerance):
            return trials[i]
    return trials[int(np.nanargmin(scores))]


def _first_candidates(cands, n_in: int, n_out: int, n_train: int) -> list:
    """The candidates a search tries before any growth (see :func:`fit_sized`)."""
    ok = [c for c in cands if n_params((n_in, *c, n_out)) <= n_train * n_out]
    return ok or [min(cands, key=sum)]


def planned_fits(n_samples: int, n_in: int, n_out: int, hidden, *,
                 candidates=CALIBRATION_CANDIDATES, seed: int = 0,
                 fractions=(0.70, 0.15, 0.15), split=None) -> int:
    """How many networks :func:`fit_sized` trains with these arguments before any growth."""
    if hidden is not None:
        return 1
    cands = [tuple(int(h) for h in np.atleast_1d(c)) for c in candidates]
    if not cands:
        return 0
    n_train = len(split[0]) if split is not None else len(
        split_indices(int(n_samples), fractions, seed)[0])
    return len(_first_candidates(cands, int(n_in), int(n_out), n_train))


def fit_sized(X, Y, hidden, *, candidates=CALIBRATION_CANDIDATES, seed: int = 0,
              fractions=(0.70, 0.15, 0.15), split=None, metadata: dict | None = None,
              tolerance: float = SIZE_TOLERANCE, grow: int = 1,
              on_step: OnStep | None = None, **fit_options) -> tuple[FitResult, SizeSearch | None]:
    """Fit with a fixed hidden size, or choose it among ``candidates`` by validation error.

    Parameters
    ----------
    X, Y, seed, fractions, split, metadata, **fit_options
        As :func:`phshape.learn.training.fit`; every candidate uses the same split and seed.
    hidden : sequence of int or None
        A fixed size (e.g. ``(10,)``, the thesis's), or None to search ``candidates``.
    candidates : sequence of tuple of int
    tolerance : float
        See :data:`SIZE_TOLERANCE`.
    grow : int
        If the largest candidate wins, double it and try again, at most ``grow`` times (the
        search does not stop at its own edge while the validation error still falls).
    on_step : callable, optional
        ``on_step(done, total)``: called before the first network and after each one, with the
        networks trained so far and the number expected (:func:`planned_fits`, plus one per
        growth step). It only observes: the fit is the same with or without it.

    Returns
    -------
    fit : FitResult
        The fit of the chosen size (its early stopping used the same validation set).
    search : SizeSearch or None
        None when ``hidden`` was fixed.
    """
    if hidden is not None:
        if on_step is not None:
            on_step(0, 1)
        res = fit(X, Y, hidden, seed=seed, fractions=fractions, split=split,
                  metadata=metadata, **fit_options)
        if on_step is not None:
            on_step(1, 1)
        return res, None
    cands = [tuple(int(h) for h in np.atleast_1d(c)) for c in candidates]
    if not cands:
        raise InputError("the size search needs at least one candidate hidden size.")
    if split is None:
        split = split_indices(np.asarray(X).shape[0], fractions, seed)
    trials, fits = [], {}

    def trial(c):
        t0 = time.perf_counter()
        res = fit(X, Y, c, seed=seed, split=split, metadata=metadata, **fit_options)
        trials.append(SizeTrial(hidden=c, n_params=n_params(res.model.layer_sizes),
                                mse_train=res.mse["train"], mse_val=res.mse["val"],
                                best_epoch=res.best_epoch, stop_reason=res.stop_reason,
                                seconds=time.perf_counter() - t0))
        fits[c] = res
        if on_step is not None:
            on_step(len(trials), len(tried))

    n_in, n_out = np.shape(X)[1], np.shape(Y)[1]
    n_res = len(split[0]) * n_out

    def admissible(c):
        return n_params((n_in, *c, n_out)) <= n_res

    tried = _first_candidates(cands, n_in, n_out, len(split[0]))
    if on_step is not None:
        on_step(0, len(tried))
    for c in tried:
        trial(c)
    chosen = choose_size(trials, tolerance)
    for _ in range(int(grow)):
        largest = max(tried, key=sum)
        bigger = tuple(2 * h for h in largest)  # the edge won: look one step beyond
        if chosen.hidden != largest or not admissible(bigger):
            break
        tried.append(bigger)
        trial(bigger)
        chosen = choose_size(trials, tolerance)
    return fits[chosen.hidden], SizeSearch(tuple(trials), chosen.hidden, tolerance, fits)


@dataclass(frozen=True, eq=False)
class LearningCurve:
    """Errors against the number of training postures (:func:`learning_curve`).

    Attributes
    ----------
    hidden : tuple of int
    n_train : ndarray of int, shape (k,)
        Training postures of each point (nested subsets of the full training set).
    mse_train, mse_val : ndarray, shape (k,)
        In output units; the validation set is the same at every point.
    n_val : int
    """

    hidden: tuple
    n_train: np.ndarray
    mse_train: np.ndarray
    mse_val: np.ndarray
    n_val: int

    def still_improving(self, margin: float = 0.05) -> bool:
        """Whether the last doubling-ish step still lowered the validation MSE by > ``margin``."""
        v = self.mse_val[np.isfinite(self.mse_val)]
        return bool(v.size >= 2 and v[-1] < (1.0 - margin) * v[-2])


def learning_curve(X, Y, hidden, *, seed: int = 0, fractions=(0.70, 0.15, 0.15),
                   shares=(0.25, 0.5, 1.0), full: FitResult | None = None,
                   on_step: OnStep | None = None, **fit_options) -> LearningCurve:
    """Refit ``hidden`` on growing shares of the training postures, same validation set.

    The split is :func:`~phshape.learn.training.split_indices` ``(n, fractions, seed)``, the one
    :func:`fit_sized` uses; the subsets are nested (prefixes of a seeded permutation of the
    training indices), each fit seeded by ``seed``. ``full``: the fit of ``hidden`` on the whole
    training set with that split and seed (e.g. from :attr:`SizeSearch.fits`), reused for the
    share 1 instead of fitting it again (it is the same fit). ``on_step(done, total)``: called
    before the first share and after each one, networks trained (or reused) out of the shares; it
    only observes.
    """
    X = np.asarray(X, dtype=float)
    tr, va, te = split_indices(X.shape[0], fractions, seed)
    order = np.random.default_rng(seed + 1).permutation(tr)
    n_tr, m_tr, m_va = [], [], []
    if on_step is not None:
        on_step(0, len(shares))
    for s in shares:
        k = max(2, int(round(float(s) * len(tr))))
        sub = np.sort(order[:k])
        if full is not None and k == len(tr):
            res = full
        else:
            res = fit(X, Y, hidden, seed=seed, split=(sub, va, te), **fit_options)
        n_tr.append(k)
        m_tr.append(res.mse["train"])
        m_va.append(res.mse["val"])
        if on_step is not None:
            on_step(len(n_tr), len(shares))
    return LearningCurve(tuple(int(h) for h in np.atleast_1d(hidden)), np.array(n_tr),
                         np.array(m_tr), np.array(m_va), int(len(va)))

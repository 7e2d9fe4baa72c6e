"""phshape.learn.sizing: hidden sizes chosen by validation error, learning curves."""

import numpy as np
import pytest

from phshape.errors import InputError
from phshape.learn import nn, sizing
from phshape.learn.training import split_indices


def _wavy(n, seed, noise=0.0):
    """A 2-D function with several bumps: a 2-neuron network cannot follow it, 12 can."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1.0, 1.0, (n, 2))
    Y = np.c_[np.sin(3.0 * X[:, 0]) * np.cos(2.5 * X[:, 1]) + 0.5 * np.sin(4.0 * X[:, 1])]
    return X, Y + rng.normal(0.0, noise, Y.shape)


@pytest.fixture(scope="module")
def searched():
    X, Y = _wavy(600, seed=1)
    res, search = sizing.fit_sized(X, Y, None, candidates=((2,), (12,)), seed=0,
                                   max_epochs=150, grow=0)
    return X, Y, res, search


def test_fixed_size_is_a_plain_fit():
    X, Y = _wavy(120, seed=2)
    res, search = sizing.fit_sized(X, Y, (4,), seed=3, max_epochs=20)
    ref = nn.fit(X, Y, (4,), seed=3, max_epochs=20)
    assert search is None
    assert np.array_equal(res.model.params(), ref.model.params())


def test_search_follows_the_stated_rule_and_prefers_capacity_when_needed(searched):
    X, Y, res, search = searched
    val = {t.hidden: t.mse_val for t in search.trials}
    # the rule, recomputed from the trials: smallest size within 2 % of the best validation MSE
    best = min(val.values())
    expected = min((h for h, v in val.items() if v <= best * (1 + sizing.SIZE_TOLERANCE)),
                   key=lambda h: sum(h))
    assert search.chosen == expected
    assert search.chosen == (12,)  # two neurons underfit the bumps by far
    assert val[(12,)] < 0.2 * val[(2,)]
    assert res.model.hidden == (12,)
    # the fit returned is the chosen candidate's, on the same split as every candidate
    tr, va, te = split_indices(len(X), (0.70, 0.15, 0.15), 0)
    assert all(np.array_equal(a, b) for a, b in zip(res.split, (tr, va, te), strict=True))
    assert res.mse["val"] == pytest.approx(val[(12,)], rel=0, abs=0)


def test_a_winning_edge_is_doubled_once():
    X, Y = _wavy(400, seed=7)
    calls = []
    _, search = sizing.fit_sized(X, Y, None, candidates=((1,), (3,)), seed=0, max_epochs=60,
                                 on_step=lambda d, t: calls.append((d, t)))
    sizes = [t.hidden for t in search.trials]
    assert sizes == [(1,), (3,), (6,)]  # 3 beats 1 on these bumps, so 6 is tried as well
    assert search.chosen == sizing.choose_size(list(search.trials)).hidden
    # networks trained out of those expected; the total grows by the one growth step
    assert calls == [(0, 2), (1, 2), (2, 2), (3, 3)]
    assert sizing.planned_fits(len(X), 2, 1, None, candidates=((1,), (3,))) == 2


def test_step_tally_adds_sub_tasks_into_one_monotone_count():
    calls = []
    tally = sizing.StepTally(lambda d, t: calls.append((d, t)))
    tally.total = 3
    first = tally.sub(3)              # counted in the total already
    for d in range(4):
        first(d, 3)
    second = tally.sub()              # announces its own steps, growing the total
    second(0, 2)
    second(1, 2)
    second(2, 3)                      # it extended by one
    second(3, 3)
    assert calls == [(0, 3), (1, 3), (2, 3), (3, 3), (3, 5), (4, 5), (5, 6), (6, 6)]
    assert sizing.StepTally(None).sub() is None


def test_learning_curve_reports_its_shares():
    X, Y = _wavy(80, seed=4)
    calls = []
    sizing.learning_curve(X, Y, (3,), max_epochs=5, on_step=lambda d, t: calls.append((d, t)))
    assert calls == [(0, 3), (1, 3), (2, 3), (3, 3)]


def test_near_ties_go_to_the_smaller_network():
    trials = [sizing.SizeTrial((20,), 100, 1.0, 1.010, 5, "validation", 0.0),
              sizing.SizeTrial((5,), 30, 1.0, 1.015, 5, "validation", 0.0),
              sizing.SizeTrial((40,), 200, 1.0, 1.000, 5, "validation", 0.0)]
    assert sizing.choose_size(trials, 0.02).hidden == (5,)
    assert sizing.choose_size(trials, 0.01).hidden == (20,)
    assert sizing.choose_size(trials, 0.0).hidden == (40,)


def test_the_test_postures_never_influence_the_choice():
    X, Y = _wavy(300, seed=4, noise=0.02)
    _, _, te = split_indices(len(X), (0.70, 0.15, 0.15), 0)
    Y_bad = Y.copy()
    Y_bad[te] = 1e3 * np.random.default_rng(5).normal(size=(len(te), 1))
    a, sa = sizing.fit_sized(X, Y, None, candidates=((2,), (6,)), seed=0, max_epochs=40)
    b, sb = sizing.fit_sized(X, Y_bad, None, candidates=((2,), (6,)), seed=0, max_epochs=40)
    assert sa.chosen == sb.chosen
    assert [t.mse_val for t in sa.trials] == [t.mse_val for t in sb.trials]
    assert np.array_equal(a.model.params(), b.model.params())


def test_search_summary_is_json_ready(searched):
    d = searched[3].to_dict()
    assert d["chosen"] == [12] and [t["hidden"] for t in d["trials"]] == [[2], [12]]
    assert "within 2%" in d["rule"]
    with pytest.raises(InputError, match="at least one candidate"):
        sizing.fit_sized(np.zeros((20, 2)), np.zeros((20, 1)), None, candidates=())


def test_learning_curve_grows_nested_training_sets_and_validation_error_falls():
    X, Y = _wavy(800, seed=6)
    lc = sizing.learning_curve(X, Y, (12,), seed=0, shares=(0.1, 0.5, 1.0), max_epochs=150)
    tr, va, _ = split_indices(len(X), (0.70, 0.15, 0.15), 0)
    assert list(lc.n_train) == [int(round(0.1 * len(tr))), int(round(0.5 * len(tr))), len(tr)]
    assert lc.n_val == len(va)
    assert lc.mse_val[-1] < 0.5 * lc.mse_val[0]  # 56 postures are far too few for 49 weights
    # at the full share the point is the plain fit on the whole training set
    full = nn.fit(X, Y, (12,), seed=0, max_epochs=150)
    assert lc.mse_val[-1] == pytest.approx(full.mse["val"], rel=1e-9)
    again = sizing.learning_curve(X, Y, (12,), seed=0, shares=(0.1, 0.5, 1.0), max_epochs=150,
                                  full=full)
    assert np.array_equal(again.mse_val, lc.mse_val)  # reusing the full fit changes nothing


def test_sizes_the_data_cannot_determine_are_not_tried():
    X, Y = _wavy(40, seed=8)  # 28 training postures x 1 output = 28 residuals
    _, search = sizing.fit_sized(X, Y, None, candidates=((2,), (5,), (20,)), seed=0,
                                 max_epochs=20)
    # weights: 2 -> 9, 5 -> 21, 20 -> 81 (> 28, skipped); 10 (41) is not tried either
    assert [t.hidden for t in search.trials][:2] == [(2,), (5,)]
    assert all(t.n_params <= 28 for t in search.trials)
    _, tiny = sizing.fit_sized(X[:6], Y[:6], None, candidates=((20,), (40,)), seed=0,
                               max_epochs=5)
    assert [t.hidden for t in tiny.trials] == [(20,)]  # none qualifies: the smallest

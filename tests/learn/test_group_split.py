"""The group split: validation and test samples are inputs the fit has not seen."""

from __future__ import annotations

import numpy as np
import pytest

from phshape.errors import InputError
from phshape.learn.training import group_split_indices, split_indices


def test_group_split_keeps_every_group_whole_and_covers_all_samples():
    rng = np.random.default_rng(4)
    groups = rng.integers(0, 64, size=668)       # a 4^3 grid of section inputs over 668 postures
    train, val, test = group_split_indices(groups, seed=2)
    assert np.array_equal(np.sort(np.concatenate([train, val, test])), np.arange(668))
    sets = [set(groups[i]) for i in (train, val, test)]
    assert not (sets[0] & sets[1] or sets[0] & sets[2] or sets[1] & sets[2])
    n_groups = len(set(groups))
    assert len(sets[1]) == round(0.15 * n_groups) and len(sets[2]) == round(0.15 * n_groups)
    # deterministic in the seed, as split_indices
    again = group_split_indices(groups, seed=2)
    assert all(np.array_equal(a, b) for a, b in zip((train, val, test), again))
    # a random split of the same samples shares inputs between training and validation
    rtrain, rval, _ = split_indices(668, seed=2)
    assert set(groups[rtrain]) & set(groups[rval])


def test_group_split_of_distinct_labels_is_a_split_of_the_samples():
    parts = group_split_indices(np.arange(20), seed=0)
    assert [p.size for p in parts] == [14, 3, 3]
    with pytest.raises(InputError):
        group_split_indices(np.zeros((3, 2)))

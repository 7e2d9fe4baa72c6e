"""train-hybrid's validation groups: postures sharing the inputs of a network's section."""

from __future__ import annotations

import numpy as np
import pandas as pd

from phshape.pipeline.hybrid import input_groups


def _frames(prefix="p", cols=None):
    grid = np.array([[a, b, c, d, e, f] for a in (0, 1) for b in (0, 1) for c in (0, 1)
                     for d in (0, 1) for e in (0, 1) for f in (0, 1)], dtype=float) * 0.5
    cols = cols or [f"{prefix}{i}" for i in range(1, 7)]
    return pd.DataFrame(grid, columns=cols)


def test_input_groups_follow_the_inputs_acting_on_each_section():
    g = input_groups(_frames())
    assert g["fk_section1"].max() + 1 == 8 and g["fk_section2"].max() + 1 == 8
    assert g["junction"].max() + 1 == 64
    # tendons of section 2 pull on section 1: its networks are grouped by every input
    t = input_groups(_frames(cols=[f"T{k}_{a}" for k in (1, 2) for a in (1, 2, 3)]), "tendon")
    assert t["fk_section1"].max() + 1 == 64 and t["fk_section2"].max() + 1 == 8
    assert input_groups(pd.DataFrame({"L1": [1.0]})) is None

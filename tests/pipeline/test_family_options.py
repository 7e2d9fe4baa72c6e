"""Families own their options (issue 23): each declares what ``from_hermite`` takes, checks it,
and the pipeline never tests a family name; a curve batch concatenates itself."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

import phshape.pipeline as pipeline_pkg
from phshape.curves import (
    CURVE_FAMILIES,
    DERIVED_FAMILIES,
    get_family,
    hermite_family,
    reference_family,
)
from phshape.errors import InputError
from phshape.pipeline.common import CurveOptions

QUINTIC = {"selection", "energy", "min_length", "max_length"}
#: Modules of pipeline/ that build, compare and report curves (issue 23: no family name tested).
CURVE_MODULES = ("common.py", "compare.py", "reconstruct.py", "measures.py", "takestream.py",
                 "streaming.py")


@pytest.mark.parametrize("name", [*CURVE_FAMILIES, *DERIVED_FAMILIES])
def test_each_family_rejects_options_it_does_not_declare_naming_the_valid_ones(name):
    cls = get_family(name)
    with pytest.raises(InputError) as err:
        cls.hermite_options({"selectoin": "cc"})
    msg = str(err.value)
    assert "selectoin" in msg and name in msg
    assert all(opt in msg for opt in cls.OPTIONS) or "valid options: none" in msg


def test_the_pool_of_shared_options_goes_to_the_families_that_declare_them():
    pool = CurveOptions(selection="cc", energy="total", min_length=200.0).curve_options()
    got = get_family("quintic-ph").hermite_options(pool, strict=False)
    assert got == {"selection": "cc", "energy": "total", "min_length": 200.0}
    # unset options: the family's defaults (None defaults are not passed)
    assert get_family("quintic-ph").hermite_options(CurveOptions().curve_options()) == {
        "selection": "min-energy", "energy": "bending"}
    for name in ("hermite", "bezier", "cubic-ph", "arc"):
        assert get_family(name).hermite_options(pool, strict=False) == {}
        with pytest.raises(InputError, match="valid options: none"):
            get_family(name).hermite_options(pool)
    # the calibrated quintic is built as its base family, with the base family's options
    assert set(get_family("quintic-ph-cal").OPTIONS) == QUINTIC
    assert hermite_family("quintic-ph-cal", corrected=True) is get_family("quintic-ph")
    assert hermite_family("quintic-ph-cal") is get_family("quintic-ph-cal")


def test_declared_options_are_keywords_of_from_hermite():
    import inspect
    for cls in CURVE_FAMILIES.values():
        params = inspect.signature(cls.from_hermite).parameters
        assert set(cls.OPTIONS) <= set(params), cls.family


def _hermite_data(n, seed=3):
    rng = np.random.default_rng(seed)
    base = np.zeros((n, 3))
    bt = np.tile([0.0, 0.0, 1.0], (n, 1))
    tip = np.column_stack([rng.uniform(-80, 80, n), rng.uniform(-80, 80, n),
                           rng.uniform(150, 240, n)])
    tt = tip / np.linalg.norm(tip, axis=1)[:, None]
    return base, bt, tip, tt


@pytest.mark.parametrize("name", ["hermite", "cubic-ph", "arc"])
def test_a_batch_concatenates_its_parts_frame_by_frame(name):
    cls = get_family(name)
    data = _hermite_data(9)
    whole = cls.from_hermite(*data, tangent_scale="chord")
    parts = [cls.from_hermite(*(a[s] for a in data), tangent_scale="chord")
             for s in (slice(0, 2), slice(2, 3), slice(3, 9))]
    joined = cls.concat(parts)
    assert type(joined) is cls and joined.n_frames == 9
    assert list(joined.status) == list(whole.status)
    # per-frame formulas (no search over the batch): the same bits as one build
    np.testing.assert_array_equal(joined.control_points, whole.control_points)
    for attr in cls._frame_attrs:
        assert np.asarray(getattr(joined, attr)).shape[0] == 9
        assert not np.asarray(getattr(joined, attr)).flags.writeable
    assert cls.concat(parts[:1]) is parts[0]


def test_concat_refuses_curves_of_two_families():
    data = _hermite_data(3)
    a = get_family("hermite").from_hermite(*data)
    b = get_family("arc").from_hermite(*data)
    with pytest.raises(InputError, match="not of one family"):
        get_family("hermite").concat([a, b])


def test_the_reference_curve_of_a_comparison_is_declared_by_the_families():
    assert reference_family(["hermite", "arc", "cubic-ph", "quintic-ph"]) == "quintic-ph"
    assert reference_family(["arc", "quintic-ph-cal", "cubic-ph"]) == "quintic-ph-cal"
    assert reference_family(["hermite", "cubic-ph"]) == "cubic-ph"
    assert reference_family(["arc", "hermite"]) == "arc"


def _family_tests(tree: ast.AST, names: set[str]) -> list[int]:
    """Lines comparing with a family name (==, !=, in, not in) or calling .startswith on one."""
    def is_name(node) -> bool:
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            return node.value in names or any(n.startswith(node.value) and len(node.value) > 2
                                              for n in names)
        if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
            return any(is_name(e) for e in node.elts)
        return False

    def forbidden(node) -> bool:
        if isinstance(node, ast.Compare):
            return any(is_name(x) for x in (node.left, *node.comparators))
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
            return node.func.attr in ("startswith", "endswith") and any(map(is_name, node.args))
        return isinstance(node, ast.comprehension) and is_name(node.iter)

    return sorted({getattr(node, "lineno", None) or node.iter.lineno
                   for node in ast.walk(tree) if forbidden(node)})


def test_no_family_name_is_tested_in_the_pipeline():
    names = set(CURVE_FAMILIES) | set(DERIVED_FAMILIES)
    folder = Path(pipeline_pkg.__file__).parent
    found = {}
    for mod in CURVE_MODULES:
        hits = _family_tests(ast.parse((folder / mod).read_text()), names)
        if hits:
            found[mod] = hits
    assert not found, f"family names tested in pipeline/ (module: lines): {found}"


def test_the_family_name_scan_sees_the_forms_it_forbids():
    names = {"quintic-ph", "cubic-ph"}
    src = ("a = f.startswith('quintic')\nb = 'quintic-ph' in curves\nc = fam == 'cubic-ph'\n"
           "d = next(c for c in ('quintic-ph', 'cubic-ph') if c in curves)\n"
           "e = fam == other\nf = 'x' in curves\n")
    assert _family_tests(ast.parse(src), names) == [1, 2, 3, 4]

"""phshape.learn.load_model: pairing, features, the load model and its JSON (thesis 4.3, Fig. 4.10)."""

import json
from pathlib import Path

import numpy as np
import pytest

from phshape.errors import InputError, ModelFileError
from phshape.learn import load_model as lm
from phshape.learn.nn import fit
from phshape.pipeline.load_model import read_load_model, write_load_model

DATA = Path(__file__).resolve().parents[2] / "data" / "cbha_loaded"
N_FRAMES = 40
FIT_MASSES = (0, 100, 150, 250, 300)
HOLDOUT = 200


def _take(mass: int) -> lm.TipPoses:
    from phshape.pipeline.load_model import read_tip_poses

    path = DATA / f"mass_{mass}g" / "take.csv"
    tp, _, _ = read_tip_poses(path, f"mass_{mass}g", None)
    k = slice(0, N_FRAMES)
    return lm.TipPoses(tp.name, tp.mass_g, tp.frame[k], tp.tip[k], tp.tip_tangent[k],
                       tp.valid[k], tp.sha256, tp.path)


@pytest.fixture(scope="module")
def takes():
    return {m: _take(m) for m in (*FIT_MASSES, HOLDOUT)}


@pytest.fixture(scope="module")
def trained(takes):
    pairs = lm.pair_by_frame(takes[0], [takes[m] for m in FIT_MASSES])
    res = fit(pairs.X, pairs.Y, hidden=(11, 11), seed=0, max_epochs=200)
    model = lm.LoadModel(network=res.model, masses_g=FIT_MASSES, holdout_masses_g=(HOLDOUT,),
                         config={"robot": {}, "base": {}, "tip": {}},
                         input_range={"min": tuple(pairs.X.min(0)),
                                      "max": tuple(pairs.X.max(0))})
    return model, pairs


# ---- the check -----------------------------------------------------------------------
def test_held_out_mass_is_predicted_better_than_the_free_load_pose(takes, trained):
    model, pairs = trained
    assert HOLDOUT not in set(pairs.mass_g.tolist())  # really held out
    free, loaded = takes[0], takes[HOLDOUT]
    tip, d = model.predict(free.tip, free.tip_tangent, float(HOLDOUT))
    err_mm, err_rad = lm.pose_errors(tip, d, loaded.tip, loaded.tip_tangent)
    base_mm, base_rad = lm.pose_errors(free.tip, free.tip_tangent, loaded.tip,
                                       loaded.tip_tangent)
    print(f"held-out {HOLDOUT} g tip error: model {err_mm.mean():.3f} mm "
          f"({np.degrees(err_rad).mean():.3f} deg), free-load pose {base_mm.mean():.3f} mm "
          f"({np.degrees(base_rad).mean():.3f} deg)")
    # The payload moves the tip by 15-20 mm at 200 g; the model must recover most of it.
    assert base_mm.mean() > 10.0
    assert err_mm.mean() < 0.1 * base_mm.mean()
    assert err_mm.max() < base_mm.min()
    assert np.degrees(err_rad).mean() < 0.2 * np.degrees(base_rad).mean()


def test_the_mass_input_matters(takes, trained):
    """A model that ignored the mass could not beat the baseline at two masses at once."""
    model, _ = trained
    free = takes[0]
    t100, _ = model.predict(free.tip, free.tip_tangent, 100.0)
    t300, _ = model.predict(free.tip, free.tip_tangent, 300.0)
    e100 = np.linalg.norm(t100 - takes[100].tip, axis=1).mean()
    e300 = np.linalg.norm(t300 - takes[300].tip, axis=1).mean()
    gap = np.linalg.norm(takes[100].tip - takes[300].tip, axis=1).mean()
    assert gap > 10.0
    assert max(e100, e300) < 0.1 * gap


def test_predicted_directions_are_unit(takes, trained):
    model, _ = trained
    _, d = model.predict(takes[0].tip, takes[0].tip_tangent, 175.0)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)


# ---- pairing and features ----------------------------------------------------------------------
def _synthetic(name, mass, frames, shift=0.0, invalid=()):
    frames = np.asarray(frames)
    tip = np.c_[frames * 1.0, frames * 2.0 + shift, np.full(frames.size, 200.0)]
    d = np.tile([0.0, 0.0, 2.0], (frames.size, 1))  # not unit: TipPoses renormalises
    valid = ~np.isin(frames, invalid)
    return lm.TipPoses(name, mass, frames, tip, d, valid)


def test_pairs_are_matched_by_frame_number_not_row_order():
    free = _synthetic("free", 0.0, [0, 1, 2, 3])
    loaded = _synthetic("m100", 100.0, [3, 1, 0, 2], shift=5.0, invalid=(2,))
    p = lm.pair_by_frame(free, [free, loaded])
    assert len(p) == 4 + 3
    rows = p.mass_g == 100.0
    assert sorted(p.frame[rows].tolist()) == [0, 1, 3]
    # output y of frame f is 2 f + 5 whatever the row order of the loaded take
    np.testing.assert_array_equal(p.Y[rows, 1], 2.0 * p.frame[rows] + 5.0)
    np.testing.assert_array_equal(p.X[rows, 1], 2.0 * p.frame[rows])
    np.testing.assert_array_equal(p.X[rows, 6], 100.0)
    np.testing.assert_allclose(p.X[:, 5], 1.0)
    assert p.dropped == {"free": 0, "m100": 1}


def test_pairing_refuses_mismatched_frames_and_a_loaded_free_take():
    free = _synthetic("free", 0.0, [0, 1, 2, 3])
    short = _synthetic("m50", 50.0, [0, 1, 2])
    with pytest.raises(InputError, match=r"m50 .*does not list the frames.*1 frame\(s\) only in free"):
        lm.pair_by_frame(free, [short])
    with pytest.raises(InputError, match="carries 50 g"):
        lm.pair_by_frame(short, [short])


def test_features_shapes_and_validation():
    X = lm.features([10.0, 0.0, 250.0], [0.0, 3.0, 4.0], 50.0)
    np.testing.assert_allclose(X, [[10.0, 0.0, 250.0, 0.0, 0.6, 0.8, 50.0]])
    with pytest.raises(InputError, match=r"`tip_tangent` must have shape \(n_frames, 3\), got \(2, 4\)"):
        lm.features(np.zeros((2, 3)), np.zeros((2, 4)), 0.0)
    with pytest.raises(InputError, match="mass_g"):
        lm.features(np.zeros((2, 3)), np.ones((2, 3)), -1.0)
    # a zero direction is a missing pose, not a division by zero
    assert np.all(np.isnan(lm.features([[0, 0, 1]], [[0, 0, 0]], 0.0)[0, 3:6]))


def test_pose_errors_small_angles_are_accurate():
    a = 1e-7
    _, ang = lm.pose_errors(np.zeros((1, 3)), [[0.0, 0.0, 1.0]], np.zeros((1, 3)),
                            [[np.sin(a), 0.0, np.cos(a)]])
    assert ang[0] == pytest.approx(a, rel=1e-6)


# ---- JSON ----------------------------------------------------------------------------------------
def test_json_round_trip_gives_identical_predictions(takes, trained, tmp_path):
    model, pairs = trained
    again = lm.LoadModel.from_dict(json.loads(json.dumps(model.to_dict())))
    a = model.predict_features(pairs.X)
    b = again.predict_features(pairs.X)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    path = tmp_path / "load_model.json"
    write_load_model(path, model)
    loaded = read_load_model(path)
    c = loaded.predict(takes[0].tip, takes[0].tip_tangent, 200.0)
    d = model.predict(takes[0].tip, takes[0].tip_tangent, 200.0)
    assert np.array_equal(c[0], d[0]) and np.array_equal(c[1], d[1])
    assert loaded.masses_g == tuple(float(m) for m in FIT_MASSES)
    assert loaded.holdout_masses_g == (float(HOLDOUT),)
    assert [p.name for p in tmp_path.iterdir()] == ["load_model.json"]
    assert b"pickle" not in path.read_bytes()


def _mutated(model, edit):
    d = json.loads(json.dumps(model.to_dict()))
    edit(d)
    return d


@pytest.mark.parametrize(("edit", "message"), [
    (lambda d: d.update(schema="phshape.mlp"), "expected schema 'phshape.load_model'"),
    (lambda d: d.update(version=2), "unsupported phshape.load_model version 2"),
    (lambda d: d.pop("network"), "missing key.*'network'"),
    (lambda d: d.update(extra=1), "unknown key.*'extra'"),
    (lambda d: d["inputs"].reverse(), "`inputs` must be"),
    (lambda d: d["network"]["layers"][0]["bias"].__setitem__(0, "x"), "network.layers\\[0\\].bias"),
    (lambda d: d["training"].update(masses_g=[0, -5]), "masses must be >= 0"),
    (lambda d: d["training"]["input_range"].update(min=[0.0]), "input_range.min: expected 7"),
])
def test_malformed_model_dicts_are_rejected_with_the_key(trained, edit, message):
    model, _ = trained
    with pytest.raises(ModelFileError, match=message):
        lm.LoadModel.from_dict(_mutated(model, edit))


def test_a_network_of_the_wrong_size_is_rejected(trained):
    model, _ = trained
    X = np.random.default_rng(0).normal(size=(30, 5))
    other = fit(X, X[:, :2], hidden=(3,), seed=0, max_epochs=2).model

    def swap(d):
        d["network"] = other.to_dict()

    with pytest.raises(ModelFileError, match="expected 7 inputs and 6 outputs"):
        lm.LoadModel.from_dict(_mutated(model, swap))


def test_corrupt_files_are_rejected_with_the_path(tmp_path, trained):
    bad = tmp_path / "load_model.json"
    bad.write_text('{"schema": "phshape.load_model", "version": 1,', encoding="utf-8")
    with pytest.raises(ModelFileError, match=r"load_model.json, line 1, column \d+: not valid JSON"):
        read_load_model(bad)
    model, _ = trained
    text = json.dumps(model.to_dict()).replace('"weight": [[', '"weight": [[NaN, ', 1)
    bad.write_text(text, encoding="utf-8")
    with pytest.raises(ModelFileError, match="non-finite"):
        read_load_model(bad)
    with pytest.raises(ModelFileError, match="file not found"):
        read_load_model(tmp_path / "missing.json")


def test_config_mismatch_is_refused():
    from phshape.take.config import load_config

    cfg = load_config(DATA / "mass_0g" / "config.toml")
    sig = lm.config_signature(cfg)
    lm.check_config(sig, cfg)  # same config: accepted
    other = json.loads(json.dumps(sig))
    other["robot"]["section_lengths_mm"] = [150.0, 120.0]
    with pytest.raises(ModelFileError, match=r"\[robot\] section_lengths_mm: model \[150.0, 120.0\]"):
        lm.check_config(other, cfg)


def test_out_of_range_flags_extrapolation(trained):
    model, pairs = trained
    X = pairs.X[:3].copy()
    assert not model.out_of_range(X).any()
    X[1, 6] = 500.0
    X[2, 0] = pairs.X[:, 0].max() + 1.0
    assert model.out_of_range(X).tolist() == [False, True, True]
    assert model.out_of_range(X, pose_only=True).tolist() == [False, False, True]


def test_loadmodel_imports_no_pandas_matplotlib_or_typer():
    import subprocess
    import sys

    code = ("import sys, phshape.learn.load_model\n"
            "print(','.join(m for m in ('pandas', 'matplotlib', 'typer') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""

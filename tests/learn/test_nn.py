"""phshape.learn.nn: the small LM-trained feed-forward network."""

import json

import numpy as np
import pytest

from phshape.errors import InputError, ModelFileError
from phshape.io.models import read_json, write_json_atomic
from phshape.learn import mlp, nn


def _smooth_data(n, seed):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1.0, 1.0, (n, 3)) * [30.0, 20.0, 1.0]  # mixed units, like mm and h
    u = X / [30.0, 20.0, 1.0]
    Y = np.c_[
        np.sin(1.5 * u[:, 0]) * u[:, 1],
        np.cos(1.2 * u[:, 1]) + u[:, 2] ** 2,
        u[:, 0] * u[:, 2] + 0.3 * u[:, 1],
    ] * [5.0, 2.0, 0.1]
    return X, Y


@pytest.fixture(scope="module")
def smooth_fit():
    X, Y = _smooth_data(300, seed=1)
    return X, Y, nn.fit(X, Y, hidden=(10,), seed=0, max_epochs=150)


def test_fit_smooth_function_beats_linear_baseline(smooth_fit):
    X, Y, res = smooth_fit
    tr, va, te = res.split
    # linear least-squares baseline (with intercept) trained on the same training samples
    A = np.c_[X, np.ones(len(X))]
    coef, *_ = np.linalg.lstsq(A[tr], Y[tr], rcond=None)
    lin_test = np.mean((A[te] @ coef - Y[te]) ** 2)
    nn_test = np.mean((res.model.predict(X[te]) - Y[te]) ** 2)
    assert nn_test == pytest.approx(res.mse["test"], rel=1e-12)
    assert nn_test < 0.01 * lin_test
    # small in absolute terms: the targets' variance is O(1)
    assert res.mse["test"] < 1e-3 * Y[te].var(axis=0).mean()
    assert res.learning_curve.shape == (len(res.learning_curve), 2)
    assert res.learning_curve[0, 0] > 100 * res.learning_curve[-1, 0]


def test_analytic_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    sizes = (4, 7, 5, 3)
    theta = rng.normal(0.0, 0.8, mlp.n_params(sizes))
    Xs = rng.uniform(-1.0, 1.0, (6, 4))
    ws, bs = mlp.unpack(theta, sizes)
    J = mlp.jacobian(ws, mlp.forward(ws, bs, Xs))
    assert J.shape == (6 * 3, theta.size)
    eps = 1e-6
    J_fd = np.empty_like(J)
    for k in range(theta.size):
        tp, tm = theta.copy(), theta.copy()
        tp[k] += eps
        tm[k] -= eps
        yp = mlp.forward(*mlp.unpack(tp, sizes), Xs)[-1].ravel()
        ym = mlp.forward(*mlp.unpack(tm, sizes), Xs)[-1].ravel()
        J_fd[:, k] = (yp - ym) / (2 * eps)
    np.testing.assert_allclose(J, J_fd, rtol=1e-6, atol=1e-8)


def test_json_round_trip_is_bit_identical(smooth_fit, tmp_path):
    X, _, res = smooth_fit
    model = res.model
    again = nn.MLP.from_dict(json.loads(json.dumps(model.to_dict())))
    assert np.array_equal(again.predict(X), model.predict(X))
    path = tmp_path / "model.json"
    write_json_atomic(path, model.to_dict())
    loaded = nn.MLP.from_dict(read_json(path), where=str(path))
    assert np.array_equal(loaded.predict(X), model.predict(X))
    assert loaded.layer_sizes == (3, 10, 3)
    assert [p.name for p in tmp_path.iterdir()] == ["model.json"]  # no temp file left behind


def _good_dict():
    X, Y = _smooth_data(40, seed=5)
    return nn.fit(X, Y, hidden=(4,), seed=0, max_epochs=3).model.to_dict()


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d.update(version=2), "unsupported phshape.mlp version 2"),
        (lambda d: d.update(schema="other"), "expected schema 'phshape.mlp'"),
        (lambda d: d.pop("layers"), "missing key(s) 'layers'"),
        (lambda d: d.update(extra=1), "unknown key(s) 'extra'"),
        (lambda d: d["layers"][0].update(weight=[[0.0] * 3] * 5), "layers[0].weight: expected shape (4, 3), got (5, 3)"),
        (lambda d: d["layers"][1]["bias"].__setitem__(0, float("nan")), "layers[1].bias: contains NaN"),
        (lambda d: d["input_scaling"].update(gain=[1.0, 0.0, 1.0]), "gains must be non-zero"),
        (lambda d: d.update(layer_sizes=[3, 4, 4, 3]), "`layers` must be a list of 3 layers"),
        (lambda d: d.update(activation="relu"), "only tanh hidden layers"),
    ],
)
def test_from_dict_rejects_bad_models(mutate, message):
    d = _good_dict()
    nn.MLP.from_dict(d)  # the unmodified dict is valid
    mutate(d)
    with pytest.raises(ModelFileError) as err:
        nn.MLP.from_dict(d, where="m.json")
    assert message in str(err.value)
    assert str(err.value).startswith("m.json")


def _load(path):
    return nn.MLP.from_dict(read_json(path), where=str(path))


def test_reading_rejects_corrupt_and_missing_files(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"schema": "phshape.mlp", "version": 1,\n  "layers": [1, 2')
    with pytest.raises(ModelFileError, match=r"bad\.json, line 2, column \d+: not valid JSON"):
        _load(bad)
    nan_file = tmp_path / "nan.json"
    nan_file.write_text('{"schema": NaN}')
    with pytest.raises(ModelFileError, match="non-finite number NaN"):
        _load(nan_file)
    with pytest.raises(ModelFileError, match="file not found"):
        _load(tmp_path / "absent.json")


def test_writing_refuses_non_finite_weights(tmp_path):
    d = _good_dict()
    model = nn.MLP.from_dict(d)
    broken = model.with_params(np.full(model.n_params, np.inf))
    with pytest.raises(ValueError):
        write_json_atomic(tmp_path / "m.json", broken.to_dict())
    assert list(tmp_path.iterdir()) == []


def test_early_stopping_keeps_best_validation_weights():
    # Tiny noisy set and a big network: the training error keeps falling while the validation
    # error rises, so the kept weights are not the last ones.
    rng = np.random.default_rng(0)
    x = rng.uniform(-1.0, 1.0, (60, 1))
    y = np.sin(3.0 * x) + rng.normal(0.0, 0.3, (60, 1))
    res = nn.fit(x, y, hidden=(25,), seed=0, fractions=(0.5, 0.25, 0.25), patience=6)
    curve = res.learning_curve
    assert res.stop_reason == "validation"
    assert len(curve) - 1 == res.best_epoch + 6
    assert curve[res.best_epoch, 1] == curve[:, 1].min()
    assert curve[-1, 0] < curve[res.best_epoch, 0]  # training error still fell ...
    assert curve[-1, 1] > curve[res.best_epoch, 1]  # ... while validation error rose
    _, va, _ = res.split
    val_mse = np.mean((res.model.predict(x[va]) - y[va]) ** 2)
    assert val_mse == pytest.approx(curve[res.best_epoch, 1], rel=1e-12)
    assert res.mse["val"] == pytest.approx(val_mse, rel=1e-12)


def test_fit_is_deterministic_for_a_seed():
    X, Y = _smooth_data(80, seed=2)
    a = nn.fit(X, Y, hidden=(5,), seed=7, max_epochs=20)
    b = nn.fit(X, Y, hidden=(5,), seed=7, max_epochs=20)
    c = nn.fit(X, Y, hidden=(5,), seed=8, max_epochs=20)
    assert np.array_equal(a.model.params(), b.model.params())
    assert np.array_equal(a.learning_curve, b.learning_curve)
    assert not np.array_equal(a.model.params(), c.model.params())


def test_two_hidden_layers_and_restarts():
    X, Y = _smooth_data(120, seed=4)
    res = nn.fit(X, Y[:, :2], hidden=(11, 11), seed=0, n_init=2, max_epochs=30)
    assert res.model.layer_sizes == (3, 11, 11, 2)
    assert res.restarts_val_mse.shape == (2,)
    assert res.restarts_val_mse[res.chosen_restart] == res.restarts_val_mse.min()
    assert res.model.predict(X).shape == (120, 2)


def test_scipy_lm_solver_also_fits():
    X, Y = _smooth_data(200, seed=6)
    res = nn.fit(X, Y, hidden=(8,), seed=0, solver="scipy-lm", max_epochs=30, chunk_nfev=10)
    assert res.solver == "scipy-lm"
    A = np.c_[X, np.ones(len(X))]
    tr, _, te = res.split
    coef, *_ = np.linalg.lstsq(A[tr], Y[tr], rcond=None)
    assert res.mse["test"] < 0.1 * np.mean((A[te] @ coef - Y[te]) ** 2)


def test_scipy_lm_with_fewer_residuals_than_weights_uses_ridge_rows():
    rng = np.random.default_rng(1)
    x = rng.uniform(-1.0, 1.0, (20, 1))
    res = nn.fit(x, np.sin(x), hidden=(20,), seed=0, solver="scipy-lm", max_epochs=5)
    assert res.solver == "scipy-lm+ridge"


def test_split_indices_is_a_deterministic_partition():
    tr, va, te = nn.split_indices(101, seed=3)
    assert (len(tr), len(va), len(te)) == (71, 15, 15)
    assert np.array_equal(np.sort(np.concatenate([tr, va, te])), np.arange(101))
    again = nn.split_indices(101, seed=3)
    assert all(np.array_equal(a, b) for a, b in zip((tr, va, te), again, strict=True))
    other = nn.split_indices(101, seed=4)
    assert not np.array_equal(tr, other[0])
    tr1, va1, te1 = nn.split_indices(2, seed=0)
    assert len(tr1) >= 1 and len(tr1) + len(va1) + len(te1) == 2
    with pytest.raises(InputError, match="summing to 1"):
        nn.split_indices(10, fractions=(0.7, 0.2, 0.2))


def test_predict_and_fit_validate_shapes():
    d = _good_dict()
    model = nn.MLP.from_dict(d)
    with pytest.raises(InputError, match=r"`X` must have shape \(n_samples, 3\), got \(5, 2\)"):
        model.predict(np.zeros((5, 2)))
    out = model.predict(np.array([[np.nan, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    assert np.all(np.isnan(out[0])) and np.all(np.isfinite(out[1]))
    with pytest.raises(InputError, match="NaN"):
        nn.fit(np.array([[np.nan]] * 10), np.zeros((10, 1)))
    with pytest.raises(InputError, match="same number of rows"):
        nn.fit(np.zeros((10, 1)), np.zeros((9, 1)))


def test_constant_input_column_is_passed_through():
    rng = np.random.default_rng(0)
    X = np.c_[rng.uniform(-1, 1, 50), np.full(50, 7.0)]
    res = nn.fit(X, X[:, :1] ** 2, hidden=(4,), seed=0, max_epochs=20)
    assert res.model.x_gain[1] == 1.0
    assert np.all(np.isfinite(res.model.predict(X)))

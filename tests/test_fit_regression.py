"""Ridge regression with a leave-one-out penalty (furfit.fit._regression), the estimator
of the fitter's curliness: against explicit refits, and its input checks."""

from __future__ import annotations

import numpy as np
import pytest

from furfit import InvalidInput
from furfit.fit._regression import PENALTIES, ridge_loo


def _data(samples=40, features=25, noise=0.1, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(samples, features)) * rng.uniform(0.1, 10.0, size=features) + rng.normal(size=features)
    w = rng.normal(size=features) / np.sqrt(features)
    Z = (X - X.mean(axis=0)) / X.std(axis=0)
    return X, Z @ w + 0.3 + noise * rng.normal(size=samples)


def _explicit(X, y, penalty, mean, scale):
    """Primal ridge on the given standardisation, intercept unpenalised."""
    Z = (X - mean) / scale
    w = np.linalg.solve(Z.T @ Z + penalty * np.eye(Z.shape[1]) - np.outer(Z.sum(0), Z.sum(0)) / len(y), Z.T @ (y - y.mean()))
    return w, y.mean() - (Z.mean(axis=0) @ w)


def test_against_the_primal_solution_and_explicit_leave_one_out_refits():
    X, y = _data()
    fit = ridge_loo(X, y)
    assert fit.penalty in PENALTIES
    w, b = _explicit(X, y, fit.penalty, fit.mean, fit.scale)
    np.testing.assert_allclose(fit.weights, w, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(fit.predict(X), (X - fit.mean) / fit.scale @ w + b, rtol=1e-8, atol=1e-10)
    # Leave-one-out by refitting without each sample (same standardisation: see the module).
    loo = []
    for i in range(len(y)):
        keep = np.arange(len(y)) != i
        w_i, b_i = _explicit(X[keep], y[keep], fit.penalty, fit.mean, fit.scale)
        loo.append(((X[i] - fit.mean) / fit.scale) @ w_i + b_i)
    np.testing.assert_allclose(fit.loo, loo, rtol=1e-7, atol=1e-9)
    assert fit.loo_rmse == pytest.approx(np.sqrt(np.mean((np.asarray(loo) - y) ** 2)))


def test_the_penalty_is_the_least_leave_one_out_error():
    X, y = _data()
    chosen = ridge_loo(X, y)
    for penalty in PENALTIES:
        assert chosen.loo_rmse <= ridge_loo(X, y, penalties=(penalty,)).loo_rmse + 1e-12
    # More noise asks for at least as much shrinkage.
    assert ridge_loo(*_data(noise=3.0)).penalty >= chosen.penalty


def test_recovers_a_linear_relation_and_ignores_constant_features():
    X, y = _data(samples=200, features=10, noise=0.01)
    X = np.concatenate([X, np.full((200, 1), 7.0)], axis=1)
    fit = ridge_loo(X, y, penalties=(1e-3,))
    assert fit.weights[-1] == 0.0 and fit.loo_rmse < 0.02
    new = X[:5] + 0.1
    assert np.all(np.isfinite(fit.predict(new)))


@pytest.mark.parametrize(
    "features, targets, match",
    [
        (np.zeros((5, 3)), np.zeros(4), "features must be"),
        (np.zeros(5), np.zeros(5), "features must be"),
        (np.zeros((2, 3)), np.zeros(2), "at least 3 samples"),
        (np.full((5, 3), np.nan), np.zeros(5), "finite"),
    ],
)
def test_bad_input(features, targets, match):
    with pytest.raises(InvalidInput, match=match):
        ridge_loo(features, targets)

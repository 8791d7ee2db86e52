"""Ridge regression with its penalty chosen by leave-one-out error (numpy).

The fitter estimates curliness by regressing it on the statistics of soft samples (with the
discrete generator's collisions) drawn around the fit (``regress_curliness``): few samples (tens), many statistics
(hundreds), so the regression is done in its kernel (dual) form, where leave-one-out
residuals have a closed form (Allen's PRESS: ``r_i / (1 − H_ii)``, H the hat matrix; the
features' standardisation is not redone without the left-out sample).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from jaxtyping import Float

from .._errors import InvalidInput

#: Penalties tried (on standardised features), the one with the least leave-one-out error kept.
PENALTIES = (1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0, 3000.0)


@dataclasses.dataclass(frozen=True)
class RidgeFit:
    """``predict(features)`` = standardised ``features`` · ``weights`` + ``intercept``.

    ``penalty`` the chosen one; ``loo`` the leave-one-out prediction of each training
    sample (the regression refitted without it) and ``loo_rmse`` their root mean squared
    error — an honest estimate of the prediction error for a new sample like these."""

    mean: np.ndarray
    scale: np.ndarray
    weights: np.ndarray
    intercept: float
    penalty: float
    loo: np.ndarray
    loo_rmse: float

    def predict(self, features: Float[np.ndarray, "... n"]) -> np.ndarray:
        return ((np.asarray(features, np.float64) - self.mean) / self.scale) @ self.weights + self.intercept


def ridge_loo(features: Float[np.ndarray, "samples n"], targets: Float[np.ndarray, " samples"], *, penalties=PENALTIES) -> RidgeFit:
    """Ridge regression of ``targets`` on ``features`` (each feature standardised by its
    spread over the samples; a feature that never moves gets weight 0), the penalty from
    ``penalties`` with the least leave-one-out (PRESS) squared error."""
    X = np.asarray(features, np.float64)
    y = np.asarray(targets, np.float64)
    if X.ndim != 2 or y.shape != (X.shape[0],):
        raise InvalidInput(f"features must be (samples, n) and targets (samples,), got {X.shape} and {y.shape}")
    if X.shape[0] < 3:
        raise InvalidInput(f"a leave-one-out ridge needs at least 3 samples, got {X.shape[0]}")
    if not (np.isfinite(X).all() and np.isfinite(y).all()):
        raise InvalidInput("features and targets must be finite")
    mean, spread = X.mean(axis=0), X.std(axis=0)
    scale = np.where(spread > 1e-12, spread, np.inf)  # a constant feature: standardised to 0
    Z = (X - mean) / scale
    centred = y - y.mean()
    gram = Z @ Z.T
    n = len(y)
    best = None
    for penalty in penalties:
        # Hat matrix of the centred problem; the intercept (the mean) adds 1/n to its diagonal.
        hat = gram @ np.linalg.inv(gram + penalty * np.eye(n))
        loo_residual = (centred - hat @ centred) / (1.0 - np.diag(hat) - 1.0 / n)
        error = float(np.mean(loo_residual**2))
        if best is None or error < best[0]:
            best = (error, penalty, loo_residual)
    error, penalty, loo_residual = best
    dual = np.linalg.solve(gram + penalty * np.eye(n), centred)
    return RidgeFit(
        mean=mean, scale=scale, weights=Z.T @ dual, intercept=float(y.mean()), penalty=float(penalty),
        loo=y - loo_residual, loo_rmse=float(np.sqrt(error)),
    )

"""Uncertainty of a fit: standard deviations of the fitted values from the Gauss–Newton
covariance of the whitened residuals at the solution, and the direction in parameter space
the statistics pin least (for a photo, usually the scale: hair width and count are seen in
pixels only)."""

from __future__ import annotations

import math
from typing import Callable, Mapping, Sequence

import numpy as np

from ._space import BOUNDS

#: Factor on the Gauss–Newton standard deviations of each value the bench calibrates,
#: measured on ``furfit bench fit`` (``bench/sd_calibration.py``) so that about 70 % of the
#: targets' errors lie within one sd and 90 % within two (docs/fitting.md, "Uncertainty").
SD_CALIBRATION: dict[str, float] = {"density": 25.4, "thickness": 8.2}
#: The factor of every other value (the nuisance: the bench gives it its truth, so nothing
#: calibrates it; the density and thickness factor of the first, 6-target calibration).
SD_CALIBRATION_OTHER = 4.0
#: Factor on the curliness regression's leave-one-out error, its sd (the same calibration).
CURLINESS_SD_CALIBRATION = 1.16
#: Forward-difference step on the solver's unconstrained variables.
STEP = 1e-2


def prior_sd(name: str) -> float:
    """The sd of a value spread evenly over its bound: what "not identified" reads as."""
    bound = BOUNDS[name]
    low, high = bound.screen_range()
    return (high - low) / math.sqrt(12.0)


def gauss_newton(residuals: Callable[[np.ndarray], np.ndarray], x: np.ndarray, names: Sequence[str], *, calibration: float | Mapping[str, float] | None = None, prior_rows: int = 0, at: np.ndarray | None = None) -> dict:
    """``sd`` by name (value units) and ``weakest`` (the least-pinned direction, its unit
    components by name, largest first, and its sd along it) at the solver's variables ``x``
    (of ``names``) for the whitened residual function ``residuals``.

    J is forward differences of the residuals; the covariance in x is s²·(JᵀJ)⁻¹ with s² the
    residual mean square over n − f degrees of freedom, mapped to values through each
    bound's derivative and scaled by ``calibration`` (one factor, or one per name; default
    :data:`SD_CALIBRATION`, else :data:`SD_CALIBRATION_OTHER`). An sd is capped at its
    bound's spread (range/√12): a value the statistics do not pin is reported as its bound
    allows. The last ``prior_rows`` residuals are priors (the scale prior): they count in
    J (the covariance is that of the objective the solver minimised) but not in s² nor in
    ``weakest``, the direction the statistics alone pin least. ``at``: ``residuals(x)``,
    when the caller has it (one evaluation fewer)."""
    if calibration is None:
        calibration = SD_CALIBRATION
    factors = np.array([calibration.get(name, SD_CALIBRATION_OTHER) if isinstance(calibration, Mapping) else float(calibration) for name in names])
    x = np.asarray(x, np.float64)
    r0 = np.asarray(residuals(x) if at is None else at, np.float64)
    n, f = len(r0), len(x)
    if f == 0:
        return {"sd": {}, "weakest": None}
    columns = []
    for i in range(f):
        step = np.zeros(f)
        step[i] = STEP
        columns.append((np.asarray(residuals(x + step), np.float64) - r0) / STEP)
    J = np.stack(columns, axis=1)
    slope = np.array([(float(BOUNDS[name].to_value(x[i] + STEP)) - float(BOUNDS[name].to_value(x[i]))) / STEP for i, name in enumerate(names)])
    slope = np.where(np.abs(slope) > 1e-12, slope, 1e-12)
    data = n - prior_rows
    variance = float(r0[:data] @ r0[:data]) / max(data - f, 1)
    J_values = J / slope  # residuals per unit of each value
    information = J_values[:data].T @ J_values[:data] / max(variance, 1e-12)
    posterior = J_values.T @ J_values / max(variance, 1e-12)  # s²·(JᵀJ)⁻¹ of the whole objective the solver minimised
    if not (np.isfinite(posterior).all() and np.isfinite(information).all()):
        return {"sd": {name: prior_sd(name) for name in names}, "weakest": None}
    covariance = np.linalg.pinv(posterior)
    caps = np.array([prior_sd(name) for name in names])
    sd = np.minimum(factors * np.sqrt(np.maximum(np.diag(covariance), 0.0)), caps)
    # The weakest direction in values scaled by their spreads (so that units do not decide it).
    scaled = information * np.outer(caps, caps)
    eigenvalues, vectors = np.linalg.eigh(scaled)
    direction = vectors[:, 0] / np.linalg.norm(vectors[:, 0])
    order = np.argsort(-np.abs(direction))
    weakest = {
        "components": {names[i]: round(float(direction[i]), 3) for i in order if abs(direction[i]) >= 0.2},
        # the factors' RMS weighted by the (unit) direction's squared components
        "sd_in_spreads": float(math.sqrt(float(direction**2 @ factors**2)) / math.sqrt(max(eigenvalues[0], 1e-300))),
    }
    return {"sd": {name: float(v) for name, v in zip(names, sd)}, "weakest": weakest}

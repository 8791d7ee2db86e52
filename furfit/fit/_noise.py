"""Noise of the statistics: the whitening that decorrelates their seed-to-seed noise (the
scales themselves are :func:`~furfit.fit._stats.statistic_scales`)."""

from __future__ import annotations

import numpy as np


def whitening(deviations: np.ndarray, *, dof: int, shrink: float = 0.5) -> np.ndarray:
    """(n, n) symmetric W with W·C·W = I for C the noise *correlation* of the statistics
    estimated from ``deviations`` (samples × n, each minus its point's mean; ``dof``
    degrees of freedom), shrunk by ``shrink`` towards the identity — few samples see many
    statistics, so only the strongest shared noise modes (a seed with more hairs moves
    coverage, quantiles and low rings together) are taken out. W removes correlation
    only: each statistic's weight stays that of its scale, floors included (so a
    statistic floored above its noise is not weighted back up)."""
    covariance = deviations.T @ deviations / max(dof, 1)
    sd = np.sqrt(np.maximum(np.diag(covariance), 1e-12))
    correlation = (1.0 - shrink) * covariance / np.outer(sd, sd) + shrink * np.eye(len(sd))
    # A statistic that never moved (a dark quantile of bald skin) is uncorrelated, not
    # down-weighted: its diagonal stays 1.
    np.fill_diagonal(correlation, 1.0)
    eigenvalues, vectors = np.linalg.eigh(correlation)
    return vectors @ np.diag(1.0 / np.sqrt(np.maximum(eigenvalues, 1e-6))) @ vectors.T

"""The curliness regression: curliness read off a target's statistics by a ridge regression
on soft samples drawn around the fit, each with the discrete generator's collisions."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import FitFailed
from ._problem import CompiledSteps, Problem, collision_outcomes
from ._regression import ridge_loo
from ._space import FUR, NAMES


#: Curliness regression: the samples' density and thickness are drawn
#: uniformly within this of the round's fit (so the regression learns to look past the
#: solver's small errors in them, which curliness trades against).
CURL_JITTER = 0.04
#: After the first round the samples' curliness spans this either side of the previous
#: answer: a ridge regression shrinks towards its samples' mean, so a first answer near
#: an end of [0, 1] is refined by samples centred on it.
CURL_WINDOW = 0.3


def curl_design(rng: np.random.Generator, samples: int, density: float, thickness: float, *, around: float | None = None, shuffle: bool = True) -> np.ndarray:
    """(samples, 3) (density, thickness, curliness) of a curliness regression's samples:
    curliness one per stratum of [0.02, 0.98] (or of :data:`CURL_WINDOW` either side of
    ``around``), in random order with ``shuffle``; density and thickness uniform within
    :data:`CURL_JITTER` of the given values, clipped to [0, 1]."""
    low, high = (0.02, 0.98) if around is None else (max(0.02, around - CURL_WINDOW), min(0.98, around + CURL_WINDOW))
    strata = rng.permutation(samples) if shuffle else np.arange(samples)
    curl = low + (high - low) * (strata + rng.uniform(size=samples)) / samples
    jitter = rng.uniform(-CURL_JITTER, CURL_JITTER, size=(samples, 2))
    return np.column_stack([np.clip(np.array([density, thickness]) + jitter, 0.0, 1.0), curl])


def regress_curliness(problem: Problem, compiled: CompiledSteps, key, x: np.ndarray, full: np.ndarray, base: np.ndarray, target, *, samples: int = 32, previous=None, around: float | None = None) -> tuple[dict, tuple[np.ndarray, np.ndarray]]:
    """Curliness of ``target`` (statistics) by regression on samples drawn around the
    solver's variables ``x``: ``samples`` soft renders (:meth:`Problem.render`), each with
    its own hair pool and that pool's collision outcome from the discrete generator
    (``place_hairs``), drawn by :func:`curl_design` (``around``: an earlier round's
    answer), the rest at the fit; their statistics regressed on curliness by ridge
    (:func:`~furfit.fit._regression.ridge_loo`, penalty by leave-one-out error), and the
    fit applied to the target, clipped to [0, 1]. ``previous`` — the (statistics,
    curliness) samples of earlier rounds — join the training set. Returns
    (``curliness``, ``sd`` (the leave-one-out RMS error, an estimate of this
    estimate's), ``penalty``, ``samples``, ``values`` and ``loo`` (each sample's
    curliness and its leave-one-out prediction): JSON-able; the training set, for the
    next round).

    Why a regression and not the solver or a loss scan: the soft model's derivative in
    curliness follows its one hair pool — where its hairs happen to fall — as much as the
    texture, and a scan of the loss over curliness at fixed density and thickness was
    thrown off by their small errors and the noise of its few pools (docs/fitting.md
    measures both). The regression uses only ensemble statistics, averages the noise of
    every sample, and is unbiased by construction over the range it is trained on. Why
    soft samples: trained on them, the regression reads curliness off discrete + GL
    images as well as one trained on discrete + GL samples (measured in docs/fitting.md;
    the collision outcome matters, the soft model's remaining bias does not), at a
    fraction of the cost."""
    index = {name: NAMES.index(name) for name in FUR}
    point = np.asarray(problem.values(jnp.asarray(x), jnp.asarray(full)), np.float32)
    rng = np.random.default_rng(np.asarray(jax.random.key_data(key)).ravel())
    design = curl_design(rng, samples, point[index["density"]], point[index["thickness"]], around=around)
    drawn = np.repeat(point[None], len(design), axis=0)
    drawn[:, [index[name] for name in FUR]] = design
    keys = jax.random.split(key, len(design))
    placements = collision_outcomes(problem.settings, keys, drawn)
    stats = np.asarray(compiled.samples(keys, jnp.asarray(drawn), jnp.asarray(base), jnp.asarray(placements)))
    values = design[:, 2]
    if previous is not None:
        stats, values = np.concatenate([previous[0], stats]), np.concatenate([previous[1], values])
    finite = np.isfinite(stats).all(axis=1)
    if finite.sum() < 3:
        raise FitFailed(f"curliness regression: only {int(finite.sum())} of {len(finite)} samples gave finite statistics")
    regression = ridge_loo(stats[finite], values[finite])
    curliness = float(np.clip(regression.predict(np.asarray(target, np.float64)), 0.0, 1.0))
    summary = {
        "curliness": curliness, "sd": regression.loo_rmse, "penalty": regression.penalty, "samples": int(finite.sum()),
        "values": values[finite].tolist(), "loo": regression.loo.tolist(),
    }
    return summary, (stats[finite], values[finite])

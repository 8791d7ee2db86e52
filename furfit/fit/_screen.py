"""The global screen: quasi-random points of the free box scored by the smooth model, the
residual scales and whitening measured where the target is, and the starts picked."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from . import _stats
from ._noise import whitening
from ._problem import Problem, statistic_names
from ._reference import gl_pool_renders
from ._refine import correction_context, effective_correction
from ._space import BOUNDS, NAMES
from ._strokes import comb_azimuth_candidates


#: Screen sub-ranges where the full bound is wider than a sensible first look.
SCREEN_RANGES = {
    "comb_tilt": (0.4, 1.4),
    "fur_length": (10.0, 80.0),
    "fur_tint_red": (-0.2, 0.2),
    "fur_tint_blue": (-0.2, 0.2),
    "skin_gain": (0.6, 1.6),
    "exponent": (10.0, 200.0),
}
#: Free parameters the screen does not search but holds, at a value the solver can move
#: from: the hair-brightness range's low end, whose thesis value 0 is its bound (where
#: the logistic's gradient vanishes). Searched too, it took a screen dimension and
#: Levenberg–Marquardt's steps from the comb and density (``bench fit --nuisance``,
#: docs/fitting.md).
SCREEN_HELD = {"variance_low": 0.1}


def screen_points(problem: Problem, count: int, seed: int, full: np.ndarray, *, stroke: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``count`` scrambled-Sobol points (free variables x) over the screen ranges, after
    the starting point itself (the defaults and any known values), and each point's
    side (0 or 1). Free parameters of :data:`SCREEN_HELD` take their held value in
    every point; with a scale prior the scale is drawn from its bulk (±2 sd about the
    convention): screened over the whole bound, the starts took any scale along the
    valley the statistics leave open, and Levenberg–Marquardt, with thickness against
    its bound there, could not walk back (docs/fitting.md).

    With a ``stroke`` angle (the photo's, :func:`stroke_orientation`) and the comb
    azimuth free, each point's azimuth is not drawn but one of the two that make its
    hairs lie along the photo's strokes (:func:`comb_azimuth_candidates` at its tilt and
    length): the first for the starting point, otherwise the one its Sobol coordinate
    picks — its side. Without, every side is 0."""
    from scipy.stats import qmc

    f = len(problem.free)
    if f == 0:
        return np.zeros((1, 0), np.float32), np.zeros(1, np.int64)
    searched = [name for name in problem.free if name not in SCREEN_HELD]
    unit = qmc.Sobol(d=len(searched), scramble=True, seed=seed).random_base2(math.ceil(math.log2(count)))[:count] if count and searched else np.zeros((count, len(searched)))
    values = np.empty((count + 1, f))
    for i, name in enumerate(problem.free):
        if name in SCREEN_HELD:
            values[:, i] = SCREEN_HELD[name]
            continue
        bound, u = BOUNDS[name], unit[:, searched.index(name)]
        low, high = SCREEN_RANGES.get(name, bound.screen_range())
        if name == "pixels_per_texel" and problem.has_scale_prior:  # the prior's bulk, ±2 sd about the convention
            low, high = (float(full[NAMES.index(name)] * math.exp(side * 2.0 * problem.scale_prior)) for side in (-1, 1))
        if bound.kind == "log":
            values[1:, i] = np.exp(np.log(low) + (np.log(high) - np.log(low)) * u)
        else:
            values[1:, i] = low + (high - low) * u
        values[0, i] = full[NAMES.index(name)]
    sides = np.zeros(count + 1, np.int64)
    if stroke is not None and "comb_azimuth" in problem.free:

        def column(name):
            return values[:, problem.free.index(name)] if name in problem.free else np.full(count + 1, full[NAMES.index(name)])

        candidates = comb_azimuth_candidates(problem.view, column("comb_tilt"), column("fur_length"), stroke)
        a = problem.free.index("comb_azimuth")
        sides[1:] = unit[:, searched.index("comb_azimuth")] >= 0.5
        values[:, a] = candidates[np.arange(count + 1), sides]
    xs = np.column_stack([BOUNDS[name].to_free(values[:, i]) for i, name in enumerate(problem.free)])
    return xs.astype(np.float32), sides


def pick_starts(losses: np.ndarray, sides: np.ndarray, starts: int) -> np.ndarray:
    """Indices of ``starts`` screen points, taking the sides in turn (each side's points
    by loss; the side with the better best point first) until one runs out, then the
    rest by loss: a photo's strokes leave the comb direction two-sided, and only the
    GL-corrected refinement tells the sides apart."""
    order = np.argsort(losses, kind="stable")
    by_side = sorted((list(order[sides[order] == side]) for side in np.unique(sides)), key=lambda ranked: losses[ranked[0]])
    turns = [ranked[rank] for rank in range(min(map(len, by_side))) for ranked in by_side]
    taken = set(turns)
    rest = [i for i in order if i not in taken]
    return np.asarray((turns + rest)[:starts])



def screen_starts(problem, compiled, opts, key, noise_key, seed, targets, fulls, base_vectors, strokes, report, *, points=None, spread=None):
    """Score the screen's quasi-random points against each target with the smooth model:
    per target the best ``opts.starts`` points, the statistic scales, the whitening and
    the best screen loss. Targets with the same known values share their screen renders.
    ``strokes`` holds per target its photo's stroke angle, or ``None``: with an angle the
    points' comb azimuths lie along it and the starts take both ways
    (:func:`screen_points`, :func:`pick_starts`).

    The scales need the seed-to-seed noise *where the target is* (near-bald points of the
    box are far noisier): the points are first ranked with each statistic scaled by its
    spread over the screen, then the best few are rendered again with a second hair pool
    and :func:`~furfit.fit._stats.statistic_scales` turns the pairs into scales. With the
    ``"gl"`` correction the best two are also drawn by the discrete generator and GL with
    four hair pools each, and each scale is the larger of the two: the smooth model
    underrates the noise of the discrete pipeline (its low-frequency spectrum and dark
    quantiles vary several times more from seed to seed: docs/fitting.md), and the
    targets are discrete. Those
    eight GL samples also give the whitening (:func:`whitening`): the statistics see the
    same hairs, so their noise is strongly correlated, and weighting them as independent
    throws away about half of what they know (docs/fitting.md). Without GL the whitening
    is the identity.

    The starts are picked on the statistics plus, when the problem has one, the scale
    prior's entry (:meth:`Problem.scale_prior_residual`), as the solver sees them.

    Returns (starts, scales, whitenings, screen losses, seed floors): the seed floor of a
    target is the loss between two of those GL hair pools of one point, with its scales
    and whitening — what a perfect fit's loss would be (NaN without GL).

    ``points``: per target its own (xs, sides) instead of the quasi-random box (the
    amortised start's, :func:`~furfit.fit._amortised.amortised_points`); ``spread``: the
    statistics' spread over the box (the regressor's training samples) instead of over
    the points — a few points near the answer do not span it."""
    correction = effective_correction(problem, opts.correction)
    ctx = correction_context(correction)
    x0s, scales, whitens, best_losses, floors = [], [], [], [], []
    cache: dict = {}
    groups = _stats.group_index(statistic_names(problem))
    for j in range(len(targets)):
        xs, sides = screen_points(problem, opts.screen, seed, fulls[j], stroke=strokes[j]) if points is None else points[j]
        full, base = jnp.asarray(fulls[j]), jnp.asarray(base_vectors[j])
        signature = (fulls[j].tobytes(), base_vectors[j].tobytes(), strokes[j], xs.tobytes())
        if signature not in cache:
            cache[signature] = np.asarray(compiled.screen(key, jnp.asarray(xs), full, base))
        stats = cache[signature]
        spread_samples = stats if spread is None else None
        box = (stats.std(axis=0) if spread is None else np.asarray(spread)) + 1e-6
        rough = np.mean(((stats - targets[j]) / box) ** 2, axis=-1)
        near = np.argsort(np.where(np.isfinite(rough), rough, np.inf), kind="stable")[: max(2, min(8, len(xs)))]
        repeat = np.asarray(compiled.screen(noise_key, jnp.asarray(xs[near]), full, base))
        def scales_of(samples):
            """statistic_scales with the box's spread: the points' own, or the given one."""
            return np.asarray(_stats.statistic_scales(samples, spread_samples=spread_samples, spread=spread, groups=groups))

        scale = scales_of(np.stack([stats[near], repeat], axis=1))
        whiten = np.eye(len(scale), dtype=np.float32)
        floor = np.nan
        if correction == "gl":
            gl = np.stack([
                np.asarray(compiled.image_stats(jnp.asarray(gl_pool_renders(problem, jax.random.fold_in(noise_key, i), np.asarray(problem.values(jnp.asarray(xs[i]), full)), base_vectors[j], pools=4, ctx=ctx))))
                for i in near[:2]
            ])
            scale = np.maximum(scale, scales_of(gl))
            whiten = whitening((gl - gl.mean(axis=1, keepdims=True)).reshape(-1, gl.shape[-1]) / scale, dof=gl.shape[0] * (gl.shape[1] - 1)).astype(np.float32)
            pairs = [(p, a, b) for p in range(gl.shape[0]) for a in range(gl.shape[1]) for b in range(a + 1, gl.shape[1])]
            floor = float(np.mean([np.mean((whiten @ ((gl[p, a] - gl[p, b]) / scale)) ** 2) for p, a, b in pairs]))
        losses = np.mean(((stats - targets[j]) / scale) ** 2, axis=-1)
        if problem.has_scale_prior:  # ranked on the fit's objective: the statistics and the scale prior
            prior = np.asarray(problem.scale_prior_residual(jnp.asarray(xs), full))
            losses = (losses * stats.shape[-1] + prior**2) / (stats.shape[-1] + 1)
        losses = np.where(np.isfinite(losses), losses, np.inf)
        best = pick_starts(losses, sides, opts.starts)
        x0s.append(xs[best])
        scales.append(scale)
        whitens.append(whiten)
        best_losses.append(float(losses[best[0]]))
        floors.append(floor)
        report(j + 1)
    return x0s, np.stack(scales), np.stack(whitens), best_losses, floors

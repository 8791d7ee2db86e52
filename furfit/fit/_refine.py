"""Refinement: rounds of Levenberg–Marquardt from each photo's starts on the smooth soft
model plus a per-round correction, and the closed-form exposure at the end."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import NoGLContext
from ..render._patch import PatchView
from . import _stats
from ._curliness import regress_curliness
from ._reference import gl_pool_renders
from ._space import NAMES

_LUMA = np.asarray(_stats.LUMA)


#: What the per-round offset added to the smooth soft model stands for (see :func:`refine_rounds`).
CORRECTIONS = ("gl", "collisions", "none")


def effective_correction(problem, correction: str) -> str:
    """``correction``, except that GL draws the flat patch only: a furry sphere (lighting
    fits) keeps the collision offset."""
    if correction == "gl" and not all(isinstance(v, PatchView) for v in problem.views):
        return "collisions"
    return correction


def correction_context(correction: str):
    """The GL context the ``"gl"`` correction draws with (``None`` for the others): the
    process's one shared context (``furfit.render.default_context``), the one the CLI and
    the renders of a fit use too."""
    if correction != "gl":
        return None
    from ..render import default_context

    try:
        return default_context()
    except NoGLContext as error:
        raise NoGLContext(f"{error}; fit with correction='collisions' (CLI --correction collisions) to work without GL") from None


def refine_rounds(problem, compiled, opts, key, x0s, targets, scales, whitens, fulls, base_vectors, regress, report) -> dict:
    """``opts.rounds`` rounds of Levenberg–Marquardt from each photo's starts.

    The solver works on the smooth soft model (every hair its first attempt, overlaps
    allowed: the density gradient intact) plus a constant offset per start, refreshed
    before each round at the current parameters. ``opts.correction``:

    * ``"gl"`` (default): the statistics of the fitter's own hair pools drawn by the
      *discrete* generator (``generate_typeset`` with the pool keys: the same hairs,
      collisions, integer truncation and fill) and the *GL* renderer, minus the smooth
      model's. The soft model then only supplies the Jacobian; at a converged round the
      residual is that of the discrete generator and GL pipeline (what the viewer shows),
      and the soft renderer's remaining bias against it (measured in docs/fitting.md)
      no longer moves the fit.
    * ``"collisions"``: the soft model with the discrete generator's collision outcome
      (``place_hairs``) minus without (no GL needed).
    * ``"none"``: no offset.

    With ``regress`` curliness is not among the solver's variables: after each round it
    is set, for every start of a photo, by :func:`regress_curliness` around the photo's
    best start, its training samples pooled over the rounds (``fulls`` is updated in
    place).

    Photos are dispatched round-robin over the JAX devices (asynchronously, so they run
    in parallel). Returns arrays per photo and start: ``x``, ``losses`` (of the corrected
    model at ``x``), ``steps``, ``codes``, ``offsets``, ``placements``, and per photo its
    ``regressions``.
    """
    devices = jax.devices()
    correction = effective_correction(problem, opts.correction)
    ctx = correction_context(correction)
    B, K = x0s.shape[:2]
    x = np.array(x0s)
    n = targets.shape[-1]
    offsets = np.zeros((B, K, n), np.float32)
    placements = np.zeros((B, K, problem.pools, problem.settings.max_hairs), np.int32)
    regressions: list[list[dict]] = [[] for _ in range(B)]
    training: list = [None] * B
    losses = np.full((B, K), np.inf)
    steps = np.zeros((B, K), np.int64)
    codes = np.zeros((B, K), np.int64)
    # Every point each start has been at (its screen point, then after each round): the
    # fit returns the best of them, never a later, worse one.
    history = [[[x[b, k].copy()] for k in range(K)] for b in range(B)]

    # Each correction by the point it was made at (the solver's variables and the full
    # vector: it depends on nothing else of a photo), so that a point met again — two
    # starts at one point, a round's start scored again with curliness unchanged —
    # reuses its renders: (placements, offset, corrected statistics).
    made: dict = {}

    def correct(b, k):
        """Refresh the offset (and placements) of start k of photo b at x[b, k]."""
        if correction == "none" or not np.isfinite(x[b, k]).all():
            return
        point = (b, np.asarray(x[b, k], np.float32).tobytes(), np.asarray(fulls[b], np.float32).tobytes())
        if point not in made:
            full = np.asarray(problem.values(jnp.asarray(x[b, k]), jnp.asarray(fulls[b])))
            placement = problem.placements(key, full)
            base = jnp.asarray(base_vectors[b])
            if correction == "gl":
                corrected = np.mean(np.asarray(compiled.image_stats(jnp.asarray(gl_pool_renders(problem, key, full, base_vectors[b], ctx=ctx)))), axis=0)
            else:
                corrected = np.asarray(compiled.placed(key, jnp.asarray(full), base, jnp.asarray(placement)))
            smooth = np.asarray(compiled.screen(key, jnp.asarray(x[b, k][None]), jnp.asarray(fulls[b]), base))[0]
            made[point] = (placement, corrected - smooth, corrected)
        placements[b, k], offsets[b, k], _ = made[point]
        return made[point][2]

    for round_ in range(opts.rounds):
        report("solver steps", round_ * opts.steps, opts.rounds * opts.steps)
        for b in range(B):
            for k in range(K):
                correct(b, k)
        pending = []
        for b in range(B):
            args = [np.asarray(a) for a in (x[b], targets[b], scales[b], fulls[b], base_vectors[b], offsets[b], whitens[b])]
            if len(devices) > 1:  # committed only to spread photos: a committed argument lowers to another compile-cache key than the prefetch's
                args = [jax.device_put(a, devices[b % len(devices)]) for a in args]
            pending.append(compiled.refine(args[0], key, *args[1:]) if problem.free else None)
        round_losses = np.zeros((B, K))
        for b, out in enumerate(pending):
            if out is None:
                continue  # nothing for the solver: curliness alone, by regression
            x_new, round_losses[b], round_steps, code = (np.asarray(a) for a in out)
            # A start whose round went non-finite keeps its previous point.
            ok = np.isfinite(x_new).all(axis=-1)
            x[b] = np.where(ok[:, None], x_new, x[b])
            codes[b] = code
            steps[b] += round_steps
            for k in range(K):
                history[b][k].append(x[b, k].copy())
        if regress:
            for b in range(B):
                best = int(np.argmin(np.where(np.isfinite(round_losses[b]), round_losses[b], np.inf)))
                summary, training[b] = regress_curliness(
                    problem, compiled, jax.random.fold_in(key, 7 + round_), x[b, best], fulls[b], base_vectors[b], targets[b],
                    samples=opts.curl_samples, previous=training[b], around=regressions[b][-1]["curliness"] if regressions[b] else None,
                )
                regressions[b].append(summary)
                fulls[b, NAMES.index("curliness")] = summary["curliness"]
                report("curliness samples", (round_ * B + b + 1) * opts.curl_samples, opts.rounds * B * opts.curl_samples)
    report("solver steps", opts.rounds * opts.steps, opts.rounds * opts.steps)
    def corrected_loss(b, k) -> float:
        """The loss of start k of photo b at x[b, k], its correction refreshed there."""
        if not np.isfinite(x[b, k]).all():
            return np.inf  # a start that never left NaN keeps an infinite loss
        corrected = correct(b, k)
        if corrected is None:  # no correction: the smooth model's own residuals
            args = (key, jnp.asarray(targets[b]), jnp.asarray(scales[b]), jnp.asarray(fulls[b]), jnp.asarray(base_vectors[b]), jnp.asarray(offsets[b, k]), jnp.asarray(whitens[b]))
            r = np.asarray(compiled.residuals(jnp.asarray(x[b, k]), args))
        else:  # smooth model + offset is the corrected statistics: no second soft render
            r = np.asarray(problem.statistics_residuals(*(jnp.asarray(a) for a in (corrected, x[b, k], targets[b], scales[b], fulls[b], whitens[b]))))
        loss = float(np.mean(r**2))
        return loss if np.isfinite(loss) else np.inf

    # Each start's points are scored on the final objective (the last correction and
    # regressed curliness); the start keeps its best, the last one on ties.
    kept = np.zeros((B, K), np.int64)  # index into the start's history: 0 the screen point, r after round r
    screen_losses = np.full(B, np.inf)
    for b in range(B):
        for k in range(K):
            report("scoring", b * K + k, B * K)
            scored = []
            for point in history[b][k]:
                x[b, k] = point
                scored.append((corrected_loss(b, k), offsets[b, k].copy(), placements[b, k].copy()))
            if k == 0:
                screen_losses[b] = scored[0][0]  # the screen's best point
            best = len(scored) - 1 - int(np.argmin([loss for loss, _, _ in scored][::-1]))
            kept[b, k] = best
            x[b, k] = history[b][k][best]
            losses[b, k], offsets[b, k], placements[b, k] = scored[best]
    return {"x": x, "losses": losses, "steps": steps, "codes": codes, "offsets": offsets, "placements": placements, "regressions": regressions, "kept": kept, "screen_losses": screen_losses}


def solve_exposure(problem, compiled, key, full, base, placements, images: np.ndarray) -> float:
    """The exposure that matches the render's mean luminance to the photo's (the
    statistics are blind to it). Two multiplicative updates, so clipping is allowed for."""
    exposure = base.exposure
    target = float(np.mean(images @ _LUMA))
    pool_key = problem.pool_keys(key)[0]
    placement = jnp.asarray(placements[0]) if problem.collisions else None
    for _ in range(2):
        render = np.asarray(compiled.render(pool_key, jnp.asarray(full), jnp.asarray(dataclasses.replace(base, exposure=exposure).vector()), placement))
        mean = float(np.mean(render @ _LUMA))
        if not np.isfinite(mean) or mean <= 1e-6:
            break
        exposure = float(np.clip(exposure * target / mean, 1e-3, 1e3))
    return exposure

"""Validation of the photo fitter without inverse crime, and what its statistics identify.

Targets are made by the DISCRETE generator (``generate_typeset``) through the GL renderer
(``render_patch_gl``) with seeds the fitter never sees; the fitter only ever renders with
the soft renderer and its own key. :func:`validate` runs ``furfit bench fit``;
:func:`identifiability` reports, from the Jacobian of the normalised statistics, which
parameters one view pins down (condition numbers and Cramér–Rao standard deviations).
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import InvalidInput
from ..model._params import FurParams, GeneratorSettings
from ..render._patch import PatchView
from . import _photo, _stats

#: The bench's scene: 128×128 pixels at 0.5 pixels per texel (the whole 256-texel tile, so
#: every hair of the type set is seen once), hairs combed 1 rad from the normal, seen
#: 0.6 rad from the normal, dark skin under lighter fur (as in a photo of fur) and the
#: exposure doubled to suit it.
BENCH_VIEW = PatchView(height=128, width=128, pixels_per_texel=0.5, skin_colour=jnp.array([0.12, 0.08, 0.06]), exposure=2.0)
#: The second view of ``--views 2``: the same patch seen straight down, where curl's
#: sideways wander of each hair's path shows most (docs/fitting.md measures it).
TOP_VIEW = dataclasses.replace(BENCH_VIEW, view_elevation=0.0)
#: (d, t, c) of the bench grid: 3 × 3 × 3 over [0.2, 0.9]³.
GRID_LEVELS = (0.2, 0.55, 0.9)
#: Target seeds start here; the seed-to-seed floor uses a second set. The fitter's own
#: key is ``jax.random.key(--seed)`` (default 0), never one of these.
TARGET_SEED, FLOOR_SEED, WARMUP_SEED = 10_000, 20_000, 30_000
#: Seeds of :func:`curliness_regression_error`'s samples (and its draw of their values).
REGRESSION_SEED = 50_000


def bench_grid(count: int) -> list[tuple[float, float, float]]:
    """``count`` (d, t, c) targets: the 27-point grid, repeated (with new seeds) if longer."""
    grid = list(itertools.product(GRID_LEVELS, repeat=3))
    return [grid[i % len(grid)] for i in range(count)]


#: The nuisance values each ``--nuisance`` row reports, fitted against true.
NUISANCE_CHECKED = ("comb_tilt", "comb_azimuth", "fur_length", "pixels_per_texel", "variance_low")


def _nuisance_truth(view: PatchView) -> dict:
    return {
        "comb_tilt": float(view.comb_tilt),
        "comb_azimuth": float(view.comb_azimuth),
        "fur_length": float(view.fur_length),
        "pixels_per_texel": float(view.pixels_per_texel),
        "variance_low": float(_photo.FIT_SETTINGS.variance_range[0]),
        "fur_colour": np.asarray(view.fur_colour, np.float64),
        "skin_colour": np.asarray(view.skin_colour, np.float64),
    }


#: Nuisance values ``validate(known=...)`` can give while fitting the rest.
NUISANCE_KNOWABLE = tuple(_nuisance_truth(BENCH_VIEW))


def validate(
    *,
    count: int = 27,
    nuisance: bool = False,
    known: tuple[str, ...] = (),
    views: tuple[PatchView, ...] = (BENCH_VIEW, TOP_VIEW),
    seed: int = 0,
    progress: Callable[[str, int, int], None] | None = None,
    **options,
) -> dict:
    """Fit ``count`` GL targets of :func:`bench_grid` and measure the fitter.

    Each target is one discrete type set (its own seed) drawn by GL in every view of
    ``views`` (one view: a photo; several: fitted jointly). With ``nuisance`` False the
    scene's comb, fur length, scale and colours are given their true values (fitting d,
    t, c); with True they are fitted too, except those named in ``known`` (any of
    :data:`NUISANCE_KNOWABLE`: a photo whose scale, say, is known). ``options`` go to
    :func:`~furfit.fit.fit_photos` (``supersample`` is 1: the GL targets are not
    antialiased). One extra target is fitted first to compile (its time is reported as
    ``compile_seconds``, not counted in ``seconds_per_fit``).

    Returns a JSON-able dict: ``mae`` and ``within_0.05`` per parameter,
    ``seconds_per_fit``, ``loss_over_floor`` (median over targets of the fitted loss over
    the loss between two GL seeds of the same parameters, with the fit's scales) and
    ``rows``.
    """
    from ..model._generator import generate_typeset
    from ..render import create_context
    from ..render._gl import render_patch_gl

    unknown = sorted(set(known) - set(NUISANCE_KNOWABLE))
    if unknown:
        raise InvalidInput(f"known: {', '.join(unknown)} not among the nuisance values {', '.join(NUISANCE_KNOWABLE)}")
    if known and not nuisance:
        raise InvalidInput("known gives nuisance values while the rest of the nuisance is fitted: it needs nuisance=True (CLI --nuisance)")
    report = progress or (lambda stage, done, total: None)
    ctx = create_context()
    settings = _photo.FIT_SETTINGS
    views = tuple(views)
    truth = _nuisance_truth(views[0])

    def target(params, seed_):
        typeset = generate_typeset(seed_, params, settings=settings)
        return np.stack([render_patch_gl(typeset, view, ctx=ctx) for view in views])

    truths = bench_grid(count)
    targets, floors = [], []
    for i, dtc in enumerate(truths):
        report("targets", i, count)
        targets.append(target(FurParams(*dtc), TARGET_SEED + i))
        floors.append(target(FurParams(*dtc), FLOOR_SEED + i))
    fixed = {name: truth[name] for name in known} if nuisance else truth
    options = {"supersample": 1, "fit_size": max(views[0].height, views[0].width), **options}
    where = {"views": views} if len(views) > 1 else {"view": views[0]}
    images = targets if len(views) > 1 else [t[0] for t in targets]
    key = jax.random.key(seed)

    report("compile", 0, 1)
    t0 = time.perf_counter()
    warm = target(FurParams(0.5, 0.5, 0.5), WARMUP_SEED)
    _photo.fit_photos([warm if len(views) > 1 else warm[0]], key=key, fixed=fixed, settings=settings, **where, **options)
    warm_seconds = time.perf_counter() - t0

    t0 = time.perf_counter()
    results = _photo.fit_photos(images, key=key, fixed=fixed, settings=settings, progress=report, **where, **options)
    seconds = (time.perf_counter() - t0) / count

    image_stats = _photo._compiled(results[0].problem).image_stats
    floor_stats = np.asarray(image_stats(jnp.asarray(np.stack(floors))))
    rows = []
    for dtc, result, floor in zip(truths, results, floor_stats):
        fitted = [result.values[name] for name in _photo.FUR]
        rows.append(
            {
                "truth": list(dtc),
                "fitted": fitted,
                "error": [f - t for f, t in zip(fitted, dtc)],
                "loss": result.loss,
                "floor": float(np.mean((result.whiten @ ((floor - result.target) / result.scales)) ** 2)),
                "result": result.result,
                "steps": result.steps,
                # (fitted, true) of the scene's numbers a photo leaves open.
                **({"nuisance": {name: [result.values[name], truth[name]] for name in NUISANCE_CHECKED}} if nuisance else {}),
            }
        )
    errors = np.abs(np.array([row["error"] for row in rows]))
    return {
        "targets": count,
        "nuisance_fitted": nuisance,
        "nuisance_known": sorted(known),
        "views": [
            {"height": v.height, "width": v.width, "pixels_per_texel": float(v.pixels_per_texel), "view_elevation": float(v.view_elevation), "comb_tilt": float(v.comb_tilt), "fur_length": float(v.fur_length)}
            for v in views
        ],
        "options": dict(options),
        "mae": {name: float(errors[:, i].mean()) for i, name in enumerate(_photo.FUR)},
        "within_0.05": {name: float((errors[:, i] <= 0.05).mean()) for i, name in enumerate(_photo.FUR)},
        "max_error": {name: float(errors[:, i].max()) for i, name in enumerate(_photo.FUR)},
        "loss_over_floor": float(np.median([row["loss"] / max(row["floor"], 1e-9) for row in rows])),
        "seconds_per_fit": seconds,
        "compile_seconds": max(0.0, warm_seconds - seconds),
        "devices": [str(d) for d in jax.devices()],
        **({"nuisance_mae": _nuisance_errors(rows)} if nuisance else {}),
        "rows": rows,
    }


def _nuisance_errors(rows: list[dict]) -> dict:
    """Mean absolute error of each reported nuisance value (azimuths wrapped to ±π)."""
    errors = {}
    for name in NUISANCE_CHECKED:
        difference = np.array([fitted - true for fitted, true in (row["nuisance"][name] for row in rows)])
        if name == "comb_azimuth":
            difference = np.remainder(difference + np.pi, 2 * np.pi) - np.pi
        errors[name] = float(np.abs(difference).mean())
    return errors


def format_table(table: dict) -> str:
    """The bench result as a human-readable table."""
    lines = [f"{'truth d t c':>17}  {'fitted d t c':>20}  {'loss':>6} {'floor':>6}  result"]
    for row in table["rows"]:
        truth = " ".join(f"{v:.2f}" for v in row["truth"])
        fitted = " ".join(f"{v:6.3f}" for v in row["fitted"])
        lines.append(f"{truth:>17}  {fitted:>20}  {row['loss']:6.2f} {row['floor']:6.2f}  {row['result']}")
    lines.append("")
    lines.append(f"{'':12}{'density':>10}{'thickness':>11}{'curliness':>11}")
    for label, key in (("MAE", "mae"), ("within 0.05", "within_0.05"), ("max error", "max_error")):
        lines.append(f"{label:12}" + "".join(f"{table[key][name]:>10.3f} " for name in _photo.FUR))
    if "nuisance_mae" in table:
        lines.append("nuisance MAE: " + ", ".join(f"{name} {value:.3f}" for name, value in table["nuisance_mae"].items()))
    lines.append(f"loss / seed-to-seed floor (median): {table['loss_over_floor']:.2f}")
    lines.append(f"seconds per fit: {table['seconds_per_fit']:.2f} (compile {table['compile_seconds']:.1f} s once), devices {table['devices']}")
    return "\n".join(lines)


def identifiability(
    params: FurParams,
    *,
    free: tuple[str, ...] = _photo.FUR,
    view: PatchView | tuple[PatchView, ...] = BENCH_VIEW,
    seeds: int = 8,
    step: float = 0.1,
    settings: GeneratorSettings = _photo.FIT_SETTINGS,
    ctx=None,
) -> dict:
    """What one view's statistics can identify at ``params``, measured on the pipeline the
    targets come from (discrete generator + GL), not on the soft model. ``view`` may be
    several views of the *same* type set (as the bench's targets are): their statistics
    are stacked, so noise they share is counted once.

    For each seed s of ``seeds`` (unseen by the bench's targets) the type set is drawn at
    ``params`` and at each free parameter ± ``step`` (the same seed: common random
    numbers), rendered in ``view`` and reduced to the fitter's statistics. The *ensemble*
    Jacobian J is the mean over seeds of the central differences; the noise is the
    seed-to-seed spread at ``params`` (correlation shrunk halfway to its diagonal, as few
    seeds see many statistics). The Fisher information of the whitened J is debiased by
    the seed-to-seed variance of the differences (a derivative estimated from few seeds
    is otherwise over-confident). Returns the condition number of the whitened J, the
    Cramér–Rao standard deviation of each parameter (the best an unbiased fit can do from
    this one image; ``inf`` where the debiased information is not positive) and their
    correlation matrix.

    Why not the soft model's own Jacobian: for one hair pool it follows that pool's
    hairs, and the derivative of *where they happen to fall* is as large as the
    derivative of the texture: it claims curliness to ±0.004–0.04 where the ensemble
    (this function) finds ±0.2 or worse (docs/fitting.md).
    """
    from ..render import create_context

    ctx = create_context() if ctx is None else ctx
    image_stats = jax.jit(lambda image: _stats.flatten_statistics(_stats.texture_statistics(image)))

    views = view if isinstance(view, tuple) else (view,)

    def stats_at(values: dict, seed: int) -> np.ndarray:
        from ..model._generator import generate_typeset
        from ..render._gl import render_patch_gl

        typeset = generate_typeset(seed, FurParams(**values), settings=settings)
        return np.concatenate([np.asarray(image_stats(jnp.asarray(render_patch_gl(typeset, v, ctx=ctx)))) for v in views])

    centre = params.as_dict()
    seed_list = [TARGET_SEED + 700 + s for s in range(seeds)]
    samples = np.stack([stats_at(centre, seed) for seed in seed_list])
    differences = np.empty((seeds, samples.shape[1], len(free)))
    for j, name in enumerate(free):
        high, low = min(1.0, centre[name] + step), max(0.0, centre[name] - step)
        for i, seed in enumerate(seed_list):
            differences[i, :, j] = (stats_at({**centre, name: high}, seed) - stats_at({**centre, name: low}, seed)) / (high - low)
    sd_noise = samples.std(axis=0, ddof=1)
    sd_noise = np.sqrt(sd_noise**2 + (0.01 * np.median(sd_noise)) ** 2)
    z = (samples - samples.mean(axis=0)) / sd_noise
    # A statistic constant over the seeds (a dark quantile of bald skin) has no
    # correlation: nan_to_num makes it 0, and its diagonal stays 1.
    with np.errstate(invalid="ignore", divide="ignore"):
        correlation = 0.5 * np.nan_to_num(np.corrcoef(z.T)) + 0.5 * np.eye(z.shape[1])
    np.fill_diagonal(correlation, 1.0)
    eigenvalues, vectors = np.linalg.eigh(correlation)
    whiten = vectors @ np.diag(1.0 / np.sqrt(np.maximum(eigenvalues, 1e-6))) @ vectors.T
    A_seeds = np.einsum("mn,snf->smf", whiten, differences / sd_noise[None, :, None])
    A = A_seeds.mean(axis=0)
    spread = A_seeds - A
    information = A.T @ A - np.einsum("smf,smg->fg", spread, spread) / (seeds * (seeds - 1))
    eigen_info = np.linalg.eigvalsh(information)
    if eigen_info.min() <= 0:
        cov = np.full((len(free), len(free)), np.nan)
        sd = np.where(np.diag(information) > 0, 1.0 / np.sqrt(np.maximum(np.diag(information), 1e-300)), np.inf)
        sd = np.full(len(free), np.inf) if not np.isfinite(sd).any() else np.maximum(sd, 0.0)
        # Without positive information in every direction the bound is unbounded in some
        # parameter combination; the diagonal shows each parameter with the others known.
        unbounded = True
    else:
        cov = np.linalg.inv(information)
        sd = np.sqrt(np.diag(cov))
        unbounded = False
    # What the fitter's diagonal weights (residual / noise, no whitening) can do: the
    # sandwich variance of that weighted least-squares estimate.
    D = differences.mean(axis=0) / sd_noise[:, None]
    bread = np.linalg.pinv(D.T @ D)
    sd_diagonal = np.sqrt(np.maximum(np.diag(bread @ D.T @ correlation @ D @ bread), 0.0))
    return {
        "params": centre,
        "free": list(free),
        "seeds": seeds,
        "sd_diagonal_weights": {name: float(v) for name, v in zip(free, sd_diagonal)},
        "step": step,
        "condition": float(np.sqrt(max(eigen_info.max(), 0.0) / eigen_info.min())) if eigen_info.min() > 0 else float("inf"),
        "sd": {name: float(v) for name, v in zip(free, sd)},
        "sd_others_known": {name: float(1.0 / np.sqrt(v)) if v > 0 else float("inf") for name, v in zip(free, np.diag(information))},
        "unbounded": unbounded,
        "correlation": None if unbounded else (cov / np.outer(sd, sd)).round(3).tolist(),
        "information": information.tolist(),
    }


def curliness_regression_error(
    params: FurParams,
    *,
    view: PatchView | tuple[PatchView, ...] = BENCH_VIEW,
    samples: int = 96,
    curve: Sequence[int] = (),
    settings: GeneratorSettings = _photo.FIT_SETTINGS,
    ctx=None,
) -> dict:
    """How well curliness can be read from one image at ``params`` by what the fitter does
    (``_photo.regress_curliness``), measured rather than bounded: ``samples`` discrete
    type sets (seeds unseen by the bench) of the fitter's design (``_photo.curl_design``
    around ``params``, curliness over [0.02, 0.98]), drawn by GL in ``view``
    (several views: stacked); the ridge regression of curliness on their statistics and
    its leave-one-out errors. (The fitter trains on soft samples instead, which read
    discrete + GL images about as well: ``bench/curl_training_samples.py``.) Returns
    ``mae`` and ``rmse`` (leave-one-out) and, for scale, ``prior_mae`` (always answering
    the samples' mean curliness). With ``curve``
    (sample counts ≤ ``samples``) the design's strata come in random order and
    ``curve`` maps each count n to the leave-one-out MAE of the regression on the first
    n samples alone: whether more samples would help.

    Unlike the Cramér–Rao bound of :func:`identifiability` (local, ±``step``, and only as
    good as its few seeds' noise estimate in hundreds of statistics) this is an error an
    estimator reaches, over the whole range, non-monotonic curl included."""
    from ..model._generator import generate_typeset
    from ..render import create_context
    from ..render._gl import render_patch_gl
    from ._regression import ridge_loo

    ctx = create_context() if ctx is None else ctx
    image_stats = jax.jit(lambda image: _stats.flatten_statistics(_stats.texture_statistics(image)))
    views = view if isinstance(view, tuple) else (view,)
    curve = tuple(int(n) for n in curve)
    if any(not 3 <= n <= samples for n in curve):
        raise InvalidInput(f"curve: every sample count must be in [3, samples={samples}], got {curve}")
    # A prefix of strata in order would cover only part of [0.02, 0.98]: shuffle for a curve.
    design = _photo.curl_design(np.random.default_rng(REGRESSION_SEED), samples, float(params.density), float(params.thickness), shuffle=bool(curve))
    stats = []
    for i, fur in enumerate(design):
        typeset = generate_typeset(REGRESSION_SEED + i, FurParams(*map(float, fur)), settings=settings)
        stats.append(np.concatenate([np.asarray(image_stats(jnp.asarray(render_patch_gl(typeset, v, ctx=ctx)))) for v in views]))
    curl, stats = design[:, 2], np.asarray(stats)

    def loo_errors(n):
        return np.abs(np.clip(ridge_loo(stats[:n], curl[:n]).loo, 0.0, 1.0) - curl[:n])

    errors = loo_errors(samples)
    out = {"mae": float(errors.mean()), "rmse": float(np.sqrt(np.mean(errors**2))), "prior_mae": float(np.abs(curl - curl.mean()).mean()), "samples": samples}
    if curve:
        out["curve"] = {n: float(loo_errors(n).mean()) for n in curve}
    return out


#: The views :func:`identifiability_table` compares: the bench's two, and each at four
#: times the scale (a close-up: 2 pixels a texel, a quarter of the tile's width).
IDENTIFY_VIEWS = {
    "angled": BENCH_VIEW,
    "top": TOP_VIEW,
    "angled close-up": dataclasses.replace(BENCH_VIEW, pixels_per_texel=2.0),
    "top close-up": dataclasses.replace(TOP_VIEW, pixels_per_texel=2.0),
}
#: The points of the table: the bench grid's centre and its thin, thick and sparse corners.
IDENTIFY_POINTS = ((0.55, 0.55, 0.55), (0.55, 0.2, 0.55), (0.55, 0.9, 0.55), (0.2, 0.55, 0.2), (0.9, 0.9, 0.9))


def identifiability_table(*, points=IDENTIFY_POINTS, views=IDENTIFY_VIEWS, seeds: int = 8, regression_samples: int = 96, progress: Callable[[str, int, int], None] | None = None) -> dict:
    """:func:`identifiability` and :func:`curliness_regression_error` (``regression_samples``
    samples; 0: skipped) at every point of ``points`` in every view of ``views`` (name →
    view), plus the bench's two views of the same type sets jointly ("angled + top").
    JSON-able rows (an unbounded deviation or condition is ``None``)."""
    from ..render import create_context

    report = progress or (lambda stage, done, total: None)
    ctx = create_context()
    scenes = {**views, "angled + top": (BENCH_VIEW, TOP_VIEW)}
    rows = []
    total = len(points) * len(scenes)

    def finite(value):
        return float(value) if np.isfinite(value) else None

    for i, point in enumerate(points):
        for j, (name, view) in enumerate(scenes.items()):
            report("identify", i * len(scenes) + j, total)
            row = identifiability(FurParams(*point), view=view, seeds=seeds, ctx=ctx)
            regression = curliness_regression_error(FurParams(*point), view=view, samples=regression_samples, ctx=ctx) if regression_samples else None
            rows.append(
                {
                    "curliness_regression": regression,
                    "point": list(point),
                    "view": name,
                    "condition": finite(row["condition"]),
                    "sd": {k: finite(v) for k, v in row["sd"].items()},
                    "sd_diagonal_weights": {k: finite(v) for k, v in row["sd_diagonal_weights"].items()},
                    "unbounded": row["unbounded"],
                }
            )
    return {"seeds": seeds, "views": {name: {"view_elevation": float(v.view_elevation), "pixels_per_texel": float(v.pixels_per_texel), "height": v.height, "width": v.width} for name, v in views.items()}, "rows": rows}


def format_identifiability(table: dict) -> str:
    """The identifiability table for humans: Cramér–Rao standard deviations per view."""
    def number(value, width):
        return f"{'inf':>{width}}" if value is None else f"{value:{width}.3f}"

    lines = [f"{'d t c':>15}  {'view':<16} {'cond':>9}  {'sd density':>10} {'thickness':>9} {'curliness':>9}   {'diagonal weights: d t c':>24}   {'curliness regression MAE':>24}"]
    for row in table["rows"]:
        sd, diagonal = row["sd"], row["sd_diagonal_weights"]
        tail = " ".join(number(diagonal[n], 7) for n in _photo.FUR)
        point = " ".join(f"{v:.2f}" for v in row["point"])
        regression = row.get("curliness_regression")
        measured = f"{regression['mae']:.3f} (prior {regression['prior_mae']:.3f})" if regression else "—"
        lines.append(f"{point:>15}  {row['view']:<16} {number(row['condition'], 9)}  {number(sd['density'], 10)} {number(sd['thickness'], 9)} {number(sd['curliness'], 9)}   {tail:>24}   {measured:>24}")
    lines.append(f"({table['seeds']} discrete-generator + GL seeds per point and view: the Cramér–Rao bound of one image; the regression column is the"
                 " leave-one-out error of the fitter's curliness regression over [0.02, 0.98] — docs/fitting.md)")
    return "\n".join(lines)


#: The lighting bench's fur (the thesis's rabbit, ch. 6.2.1) and its patch, 64×64 at 0.5
#: pixels per texel (a quarter of the tile).
LIGHTING_FUR = FurParams(density=0.75, thickness=0.45, curliness=0.4)
LIGHTING_VIEW = dataclasses.replace(BENCH_VIEW, height=64, width=64, exposure=1.0)  # no highlight clipped at 1
LIGHT_SEED = 40_000


def lighting_views(view: PatchView = LIGHTING_VIEW) -> tuple[PatchView, ...]:
    """The same patch under four lights: the listing's (1, 1, 1), its mirror across the
    patch, straight overhead, and the light whose half vector is perpendicular to the
    combed hair (the Kajiya–Kay highlight, eq. 2.4, at its brightest) — one image under
    one light cannot tell the four weights apart: on a combed patch every term is nearly
    one number."""
    T = np.asarray(view.hair_direction(), np.float64)
    V = np.asarray(view.eye_direction(), np.float64)
    highlight = V - 2.0 * np.dot(T, V) * T  # reflection of V in the plane normal to T: H ⟂ T
    lights = [np.array([0.577, 0.577, 0.577]), np.array([-0.577, 0.577, 0.577]), np.array([0.0, 0.0, 1.0]), highlight]
    return tuple(dataclasses.replace(view, light_direction=jnp.asarray(light / np.linalg.norm(light), jnp.float32)) for light in lights)


def random_weights(cases: int):
    """``cases`` true lighting-weight sets for the lighting benches (fixed draw, seed 12345):
    ambient U[0.1, 0.3], diffuse U[0.2, 0.5], Lambert U[0.05, 0.3], specular U[0.1, 0.4],
    exponent U[20, 80]."""
    from ..render._shading import LightingWeights

    rng = np.random.default_rng(12345)
    return [
        LightingWeights(ambient=float(a), diffuse=float(d), lambert=float(l), specular=float(s), exponent=float(e))
        for a, d, l, s, e in zip(rng.uniform(0.1, 0.3, cases), rng.uniform(0.2, 0.5, cases), rng.uniform(0.05, 0.3, cases), rng.uniform(0.1, 0.4, cases), rng.uniform(20.0, 80.0, cases))
    ]


def validate_lighting(*, cases: int = 6, seed: int = 0, progress: Callable[[str, int, int], None] | None = None, **options) -> dict:
    """Fit the lighting weights (ambient, Kajiya–Kay diffuse, Lambert, specular, exponent)
    to GL renders of a discrete type set (unseen seeds) of :data:`LIGHTING_FUR` under the
    four lights of :func:`lighting_views`, ``cases`` random true weight sets; the fur
    parameters, scene and colours are given. Returns the error of each weight per case,
    the mean and worst absolute error, the share of cases with every weight within 0.05,
    and seconds per fit."""
    from ..model._generator import generate_typeset
    from ..render import create_context
    from ..render._gl import render_patch_gl

    report = progress or (lambda stage, done, total: None)
    ctx = create_context()
    views = lighting_views()
    truths = random_weights(cases)
    targets = []
    for i, weights in enumerate(truths):
        report("targets", i, cases)
        typeset = generate_typeset(LIGHT_SEED + i, LIGHTING_FUR, settings=_photo.FIT_SETTINGS)
        targets.append(np.stack([render_patch_gl(typeset, view, weights=weights, ctx=ctx) for view in views]))
    fixed = {**LIGHTING_FUR.as_dict(), **_nuisance_truth(views[0]), "exposure": float(views[0].exposure)}
    options = {"supersample": 1, **options}
    t0 = time.perf_counter()
    results = _photo.fit_photos(targets, key=jax.random.key(seed), what="lighting", views=views, fixed=fixed, progress=report, **options)
    seconds = (time.perf_counter() - t0) / cases
    names = ("ambient", "diffuse", "lambert", "specular")
    rows = []
    for truth, result in zip(truths, results):
        rows.append(
            {
                "truth": {n: float(getattr(truth, n)) for n in names + ("exponent",)},
                "fitted": {n: result.values[n] for n in names + ("exponent",)},
                "loss": result.loss,
                "result": result.result,
            }
        )
    errors = np.array([[abs(row["fitted"][n] - row["truth"][n]) for n in names] for row in rows])
    return {
        "cases": cases,
        "fur": LIGHTING_FUR.as_dict(),
        "lights": [np.asarray(v.light_direction).round(3).tolist() for v in views],
        "mae": {n: float(errors[:, i].mean()) for i, n in enumerate(names)},
        "max_error": {n: float(errors[:, i].max()) for i, n in enumerate(names)},
        "all_within_0.05": float((errors.max(axis=1) <= 0.05).mean()),
        "exponent_relative_error": float(np.median([abs(r["fitted"]["exponent"] / r["truth"]["exponent"] - 1.0) for r in rows])),
        "seconds_per_fit": seconds,
        "rows": rows,
    }


def format_lighting(table: dict) -> str:
    """The lighting bench as a human-readable table."""
    names = ("ambient", "diffuse", "lambert", "specular", "exponent")
    lines = [f"{'':8}" + "".join(f"{n:>18}" for n in names)]
    for row in table["rows"]:
        lines.append(f"{'case':8}" + "".join(f"{row['truth'][n]:>8.3f} → {row['fitted'][n]:<7.3f}" for n in names))
    lines.append("MAE     " + "".join(f"{table['mae'][n]:>18.3f}" for n in names[:4]))
    lines.append(f"cases with every weight within 0.05: {table['all_within_0.05']:.2f}; exponent median relative error {table['exponent_relative_error']:.2f}; {table['seconds_per_fit']:.1f} s per fit")
    return "\n".join(lines)

"""What the fitter's statistics identify, measured on the pipeline the targets come from
(discrete generator + GL, :func:`~furfit.fit.reference_statistics`): Cramér–Rao standard
deviations from the ensemble Jacobian, and the error the curliness regression reaches."""

from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

import numpy as np

from .._errors import InvalidInput
from ..fit import FIT_SETTINGS, FUR, curl_design, reference_statistics, ridge_loo, whitening
from ..model import FurParams, GeneratorSettings
from ..render import PatchView
from ._bench import BENCH_VIEW, REGRESSION_SEED, TARGET_SEED, TOP_VIEW

def identifiability(
    params: FurParams,
    *,
    free: tuple[str, ...] = FUR,
    view: PatchView | tuple[PatchView, ...] = BENCH_VIEW,
    seeds: int = 8,
    step: float = 0.1,
    settings: GeneratorSettings = FIT_SETTINGS,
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
    derivative of the texture: it claims curliness an order of magnitude better than the
    ensemble (this function) finds (docs/fitting.md).
    """
    views = view if isinstance(view, tuple) else (view,)

    def stats_at(values: dict, seed: int) -> np.ndarray:
        return reference_statistics(seed, FurParams(**values), views, settings=settings, ctx=ctx)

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
    whiten = whitening(z, dof=seeds - 1)  # the fitter's: correlation shrunk halfway to the identity
    correlation = np.linalg.inv(whiten @ whiten)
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
    settings: GeneratorSettings = FIT_SETTINGS,
    ctx=None,
) -> dict:
    """How well curliness can be read from one image at ``params`` by what the fitter does
    (``regress_curliness``), measured rather than bounded: ``samples`` discrete
    type sets (seeds unseen by the bench) of the fitter's design (``curl_design``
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
    views = view if isinstance(view, tuple) else (view,)
    curve = tuple(int(n) for n in curve)
    if any(not 3 <= n <= samples for n in curve):
        raise InvalidInput(f"curve: every sample count must be in [3, samples={samples}], got {curve}")
    # A prefix of strata in order would cover only part of [0.02, 0.98]: shuffle for a curve.
    design = curl_design(np.random.default_rng(REGRESSION_SEED), samples, float(params.density), float(params.thickness), shuffle=bool(curve))
    stats = []
    for i, fur in enumerate(design):
        stats.append(reference_statistics(REGRESSION_SEED + i, FurParams(*map(float, fur)), views, settings=settings, ctx=ctx))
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
    report = progress or (lambda stage, done, total: None)
    ctx = None  # the process's shared GL context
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
        tail = " ".join(number(diagonal[n], 7) for n in FUR)
        point = " ".join(f"{v:.2f}" for v in row["point"])
        regression = row.get("curliness_regression")
        measured = f"{regression['mae']:.3f} (prior {regression['prior_mae']:.3f})" if regression else "—"
        lines.append(f"{point:>15}  {row['view']:<16} {number(row['condition'], 9)}  {number(sd['density'], 10)} {number(sd['thickness'], 9)} {number(sd['curliness'], 9)}   {tail:>24}   {measured:>24}")
    lines.append(f"({table['seeds']} discrete-generator + GL seeds per point and view: the Cramér–Rao bound of one image; the regression column is the"
                 " leave-one-out error of the fitter's curliness regression over [0.02, 0.98] — docs/fitting.md)")
    return "\n".join(lines)


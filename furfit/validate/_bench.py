"""The fitter validated without inverse crime (``furfit bench fit``): targets made by the
DISCRETE generator through the GL renderer (:func:`~furfit.fit.reference_images`) with
seeds the fitter never sees; the fitter only ever renders with the soft renderer and its
own key. Also the lighting-weight bench on flat patches under four lights."""

from __future__ import annotations

import dataclasses
import itertools
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import InvalidInput
from ..fit import FIT_SETTINGS, FUR, fit_photos, reference_images
from ..model import Coat, FurParams
from ..render import LightingWeights, PatchView

#: The bench's scene: 128×128 pixels at 0.5 pixels per texel (the whole 256-texel tile, so
#: every hair of the type set is seen once), hairs combed 1 rad from the normal, seen
#: 0.6 rad from the normal, dark skin under lighter fur (as in a photo of fur) and the
#: exposure doubled to suit it.
BENCH_VIEW = PatchView(height=128, width=128, pixels_per_texel=0.5, skin_colour=jnp.array([0.12, 0.08, 0.06]), exposure=2.0)
#: The second view of ``--views 2``: the same patch seen straight down, where curl's
#: sideways wander of each hair's path shows most (docs/fitting.md measures it).
TOP_VIEW = dataclasses.replace(BENCH_VIEW, view_elevation=0.0)
#: ``bench fit --scene default``: the default patch (1 pixel a texel), the scene and scale
#: ``furfit fit`` assumes for a photo when nothing is given.
DEFAULT_SCENE = PatchView()
#: (d, t, c) of the bench grid: 3 × 3 × 3 over [0.2, 0.9]³.
GRID_LEVELS = (0.2, 0.55, 0.9)
#: Target seeds start here; the seed-to-seed floor uses a second set. The fitter's own
#: key is ``jax.random.key(--seed)`` (default 0), never one of these.
TARGET_SEED, FLOOR_SEED, WARMUP_SEED = 10_000, 20_000, 30_000
#: Seeds of :func:`curliness_regression_error`'s samples (and its draw of their values).
REGRESSION_SEED = 50_000


def bench_grid(count: int, *, spread: bool = False) -> list[tuple[float, float, float]]:
    """``count`` (d, t, c) targets: the 27-point grid, repeated (with new seeds) if longer;
    with ``spread`` (and fewer than 27) every (27/count)-th point of it instead of the first
    ``count`` (the grid's thin corner)."""
    grid = list(itertools.product(GRID_LEVELS, repeat=3))
    if spread and count < len(grid):
        return [grid[(i * len(grid)) // count] for i in range(count)]
    return [grid[i % len(grid)] for i in range(count)]


#: The nuisance values each ``--nuisance`` row reports, fitted against true.
NUISANCE_CHECKED = ("comb_tilt", "comb_azimuth", "fur_length", "pixels_per_texel", "variance_low")


#: The coats of ``validate(coat_targets=True)``'s targets (issue 18 item 5), in turn: a banded
#: tabby-like coat with fur over most of the stack, a dark-tipped short one, a plain one of
#: long hairs. Their values lie between the coat stage's screened ones, not on them.
COAT_TARGETS = (
    Coat(length_mean=0.45, length_spread=0.3, root_colour=(0.30, 0.22, 0.15), tip_colour=(0.80, 0.66, 0.50), band_colour=(0.95, 0.85, 0.62), band_width=0.3, band_position=0.65, brightness_spread=0.3),
    Coat(length_mean=0.3, length_spread=0.2, root_colour=(0.62, 0.55, 0.48), tip_colour=(0.22, 0.18, 0.16), brightness_spread=0.55),
    Coat(length_mean=0.62, length_spread=0.3, root_colour=(0.55, 0.42, 0.30), tip_colour=(0.70, 0.58, 0.44), brightness_spread=0.15),
)  # fmt: skip


def _coat_errors(result, coat: Coat, view: PatchView) -> dict:
    """(fitted, true) of the coat values a coat target has: the root and tip colours as
    drawn (coat colour × fur-colour gain × exposure), the brightness spread, the mean hair
    length in texels (stack height × ``length_mean``) and the band's width."""
    fitted = result.coat if result.coat is not None else Coat()
    gain = np.asarray(result.values["fur_colour"], np.float64) * float(result.values["exposure"])
    true_gain = np.asarray(view.fur_colour, np.float64) * float(view.exposure)
    out = {name: [list(np.asarray(getattr(fitted, name)) * gain), list(np.asarray(getattr(coat, name)) * true_gain)] for name in ("root_colour", "tip_colour")}
    out["brightness_spread"] = [float(fitted.brightness_spread), float(coat.brightness_spread)]
    out["mean_length_texels"] = [float(result.values["fur_length"]) * float(fitted.length_mean), float(view.fur_length) * float(coat.length_mean)]
    out["band_width"] = [float(fitted.band_width), float(coat.band_width)]
    return out


def _coat_mae(rows: list[dict]) -> dict:
    """Mean absolute error of each coat value over the rows (colours: over the channels)."""
    names = rows[0]["coat"].keys()
    return {name: float(np.mean([np.mean(np.abs(np.subtract(*row["coat"][name]))) for row in rows])) for name in names}


def _nuisance_truth(view: PatchView) -> dict:
    return {
        "comb_tilt": float(view.comb_tilt),
        "comb_azimuth": float(view.comb_azimuth),
        "fur_length": float(view.fur_length),
        "pixels_per_texel": float(view.pixels_per_texel),
        "variance_low": float(FIT_SETTINGS.variance_range[0]),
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
    cramer_rao_seeds: int = 4,
    spread: bool = False,
    coat_targets: bool = False,
    progress: Callable[[str, int, int], None] | None = None,
    **options,
) -> dict:
    """Fit ``count`` GL targets of :func:`bench_grid` (``spread``: spread over it) and measure the fitter.

    Each row also holds each fur parameter's reported ``sd`` and, with ``cramer_rao_seeds``
    (0: skipped), the Cramér–Rao bound at its truth (:func:`~furfit.validate.identifiability`,
    that many unseen seeds, density, thickness and curliness free, the rest known: a
    lower bound when the nuisance is fitted too); the table the share of errors within
    one and two sd (``sd_coverage``) and the MAE over the mean bound per parameter.

    Each target is one discrete type set (its own seed) drawn by GL in every view of
    ``views`` (one view: a photo; several: fitted jointly). With ``nuisance`` False the
    scene's comb, fur length, scale and colours are given their true values (fitting d,
    t, c); with True they are fitted too, except those named in ``known`` (any of
    :data:`NUISANCE_KNOWABLE`: a photo whose scale, say, is known). ``options`` go to
    :func:`~furfit.fit.fit_photos` (``supersample`` is 1: the GL targets are not
    antialiased). One extra target is fitted first to compile (its time is reported as
    ``compile_seconds``, not counted in ``seconds_per_fit``). With ``coat_targets`` each target
    wears a coat of :data:`COAT_TARGETS` in turn (drawn by the discrete generator and GL,
    white fur colour, the views' exposure), and each row reports its coat values fitted
    against true (``coat``; the table ``coat_mae``).

    Returns a JSON-able dict: ``mae`` and ``within_0.05`` per parameter,
    ``seconds_per_fit``, ``loss_over_floor`` (median over targets of the fitted loss over
    the loss between two GL seeds of the same parameters, with the fit's scales) and
    ``rows``.
    """
    unknown = sorted(set(known) - set(NUISANCE_KNOWABLE))
    if unknown:
        raise InvalidInput(f"known: {', '.join(unknown)} not among the nuisance values {', '.join(NUISANCE_KNOWABLE)}")
    if known and not nuisance:
        raise InvalidInput("known gives nuisance values while the rest of the nuisance is fitted: it needs nuisance=True (CLI --nuisance)")
    report = progress or (lambda stage, done, total: None)
    settings = FIT_SETTINGS
    views = tuple(views)
    if coat_targets:  # the coat's colour layers are the colour: the views' fur colour is white
        views = tuple(dataclasses.replace(view, fur_colour=jnp.ones(3)) for view in views)
    truth = _nuisance_truth(views[0])
    coats = [COAT_TARGETS[i % len(COAT_TARGETS)] if coat_targets else None for i in range(count)]

    def target(params, seed_, coat_=None):
        return reference_images(seed_, params, views, settings=dataclasses.replace(settings, coat=coat_))

    truths = bench_grid(count, spread=spread)
    targets, floors = [], []
    for i, dtc in enumerate(truths):
        report("targets", i, count)
        targets.append(target(FurParams(*dtc), TARGET_SEED + i, coats[i]))
        floors.append(target(FurParams(*dtc), FLOOR_SEED + i, coats[i]))
    fixed = {name: truth[name] for name in known} if nuisance else truth
    options = {"supersample": 1, "fit_size": max(views[0].height, views[0].width), **options}
    where = {"views": views} if len(views) > 1 else {"view": views[0]}
    images = targets if len(views) > 1 else [t[0] for t in targets]
    key = jax.random.key(seed)

    report("compile", 0, 1)
    t0 = time.perf_counter()
    warm = target(FurParams(0.5, 0.5, 0.5), WARMUP_SEED, coats[0])
    fit_photos([warm if len(views) > 1 else warm[0]], key=key, fixed=fixed, settings=settings, **where, **options)
    warm_seconds = time.perf_counter() - t0

    t0 = time.perf_counter()
    results = fit_photos(images, key=key, fixed=fixed, settings=settings, progress=report, **where, **options)
    seconds = (time.perf_counter() - t0) / count

    floor_stats = results[0].statistics(np.stack(floors))
    rows = []
    for i, (dtc, result, floor) in enumerate(zip(truths, results, floor_stats)):
        fitted = [result.values[name] for name in FUR]
        rows.append(
            {
                "truth": list(dtc),
                "fitted": fitted,
                "error": [f - t for f, t in zip(fitted, dtc)],
                "loss": result.loss,
                "floor": float(np.mean((result.whiten @ ((floor - result.target) / result.scales)) ** 2)),
                "result": result.result,
                "steps": result.steps,
                "sd": [(result.sd or {}).get(name) for name in FUR],
                # (fitted, true) of the scene's numbers a photo leaves open.
                **({"nuisance": {name: [result.values[name], truth[name]] for name in NUISANCE_CHECKED}} if nuisance else {}),
                **({"coat": _coat_errors(result, coats[i], views[0])} if coat_targets else {}),
            }
        )
    if cramer_rao_seeds:
        from ._identify import identifiability

        for i, row in enumerate(rows):
            report("cramer-rao", i, count)
            bound = identifiability(FurParams(*row["truth"]), view=views, seeds=cramer_rao_seeds, settings=settings)
            row["cramer_rao_sd"] = [bound["sd"][name] if np.isfinite(bound["sd"][name]) else None for name in FUR]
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
        "mae": {name: float(errors[:, i].mean()) for i, name in enumerate(FUR)},
        "within_0.05": {name: float((errors[:, i] <= 0.05).mean()) for i, name in enumerate(FUR)},
        "max_error": {name: float(errors[:, i].max()) for i, name in enumerate(FUR)},
        "loss_over_floor": float(np.median([row["loss"] / max(row["floor"], 1e-9) for row in rows])),
        "seconds_per_fit": seconds,
        "compile_seconds": max(0.0, warm_seconds - seconds),
        "devices": [str(d) for d in jax.devices()],
        **({"nuisance_mae": _nuisance_errors(rows)} if nuisance else {}),
        **({"coat_mae": _coat_mae(rows), "coat_targets": [c.as_dict() for c in COAT_TARGETS]} if coat_targets else {}),
        "sd_coverage": _coverage(rows),
        **({"cramer_rao": _bounds(rows)} if cramer_rao_seeds else {}),
        "rows": rows,
    }


def _coverage(rows: list[dict]) -> dict:
    """Per fur parameter: the share of targets with |error| ≤ sd and ≤ 2 sd, and the median sd."""
    out = {}
    for i, name in enumerate(FUR):
        pairs = [(abs(row["error"][i]), row["sd"][i]) for row in rows if row["sd"][i] is not None]
        if not pairs:
            continue
        error, sd = np.array(pairs).T
        out[name] = {"within_1sd": float((error <= sd).mean()), "within_2sd": float((error <= 2 * sd).mean()), "median_sd": float(np.median(sd))}
    return out


def _bounds(rows: list[dict]) -> dict:
    """Per fur parameter: the mean Cramér–Rao bound over the targets where it is finite,
    and the MAE over it (1: as good as an unbiased fit of one image can be)."""
    out = {}
    for i, name in enumerate(FUR):
        pairs = [(abs(row["error"][i]), row["cramer_rao_sd"][i]) for row in rows if row.get("cramer_rao_sd") and row["cramer_rao_sd"][i] is not None]
        if not pairs:
            out[name] = {"mean_bound": None, "mae_over_bound": None, "targets": 0}
            continue
        error, bound = np.array(pairs).T
        out[name] = {"mean_bound": float(bound.mean()), "mae_over_bound": float(error.mean() / max(bound.mean(), 1e-12)), "targets": len(pairs)}
    return out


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
        lines.append(f"{label:12}" + "".join(f"{table[key][name]:>10.3f} " for name in FUR))
    if "nuisance_mae" in table:
        lines.append("nuisance MAE: " + ", ".join(f"{name} {value:.3f}" for name, value in table["nuisance_mae"].items()))
    if "coat_mae" in table:
        lines.append("coat MAE: " + ", ".join(f"{name} {value:.3f}" for name, value in table["coat_mae"].items()))
    for name, row in table.get("sd_coverage", {}).items():
        lines.append(f"sd {name}: median {row['median_sd']:.3f}; |error| <= sd for {row['within_1sd']:.2f}, <= 2 sd for {row['within_2sd']:.2f} of targets")
    for name, row in table.get("cramer_rao", {}).items():
        if row["mean_bound"] is not None:
            lines.append(f"Cramér–Rao {name}: mean bound {row['mean_bound']:.3f}, MAE / bound {row['mae_over_bound']:.2f} ({row['targets']} targets)")
    lines.append(f"loss / seed-to-seed floor (median): {table['loss_over_floor']:.2f}")
    lines.append(f"seconds per fit: {table['seconds_per_fit']:.2f} (compile {table['compile_seconds']:.1f} s once), devices {table['devices']}")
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
    report = progress or (lambda stage, done, total: None)
    views = lighting_views()
    truths = random_weights(cases)
    targets = []
    for i, weights in enumerate(truths):
        report("targets", i, cases)
        targets.append(reference_images(LIGHT_SEED + i, LIGHTING_FUR, views, settings=FIT_SETTINGS, weights=weights))
    fixed = {**LIGHTING_FUR.as_dict(), **_nuisance_truth(views[0]), "exposure": float(views[0].exposure)}
    options = {"supersample": 1, **options}
    t0 = time.perf_counter()
    results = fit_photos(targets, key=jax.random.key(seed), what="lighting", views=views, fixed=fixed, progress=report, **options)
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


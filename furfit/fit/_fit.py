"""Fitting photos: :func:`fit_photo` / :func:`fit_photos` with :class:`FitOptions`, returning
:class:`FitResult` (docs/fitting.md describes the pipeline and its measurements)."""

from __future__ import annotations

import dataclasses
import time
import warnings
from typing import Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import FitFailed, InvalidInput
from ..model._params import Coat, FurParams, GeneratorSettings
from ..render._patch import PatchView
from ..render._shading import LightingWeights
from . import _amortised, _stats
from ._amortised import amortised_points
from ._coat import fit_coat
from ._input import as_image, bundled_photo, crop_image, downsample, fit_shape, starting_point, view_stack
from ._problem import Problem, compiled_steps, residual_names
from ._refine import CORRECTIONS, refine_rounds, solve_exposure
from ._screen import screen_points, screen_starts
from ._solver import rank_starts, result_name
from ._space import BOUNDS, FIT_SETTINGS, FUR, NAMES, Base, check_fixed, colours, free_parameters
from ._strokes import STROKE_COHERENCE, stroke_orientation
from ._uncertainty import CURLINESS_SD_CALIBRATION, gauss_newton, prior_sd


#: Each start's defaults for the options left ``None``: the amortised start (the shipped
#: regressor, :mod:`furfit.fit._amortised`) screens its prediction, ``screen // 2``
#: points around it and ``screen - screen // 2`` of the box, and refines one round; the
#: global screen searches ``screen`` points of the box, two rounds. Curliness is regressed per photo either way: the regressor's own curliness is
#: no better than the prior's (docs/fitting.md).
#: The scale prior's sd in log units (:meth:`~furfit.fit._problem.Problem.scale_prior_residual`)
#: for ``--scale-prior``, chosen on the tuning targets of ``bench/scale_prior.py``; off by
#: default, because on real photos the judge found the free scale closer (docs/fitting.md).
SCALE_PRIOR_SD = 0.1

START_DEFAULTS = {
    "amortised": {"starts": 2, "screen": 6, "rounds": 1, "curl_samples": 32},
    "screen": {"starts": 2, "screen": 32, "rounds": 2, "curl_samples": 32},
}


@dataclasses.dataclass(frozen=True)
class FitOptions:
    """How hard a fit works (see :func:`fit_photo` for each field; ``None``: the
    default of the ``start``, :data:`START_DEFAULTS`)."""

    start: str = "screen"
    starts: int | None = None
    screen: int | None = None
    fit_size: int = 64
    steps: int = 6
    rounds: int | None = None
    pools: int = 1
    supersample: int = 2
    correction: str = "gl"
    curl_samples: int | None = None
    coat: bool = True
    scale_prior: float = 0.0

    def __post_init__(self):
        if self.start not in START_DEFAULTS:
            raise InvalidInput(f"start must be one of {', '.join(START_DEFAULTS)}, got {self.start!r}")
        for name, value in START_DEFAULTS[self.start].items():  # a field left None takes its start's default
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        def need(name, low, high):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or not low <= value <= high:
                raise InvalidInput(f"{name} must be an integer in [{low}, {high}], got {value!r}")

        need("starts", 1, 64)
        need("screen", 0, 4096)
        need("fit_size", _stats.MIN_SIZE, 512)
        need("steps", 1, 1000)
        need("rounds", 1, 20)
        need("pools", 1, 16)
        need("supersample", 1, 4)
        if self.curl_samples != 0:
            need("curl_samples", 8, 1024)
        if self.starts > self.screen + 1:
            raise InvalidInput(f"starts ({self.starts}) must not exceed screen + 1 ({self.screen + 1})")
        if self.correction not in CORRECTIONS:
            raise InvalidInput(f"correction must be one of {', '.join(CORRECTIONS)}, got {self.correction!r}")
        if isinstance(self.scale_prior, bool) or not isinstance(self.scale_prior, (int, float)) or not 0.0 <= self.scale_prior <= 10.0:
            raise InvalidInput(f"scale_prior must be a number in [0, 10] (the prior's sd in log units; 0: none), got {self.scale_prior!r}")
        if not isinstance(self.coat, bool):
            raise InvalidInput(f"coat must be True or False, got {self.coat!r}")

    @classmethod
    def from_options(cls, options: Mapping[str, object]) -> "FitOptions":
        """The options of ``fit_photo(**options)``; an unknown name is an :class:`InvalidInput` naming it."""
        known = [field.name for field in dataclasses.fields(cls)]
        unknown = sorted(set(options) - set(known))
        if unknown:
            raise InvalidInput(f"unknown fit option{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))}; known: {', '.join(known)}")
        return cls(**options)


@dataclasses.dataclass
class FitResult:
    """One photo's fit. ``values`` holds every parameter (fitted or fixed) by name plus
    ``fur_colour``, ``skin_colour``, ``light_direction`` (lists) and ``exposure``;
    ``pixels_per_texel`` there is in *crop* pixels (the photo's scale).

    ``loss`` is the mean squared normalised residual at the fit (≈ 1–2 when the render
    matches to within seed-to-seed noise), the scale prior's entry included when the
    scale was fitted (``scale["statistics_loss"]``: without it); ``residuals`` the
    normalised residual of each statistic (``group/name``, and ``prior/…``); ``starts`` one dict per refined start (``loss``,
    ``steps``, ``result``, ``values`` of the free parameters); ``result`` and ``steps``
    are those of the best start; ``seconds`` the wall time of this photo's fit (a batch's
    time shared out evenly), compilation included. ``screen_loss`` is the loss, on the
    same objective as ``loss`` (the final correction), of the screen's best point — the
    fit returns the best point any start reached, so ``loss`` ≤ ``screen_loss``;
    ``seed_floor`` the loss between two seeds of the same fur (what a perfect fit would
    reach; ``None`` without the GL correction); ``outcome`` all of this in words.
    """

    values: dict
    free: tuple[str, ...]
    loss: float
    residuals: dict[str, float]
    steps: int
    result: str
    starts: list[dict]
    seconds: float
    screen_loss: float
    crop_shape: tuple[int, int]
    fit_shape: tuple[int, int]
    problem: Problem = dataclasses.field(repr=False)
    base: Base = dataclasses.field(repr=False)
    full: np.ndarray = dataclasses.field(repr=False)
    x: np.ndarray = dataclasses.field(repr=False)  # the solver's variables at the fit (problem.free: without curliness when it was regressed)
    key: object = dataclasses.field(repr=False)  # the fitter's key (its hair pools)
    target: np.ndarray = dataclasses.field(repr=False)  # the photo's statistics
    scales: np.ndarray = dataclasses.field(repr=False)  # the residual scales
    whiten: np.ndarray = dataclasses.field(repr=False)  # (n, n) noise decorrelation of the scaled residuals
    offset: np.ndarray = dataclasses.field(repr=False)  # the correction (gl or collisions) at the fit
    placement: np.ndarray = dataclasses.field(repr=False)  # (pools, max_hairs) collision outcome at the fit
    curl_regression: list[dict] | None = None  # each round's regress_curliness summary, when curliness was regressed
    strokes: dict | None = None  # the photo's stroke_orientation and whether it placed the screen's comb azimuths
    seed_floor: float | None = None
    outcome: str = ""
    sd: dict | None = None  # standard deviation of each fitted value by name (furfit.fit._uncertainty)
    weakest: dict | None = None  # the direction the statistics pin least, in the solver's fitted values
    scale: dict | None = None  # how the photo's scale (pixels_per_texel) was set, and what that leaves open
    coat: Coat | None = None  # the coat stage's coat (furfit.fit._coat); None: the thesis's colour model
    coat_fit: dict | None = None  # the coat stage's record: its candidates' values and losses, its seconds
    start: dict | None = None  # how the starts were found: "amortised" (with the regressor's prediction) or "screen" (and why)

    @property
    def params(self) -> FurParams:
        return FurParams(**{name: float(np.clip(self.values[name], 0.0, 1.0)) for name in FUR})

    @property
    def settings(self) -> GeneratorSettings:
        """The generator settings at the fit (the fitted variance range): with
        :attr:`params`, what ``generate_typeset`` needs to draw the fitted type set."""
        settings = self.problem.settings_at(self.full)
        return settings if self.coat is None else dataclasses.replace(settings, coat=self.coat)

    @property
    def weights(self) -> LightingWeights:
        return self.problem.scenes(jnp.asarray(self.full), jnp.asarray(self.base.vector()))[2]

    def fit_view(self):
        """The fitted scene (first view) at the fit image's size and scale (what the soft
        renderer drew)."""
        return self.problem.scenes(jnp.asarray(self.full), jnp.asarray(self.base.vector()))[1][0]

    def view(self, height: int | None = None, width: int | None = None):
        """The fitted scene (first view) at the photo crop's scale, ``height`` × ``width``
        pixels (default: the crop's size) — for the GL render of the fit."""
        fitted = self.fit_view()
        coat = {} if self.coat is None else {name: np.asarray(self.values[name], np.float32) for name in ("fur_colour", "skin_colour", "exposure", "fur_length")}
        return dataclasses.replace(
            jax.tree_util.tree_map(np.asarray, fitted),
            height=self.crop_shape[0] if height is None else height,
            width=self.crop_shape[1] if width is None else width,
            pixels_per_texel=float(self.values["pixels_per_texel"]),
            **coat,
        )

    def residual_args(self) -> tuple:
        """The ``args`` of ``compiled_steps(problem).residuals`` at this fit (its hair pools,
        target, scales, correction and whitening), with the full vector's scale at the
        convention the scale prior pulls towards (:meth:`Problem.scale_prior_residual`)."""
        full = np.array(self.full)
        if self.problem.has_scale_prior:
            full[NAMES.index("pixels_per_texel")] = self.scale["convention"] * self.fit_shape[1] / self.crop_shape[1]
        return (self.key, *(jnp.asarray(a) for a in (self.target, self.scales, full, self.base.vector(), self.offset, self.whiten)))

    def statistics(self, images) -> np.ndarray:
        """(N, n): the statistic vector of each of ``images`` (N, views, H, W, 3) at the fit
        image's size, as this fit's problem computes it (what :attr:`target` is of the photo)."""
        return np.asarray(compiled_steps(self.problem).image_stats(jnp.asarray(images)))

    def as_dict(self) -> dict:
        """JSON-able summary: ``density``, ``thickness``, ``curliness`` at the top level,
        then everything else."""
        out = {name: float(self.values[name]) for name in FUR}
        out.update(
            loss=self.loss,
            seconds=self.seconds,
            result=self.result,
            steps=self.steps,
            screen_loss=self.screen_loss,
            seed_floor=self.seed_floor,
            outcome=self.outcome,
            sd=self.sd,
            weakest_direction=self.weakest,
            scale=self.scale,
            free=list(self.free),
            values={k: v if isinstance(v, dict) else (list(map(float, v)) if isinstance(v, (list, tuple, np.ndarray)) else float(v)) for k, v in self.values.items()},
            residuals=self.residuals,
            residual_rms_by_group=_group_rms(self.residuals),
            starts=self.starts,
            crop_shape=list(self.crop_shape),
            fit_shape=list(self.fit_shape),
            curl_regression=self.curl_regression,
            curliness_sd=self.curl_regression[-1]["sd"] if self.curl_regression else None,
            strokes=self.strokes,
            coat_fit=self.coat_fit,
            start=self.start,
        )
        return out


def _group_rms(residuals: Mapping[str, float]) -> dict[str, float]:
    groups: dict[str, list[float]] = {}
    for name, value in residuals.items():
        groups.setdefault(name.split("/")[0], []).append(value)
    return {group: float(np.sqrt(np.mean(np.square(values)))) for group, values in groups.items()}



def fit_photos(
    images: Sequence,
    *,
    key,
    what: str = "fur",
    fixed: Mapping[str, object] | None = None,
    view=None,
    views: Sequence | None = None,
    weights: LightingWeights | None = None,
    crop: Sequence[int] | None = None,
    fit_view: bool = False,
    settings: GeneratorSettings | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    **options,
) -> list[FitResult]:
    """Fit every image of ``images`` (paths or (H, W, 3) arrays in [0, 1]); arguments as
    for :func:`fit_photo` (``crop`` applies to every image). Images of one fit shape share
    one compilation; their refinements are dispatched round-robin over the JAX devices.

    ``views``: several scenes of the same fur (for instance two view elevations): then
    each entry of ``images`` is a sequence of one array per view, each of that view's
    size (no crop, no resizing), and the statistics of all views are fitted jointly —
    the way to pin parameters one view leaves loose (docs/fitting.md)."""
    t0 = time.perf_counter()
    opts = FitOptions.from_options(options)
    fixed = check_fixed(dict(fixed or {}))
    free = free_parameters(what, fixed, fit_view=fit_view)
    if views is not None and len(views) > 1:  # each view keeps its own elevation and light
        free = tuple(name for name in free if name not in ("view_elevation", "light_polar", "light_azimuth"))
    weights = LightingWeights() if weights is None else weights
    settings = FIT_SETTINGS if settings is None else settings
    report = progress or (lambda stage, done, total: None)
    views, crops = _crops(images, view, views, crop)
    amortised, start_note = None, None
    if opts.start == "amortised":
        amortised, start_note = _amortised_start(views, what, free, weights, settings)
        if amortised is None:  # the fit the regressor does not cover: the global screen, its defaults
            opts = FitOptions.from_options({**options, "start": "screen"})
    by_shape: dict[tuple[int, int], list[int]] = {}
    for i, stack in enumerate(crops):
        shape = fit_shape(stack.shape[1:3], opts.fit_size) if len(views) == 1 else tuple(stack.shape[1:3])
        by_shape.setdefault(shape, []).append(i)
    keys = jax.random.split(key, 3)  # the fit's hair pools, the noise pools, the screen's Sobol seed
    results: list[FitResult | None] = [None] * len(crops)
    done = 0
    for shape, members in by_shape.items():
        group = _fit_group(shape, [crops[i] for i in members], views, free, fixed, weights, settings, what != "fur", opts, keys, report, amortised, start_note)
        for i, result in zip(members, group):
            results[i] = result
        done += len(members)
        report("photos", done, len(crops))
    if opts.coat and what == "fur" and len(views) == 1 and opts.correction == "gl":  # the stage renders by GL
        results = [fit_coat(result, stack[0], seed=key) for result, stack in zip(results, crops)]
    seconds = (time.perf_counter() - t0) / len(crops)
    for result in results:
        result.seconds = seconds
    return results


def _crops(images, view, views, crop) -> tuple[tuple, list[np.ndarray]]:
    """(views, one (V, H, W, 3) stack per image): the checked (and, for one view, cropped) images."""
    if views is not None:
        if view is not None or crop is not None:
            raise InvalidInput("give either views (several scenes, images as given) or view/crop, not both")
        views = tuple(views)
        crops = [view_stack(image, views) for image in images]
    else:
        views = (PatchView() if view is None else view,)
        crops = [crop_image(as_image(image), crop)[None] for image in images]
    if not crops:
        raise InvalidInput("no images to fit")
    return views, crops


#: The problems this process has fitted (their steps compiled).
_FITTED: set = set()


def _amortised_start(views, what, free, weights, settings):
    """(the shipped regressor, ``None``) when it covers this fit — one default-angled
    ``PatchView`` of fur with the default light, weights and generator — else (``None``,
    why not: the fit falls back to the global screen)."""
    view = views[0]
    default = PatchView()
    checks = [
        (len(views) == 1, "several views"),
        (isinstance(view, PatchView), "not a flat patch"),
        (what == "fur", f"what={what!r}"),
        ("view_elevation" not in free and abs(float(view.view_elevation) - float(default.view_elevation)) < 1e-6, "a view elevation other than the regressor's"),
        (np.allclose(np.asarray(view.light_direction), np.asarray(default.light_direction)) and weights == LightingWeights(), "a light or lighting weights other than the regressor's"),
        (dataclasses.replace(settings, variance_range=FIT_SETTINGS.variance_range) == FIT_SETTINGS, "generator settings other than FIT_SETTINGS"),
    ]
    for ok, why in checks:
        if not ok:
            return None, {"start": "screen", "why": f"the amortised start does not cover this fit ({why})"}
    try:
        return _amortised.load_regressor(), {"start": "amortised"}
    except _amortised.RegressorMismatch as error:
        warnings.warn(f"{error}; screening instead", stacklevel=3)
        return None, {"start": "screen", "why": str(error)}


def _fit_group(shape, crops, views, free, fixed, weights, settings, lighting, opts, keys, report, amortised=None, start_note=None) -> list[FitResult]:
    """Fit the images ``crops`` (stacks of one fit ``shape``) together: one problem, one
    compilation, their screens and refinements batched. ``amortised``: the regressor
    whose prediction the screen looks around (:func:`amortised_points`)."""
    fit_key, noise_key, sobol_key = keys
    sobol_seed = int(jax.random.randint(sobol_key, (), 0, 2**31 - 1))
    # Curliness is left to a regression on soft samples with the discrete generator's
    # collisions, not to the solver (see regress_curliness), where GL can draw the views.
    regressing = bool(opts.curl_samples) and "curliness" in free and opts.correction == "gl" and all(isinstance(v, PatchView) for v in views)
    solver_free = tuple(name for name in free if name != "curliness") if regressing else free
    problem = Problem(
        shape=shape, free=solver_free, views=tuple(dataclasses.replace(v, height=shape[0], width=shape[1]) for v in views), settings=settings,
        pools=opts.pools, steps=opts.steps, supersample=opts.supersample, collisions=opts.correction != "none", shading=lighting, weights=weights,
        scale_prior=float(opts.scale_prior),
    )
    compiled = compiled_steps(problem)
    if problem not in _FITTED:  # new to this process: its steps trace and compile (or load from the cache) as they are first called
        _FITTED.add(problem)
        report("compiling", 0, 1)
    fit_images = np.stack([np.stack([downsample(image, shape) for image in stack]) for stack in crops])  # (B, V, H, W, 3)
    # pixels_per_texel is fitted in fit-image pixels; the view's and fixed are in crop pixels.
    zoom = np.array([shape[1] / stack.shape[2] for stack in crops])
    starting = [starting_point(stack[0], problem.view, weights, settings, fixed, lighting) for stack in fit_images]
    for (full, _), z in zip(starting, zoom):
        full[NAMES.index("pixels_per_texel")] *= z
    fulls = np.stack([full for full, _ in starting])
    bases = [base for _, base in starting]
    base_vectors = np.stack([b.vector() for b in bases])
    targets = np.asarray(compiled.image_stats(jnp.asarray(fit_images)))

    # The first view's strokes place the screen's comb azimuths (see screen_points),
    # read at the crop's own size: downsampling to the fit size blurs them.
    strokes = [stroke_orientation(stack[0]) for stack in crops]
    placing = ["comb_azimuth" in solver_free and coherence >= STROKE_COHERENCE for _, coherence in strokes]
    points, starts_info = None, [dict(start_note or {"start": "screen"}) for _ in crops]
    if amortised is not None:
        points = []
        for j, stack in enumerate(crops):
            feature_shape = fit_shape(stack.shape[1:3], _amortised.FEATURE_SIZE)
            # At the feature size the fit's own statistics are the features (no second trace).
            feature = targets[j] if tuple(shape) == tuple(feature_shape) else _amortised.features(stack[0])
            xs, sides, predicted = amortised_points(
                amortised, feature, solver_free, fulls[j], zoom=shape[1] / feature_shape[1], view=problem.view,
                stroke=strokes[j][0] if placing[j] else None, count=opts.screen // 2, seed=sobol_seed + j,
            )
            # Half the points from the global screen's box: where the prediction is far off
            # (a fur unlike the training design), the box still offers a start.
            box, box_sides = screen_points(problem, opts.screen - opts.screen // 2, sobol_seed, fulls[j], stroke=strokes[j][0] if placing[j] else None)
            xs, sides = np.concatenate([xs, box[1:]]), np.concatenate([sides, box_sides[1:]])
            points.append((xs, sides))
            predicted["pixels_per_texel"] /= zoom[j]  # reported in crop pixels
            starts_info[j]["predicted"] = predicted
    x0s, scales, whitens, _, floors = screen_starts(
        problem, compiled, opts, fit_key, noise_key, sobol_seed, targets, fulls, base_vectors,
        [angle if use else None for (angle, _), use in zip(strokes, placing)], lambda j: report("screen points", j * (opts.screen + 1), len(crops) * (opts.screen + 1)),
        points=points, spread=None if amortised is None else amortised.spread,
    )
    fit = refine_rounds(problem, compiled, opts, fit_key, np.stack(x0s), targets, scales, whitens, fulls, base_vectors, regressing, report)
    results = []
    for j, stack in enumerate(crops):
        noise = {"target": targets[j], "scales": scales[j], "whiten": whitens[j]}
        stroke = {"angle": strokes[j][0], "coherence": strokes[j][1], "placed_comb_azimuth": placing[j]}
        noise["floor"] = floors[j]
        result = _result(problem, compiled, fit, j, free, fixed, fulls[j], bases[j], fit_images[j], zoom[j], noise, stroke, stack.shape[1:3], fit_key, regressing, opts)
        result.start = starts_info[j]
        results.append(result)
    return results


def _result(problem, compiled, fit, j, free, fixed, full0, base, images, zoom, noise, strokes, crop_shape, key, regressing, opts) -> FitResult:
    """The :class:`FitResult` of image ``j`` of a group from the refinement's arrays ``fit``:
    its best start, the exposure solved there, its residuals by name."""
    losses = fit["losses"][j]
    if not np.isfinite(losses).any():
        codes = ", ".join(result_name(c) for c in fit["codes"][j])
        raise FitFailed(f"image {j}: every one of the {opts.starts} starts failed ({codes})")
    order = rank_starts(losses)
    best = order[0]
    x = fit["x"][j, best]
    full = np.asarray(problem.values(jnp.asarray(x), jnp.asarray(full0)))
    if not problem.shading and "exposure" not in fixed:  # lighting needs the exposure known
        base = dataclasses.replace(base, exposure=solve_exposure(problem, compiled, key, full, base, fit["placements"][j, best], images))
    args = (key, jnp.asarray(noise["target"]), jnp.asarray(noise["scales"]), jnp.asarray(full0), jnp.asarray(base.vector()), jnp.asarray(fit["offsets"][j, best]), jnp.asarray(noise["whiten"]))
    whitened = np.asarray(compiled.residuals(jnp.asarray(x), args))
    # Per statistic, the residual before whitening (whitened entries have no names).
    residual = np.asarray(compiled.residuals(jnp.asarray(x), args[:-1] + (jnp.eye(len(noise["target"])),)))
    fitted = {name: float(v) for name, v in zip(NAMES, full)}
    fitted["pixels_per_texel"] = float(full[NAMES.index("pixels_per_texel")] / zoom)
    fur, skin = (np.asarray(c) for c in colours(jnp.asarray(full), jnp.asarray(base.vector())))
    light = np.asarray(problem.scenes(jnp.asarray(full), jnp.asarray(base.vector()))[1][0].light_direction)
    fitted.update(fur_colour=fur.tolist(), skin_colour=skin.tolist(), exposure=base.exposure, light_direction=light.tolist())
    loss = float(np.mean(whitened**2))
    prior_rows = int(problem.has_scale_prior)
    uncertainty = gauss_newton(lambda point: np.asarray(compiled.residuals(jnp.asarray(point, jnp.float32), args)), x, problem.free, prior_rows=prior_rows, at=whitened)
    sd = dict(uncertainty["sd"])
    if "pixels_per_texel" in sd:
        sd["pixels_per_texel"] /= zoom  # reported in crop pixels, as the value is
    if regressing and fit["regressions"][j]:
        sd["curliness"] = min(CURLINESS_SD_CALIBRATION * float(fit["regressions"][j][-1]["sd"]), prior_sd("curliness"))  # worse than the prior: not identified
    floor = float(noise["floor"]) if np.isfinite(noise["floor"]) else None
    result = result_name(fit["codes"][j, best])
    return FitResult(
        values=fitted,
        free=free,
        loss=loss,
        residuals={f"{g}/{n}": float(r) for (g, n), r in zip(residual_names(problem), residual)},
        steps=int(fit["steps"][j, best]),
        result=result,
        starts=[
            {
                "loss": float(losses[k]) if np.isfinite(losses[k]) else None,
                "steps": int(fit["steps"][j, k]),
                "result": result_name(fit["codes"][j, k]),
                "values": {
                    **{name: float(BOUNDS[name].to_value(jnp.asarray(fit["x"][j, k, n]))) for n, name in enumerate(problem.free)},
                    **({"curliness": fitted["curliness"]} if regressing else {}),
                },
            }
            for k in order
        ],
        seconds=0.0,
        screen_loss=float(fit["screen_losses"][j]),
        crop_shape=tuple(crop_shape),
        fit_shape=tuple(problem.shape),
        problem=problem,
        base=base,
        full=full,
        x=np.asarray(x),
        key=key,
        target=noise["target"],
        scales=noise["scales"],
        whiten=noise["whiten"],
        offset=np.asarray(fit["offsets"][j, best]),
        placement=np.asarray(fit["placements"][j, best]),
        curl_regression=fit["regressions"][j] or None,
        strokes=strokes,
        seed_floor=floor,
        sd=sd,
        weakest=uncertainty["weakest"],
        scale=scale_note(
            fitted["pixels_per_texel"], fitted="pixels_per_texel" in free, given="pixels_per_texel" in fixed, weakest=uncertainty["weakest"],
            start=float(full0[NAMES.index("pixels_per_texel")] / zoom), prior_sd=problem.scale_prior if problem.has_scale_prior else None,
            statistics_loss=float(np.mean(whitened[: len(whitened) - prior_rows] ** 2)),
        ),
        outcome=describe_outcome(result, loss, floor, kept=int(fit["kept"][j, best]), rounds=opts.rounds, steps=opts.steps),
    )


def scale_note(pixels_per_texel: float, *, fitted: bool, given: bool, weakest: dict | None, start: float, prior_sd: float | None = None, statistics_loss: float | None = None) -> dict:
    """How the photo's scale was set: given, held at the view's, or fitted — and then which
    direction the statistics leave open (``weakest``), the convention (``start``, the
    view's photo pixels a texel) and, with ``prior_sd``, the scale prior that pulled the
    fit towards it (``statistics_loss``: the loss without the prior's entry)."""
    if not fitted:
        how = "given" if given else "held at the view's (not fitted)"
        return {"pixels_per_texel": pixels_per_texel, "given": True, "note": f"the scale was {how}: {pixels_per_texel:.3g} photo pixels a texel"}
    direction = ", ".join(f"{name} {value:+.2f}" for name, value in (weakest or {}).get("components", {}).items()) or "none found"
    if prior_sd is None:
        how = f"screening from the view's {start:.3g} (its convention), with no prior on it"
    else:
        how = (
            f"held near the convention of the view's {start:.3g} photo pixels a texel by a weak prior "
            f"(log-normal, sd {prior_sd:.3g} in log scale; {np.log(pixels_per_texel / start):+.2f} from it)"
        )
    return {
        "pixels_per_texel": pixels_per_texel,
        "given": False,
        "convention": start,
        "prior_sd": prior_sd,
        "statistics_loss": statistics_loss,
        "weakest_direction": (weakest or {}).get("components"),
        "note": (
            f"the scale was not given (--pixels-per-texel): a photo shows hair width and count in pixels only, so the fit chose "
            f"{pixels_per_texel:.3g} photo pixels a texel, {how}; the direction the statistics pin least is {direction} "
            f"— give --pixels-per-texel if the photo's scale is known"
        ),
    }


#: How each optimistix outcome reads in words.
_OUTCOME_WORDS = {
    "successful": "converged",
    "nonlinear_max_steps_reached": "stopped at the step limit",
    "max_steps_reached": "stopped at the step limit",
}


def describe_outcome(result: str, loss: float, floor: float | None, *, kept: int, rounds: int, steps: int) -> str:
    """One line saying how a fit ended: the solver's outcome (a fit runs a fixed budget of
    ``rounds`` × ``steps`` Levenberg–Marquardt steps, so the step limit is its usual end),
    which point was kept (``kept``: 0 the screen's, r the one after round r) and the loss
    against the seed-to-seed ``floor``."""
    words = _OUTCOME_WORDS.get(result, f"the solver reported {result.replace('_', ' ')}")
    if words == "stopped at the step limit":
        words += f" ({rounds} rounds of {steps} Levenberg–Marquardt steps, the fit's budget)"
    if kept < rounds:
        words += "; kept the screen's point, no round improved on it" if kept == 0 else f"; kept the point after round {kept}, a later round was worse"
    text = f"{words}; loss {loss:.3g}"
    if floor is not None and floor > 0:
        ratio = loss / floor
        verdict = "within the noise between two seeds of one fur" if ratio <= 1.5 else "above the noise between two seeds of one fur: the render does not match the photo fully"
        text += f" — {ratio:.2f}× the seed-to-seed floor {floor:.3g}, {verdict}"
    return text


def fit_photo(
    image,
    *,
    key,
    what: str = "fur",
    fixed: Mapping[str, object] | None = None,
    view: PatchView | None = None,
    weights: LightingWeights | None = None,
    crop: Sequence[int] | None = None,
    fit_view: bool = False,
    settings: GeneratorSettings | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    **options,
) -> FitResult:
    """Fit density, thickness, curliness and the nuisance parameters (``what="fur"``),
    the lighting weights (``"lighting"``) or both (``"all"``) to one photo of fur.

    ``image``: a path or an (H, W, 3) float array in [0, 1]; ``crop`` (x, y, w, h) pixels;
    ``key``: the fitter's own randomness (its hair pools and screen), never the photo's;
    ``fixed``: values to hold (any of :data:`NAMES` or ``fur_colour``, ``skin_colour``,
    ``light_direction``, ``exposure``; ``pixels_per_texel`` in photo pixels);
    ``view``/``weights``: the scene's other numbers (camera azimuth, wind, …) and the
    defaults of unfitted values; ``fit_view``: also fit the view elevation; ``settings``:
    the generator's (default :data:`FIT_SETTINGS`); ``progress(stage, done, total)``:
    called as the fit goes, with real counts per stage — ``"compiling"`` (0 of 1: the
    first fit of a problem in this process traces and compiles its steps), ``"screen
    points"``, ``"solver steps"`` (per start), ``"curliness samples"``, ``"scoring"`` (the
    points each start reached, scored on the final objective) and ``"photos"``.

    ``options`` (:class:`FitOptions`; a count left out takes its ``start``'s default,
    :data:`START_DEFAULTS`): ``start`` where the screen looks — ``"amortised"`` (around the shipped regressor's prediction from the photo's statistics, half the
    points from the box; one default-angled view of fur only, any other fit screens) or
    ``"screen"`` (default: the whole box; the amortised start is not the default
    because on the one-view synthetic bench it lost density accuracy, docs/fitting.md); ``starts`` refined starts (the screen's best),
    ``screen`` screen points, ``fit_size`` the longest side of the image the
    statistics see, ``steps`` Levenberg–Marquardt steps per round, ``rounds`` rounds (the
    collision correction refreshed before each), ``pools`` hair pools per render,
    ``supersample`` samples per pixel side, ``correction`` what the smooth soft model is
    corrected by each round: ``"gl"`` (default; the fitter's own hair pools through the
    discrete generator and the GL renderer), ``"collisions"`` (the generator's collision
    outcome only, no GL) or ``"none"`` (see :func:`refine_rounds`); ``curl_samples`` the
    soft samples (each with the discrete generator's collisions) drawn after each round for the curliness regression, which then
    sets curliness instead of the solver (:func:`regress_curliness`; 0: the solver fits
    it; only with the ``"gl"`` correction on flat patches); ``coat`` (default True) the
    coat stage (:func:`~furfit.fit._coat.fit_coat`, a one-view ``what="fur"`` fit with the
    ``"gl"`` correction only): the root, tip and band colours, brightness spread and
    lengths over the stack that make the GL render look like the photo, in place of the
    thesis's colour model (fur colour × grey variance); the result's ``coat`` holds it;
    ``scale_prior`` (default 0: none; :data:`SCALE_PRIOR_SD` is the width chosen for
    it) the sd in log units of a weak Gaussian prior pulling a fitted scale towards the
    view's convention (its ``pixels_per_texel``): a photo pins hair width and count in
    pixels only; it has no effect when ``pixels_per_texel`` is fixed (result ``scale`` says which).

    Raises :class:`~furfit.FitFailed` when every start fails.
    """
    return fit_photos(
        [image], key=key, what=what, fixed=fixed, view=view, weights=weights, crop=crop, fit_view=fit_view,
        settings=settings, progress=progress, **options,
    )[0]


def fit_default_photo(*, key=None, progress: Callable[[str, int, int], None] | None = None, **kwargs) -> FitResult:
    """Fit the default bundled crop (``data/chelsea-crown.png``) — what ``furfit demo`` shows."""
    return fit_photo(bundled_photo(), key=jax.random.key(0) if key is None else key, progress=progress, **kwargs)

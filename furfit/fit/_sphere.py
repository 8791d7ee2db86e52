"""Lighting weights fitted to images of a furry sphere (issue 6, "lighting weights within
0.05 on sphere targets").

**Targets** (:func:`gl_sphere_target`): a discrete type set (``generate_typeset``) on a
prepared sphere mesh (``prepare_mesh``: cube-mapped fur coordinates, eqs. 4.2–4.4) drawn
by the GL model renderer (``ModelRenderer``, skin, shells and fins, lit per pixel) — never
by the soft renderer the fitter optimises. Its conventions, matched to
:class:`~furfit.render.SphereView` (``render_sphere_soft``):

* the unit sphere (icosphere, 2562 vertices) at the origin, an orthographic
  ``OrbitCamera`` with yaw = pitch = 0, so world = camera coordinates (x right, y up,
  z to the eye) and the light, a direction (w = 0) in world space, is the view's camera-
  space ``light_direction`` as it is; the frame's half height is H / (2·radius) world
  units, so the sphere is ``radius`` pixels;
* one world unit is ``radius / pixels_per_texel`` texels: the cube mapping's ``sfact`` is
  that times the cube side over the map size (texel density of the soft sphere where the
  sphere faces a cube face), the fur length ``fur_length`` texels is
  ``fur_length · pixels_per_texel / radius`` world units;
* every vertex's hair direction is the view's comb, cos(tilt)·n + sin(tilt)·(cos(az)·east
  + sin(az)·north), east = y × n (the soft sphere's frame; the mesh's own comb rule can
  only tilt towards one world vector);
* no wind, dynamics off (eq. 3.16 with hf(u) = u), background the view's.

What cannot match, and why the fit is blind to it: the GL sphere has fins at the
silhouette and the soft one none; its fur coordinates are cube-mapped (texels stretched
up to 1/cos 45° towards the cube's edges, the normal map's frame the mesh's fur-uv
gradient rather than east/north exactly) where the soft sphere's are longitude–latitude;
the GL image is 8-bit. The statistics (:func:`sphere_statistics`) are mean colours over
rings × sectors (5 × 8) of the disc inside :data:`MASK_RADIUS` (0.85) of the radius: the
rim, where the fins (measured: none below 0.83 R, 1 % of their pixels below 0.845 R at the
bench's view), the poles and the grazing shells are, is never seen, and a region's mean
colour depends on the hairs' coverage and shading, not on where single hairs fall. Checked
on the same type set: with longitude–latitude fur coordinates put on the mesh instead of
the cube mapping, the GL and soft spheres' region means agree to 0.5 % per lighting term
(ambient 2 %); with the cube mapping the difference is at the level of hair-placement noise.

**Fit** (:func:`fit_sphere_lighting`): Levenberg–Marquardt (optimistix, ``throw=False``)
on (statistics(soft render) − statistics(image)) / noise, the soft render
(``render_sphere_soft``) of maps drawn with the fitter's own key at the known fur
parameters; ambient, diffuse, Lambert and specular weights in [0, 1] through a logistic,
the exponent in :data:`EXPONENT_BOUND` through a log-logistic, optionally the light
direction. Several starts run at once under ``vmap``; several views (lights) of the same
fur are fitted jointly, with one brightness gain per region shared by the views profiled
out in closed form: the statistics' noise (about 4 % of a region's mean, seed to seed) is
mostly where the hairs fall and how bright each one is, which every light sees alike.

Identifiability (Cramér–Rao, :func:`validate_sphere_lighting`): under one light the
diffuse, Lambert and specular weights trade against each other (sd ≈ 0.1–0.2, Jacobian
condition ~10⁵); three lights bring them to ≈ 0.02–0.05. The exponent stays weakly
identified (sd ≈ 50–100 at n ≈ 50): the hairs' own spread of directions (normal-map
leans, sd ≈ 0.1 rad) blurs the lobe as much as n does beyond n ≈ 50.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from .._errors import InvalidInput
from ._solver import least_squares_starts, rank_starts, result_name
from ._space import BOUNDS, FIT_SETTINGS, Bound, polar_azimuth

#: Statistics see the disc inside this fraction of the sphere's radius (the rim is left out).
MASK_RADIUS = 0.85
#: Ring edges (fractions of the radius) and sectors per ring of :func:`sphere_statistics`.
RING_EDGES = (0.0, 0.3, 0.5, 0.65, 0.75, MASK_RADIUS)
SECTORS = 8


def check_sphere_view(view) -> None:
    from ..render import SphereView

    if not isinstance(view, SphereView):
        raise InvalidInput(f"view must be a SphereView, got {type(view).__name__}")
    for name in ("radius", "pixels_per_texel", "fur_length", "exposure"):
        value = np.asarray(getattr(view, name), np.float64)
        if value.shape != () or not np.isfinite(value) or value <= 0:
            raise InvalidInput(f"view.{name} must be one positive number, got {value!r}")
    tilt = float(view.comb_tilt)
    if not 0.0 <= tilt <= math.pi / 2:
        raise InvalidInput(f"view.comb_tilt must be in [0, pi/2] radians, got {tilt:g}")
    light = np.asarray(view.light_direction, np.float64)
    if light.shape != (3,) or not np.isfinite(light).all() or np.linalg.norm(light) < 1e-9:
        raise InvalidInput(f"view.light_direction must be a non-zero 3-vector, got {light!r}")


def region_weights(height: int, width: int, radius: float) -> np.ndarray:
    """(regions, H·W) float32: row k averages the pixels of ring × sector k of the disc of
    ``radius`` pixels centred in an H × W image (rings :data:`RING_EDGES`, each cut in
    :data:`SECTORS` sectors; pixel centres decide membership). Regions no pixel falls in
    are dropped."""
    x = np.arange(width) + 0.5 - width / 2.0
    y = height / 2.0 - np.arange(height) - 0.5
    X, Y = np.meshgrid(x, y)
    r = np.hypot(X, Y) / radius
    ring = np.searchsorted(np.asarray(RING_EDGES), r, side="right") - 1
    sector = np.minimum(((np.arctan2(Y, X) + math.pi) / (2.0 * math.pi) * SECTORS).astype(int), SECTORS - 1)
    inside = (ring >= 0) & (ring < len(RING_EDGES) - 1)
    index = np.where(inside, ring * SECTORS + sector, -1).reshape(-1)
    onehot = (index[None, :] == np.arange((len(RING_EDGES) - 1) * SECTORS)[:, None]).astype(np.float64)
    counts = onehot.sum(axis=1)
    onehot = onehot[counts > 0]
    return (onehot / onehot.sum(axis=1, keepdims=True)).astype(np.float32)


def sphere_statistics(images, regions):
    """Mean RGB of each region: ``images`` (..., H, W, 3), ``regions`` (R, H·W) from
    :func:`region_weights` -> (..., R·3)."""
    import jax.numpy as jnp

    images = jnp.asarray(images)
    flat = images.reshape(images.shape[:-3] + (-1, 3))
    stats = jnp.einsum("rp,...pc->...rc", jnp.asarray(regions), flat)
    return stats.reshape(stats.shape[:-2] + (-1,))


# --------------------------------------------------------------------------- the fit

#: The weights fitted, in the order of the fit's vectors (bounds: :func:`_bound`).
WEIGHT_NAMES = ("ambient", "diffuse", "lambert", "specular", "exponent")
LIGHT_NAMES = ("light_polar", "light_azimuth")
#: Noise model of a region's mean colour (the residual's scale): an absolute floor plus a
#: share of the value, set from the seed-to-seed spread of GL sphere targets (docs/fitting.md).
NOISE_FLOOR, NOISE_RELATIVE = 0.004, 0.04
#: Exponent starts (the four weights start at 0.25): several, because the loss is flat in
#: the exponent and need not be convex in it.
EXPONENT_STARTS = (12.0, 30.0, 80.0, 160.0)
#: The exponent's bound: the photo fit's floor of 8 (below it the highlight is as broad as the
#: diffuse term) and a ceiling of 200 — on the sphere the statistics barely see the lobe's
#: width at large exponents (its Cramér–Rao bound: docs/fitting.md), and an unbounded
#: exponent drifts to the ceiling, dragging the specular weight with it.
EXPONENT_BOUND = (8.0, 200.0)


def _bound(name: str) -> Bound:
    if name == "exponent":
        return Bound(*EXPONENT_BOUND, "log")
    return BOUNDS[name]


@dataclasses.dataclass(frozen=True)
class SphereLightingFit:
    """Outcome of :func:`fit_sphere_lighting`.

    ``weights``: the fitted :class:`~furfit.render.LightingWeights`; ``values``: the fitted
    numbers by name (with ``light_polar``/``light_azimuth`` and ``light_direction`` when
    the light was fitted); ``loss``: mean squared normalised residual (about 1 at the
    noise floor without gains; with them 0.1–0.6, the gains removing most of the noise
    the scales allow for); ``result``: the optimistix result of the best start (``successful``,
    ``nonlinear_max_steps_reached``, …); ``steps``; ``starts``: every start's loss, result
    and values (a failed start is ranked last); ``condition``: condition number of the
    Jacobian of the normalised residual in the fitted values at the fit, and ``sd`` the
    Cramér–Rao standard deviations (sqrt diag (JᵀJ)⁻¹, unit residual noise); ``seconds``.
    """

    weights: object
    values: dict
    loss: float
    result: str
    steps: int
    starts: list
    condition: float
    sd: dict
    seconds: float

    def as_dict(self) -> dict:
        return {k: v for k, v in dataclasses.asdict(self).items() if k != "weights"}


def _as_views(views) -> tuple:
    from ..render import SphereView

    views = (views,) if isinstance(views, SphereView) else tuple(views)
    if not views:
        raise InvalidInput("views must be one SphereView or a non-empty sequence of them")
    for view in views:
        check_sphere_view(view)
    first = views[0]
    for view in views[1:]:
        if (view.height, view.width, float(view.radius)) != (first.height, first.width, float(first.radius)):
            raise InvalidInput("views must share height, width and radius (the statistics' regions)")
    return views


def _pooled_maps(key, fur, settings, pools: int):
    """Soft maps stacked over pools: from FurParams (``pools`` keys from ``key``, each with
    the discrete generator's placement) or given SoftMaps (one or a sequence)."""
    import jax
    import jax.numpy as jnp

    from ..model import FurParams, place_hairs
    from ..render import SoftMaps, soft_shell_maps

    if isinstance(fur, FurParams):
        maps = []
        for k in jax.random.split(key, pools):
            placement = jnp.asarray(place_hairs(k, fur, settings=settings).attempt)
            maps.append(soft_shell_maps(k, fur, settings=settings, placement=placement, mode="straight_through"))
    elif isinstance(fur, SoftMaps):
        maps = [fur]
    elif isinstance(fur, (list, tuple)) and fur and all(isinstance(m, SoftMaps) for m in fur):
        maps = list(fur)
        if len({m.drawn_shells for m in maps}) != 1 or len({m.alpha.shape for m in maps}) != 1:
            raise InvalidInput("fur: every SoftMaps must have the same shape and drawn shells")
    else:
        raise InvalidInput(f"fur must be FurParams, SoftMaps or a sequence of SoftMaps, got {type(fur).__name__}")
    return jax.tree.map(lambda *a: jnp.stack(a), *maps)


def _check_images(images, views) -> np.ndarray:
    data = np.asarray(images, np.float32)
    if data.ndim == 3:
        data = data[None]
    want = (len(views), views[0].height, views[0].width, 3)
    if data.shape != want:
        raise InvalidInput(f"images must have shape {want[1:]} (one view) or {want} (one per view), got {np.asarray(images).shape}")
    if not np.isfinite(data).all():
        raise InvalidInput("images have NaN or infinite values")
    return data


def _residual_args(images: np.ndarray, maps, views: tuple, base) -> tuple:
    """The residual's arguments: (pooled maps, views stacked, region weights, target
    statistics (views, regions·3), their noise scales, base weights)."""
    import jax
    import jax.numpy as jnp

    stacked = jax.tree.map(lambda *a: jnp.stack([jnp.asarray(x, jnp.float32) for x in a]), *views)
    regions = jnp.asarray(region_weights(views[0].height, views[0].width, float(views[0].radius)))
    target = sphere_statistics(jnp.asarray(images), regions)
    return maps, stacked, regions, target, NOISE_FLOOR + NOISE_RELATIVE * jnp.abs(target), base


@functools.lru_cache(maxsize=8)
def _solver(free: tuple[str, ...], max_steps: int, gains: bool):
    """(solve, jacobian, residuals): the jitted multi-start LM solve, the normalised
    residual and its Jacobian in the fitted values, for the fitted names ``free``; ``gains``: profile out one gain per
    region shared by all views (see :func:`fit_sphere_lighting`)."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from ..render import render_sphere_soft

    bounds = [_bound(name) for name in free]

    def values_of(x):
        return jnp.stack([b.to_value(x[i]) for i, b in enumerate(bounds)])

    def residuals_at(values, args):
        maps, views, regions, target, scales, base = args
        v = dict(zip(free, values))
        weights = eqx.tree_at(lambda w: tuple(getattr(w, n) for n in WEIGHT_NAMES), base, tuple(v[n] for n in WEIGHT_NAMES))
        if "light_polar" in v:
            p, a = v["light_polar"], v["light_azimuth"]
            light = jnp.stack([jnp.sin(p) * jnp.cos(a), jnp.sin(p) * jnp.sin(a), jnp.cos(p)])
            views = eqx.tree_at(lambda w: w.light_direction, views, jnp.broadcast_to(light, views.light_direction.shape))

        def one_view(view):
            images = jax.vmap(lambda m: render_sphere_soft(m, view, weights=weights))(maps)
            return jnp.mean(sphere_statistics(images, regions), axis=0)

        model = jax.vmap(one_view)(views)  # (views, regions·3): views stacked on a leading axis
        if gains:
            # Each region's weighted least-squares gain over its views and colours, in
            # closed form, normalised to mean 1 so that the weights keep their scale.
            m, t, w = (a.reshape(a.shape[0], -1, 3) for a in (model, target, 1.0 / scales**2))
            g = jnp.sum(w * m * t, axis=(0, 2)) / jnp.maximum(jnp.sum(w * m * m, axis=(0, 2)), 1e-12)
            model = (m * (g / jnp.mean(g))[None, :, None]).reshape(model.shape)
        return ((model - target) / scales).reshape(-1)

    def solve(x0s, args):
        x, r, steps, codes = least_squares_starts(lambda x, a: residuals_at(values_of(x), a), x0s, args, max_steps=max_steps, rtol=1e-5, atol=1e-5)
        return jax.vmap(values_of)(x), jnp.mean(r**2, axis=-1), steps, codes

    solve = eqx.filter_jit(solve)
    return solve, eqx.filter_jit(jax.jacfwd(residuals_at)), eqx.filter_jit(residuals_at)


def fit_sphere_lighting(
    images,
    fur,
    views,
    *,
    key,
    settings=None,
    pools: int = 2,
    fit_light: bool = False,
    max_steps: int = 60,
    exponent_starts: tuple[float, ...] = EXPONENT_STARTS,
    base_weights=None,
    gains: bool | None = None,
) -> SphereLightingFit:
    """Fit the lighting weights (ambient, Kajiya–Kay diffuse eq. 2.2, Lambert, specular
    eq. 2.4 and its exponent) to furry-sphere ``images`` with the fur known.

    ``images``: (H, W, 3) for one view or (V, H, W, 3), one per view of ``views`` (one
    :class:`~furfit.render.SphereView` or a sequence: the same fur under several lights,
    fitted jointly; they must share size and radius); colours, exposure, comb and fur
    length are the views' (known). ``fur``: :class:`~furfit.model.FurParams` (the fitter
    draws ``pools`` hair pools from ``key`` with the discrete generator's placement, in
    ``straight_through`` mode — the discrete rule, as nothing is differentiated through
    the maps — and averages the statistics over them) or :class:`~furfit.render.SoftMaps` (one or a
    sequence). ``settings``: generator settings (default ``FIT_SETTINGS``).
    ``fit_light``: also fit the light direction (polar angle from the view axis in
    [0, 1.5] rad and azimuth; one view only; it starts at the view's light).
    ``exponent_starts``: one LM start per value (the weights start at 0.25), solved
    together under ``vmap``; ``base_weights``: the unfitted weights (shadow offsets, pore
    darkening; default the listing's). ``gains``: profile out one brightness gain per
    region, shared by all views and normalised to mean 1 (default: with several views).
    The statistics' noise is mostly where the hairs fall and how bright each is (its
    variance map value): a factor on each region that every light sees alike, so with
    several lights the gains absorb it and the weights are fitted from how the regions'
    brightness changes from light to light; with one view they would absorb the signal.

    Raises :class:`~furfit.InvalidInput` on bad arguments and
    :class:`~furfit.FitFailed` when every start ends with a non-finite loss; a start that
    stops early reports it in ``result``.
    """
    import time

    import jax
    import jax.numpy as jnp

    from .._errors import FitFailed
    from ..render import LightingWeights

    started = time.perf_counter()
    views = _as_views(views)
    data = _check_images(images, views)
    if not isinstance(pools, int) or not 1 <= pools <= 16:
        raise InvalidInput(f"pools must be an integer in [1, 16], got {pools!r}")
    if not isinstance(max_steps, int) or not 1 <= max_steps <= 10_000:
        raise InvalidInput(f"max_steps must be an integer in [1, 10000], got {max_steps!r}")
    exponent_starts = tuple(float(e) for e in exponent_starts)
    low, high = EXPONENT_BOUND
    if not exponent_starts or not all(low <= e <= high for e in exponent_starts):
        raise InvalidInput(f"exponent_starts must be non-empty values in [{low:g}, {high:g}], got {exponent_starts}")
    if fit_light and len(views) > 1:
        raise InvalidInput("fit_light needs a single view (several views keep their own lights)")
    settings = FIT_SETTINGS if settings is None else settings
    base = LightingWeights() if base_weights is None else base_weights
    base = jax.tree.map(jnp.asarray, base)
    free = WEIGHT_NAMES + (LIGHT_NAMES if fit_light else ())

    args = _residual_args(data, _pooled_maps(key, fur, settings, pools), views, base)

    light0 = polar_azimuth(np.asarray(views[0].light_direction))
    starts = []
    for exponent in exponent_starts:
        start = {"ambient": 0.25, "diffuse": 0.25, "lambert": 0.25, "specular": 0.25, "exponent": exponent, "light_polar": min(light0[0], 1.45), "light_azimuth": light0[1]}
        starts.append([float(_bound(name).to_free(start[name])) for name in free])
    solve, jacobian, _ = _solver(free, max_steps, len(views) > 1 if gains is None else bool(gains))
    values, losses, steps, codes = (np.asarray(a) for a in solve(jnp.asarray(starts, jnp.float32), args))

    finite = np.isfinite(losses) & np.isfinite(values).all(axis=1)
    if not finite.any():
        raise FitFailed(f"every one of {len(starts)} starts ended with a non-finite loss ({[result_name(c) for c in codes]})")
    order = rank_starts(np.where(finite, losses, np.inf))
    best = order[0]
    fitted = {name: float(values[best, i]) for i, name in enumerate(free)}
    J = np.asarray(jacobian(jnp.asarray(values[best]), args), np.float64)
    sd = np.sqrt(np.maximum(np.diag(np.linalg.pinv(J.T @ J)), 0.0)) if np.isfinite(J).all() else np.full(len(free), np.nan)
    weights = dataclasses.replace(LightingWeights() if base_weights is None else base_weights, **{n: fitted[n] for n in WEIGHT_NAMES})
    if fit_light:
        p, a = fitted["light_polar"], fitted["light_azimuth"]
        fitted["light_direction"] = [math.sin(p) * math.cos(a), math.sin(p) * math.sin(a), math.cos(p)]
    return SphereLightingFit(
        weights=weights,
        values=fitted,
        loss=float(losses[best]),
        result=result_name(codes[best]),
        steps=int(steps[best]),
        starts=[{"loss": float(losses[i]), "result": result_name(codes[i]), "values": dict(zip(free, map(float, values[i])))} for i in order],
        condition=float(np.linalg.cond(J)) if np.isfinite(J).all() else math.inf,
        sd={name: float(s) for name, s in zip(free, sd)},
        seconds=time.perf_counter() - started,
    )

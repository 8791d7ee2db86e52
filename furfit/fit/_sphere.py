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

#: Statistics see the disc inside this fraction of the sphere's radius (the rim is left out).
MASK_RADIUS = 0.85
#: Ring edges (fractions of the radius) and sectors per ring of :func:`sphere_statistics`.
RING_EDGES = (0.0, 0.3, 0.5, 0.65, 0.75, MASK_RADIUS)
SECTORS = 8
#: Icosphere subdivisions of the GL target's mesh (2562 vertices, 5120 faces).
SUBDIVISIONS = 4


def _comb_directions(normals: np.ndarray, tilt: float, azimuth: float) -> np.ndarray:
    """The soft sphere's combed hair direction at unit ``normals`` (V, 3) (see
    ``render_sphere_soft``); at the poles (east undefined) the hair stays on the normal."""
    east = np.stack([normals[:, 2], np.zeros(len(normals)), -normals[:, 0]], axis=1)  # y × n
    size = np.linalg.norm(east, axis=1, keepdims=True)
    east = np.where(size > 1e-9, east / np.maximum(size, 1e-300), 0.0)
    north = np.cross(normals, east)
    tangent = math.cos(azimuth) * east + math.sin(azimuth) * north
    tilt_ = np.where(size[:, 0] > 1e-9, tilt, 0.0)[:, None]
    return np.cos(tilt_) * normals + np.sin(tilt_) * tangent


def sphere_model(view, size: int):
    """The unit furry sphere matching ``view`` for fur maps of ``size`` texels (see the
    module docstring): a ``FurModel`` from ``prepare_mesh`` with the view's comb."""
    import trimesh

    from ..model._mesh import CubeFrame, prepare_mesh, with_fur

    mesh = trimesh.creation.icosphere(subdivisions=SUBDIVISIONS, radius=1.0)
    texels_per_unit = float(view.radius) / float(view.pixels_per_texel)
    side = CubeFrame.around(np.asarray(mesh.vertices)).side
    model, _ = prepare_mesh(mesh, sfact=texels_per_unit * side / size, length=float(view.fur_length) / texels_per_unit)
    direction = _comb_directions(np.asarray(model.normals, np.float64), float(view.comb_tilt), float(view.comb_azimuth))
    return with_fur(model, direction=direction)


def _check_view(view) -> None:
    from ..render._soft_sphere import SphereView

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


def gl_sphere_target(typeset, view, *, weights=None, fins: bool = True, ctx=None) -> np.ndarray:
    """The furry sphere of ``view`` (a :class:`~furfit.render.SphereView`) with the type
    set ``typeset`` drawn by GL (``ModelRenderer``, per-pixel lighting, fins on): the
    target the sphere fit is validated on. ``weights``: the
    :class:`~furfit.render.LightingWeights` (default the listing's); ``fins``: draw the
    silhouette fins (eq. 3.1; off only to measure what they change). Returns (H, W, 3)
    float32 in [0, 1], row 0 at the top."""
    from ..render import create_context
    from ..render._gl_model import ModelRenderer, OrbitCamera
    from ..render._shading import LightingWeights

    _check_view(view)
    weights = LightingWeights() if weights is None else weights
    ctx = create_context() if ctx is None else ctx
    size = int(np.asarray(typeset.shells).shape[1])
    model = sphere_model(view, size)
    light = np.asarray(view.light_direction, np.float64)
    distance = 4.0  # world units: the eye beyond the fur; only near/far depend on it
    half = view.height / (2.0 * float(view.radius))
    camera = OrbitCamera(distance=distance, yaw=0.0, pitch=0.0, orthographic=True, fov_y=2.0 * math.atan(half / distance), near=0.5, far=8.0)
    renderer = ModelRenderer(
        ctx, model, [typeset], camera=camera, light=(*(light / np.linalg.norm(light)), 0.0), weights=weights,
        fur_colours=[tuple(float(c) for c in np.asarray(view.fur_colour))], skin_colour=tuple(float(c) for c in np.asarray(view.skin_colour)),
        dynamics=False, per_pixel_lighting=True, background=tuple(float(c) for c in np.asarray(view.background)),
        lod=False,  # every layer: the fitter's GL targets stay exact (issue 19's LOD is the viewer's)
    )  # fmt: skip
    try:
        renderer.exposure = float(view.exposure)
        renderer.show_fins = bool(fins)
        renderer.step()
        return renderer.render_image((view.width, view.height))
    finally:
        renderer.release()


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
#: share of the value — GL sphere targets of four type-set seeds at the bench's view: sd
#: 0.008 (median) at a mean of 0.17, 4–5 % of the value.
NOISE_FLOOR, NOISE_RELATIVE = 0.004, 0.04
#: Exponent starts (the four weights start at 0.25): several, because the loss is flat in
#: the exponent and need not be convex in it.
EXPONENT_STARTS = (12.0, 30.0, 80.0, 160.0)
#: The exponent's bound: ``_photo``'s floor of 8 (below it the highlight is as broad as the
#: diffuse term) and a ceiling of 200 — on the sphere the statistics barely see the lobe's
#: width beyond ~100 (Cramér–Rao sd of the exponent > 30 at n = 50 even under three lights),
#: and an unbounded exponent drifts to the ceiling, dragging the specular weight with it.
EXPONENT_BOUND = (8.0, 200.0)


def _bound(name: str):
    from . import _photo

    if name == "exponent":
        return _photo.Bound(*EXPONENT_BOUND, "log")
    return _photo.BOUNDS[name]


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
    from ..render._soft_sphere import SphereView

    views = (views,) if isinstance(views, SphereView) else tuple(views)
    if not views:
        raise InvalidInput("views must be one SphereView or a non-empty sequence of them")
    for view in views:
        _check_view(view)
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

    from ..model._generator import place_hairs
    from ..model._params import FurParams
    from ..render._soft import SoftMaps, soft_shell_maps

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
    import optimistix as optx

    from ..render._soft_sphere import render_sphere_soft
    from . import _photo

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

    solver = optx.LevenbergMarquardt(rtol=1e-5, atol=1e-5)

    def solve_one(x0, args):
        solution = optx.least_squares(lambda x, a: residuals_at(values_of(x), a), solver, x0, args=args, max_steps=max_steps, throw=False)
        r = residuals_at(values_of(solution.value), args)
        return values_of(solution.value), jnp.mean(r**2), solution.stats["num_steps"], solution.result._value

    solve = eqx.filter_jit(jax.vmap(solve_one, in_axes=(0, None)))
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
    from ..render._shading import LightingWeights
    from . import _photo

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
    settings = _photo.FIT_SETTINGS if settings is None else settings
    base = LightingWeights() if base_weights is None else base_weights
    base = jax.tree.map(jnp.asarray, base)
    free = WEIGHT_NAMES + (LIGHT_NAMES if fit_light else ())

    args = _residual_args(data, _pooled_maps(key, fur, settings, pools), views, base)

    light0 = _photo._polar_azimuth(np.asarray(views[0].light_direction))
    starts = []
    for exponent in exponent_starts:
        start = {"ambient": 0.25, "diffuse": 0.25, "lambert": 0.25, "specular": 0.25, "exponent": exponent, "light_polar": min(light0[0], 1.45), "light_azimuth": light0[1]}
        starts.append([float(_bound(name).to_free(start[name])) for name in free])
    solve, jacobian, _ = _solver(free, max_steps, len(views) > 1 if gains is None else bool(gains))
    values, losses, steps, codes = (np.asarray(a) for a in solve(jnp.asarray(starts, jnp.float32), args))

    finite = np.isfinite(losses) & np.isfinite(values).all(axis=1)
    if not finite.any():
        raise FitFailed(f"every one of {len(starts)} starts ended with a non-finite loss ({[_photo.result_name(c) for c in codes]})")
    ok = codes == 0
    # Rank: finite before non-finite, successful before stopped, then by loss.
    order = sorted(range(len(starts)), key=lambda i: (not finite[i], not ok[i], float(losses[i]) if finite[i] else math.inf))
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
        result=_photo.result_name(int(codes[best])),
        steps=int(steps[best]),
        starts=[{"loss": float(losses[i]), "result": _photo.result_name(int(codes[i])), "values": dict(zip(free, map(float, values[i])))} for i in order],
        condition=float(np.linalg.cond(J)) if np.isfinite(J).all() else math.inf,
        sd={name: float(s) for name, s in zip(free, sd)},
        seconds=time.perf_counter() - started,
    )


# --------------------------------------------------------------------------- validation


def _lit(view, light) -> object:
    light = np.asarray(light, np.float64)
    return dataclasses.replace(view, light_direction=np.asarray(light / np.linalg.norm(light), np.float32))


def sphere_views():
    """The validation's views: a 128 × 128 sphere of radius 48 pixels at 0.25 pixels per
    texel (192 texels: the disc holds about two tiles of the type set), fur 16 texels long,
    combed down 1 rad, dark skin under lighter fur, exposure 2.5 (the brightest pixels
    just below 1); under three lights (camera space): the listing's (1, 1, 1), from the
    side (0.9, 0, 0.44) and from lower right (1, −1, 1) — one light does not tell the
    diffuse, Lambert and specular weights apart (Cramér–Rao sd ≈ 0.1 each, see
    :func:`validate_sphere_lighting`'s ``single_light``), three bring them to ≈ 0.03."""
    import jax.numpy as jnp

    from ..render._soft_sphere import SphereView

    view = SphereView(pixels_per_texel=0.25, fur_length=16.0, exposure=2.5, skin_colour=jnp.array([0.12, 0.08, 0.06]))
    return tuple(_lit(view, light) for light in ((0.577, 0.577, 0.577), (0.9, 0.0, 0.44), (0.577, -0.577, 0.577)))


def validate_sphere_lighting(*, cases: int = 6, seed: int = 0, pools: int = 2, progress=None) -> dict:
    """Fit the lighting weights to GL furry-sphere targets without inverse crime:
    ``cases`` random true weight sets (as ``validate_lighting`` draws them), each on a
    discrete type set of ``LIGHTING_FUR`` with an unseen seed drawn by
    :func:`gl_sphere_target` in the three :func:`sphere_views`, fitted jointly by
    :func:`fit_sphere_lighting` with the fitter's own key ``jax.random.key(seed)``.

    Returns a JSON-able dict: per weight ``mae`` and ``max_error``, ``all_within_0.05``
    (share of cases with all four weights within 0.05), the exponent's median relative
    error, ``seconds_per_fit`` (after one compiling fit, ``compile_seconds``), the median
    Cramér–Rao sd per weight under the three lights and under the first light alone
    (``single_light``, with its Jacobian condition number), and ``rows``."""
    import time

    import jax

    from ..model._generator import generate_typeset
    from ..render import create_context
    from ..render._shading import LightingWeights
    from . import _identify, _photo

    if not isinstance(cases, int) or not 1 <= cases <= 1000:
        raise InvalidInput(f"cases must be an integer in [1, 1000], got {cases!r}")
    report = progress or (lambda stage, done, total: None)
    ctx = create_context()
    views = sphere_views()
    fur = _identify.LIGHTING_FUR
    truths = _identify.random_weights(cases)
    key = jax.random.key(seed)

    def target(weights, typeset_seed):
        typeset = generate_typeset(typeset_seed, fur, settings=_photo.FIT_SETTINGS)
        return np.stack([gl_sphere_target(typeset, view, weights=weights, ctx=ctx) for view in views])

    report("compile", 0, 1)
    warm = fit_sphere_lighting(target(LightingWeights(), _identify.WARMUP_SEED + 1), fur, views, key=key, pools=pools)
    single = fit_sphere_lighting(target(LightingWeights(), _identify.WARMUP_SEED + 1)[:1], fur, views[:1], key=key, pools=pools)
    rows, seconds = [], 0.0
    for i, truth in enumerate(truths):
        report("fits", i, cases)
        images = target(truth, _identify.LIGHT_SEED + 1000 + i)
        t0 = time.perf_counter()
        fit = fit_sphere_lighting(images, fur, views, key=key, pools=pools)
        seconds += time.perf_counter() - t0
        rows.append(
            {
                "truth": {n: float(getattr(truth, n)) for n in WEIGHT_NAMES},
                "fitted": {n: fit.values[n] for n in WEIGHT_NAMES},
                "loss": fit.loss,
                "result": fit.result,
                "steps": fit.steps,
                "sd": fit.sd,
            }
        )
    names = WEIGHT_NAMES[:4]
    errors = np.array([[abs(row["fitted"][n] - row["truth"][n]) for n in names] for row in rows])
    return {
        "cases": cases,
        "fur": fur.as_dict(),
        "view": {"height": views[0].height, "width": views[0].width, "radius": float(views[0].radius), "pixels_per_texel": float(views[0].pixels_per_texel), "fur_length": float(views[0].fur_length), "mask_radius": MASK_RADIUS},
        "lights": [np.asarray(v.light_direction).round(3).tolist() for v in views],
        "pools": pools,
        "mae": {n: float(errors[:, i].mean()) for i, n in enumerate(names)},
        "max_error": {n: float(errors[:, i].max()) for i, n in enumerate(names)},
        "all_within_0.05": float((errors.max(axis=1) <= 0.05).mean()),
        "exponent_relative_error": float(np.median([abs(r["fitted"]["exponent"] / r["truth"]["exponent"] - 1.0) for r in rows])),
        "cramer_rao_sd": {n: float(np.median([r["sd"][n] for r in rows])) for n in WEIGHT_NAMES},
        "single_light": {"condition": single.condition, "cramer_rao_sd": single.sd},
        "seconds_per_fit": seconds / cases,
        "compile_seconds": max(0.0, warm.seconds - seconds / cases),
        "results": sorted({row["result"] for row in rows}),
        "rows": rows,
    }


def format_sphere_lighting(table: dict) -> str:
    """The sphere lighting bench as a human-readable table."""
    lines = ["furry-sphere targets (GL model renderer), lights " + ", ".join(str(light) for light in table["lights"])]
    lines.append(f"{'':8}" + "".join(f"{n:>18}" for n in WEIGHT_NAMES) + "  result")
    for row in table["rows"]:
        lines.append(f"{'case':8}" + "".join(f"{row['truth'][n]:>8.3f} → {row['fitted'][n]:<7.3f}" for n in WEIGHT_NAMES) + f"  {row['result']}")
    lines.append("MAE     " + "".join(f"{table['mae'][n]:>18.3f}" for n in WEIGHT_NAMES[:4]))
    lines.append("max     " + "".join(f"{table['max_error'][n]:>18.3f}" for n in WEIGHT_NAMES[:4]))
    lines.append("CR sd   " + "".join(f"{table['cramer_rao_sd'][n]:>18.3f}" for n in WEIGHT_NAMES))
    lines.append(f"one light: CR sd " + ", ".join(f"{n} {v:.3f}" for n, v in table["single_light"]["cramer_rao_sd"].items()) + f"; condition {table['single_light']['condition']:.3g}")
    lines.append(f"cases with every weight within 0.05: {table['all_within_0.05']:.2f}; exponent median relative error {table['exponent_relative_error']:.2f}; {table['seconds_per_fit']:.1f} s per fit (compile {table['compile_seconds']:.1f} s)")
    return "\n".join(lines)

"""Fitting fur parameters, colour and lighting weights to a photo (issue 6).

The fitter renders the flat fur patch (:class:`~furfit.render.PatchView`) with the soft,
differentiable renderer (issue 5) and moves the parameters until the render's texture
statistics (:mod:`furfit.fit._stats`) match the photo's:

1. **Target.** The photo (or crop) is box-filtered down to at most ``fit_size`` pixels on
   its longer side; its statistics are the target. The fur and skin colours start from
   the photo itself (mean colour of its brightest and darkest pixels).
2. **Parameters.** Every parameter lives in a bounded interval and is fitted through an
   unconstrained variable (logistic, or log-logistic for scales; angles that wrap are
   left free): density, thickness and curliness in [0, 1]; the nuisance parameters a photo
   needs — comb tilt and direction, fur length (texels), scale (pixels per texel), a tint
   of the fur colour and a gain of the skin colour; optionally the view elevation; and
   for lighting the weights of the shading listing (ambient, Kajiya–Kay diffuse eq. 2.2,
   Lambert, specular eq. 2.4 and its exponent) and the light direction. Anything in
   ``fixed`` is held at its value. Exposure is not fitted: the statistics are blind to it
   (by design, so that it cannot pose as density) and it is solved in closed form at the
   end — except for lighting, where the image's absolute brightness is the signal and the
   exposure and fur colour must be known.
3. **Residuals.** (statistics(render) − statistics(photo)) / scale, one entry per
   statistic. The scales come from generator samples: the seed-to-seed noise of each
   statistic with a floor tied to its group's spread over the screen's parameter samples
   (:func:`~furfit.fit._stats.statistic_scales`).
4. **Global screen.** ``screen`` quasi-random (scrambled Sobol) parameter points in the
   free box are rendered and scored by loss; the best ``starts`` distinct points seed
5. **refinement**: Levenberg–Marquardt (optimistix) on the residual vector for every start
   at once under ``vmap``, ``throw=False``; each start reports its optimistix result, and
   a start that fails or returns a non-finite loss is ranked last and never replaces a
   finite one. The best start is the fit; :class:`FitResult` keeps every start. Before
   each round the smooth soft model is offset to the discrete generator + GL pipeline
   (:func:`_refine`), and after it curliness is set by a regression on samples of that
   pipeline (:func:`regress_curliness`), not by the solver.

Several photos are fitted together (:func:`fit_photos`): targets are stacked and the
screen and refinement run batched, sharded over the available JAX devices when there are
several.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import Callable, Mapping, NamedTuple, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._errors import FitFailed, InvalidInput, check_range
from ..model._bend import THESIS_BEND, BendCoefficients
from ..model._params import FurParams, GeneratorSettings
from ..render._patch import PatchView
from ..render._shading import LightingWeights
from . import _stats
from ._regression import ridge_loo

# --------------------------------------------------------------------------- parameters


@dataclasses.dataclass(frozen=True)
class Bound:
    """How a fitted value maps to an unconstrained variable x.

    ``logistic``: value = low + (high − low)·σ(x); ``log``: the same on log(value);
    ``angle``: value = x (radians; the patch is periodic in it).
    """

    low: float
    high: float
    kind: str = "logistic"

    def to_value(self, x):
        if self.kind == "angle":
            return x
        s = jax.nn.sigmoid(x)
        if self.kind == "log":
            return jnp.exp(math.log(self.low) + (math.log(self.high) - math.log(self.low)) * s)
        return self.low + (self.high - self.low) * s

    def to_free(self, value) -> np.ndarray:
        value = np.asarray(value, np.float64)
        if self.kind == "angle":
            return np.angle(np.exp(1j * value))
        if self.kind == "log":
            value, low, high = np.log(value), math.log(self.low), math.log(self.high)
        else:
            low, high = self.low, self.high
        s = np.clip((value - low) / (high - low), 1e-4, 1 - 1e-4)
        return np.log(s) - np.log1p(-s)

    def screen_range(self) -> tuple[float, float]:
        return (-math.pi, math.pi) if self.kind == "angle" else (self.low, self.high)


#: Every parameter the fitter knows, in the order of its internal vectors.
BOUNDS: dict[str, Bound] = {
    "density": Bound(0.0, 1.0),
    "thickness": Bound(0.0, 1.0),
    "curliness": Bound(0.0, 1.0),
    "comb_tilt": Bound(0.1, 1.45),  # radians from the skin normal
    "comb_azimuth": Bound(-math.pi, math.pi, "angle"),
    "fur_length": Bound(4.0, 160.0, "log"),  # texels
    "pixels_per_texel": Bound(0.05, 4.0, "log"),  # fit-image pixels
    "view_elevation": Bound(0.0, 1.35),  # radians from the normal
    "fur_tint_red": Bound(-1.0, 1.0),  # log of the red/green ratio change
    "fur_tint_blue": Bound(-1.0, 1.0),  # log of the blue/green ratio change
    "skin_gain": Bound(0.1, 3.0, "log"),  # multiplies the skin colour
    "variance_low": Bound(0.0, 0.8),  # table 4.1's per-hair variance is U[variance_low, 0.8] (thesis: 0)
    "ambient": Bound(0.0, 1.0),
    "diffuse": Bound(0.0, 1.0),
    "lambert": Bound(0.0, 1.0),
    "specular": Bound(0.0, 1.0),
    "exponent": Bound(8.0, 400.0, "log"),  # below ~8 the highlight is as broad as the diffuse term and stands in for it
    "light_polar": Bound(0.0, 1.5),
    "light_azimuth": Bound(-math.pi, math.pi, "angle"),
}
NAMES: tuple[str, ...] = tuple(BOUNDS)
FUR = ("density", "thickness", "curliness")
NUISANCE = ("comb_tilt", "comb_azimuth", "fur_length", "pixels_per_texel", "fur_tint_red", "fur_tint_blue", "skin_gain", "variance_low")
LIGHTING = ("ambient", "diffuse", "lambert", "specular", "exponent", "light_polar", "light_azimuth")
#: Parameters fitted by default for each ``what`` (minus those fixed).
WHAT = {"fur": FUR + NUISANCE, "lighting": LIGHTING, "all": FUR + NUISANCE + LIGHTING}
#: Screen sub-ranges where the full bound is wider than a sensible first look.
_SCREEN_RANGES = {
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
#: Levenberg–Marquardt's steps from the comb and density (``bench fit --nuisance``:
#: direction right in 16 of 27 instead of 21).
_SCREEN_HELD = {"variance_low": 0.1}
#: The generator settings the fitter assumes by default: the thesis's, but with thin hairs
#: kept (``thin_hairs``) — the thesis's generator draws no fur below thickness ≈ 0.3, so
#: fine fur (and thickness in [0.2, 0.3]) could not be fitted at all.
FIT_SETTINGS = GeneratorSettings(thin_hairs=True)
#: Names accepted in ``fixed`` besides :data:`NAMES`.
VECTOR_FIXES = ("fur_colour", "skin_colour", "light_direction", "exposure")
_LUMA = np.asarray(_stats.LUMA)


def _polar_azimuth(direction) -> tuple[float, float]:
    d = np.asarray(direction, np.float64)
    d = d / max(np.linalg.norm(d), 1e-12)
    return float(np.arccos(np.clip(d[2], -1.0, 1.0))), float(np.arctan2(d[1], d[0]))


@dataclasses.dataclass(frozen=True)
class _Base:
    """Numbers every render needs that are not in the parameter vector: the colours the
    tint and gain act on, and the exposure. ``vector`` is [fur rgb, skin rgb, exposure]."""

    fur_colour: tuple[float, float, float]
    skin_colour: tuple[float, float, float]
    exposure: float

    def vector(self) -> np.ndarray:
        return np.asarray([*self.fur_colour, *self.skin_colour, self.exposure], np.float32)


def _defaults(view, weights: LightingWeights, settings: GeneratorSettings) -> np.ndarray:
    """The full parameter vector at ``view``, ``weights`` and the generator's ``settings``
    (fur parameters at 0.5)."""
    polar, azimuth = _polar_azimuth(view.light_direction)
    values = {
        "density": 0.5,
        "thickness": 0.5,
        "curliness": 0.5,
        "comb_tilt": float(view.comb_tilt),
        "comb_azimuth": float(view.comb_azimuth),
        "fur_length": float(view.fur_length),
        "pixels_per_texel": float(view.pixels_per_texel),
        "view_elevation": float(getattr(view, "view_elevation", 0.0)),  # a sphere view has none
        "fur_tint_red": 0.0,
        "fur_tint_blue": 0.0,
        "skin_gain": 1.0,
        "variance_low": float(settings.variance_range[0]),
        "ambient": float(weights.ambient),
        "diffuse": float(weights.diffuse),
        "lambert": float(weights.lambert),
        "specular": float(weights.specular),
        "exponent": float(weights.exponent),
        "light_polar": polar,
        "light_azimuth": azimuth,
    }
    return np.asarray([values[name] for name in NAMES], np.float32)


def _colours(full, base):
    """Fur and skin colour (RGB) from the tint/gain parameters and the base colours: the
    tint changes the fur's red/green and blue/green ratios keeping its luminance."""
    v = dict(zip(NAMES, full))
    base_fur, base_skin = base[0:3], base[3:6]
    tinted = base_fur * jnp.stack([jnp.exp(v["fur_tint_red"]), 1.0, jnp.exp(v["fur_tint_blue"])])
    fur = tinted * (base_fur @ _LUMA) / jnp.maximum(tinted @ _LUMA, 1e-6)
    return fur, base_skin * v["skin_gain"]


#: What each view of a multi-view fit keeps as its own (the rest comes from the parameters).
PER_VIEW = ("view_elevation", "light_direction")


def scene(full: Float[Array, "p"], base: Float[Array, "7"], view, weights: LightingWeights, *, own: tuple[str, ...] = ()):
    """(FurParams, view, LightingWeights) for the full parameter vector ``full`` (order
    :data:`NAMES`) and the base vector of :class:`_Base` (traceable). ``view`` is a
    :class:`~furfit.render.PatchView` or a furry-sphere ``SphereView``; only the fields it
    has are set, and none of ``own`` (several views keep their elevation and light)."""
    v = dict(zip(NAMES, full))
    params = FurParams(density=v["density"], thickness=v["thickness"], curliness=v["curliness"])
    fur, skin = _colours(full, base)
    polar, azimuth = v["light_polar"], v["light_azimuth"]
    light = jnp.stack([jnp.sin(polar) * jnp.cos(azimuth), jnp.sin(polar) * jnp.sin(azimuth), jnp.cos(polar)])
    values = {
        "comb_tilt": v["comb_tilt"],
        "comb_azimuth": v["comb_azimuth"],
        "fur_length": v["fur_length"],
        "pixels_per_texel": v["pixels_per_texel"],
        "fur_colour": fur,
        "skin_colour": skin,
        "exposure": base[6],
        "light_direction": light,
    }
    values["view_elevation"] = v["view_elevation"]
    names = [name for name in values if hasattr(view, name) and name not in own]
    view = eqx.tree_at(lambda p: tuple(getattr(p, name) for name in names), view, tuple(values[name] for name in names), is_leaf=lambda x: x is None)
    weights = eqx.tree_at(
        lambda w: (w.ambient, w.diffuse, w.lambert, w.specular, w.exponent),
        weights,
        (v["ambient"], v["diffuse"], v["lambert"], v["specular"], v["exponent"]),
    )
    return params, view, weights


# --------------------------------------------------------------------------- the problem


def render_maps(maps, view, weights: LightingWeights, bend: BendCoefficients = THESIS_BEND):
    """Draw soft maps in ``view``: the flat patch (``render_patch_soft``) for a
    :class:`~furfit.render.PatchView`, the furry sphere (``render_sphere_soft``) otherwise."""
    if isinstance(view, PatchView):
        from ..render._soft import render_patch_soft

        return render_patch_soft(maps, view, weights=weights, bend=bend)
    from ..render._soft_sphere import render_sphere_soft

    return render_sphere_soft(maps, view, weights=weights)


def _box_downsample(image, factor: int):
    if factor == 1:
        return image
    h, w, c = image.shape
    return jnp.mean(image.reshape(h // factor, factor, w // factor, factor, c), axis=(1, 3))


def _supersampled(view, factor: int):
    if factor == 1:
        return view
    return dataclasses.replace(view, height=view.height * factor, width=view.width * factor, pixels_per_texel=view.pixels_per_texel * factor)


def _maps_of(static, fur, key, attempt):
    """soft_shell_maps of the fur parameters stacked in ``fur`` (``static`` = their
    pytree structure, the generator settings, whether ``attempt`` is a placement, the
    indices of the parameters whose tangents the rule pushes)."""
    from ..render._soft import soft_shell_maps

    treedef, settings, placed, _ = static
    params = jax.tree_util.tree_unflatten(treedef, list(fur))
    return soft_shell_maps(key, params, settings=settings, placement=attempt if placed else None)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _maps_with_rule(static, fur, key, attempt):
    return _maps_of(static, fur, key, attempt)


@_maps_with_rule.defjvp
def _maps_jvp(static, primals, tangents):
    fur, key, attempt = primals
    varying = np.asarray(static[3], np.int32)
    fur_dot = tangents[0][varying]  # the key's and the placement's tangents are symbolic zeros
    maps, column = jax.linearize(lambda f: _maps_of(static, f, key, attempt), fur)
    columns = jax.vmap(column)(jnp.eye(fur.shape[0], dtype=fur.dtype)[varying])
    return maps, jax.tree_util.tree_map(lambda c: jnp.tensordot(fur_dot, c, axes=1), columns)


def _shell_maps(key, params: FurParams, settings: GeneratorSettings, placement, *, varying: tuple[str, ...] = FUR):
    """``soft_shell_maps`` with a forward-mode rule that pushes tangents through the maps
    once per fur parameter named in ``varying`` (static), not once per tangent; the
    tangents of the others are taken as zero (pass the solver's free fur parameters).

    Why: the solver's Jacobian is forward mode with one tangent per free variable (ten
    for a photo: the comb, length, scale, colours and hair brightness too), yet only the
    fur parameters reach the maps, which cost most of a render — and of those the solver
    moves density and thickness only (curliness is regressed). The rule computes the
    maps' columns from the primal alone — under the Jacobian's ``vmap`` they are not
    batched — and contracts them with the incoming tangent (linear in it, so reverse
    mode still transposes it)."""
    leaves, treedef = jax.tree_util.tree_flatten(params)
    fur = jnp.stack([jnp.asarray(leaf, jnp.float32) for leaf in leaves])
    attempt = jnp.zeros((settings.max_hairs,), jnp.int32) if placement is None else jnp.asarray(getattr(placement, "attempt", placement), jnp.int32)
    index = tuple(FUR.index(name) for name in varying)
    return _maps_with_rule((treedef, settings, placement is not None, index), fur, key, attempt)


def with_variance_low(maps, low: Float[Array, ""], settings: GeneratorSettings):
    """``maps`` drawn with ``settings.variance_range`` (l, h) as if drawn with (``low``, h).

    Table 4.1's variance is l + (h − l)·u of one uniform u per hair, so the two draws are
    affine images of each other, v ↦ low + (h − low)·(v − l)/(h − l); the fill's weighted
    means and the renderer's bilinear sampling commute with it (their weights sum to 1).
    The identity at ``low`` = l."""
    l0, high = (float(v) for v in settings.variance_range)
    if high == l0:
        raise InvalidInput(f"settings.variance_range must not be empty, got {settings.variance_range}")
    variance = low + (high - low) * ((maps.variance - l0) / (high - l0))
    return eqx.tree_at(lambda m: m.variance, maps, variance)


@dataclasses.dataclass(frozen=True, eq=False)
class Problem:
    """Everything static about a fit (hashable: one compilation per distinct problem).

    ``views``: the scenes each target has one image of (usually one photo, one view; all
    of the same size ``shape`` = (height, width)); ``free`` the fitted names; ``pools``
    how many independent hair pools each model evaluation averages its statistics over
    (each pool's maps are drawn once and rendered in every view); ``steps``
    Levenberg–Marquardt steps per round; ``collisions`` whether each round corrects the
    smooth model by the discrete generator's collision outcome (see :func:`fit_photo`);
    ``supersample`` renders ``s``·``s`` samples per pixel (a photo's pixel integrates
    light; a GL render without MSAA does not); ``shading`` adds block-mean colours
    (absolute brightness: needed to fit lighting weights).
    """

    shape: tuple[int, int]
    free: tuple[str, ...]
    views: tuple = (PatchView(),)
    settings: GeneratorSettings = GeneratorSettings()
    pools: int = 1
    steps: int = 6
    supersample: int = 1
    collisions: bool = True
    shading: bool = False
    weights: LightingWeights = dataclasses.field(default_factory=LightingWeights)
    bend: BendCoefficients = THESIS_BEND

    def __post_init__(self):
        if not self.views:
            raise InvalidInput("a fit needs at least one view")
        for view in self.views:
            if (view.height, view.width) != tuple(self.shape):
                raise InvalidInput(f"every view must be {self.shape[0]}×{self.shape[1]} pixels (the fit image), got {view.height}×{view.width}")
        if len(self.views) > 1 and {"view_elevation", "light_polar", "light_azimuth"} & set(self.free):
            raise InvalidInput("the view elevation and the light direction can only be fitted with a single view (several views keep their own)")
        # The views, weights and bend are traced into the compiled functions as
        # constants, so two problems are the same only if their numbers are.
        leaves = jax.tree_util.tree_leaves((self.views, self.weights, self.bend))
        kinds = tuple(type(view).__name__ for view in self.views)
        object.__setattr__(self, "_constants", kinds + tuple(np.asarray(leaf, np.float64).round(9).tobytes() for leaf in leaves))

    def _key(self):
        return (self.shape, self.free, self.settings, self.pools, self.steps, self.supersample, self.collisions, self.shading, self._constants)

    def __hash__(self):
        return hash(self._key())

    def __eq__(self, other):
        return isinstance(other, Problem) and self._key() == other._key()

    @property
    def view(self):
        """The first (for photos: the only) view."""
        return self.views[0]

    @property
    def varying_fur(self) -> tuple[str, ...]:
        """The fur parameters the solver moves: the only ones whose derivatives the soft
        maps carry (:func:`_shell_maps`), so :meth:`render` and everything built on it
        are differentiable in the free entries of ``full`` only."""
        return tuple(name for name in FUR if name in self.free)

    def free_index(self) -> np.ndarray:
        return np.array([NAMES.index(name) for name in self.free], dtype=np.int32)

    def values(self, x: Float[Array, "f"], full: Float[Array, "p"]) -> Float[Array, "p"]:
        """The full parameter vector: ``full`` with the free entries from ``x``."""
        if not self.free:
            return full
        free = jnp.stack([BOUNDS[name].to_value(x[i]) for i, name in enumerate(self.free)])
        return full.at[self.free_index()].set(free)

    def scenes(self, full, base):
        """(params, [view per view], weights) at ``full``/``base``."""
        own = PER_VIEW if len(self.views) > 1 else ()
        scenes = [scene(full, base, view, self.weights, own=own) for view in self.views]
        return scenes[0][0], [view for _, view, _ in scenes], scenes[0][2]

    def settings_at(self, full) -> GeneratorSettings:
        """The discrete generator's settings at ``full``: :attr:`settings` with table 4.1's
        variance range starting at ``full``'s ``variance_low``."""
        low = float(np.asarray(full)[NAMES.index("variance_low")])
        return dataclasses.replace(self.settings, variance_range=(low, float(self.settings.variance_range[1])))

    def render(self, key, full, base, placement=None) -> Float[Array, "views h w 3"]:
        """The soft render of every view at ``full``/``base`` (one hair pool, ``key``;
        ``placement`` the collision outcome or ``None``), at the fit image's size."""
        params, views, weights = self.scenes(full, base)
        maps = _shell_maps(key, params, self.settings, placement, varying=self.varying_fur)
        maps = with_variance_low(maps, full[NAMES.index("variance_low")], self.settings)
        return jnp.stack([_box_downsample(render_maps(maps, _supersampled(view, self.supersample), weights, self.bend), self.supersample) for view in views])

    def statistics(self, images: Float[Array, "views h w 3"]) -> Float[Array, "n"]:
        """The statistic vector of one image per view, concatenated."""
        parts = []
        for image in images:
            parts.append(_stats.flatten_statistics(_stats.texture_statistics(image)))
            if self.shading:
                parts.append(_stats.shading_statistics(image))
        return jnp.concatenate(parts)

    def pool_keys(self, key):
        return jax.random.split(key, self.pools)

    def model_statistics(self, key, full, base, placements=None) -> Float[Array, "n"]:
        """Statistics of the soft render averaged over the ``pools`` hair pools;
        ``placements`` (pools, max_hairs) or ``None`` (every hair's first attempt)."""
        keys = self.pool_keys(key)
        if placements is None:
            placements = [None] * self.pools
        # A Python loop, not vmap: pools are few, and vmap over the soft renderer inside
        # the vmap over starts and the solver's Jacobian crashed XLA:CPU (segfault).
        return sum(self.statistics(self.render(keys[i], full, base, placements[i])) for i in range(self.pools)) / self.pools

    def residuals(self, x, args) -> Float[Array, "n"]:
        """whiten · (smooth model + offset − target) / scale at free variables ``x``;
        ``args`` = (key, target, scales, full, base, offset, whiten) — ``whiten`` (n, n)
        decorrelates the statistics' seed-to-seed noise (identity: none)."""
        key, target, scales, full, base, offset, whiten = args
        r = whiten @ ((self.model_statistics(key, self.values(x, full), base) + offset - target) / scales)
        # A non-finite render must not poison the solve: give it a large, flat residual.
        return jnp.where(jnp.isfinite(r), r, 1e3)

    def placements(self, key, full: np.ndarray) -> np.ndarray:
        """(pools, max_hairs) int32: the discrete generator's collision outcome
        (``place_hairs``) for each pool's key at the parameters of ``full``."""
        keys = self.pool_keys(key)
        return collision_outcomes(self.settings, keys, np.broadcast_to(np.asarray(full), (len(keys),) + np.shape(full)))


def collision_outcomes(settings: GeneratorSettings, keys, fulls: np.ndarray) -> np.ndarray:
    """(N, max_hairs) int32: the discrete generator's collision outcome (``place_hairs``)
    for each of ``keys`` at the fur parameters of the matching row of ``fulls``."""
    from ..model._generator import place_hairs

    return np.stack([place_hairs(k, fur_at(full), settings=settings).attempt for k, full in zip(keys, fulls)]).astype(np.int32)


def fur_at(full) -> FurParams:
    """The fur parameters of the full vector ``full``, clipped to [0, 1] (concrete
    floats: what the discrete generator takes)."""
    v = dict(zip(NAMES, np.asarray(full, np.float64)))
    return FurParams(**{name: float(np.clip(v[name], 0.0, 1.0)) for name in FUR})


def statistic_names(problem: Problem) -> tuple[tuple[str, str], ...]:
    """(group, name) of each entry of ``problem``'s statistic vector (names prefixed by
    the view's index when there are several views)."""
    per_view = _stats.statistic_names() + (_stats.shading_names() if problem.shading else ())
    if len(problem.views) == 1:
        return per_view
    return tuple((group, f"view{i}_{name}") for i in range(len(problem.views)) for group, name in per_view)


# --------------------------------------------------------------------------- compiled steps


class _Compiled(NamedTuple):
    image_stats: Callable  # (B, H, W, 3) -> (B, n)
    screen: Callable  # (key, xs (N, f), full (p,), base (7,)) -> (N, n) smooth-model statistics
    placed: Callable  # (key, full, base, placements (pools, M)) -> (n,) statistics with collisions
    refine: Callable  # (x0 (K, f), key, target (n,), scale, full, base, offsets (K, n), whiten (n, n)) -> values, losses, steps, codes
    residuals: Callable  # (x (f,), args) -> (n,)
    render: Callable  # (key, full, base, placement (M,) or None) -> (H, W, 3)
    samples: Callable  # (keys (N,), fulls (N, p), base, placements (N, M)) -> (N, n), each its own pool


@functools.lru_cache(maxsize=16)
def _compiled(problem: Problem) -> _Compiled:
    """The jitted steps of ``problem``, compiled once per distinct problem."""
    import optimistix as optx

    def screen(key, xs, full, base):
        return jax.lax.map(lambda x: problem.model_statistics(key, problem.values(x, full), base), xs)

    # Tolerances on the unconstrained variables: 1e-3 is far below what the statistics resolve.
    solver = optx.LevenbergMarquardt(rtol=1e-3, atol=1e-3)

    def refine_one(x0, key, target, scales, full, base, offset, whiten):
        args = (key, target, scales, full, base, offset, whiten)
        solution = optx.least_squares(problem.residuals, solver, x0, args=args, max_steps=problem.steps, throw=False)
        r = problem.residuals(solution.value, args)
        # A Solution cannot leave jit: return its value, loss, step count and result code.
        return solution.value, jnp.mean(r**2), solution.stats["num_steps"], solution.result._value

    # The starts of one photo under vmap; photos go one after another (each start's
    # Jacobian through the soft renderer holds a few hundred MB).
    refine = jax.vmap(refine_one, in_axes=(0, None, None, None, None, None, 0, None))
    return _Compiled(
        image_stats=jax.jit(jax.vmap(problem.statistics)),
        screen=jax.jit(screen),
        placed=jax.jit(problem.model_statistics),
        refine=jax.jit(refine),
        residuals=jax.jit(problem.residuals),
        render=jax.jit(problem.render),
        samples=jax.jit(lambda keys, fulls, base, placements: jax.lax.map(lambda a: problem.statistics(problem.render(a[0], a[1], base, a[2])), (keys, fulls, placements))),
    )


def result_name(code: int) -> str:
    """The optimistix RESULTS name of a result code (``successful``, ``nonlinear_max_steps_reached``, …)."""
    import optimistix as optx

    for name, item in optx.RESULTS._name_to_item.items():
        if int(item._value) == int(code):
            return name
    return f"unknown({code})"


# --------------------------------------------------------------------------- photos

#: The real photo crops shipped in ``data/`` (see ``data/PHOTOS.md``); the first is the default.
BUNDLED_PHOTOS = ("chelsea-crown", "chelsea-forehead", "grass")


def bundled_photo(name: str = BUNDLED_PHOTOS[0]):
    """Path of a bundled photo crop (one of :data:`BUNDLED_PHOTOS`)."""
    from importlib.resources import files

    if name not in BUNDLED_PHOTOS:
        raise InvalidInput(f"unknown bundled photo {name!r}; choose one of {', '.join(BUNDLED_PHOTOS)}")
    return files("furfit.data").joinpath(f"{name}.png")


def _as_image(image, what: str = "image") -> np.ndarray:
    """A path (read with :func:`furfit._images.load_image`) or an array, checked to be
    (H, W, 3) finite values in [0, 1], as float32."""
    if isinstance(image, (str, bytes)) or hasattr(image, "__fspath__") or hasattr(image, "read_bytes"):
        from .._images import load_image

        return load_image(image, min_size=_stats.MIN_SIZE)
    array = np.asarray(image)
    if array.ndim != 3 or array.shape[-1] != 3:
        raise InvalidInput(f"{what} must be an RGB array of shape (height, width, 3), got shape {array.shape}")
    if not np.issubdtype(array.dtype, np.floating):
        raise InvalidInput(f"{what} must hold floats in [0, 1], got dtype {array.dtype}")
    array = array.astype(np.float32)
    if not np.isfinite(array).all() or array.min() < 0.0 or array.max() > 1.0:
        raise InvalidInput(f"{what} must hold finite values in [0, 1]")
    return array


def crop_image(image: np.ndarray, crop: Sequence[int] | None) -> np.ndarray:
    """``image[y:y+h, x:x+w]`` for ``crop`` = (x, y, w, h) in pixels, which must lie
    inside the image and be at least 16×16."""
    if crop is None:
        out = image
    else:
        if len(crop) != 4 or not all(isinstance(c, (int, np.integer)) for c in crop):
            raise InvalidInput(f"crop must be four integers X,Y,W,H, got {crop!r}")
        x, y, w, h = (int(c) for c in crop)
        height, width = image.shape[:2]
        if x < 0 or y < 0 or w <= 0 or h <= 0 or x + w > width or y + h > height:
            raise InvalidInput(f"crop {x},{y},{w},{h} (X,Y,W,H) lies outside the {width}×{height} image")
        out = image[y : y + h, x : x + w]
    if min(out.shape[:2]) < _stats.MIN_SIZE:
        raise InvalidInput(f"the image to fit is {out.shape[1]}×{out.shape[0]} pixels; at least {_stats.MIN_SIZE}×{_stats.MIN_SIZE} is needed")
    if float(np.ptp(out @ _LUMA)) < 1e-3:
        raise InvalidInput("the image to fit is flat (no texture to fit)")
    return out


def _view_stack(images, views) -> np.ndarray:
    """(V, H, W, 3): one checked array per view, each of its view's size."""
    if isinstance(images, np.ndarray) and images.ndim == 3:
        images = [images]
    images = [_as_image(image, "each image of a multi-view target") for image in images]
    if len(images) != len(views):
        raise InvalidInput(f"a multi-view target needs one image per view ({len(views)}), got {len(images)}")
    for image, view in zip(images, views):
        if image.shape[:2] != (view.height, view.width):
            raise InvalidInput(f"an image of a multi-view target is {image.shape[1]}×{image.shape[0]} but its view is {view.width}×{view.height}")
    if len({image.shape for image in images}) != 1:
        raise InvalidInput("every view of a multi-view target must have the same size")
    return np.stack(images)


def fit_shape(shape: tuple[int, int], fit_size: int) -> tuple[int, int]:
    """(height, width) of the fit image for a crop of ``shape``: longer side ``fit_size``
    at most, aspect kept."""
    h, w = shape
    factor = max(h, w) / fit_size
    if factor <= 1.0:
        return h, w
    return max(_stats.MIN_SIZE, round(h / factor)), max(_stats.MIN_SIZE, round(w / factor))


def downsample(image: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Antialiased resize of ``image`` to ``shape`` (a box-like triangle filter)."""
    if tuple(image.shape[:2]) == tuple(shape):
        return np.asarray(image, np.float32)
    return np.asarray(jax.image.resize(jnp.asarray(image), (*shape, 3), method="linear", antialias=True), np.float32)


def base_colours(image: np.ndarray, view: PatchView) -> _Base:
    """Starting fur and skin colours from a photo: the chromaticity of its brightest 30 %
    and darkest 10 % of pixels, at the luminance of ``view``'s fur and skin colours
    (exposure, fitted at the end, takes up the absolute brightness)."""
    pixels = image.reshape(-1, 3)
    order = np.argsort(pixels @ _LUMA)
    n = len(order)
    bright = pixels[order[int(0.7 * n) :]].mean(axis=0)
    dark = pixels[order[: max(1, int(0.1 * n))]].mean(axis=0)

    def at_luminance(colour, reference):
        colour = np.maximum(colour, 1e-3)
        return tuple(float(c) for c in np.clip(colour * float(np.asarray(reference) @ _LUMA) / float(colour @ _LUMA), 0.0, 1.0))

    return _Base(at_luminance(bright, view.fur_colour), at_luminance(dark, view.skin_colour), 1.0)


# --------------------------------------------------------------------------- results


@dataclasses.dataclass
class FitResult:
    """One photo's fit. ``values`` holds every parameter (fitted or fixed) by name plus
    ``fur_colour``, ``skin_colour``, ``light_direction`` (lists) and ``exposure``;
    ``pixels_per_texel`` there is in *crop* pixels (the photo's scale).

    ``loss`` is the mean squared normalised residual at the fit (≈ 1–2 when the render
    matches to within seed-to-seed noise); ``residuals`` the normalised residual of each
    statistic (``group/name``); ``starts`` one dict per refined start (``loss``,
    ``steps``, ``result``, ``values`` of the free parameters); ``result`` and ``steps``
    are those of the best start; ``seconds`` the wall time of this photo's fit (a batch's
    time shared out evenly), compilation included.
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
    base: _Base = dataclasses.field(repr=False)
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

    @property
    def params(self) -> FurParams:
        return FurParams(**{name: float(np.clip(self.values[name], 0.0, 1.0)) for name in FUR})

    @property
    def settings(self) -> GeneratorSettings:
        """The generator settings at the fit (the fitted variance range): with
        :attr:`params`, what ``generate_typeset`` needs to draw the fitted type set."""
        return self.problem.settings_at(self.full)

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
        return dataclasses.replace(
            jax.tree_util.tree_map(np.asarray, fitted),
            height=self.crop_shape[0] if height is None else height,
            width=self.crop_shape[1] if width is None else width,
            pixels_per_texel=float(self.values["pixels_per_texel"]),
        )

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
            free=list(self.free),
            values={k: (list(map(float, v)) if isinstance(v, (list, tuple, np.ndarray)) else float(v)) for k, v in self.values.items()},
            residuals=self.residuals,
            residual_rms_by_group=_group_rms(self.residuals),
            starts=self.starts,
            crop_shape=list(self.crop_shape),
            fit_shape=list(self.fit_shape),
            curl_regression=self.curl_regression,
            curliness_sd=self.curl_regression[-1]["sd"] if self.curl_regression else None,
            strokes=self.strokes,
        )
        return out


def _group_rms(residuals: Mapping[str, float]) -> dict[str, float]:
    groups: dict[str, list[float]] = {}
    for name, value in residuals.items():
        groups.setdefault(name.split("/")[0], []).append(value)
    return {group: float(np.sqrt(np.mean(np.square(values)))) for group, values in groups.items()}


# --------------------------------------------------------------------------- fitting


def free_parameters(what: str, fixed: Mapping[str, object] = {}, *, fit_view: bool = False) -> tuple[str, ...]:
    """The names fitted for ``what`` ("fur", "lighting" or "all") once ``fixed`` are held."""
    if what not in WHAT:
        raise InvalidInput(f"what must be one of {', '.join(WHAT)}, got {what!r}")
    held = set(fixed)
    if "fur_colour" in held:
        held |= {"fur_tint_red", "fur_tint_blue"}
    if "skin_colour" in held:
        held.add("skin_gain")
    if "light_direction" in held:
        held |= {"light_polar", "light_azimuth"}
    wanted = set(WHAT[what]) | ({"view_elevation"} if fit_view else set())
    return tuple(name for name in NAMES if name in wanted and name not in held)


def _check_fixed(fixed: Mapping[str, object]) -> dict:
    checked = {}
    for name, value in fixed.items():
        if name in ("fur_colour", "skin_colour", "light_direction"):
            try:
                vector = np.asarray(value, np.float64).reshape(-1)
            except (TypeError, ValueError):
                raise InvalidInput(f"fixed {name} must be three numbers, got {value!r}") from None
            if vector.shape != (3,) or not np.isfinite(vector).all():
                raise InvalidInput(f"fixed {name} must be three finite numbers, got {value!r}")
            if name != "light_direction" and (vector.min() < 0 or vector.max() > 1):
                raise InvalidInput(f"fixed {name} must be three numbers in [0, 1], got {value!r}")
            if name == "light_direction" and np.linalg.norm(vector) < 1e-9:
                raise InvalidInput("fixed light_direction must not be zero")
            checked[name] = vector
        elif name == "exposure":
            checked[name] = check_range("fixed exposure", value, 1e-3, 1e3)
        elif name in BOUNDS:
            bound = BOUNDS[name]
            low, high = (-1e6, 1e6) if bound.kind == "angle" else (bound.low, bound.high)
            checked[name] = check_range(f"fixed {name}", value, low, high)
        else:
            raise InvalidInput(f"unknown parameter {name!r} in fixed; known: {', '.join(NAMES + VECTOR_FIXES)}")
    return checked


def _starting_point(image: np.ndarray, view: PatchView, weights: LightingWeights, settings: GeneratorSettings, fixed: dict, lighting: bool) -> tuple[np.ndarray, _Base]:
    """The full parameter vector (defaults, then ``fixed``) and the base colours."""
    full = _defaults(view, weights, settings)
    for name, value in fixed.items():
        if name in BOUNDS:
            full[NAMES.index(name)] = value
    if "light_direction" in fixed:
        polar, azimuth = _polar_azimuth(fixed["light_direction"])
        full[NAMES.index("light_polar")], full[NAMES.index("light_azimuth")] = polar, azimuth
    # Lighting needs absolute colours: take the view's (or the fixed) ones, not the photo's.
    if lighting:
        base = _Base(tuple(np.asarray(view.fur_colour, float)), tuple(np.asarray(view.skin_colour, float)), float(view.exposure))
    else:
        base = base_colours(image, view)
    base = dataclasses.replace(
        base,
        fur_colour=tuple(float(c) for c in fixed.get("fur_colour", base.fur_colour)),
        skin_colour=tuple(float(c) for c in fixed.get("skin_colour", base.skin_colour)),
        exposure=float(fixed.get("exposure", base.exposure)),
    )
    return full, base


#: Below this coherence of an image's structure tensor (1: one stroke direction
#: everywhere, 0: none) its strokes do not say which way the fur is combed: the bench's
#: GL targets reach 0.16–0.60, the bundled crops 0.08 (crown, swirls), 0.39 (forehead),
#: 0.17 (grass).
STROKE_COHERENCE = 0.15


def stroke_orientation(image: np.ndarray, *, sigma: float = 1.5) -> tuple[float, float]:
    """(angle, coherence) of the strokes of an (H, W, 3) image: the angle in [0, π) from
    screen right towards screen up of the direction the luminance varies least along
    (perpendicular to the dominant gradient of the image-wide structure tensor at
    ``sigma`` pixels, ``skimage.feature.structure_tensor``), and that tensor's coherence
    ((Jxx − Jyy)² + 4Jxy²)^½ / (Jxx + Jyy)."""
    from skimage.feature import structure_tensor

    rows_rows, rows_cols, cols_cols = (float(np.mean(a)) for a in structure_tensor(np.asarray(image, np.float64) @ _LUMA, sigma=sigma, order="rc"))
    spread = rows_rows + cols_cols
    coherence = math.hypot(cols_cols - rows_rows, 2.0 * rows_cols) / spread if spread > 0 else 0.0
    gradient = 0.5 * math.atan2(2.0 * rows_cols, cols_cols - rows_rows)  # from +column towards +row (down)
    return float((math.pi / 2 - gradient) % math.pi), float(coherence)


#: Comb azimuths (rad) at which :func:`comb_azimuth_candidates` compares stroke angles.
_AZIMUTH_GRID = np.linspace(-np.pi, np.pi, 360, endpoint=False)


@jax.jit
def _screen_hair_angles(view: PatchView, comb_tilt: Float[Array, "n"], fur_length: Float[Array, "n"]) -> Float[Array, "n grid"]:
    """Screen angle (from right towards up) of a hair's top shell from its root, for each
    tilt and length and each azimuth of :data:`_AZIMUTH_GRID` (one compilation per view size)."""

    def angle(tilt, length, azimuth):
        scene_ = dataclasses.replace(view, comb_tilt=tilt, fur_length=length, comb_azimuth=azimuth)
        right, up, _ = scene_.camera_basis()
        top = scene_.shell_offsets(16)[-1]
        return jnp.arctan2(top @ up, top @ right)

    over_azimuths = jax.vmap(angle, in_axes=(None, None, 0))
    return jax.vmap(over_azimuths, in_axes=(0, 0, None))(comb_tilt, fur_length, jnp.asarray(_AZIMUTH_GRID, jnp.float32))


def comb_azimuth_candidates(view: PatchView, comb_tilt: np.ndarray, fur_length: np.ndarray, stroke: float) -> np.ndarray:
    """(N, 2) comb azimuths (rad) whose hairs, at each of the N tilts and lengths, project
    onto the screen of ``view`` along the angle ``stroke`` (of
    :func:`stroke_orientation`): where a hair's top shell lies from its root
    (``shell_offsets``, the bend of eqs. 3.14–3.16 included) seen through the camera. A
    line's angle is blind to which end is the root, so there are two: column 0 the
    azimuth whose tips point along +``stroke`` on screen, column 1 the one whose tips
    point against it (the best-matched azimuth of each way)."""
    theta = np.asarray(_screen_hair_angles(view, jnp.asarray(comb_tilt, jnp.float32), jnp.asarray(fur_length, jnp.float32)), np.float64)
    along = np.cos(theta - stroke)  # > 0: tips along +stroke
    mismatch = 1.0 - along**2  # sin² of the angle between the lines
    candidates = np.empty((len(theta), 2))
    for column, way in enumerate((along > 0, along <= 0)):
        candidates[:, column] = _AZIMUTH_GRID[np.argmin(np.where(way, mismatch, np.inf), axis=1)]
    return candidates


def _screen_points(problem: Problem, count: int, seed: int, full: np.ndarray, *, stroke: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``count`` scrambled-Sobol points (free variables x) over the screen ranges, after
    the starting point itself (the defaults and any known values), and each point's
    side (0 or 1). Free parameters of :data:`_SCREEN_HELD` take their held value in
    every point.

    With a ``stroke`` angle (the photo's, :func:`stroke_orientation`) and the comb
    azimuth free, each point's azimuth is not drawn but one of the two that make its
    hairs lie along the photo's strokes (:func:`comb_azimuth_candidates` at its tilt and
    length): the first for the starting point, otherwise the one its Sobol coordinate
    picks — its side. Without, every side is 0."""
    from scipy.stats import qmc

    f = len(problem.free)
    if f == 0:
        return np.zeros((1, 0), np.float32), np.zeros(1, np.int64)
    searched = [name for name in problem.free if name not in _SCREEN_HELD]
    unit = qmc.Sobol(d=len(searched), scramble=True, seed=seed).random_base2(math.ceil(math.log2(count)))[:count] if count and searched else np.zeros((count, len(searched)))
    values = np.empty((count + 1, f))
    for i, name in enumerate(problem.free):
        if name in _SCREEN_HELD:
            values[:, i] = _SCREEN_HELD[name]
            continue
        bound, u = BOUNDS[name], unit[:, searched.index(name)]
        low, high = _SCREEN_RANGES.get(name, bound.screen_range())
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


def _pick_starts(losses: np.ndarray, sides: np.ndarray, starts: int) -> np.ndarray:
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


#: What the per-round offset added to the smooth soft model stands for (see :func:`_refine`).
CORRECTIONS = ("gl", "collisions", "none")


@dataclasses.dataclass(frozen=True)
class FitOptions:
    """How hard a fit works (see :func:`fit_photo` for each field)."""

    starts: int = 2
    screen: int = 32
    fit_size: int = 64
    steps: int = 6
    rounds: int = 2
    pools: int = 1
    supersample: int = 2
    correction: str = "gl"
    curl_samples: int = 32

    def __post_init__(self):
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
    opts = FitOptions(**options)
    fixed = _check_fixed(dict(fixed or {}))
    free = free_parameters(what, fixed, fit_view=fit_view)
    if views is not None and len(views) > 1:  # each view keeps its own elevation and light
        free = tuple(name for name in free if name not in ("view_elevation", "light_polar", "light_azimuth"))
    lighting = what != "fur"
    weights = LightingWeights() if weights is None else weights
    settings = FIT_SETTINGS if settings is None else settings
    report = progress or (lambda stage, done, total: None)

    if views is not None:
        if view is not None or crop is not None:
            raise InvalidInput("give either views (several scenes, images as given) or view/crop, not both")
        views = tuple(views)
        crops = [_view_stack(image, views) for image in images]
    else:
        views = (PatchView() if view is None else view,)
        crops = [crop_image(_as_image(image), crop)[None] for image in images]
    if not crops:
        raise InvalidInput("no images to fit")
    results: list[FitResult | None] = [None] * len(crops)
    by_shape: dict[tuple[int, int], list[int]] = {}
    for i, stack in enumerate(crops):
        shape = fit_shape(stack.shape[1:3], opts.fit_size) if len(views) == 1 else tuple(stack.shape[1:3])
        by_shape.setdefault(shape, []).append(i)
    fit_key, noise_key, sobol_key = jax.random.split(key, 3)
    sobol_seed = int(jax.random.randint(sobol_key, (), 0, 2**31 - 1))
    done, total = 0, len(crops)
    # Curliness is left to a regression on discrete + GL samples, not to the solver (see
    # regress_curliness), where GL can draw the views.
    regressing = bool(opts.curl_samples) and "curliness" in free and opts.correction == "gl" and all(isinstance(v, PatchView) for v in views)
    solver_free = tuple(name for name in free if name != "curliness") if regressing else free
    for shape, members in by_shape.items():
        report("prepare", done, total)
        problem = Problem(
            shape=shape, free=solver_free, views=tuple(dataclasses.replace(v, height=shape[0], width=shape[1]) for v in views), settings=settings,
            pools=opts.pools, steps=opts.steps, supersample=opts.supersample, collisions=opts.correction != "none", shading=lighting, weights=weights,
        )
        compiled = _compiled(problem)
        fit_images = np.stack([np.stack([downsample(image, shape) for image in crops[i]]) for i in members])  # (B, V, H, W, 3)
        # pixels_per_texel is fitted in fit-image pixels; the view's and fixed are in crop pixels.
        zoom = np.array([shape[1] / crops[i].shape[2] for i in members])
        starting = [_starting_point(stack[0], problem.view, weights, settings, fixed, lighting) for stack in fit_images]
        for (full, _), z in zip(starting, zoom):
            full[NAMES.index("pixels_per_texel")] *= z
        fulls = np.stack([full for full, _ in starting])
        bases = [base for _, base in starting]
        base_vectors = np.stack([b.vector() for b in bases])
        targets = np.asarray(compiled.image_stats(jnp.asarray(fit_images)))

        # The first view's strokes place the screen's comb azimuths (see _screen_points),
        # read at the crop's own size: downsampling to the fit size blurs them.
        strokes = [stroke_orientation(crops[i][0]) for i in members]
        placing = ["comb_azimuth" in solver_free and coherence >= STROKE_COHERENCE for _, coherence in strokes]
        x0s, scales, whitens, screen_losses = _screen(
            problem, compiled, opts, fit_key, noise_key, sobol_seed, targets, fulls, base_vectors,
            [angle if use else None for (angle, _), use in zip(strokes, placing)], lambda j: report("screen", done + j, total),
        )
        fit = _refine(problem, compiled, opts, fit_key, np.stack(x0s), targets, scales, whitens, fulls, base_vectors, regressing, lambda r: report(f"refine {r}/{opts.rounds}", done, total))

        for j, i in enumerate(members):
            losses = fit["losses"][j]
            finite = np.isfinite(losses)
            if not finite.any():
                codes = ", ".join(result_name(c) for c in fit["codes"][j])
                raise FitFailed(f"image {i}: every one of the {opts.starts} starts failed ({codes})")
            order = np.argsort(np.where(finite, losses, np.inf), kind="stable")
            best = order[0]
            full = np.asarray(problem.values(jnp.asarray(fit["x"][j, best]), jnp.asarray(fulls[j])))
            base = bases[j]
            if not lighting and "exposure" not in fixed:
                base = dataclasses.replace(base, exposure=_solve_exposure(problem, compiled, fit_key, full, base, fit["placements"][j, best], fit_images[j]))
            args = (fit_key, jnp.asarray(targets[j]), jnp.asarray(scales[j]), jnp.asarray(fulls[j]), jnp.asarray(base.vector()), jnp.asarray(fit["offsets"][j, best]), jnp.asarray(whitens[j]))
            whitened = np.asarray(compiled.residuals(jnp.asarray(fit["x"][j, best]), args))
            # Per statistic, the residual before whitening (whitened entries have no names).
            residual = np.asarray(compiled.residuals(jnp.asarray(fit["x"][j, best]), args[:-1] + (jnp.eye(len(whitened)),)))
            fitted = {name: float(v) for name, v in zip(NAMES, full)}
            fitted["pixels_per_texel"] = float(full[NAMES.index("pixels_per_texel")] / zoom[j])
            fur, skin = (np.asarray(c) for c in _colours(jnp.asarray(full), jnp.asarray(base.vector())))
            light = np.asarray(problem.scenes(jnp.asarray(full), jnp.asarray(base.vector()))[1][0].light_direction)
            fitted.update(fur_colour=fur.tolist(), skin_colour=skin.tolist(), exposure=base.exposure, light_direction=light.tolist())
            results[i] = FitResult(
                values=fitted,
                free=free,
                loss=float(np.mean(whitened**2)),
                residuals={f"{g}/{n}": float(r) for (g, n), r in zip(statistic_names(problem), residual)},
                steps=int(fit["steps"][j, best]),
                result=result_name(fit["codes"][j, best]),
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
                screen_loss=screen_losses[j],
                crop_shape=tuple(crops[i].shape[1:3]),
                fit_shape=tuple(shape),
                problem=problem,
                base=base,
                full=full,
                x=np.asarray(fit["x"][j, best]),
                key=fit_key,
                target=targets[j],
                scales=scales[j],
                whiten=whitens[j],
                offset=np.asarray(fit["offsets"][j, best]),
                placement=np.asarray(fit["placements"][j, best]),
                curl_regression=fit["regressions"][j] or None,
                strokes={"angle": strokes[j][0], "coherence": strokes[j][1], "placed_comb_azimuth": placing[j]},
            )
        done += len(members)
        report("done", done, total)
    seconds = (time.perf_counter() - t0) / len(crops)
    for result in results:
        result.seconds = seconds
    return results


def _screen(problem, compiled, opts, key, noise_key, seed, targets, fulls, base_vectors, strokes, report):
    """Score the screen's quasi-random points against each target with the smooth model:
    per target the best ``opts.starts`` points, the statistic scales, the whitening and
    the best screen loss. Targets with the same known values share their screen renders.
    ``strokes`` holds per target its photo's stroke angle, or ``None``: with an angle the
    points' comb azimuths lie along it and the starts take both ways
    (:func:`_screen_points`, :func:`_pick_starts`).

    The scales need the seed-to-seed noise *where the target is* (near-bald points of the
    box are far noisier): the points are first ranked with each statistic scaled by its
    spread over the screen, then the best few are rendered again with a second hair pool
    and :func:`~furfit.fit._stats.statistic_scales` turns the pairs into scales. With the
    ``"gl"`` correction the best two are also drawn by the discrete generator and GL with
    four hair pools each, and each scale is the larger of the two: the smooth model
    underrates the noise of the discrete pipeline (its low-frequency spectrum and dark
    quantiles vary up to 7× more from seed to seed), and the targets are discrete. Those
    eight GL samples also give the whitening (:func:`whitening`): the statistics see the
    same hairs, so their noise is strongly correlated, and weighting them as independent
    throws away about half of what they know (docs/fitting.md). Without GL the whitening
    is the identity."""
    correction = _correction(problem, opts)
    ctx = _correction_context(correction)
    x0s, scales, whitens, best_losses = [], [], [], []
    cache: dict = {}
    groups = _stats.group_index(statistic_names(problem))
    for j in range(len(targets)):
        xs, sides = _screen_points(problem, opts.screen, seed, fulls[j], stroke=strokes[j])
        full, base = jnp.asarray(fulls[j]), jnp.asarray(base_vectors[j])
        signature = (fulls[j].tobytes(), base_vectors[j].tobytes(), strokes[j])
        if signature not in cache:
            cache[signature] = np.asarray(compiled.screen(key, jnp.asarray(xs), full, base))
        stats = cache[signature]
        spread = stats.std(axis=0) + 1e-6
        rough = np.mean(((stats - targets[j]) / spread) ** 2, axis=-1)
        near = np.argsort(np.where(np.isfinite(rough), rough, np.inf), kind="stable")[: max(2, min(8, len(xs)))]
        repeat = np.asarray(compiled.screen(noise_key, jnp.asarray(xs[near]), full, base))
        scale = np.asarray(_stats.statistic_scales(np.stack([stats[near], repeat], axis=1), spread_samples=stats, groups=groups))
        whiten = np.eye(len(scale), dtype=np.float32)
        if correction == "gl":
            gl = np.stack([
                np.asarray(compiled.image_stats(jnp.asarray(gl_pool_renders(problem, jax.random.fold_in(noise_key, i), np.asarray(problem.values(jnp.asarray(xs[i]), full)), base_vectors[j], pools=4, ctx=ctx))))
                for i in near[:2]
            ])
            scale = np.maximum(scale, np.asarray(_stats.statistic_scales(gl, spread_samples=stats, groups=groups)))
            whiten = whitening((gl - gl.mean(axis=1, keepdims=True)).reshape(-1, gl.shape[-1]) / scale, dof=gl.shape[0] * (gl.shape[1] - 1))
        losses = np.mean(((stats - targets[j]) / scale) ** 2, axis=-1)
        losses = np.where(np.isfinite(losses), losses, np.inf)
        best = _pick_starts(losses, sides, opts.starts)
        x0s.append(xs[best])
        scales.append(scale)
        whitens.append(whiten)
        best_losses.append(float(losses[best[0]]))
        report(j + 1)
    return x0s, np.stack(scales), np.stack(whitens), best_losses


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
    return (vectors @ np.diag(1.0 / np.sqrt(np.maximum(eigenvalues, 1e-6))) @ vectors.T).astype(np.float32)


def _refine(problem, compiled, opts, key, x0s, targets, scales, whitens, fulls, base_vectors, regress, report) -> dict:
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
    correction = _correction(problem, opts)
    ctx = _correction_context(correction)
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

    def correct(b, k):
        """Refresh the offset (and placements) of start k of photo b at x[b, k]."""
        if correction == "none" or not np.isfinite(x[b, k]).all():
            return
        full = np.asarray(problem.values(jnp.asarray(x[b, k]), jnp.asarray(fulls[b])))
        placements[b, k] = problem.placements(key, full)
        base = jnp.asarray(base_vectors[b])
        if correction == "gl":
            corrected = np.mean(np.asarray(compiled.image_stats(jnp.asarray(gl_pool_renders(problem, key, full, base_vectors[b], ctx=ctx)))), axis=0)
        else:
            corrected = np.asarray(compiled.placed(key, jnp.asarray(full), base, jnp.asarray(placements[b, k])))
        smooth = np.asarray(compiled.screen(key, jnp.asarray(x[b, k][None]), jnp.asarray(fulls[b]), base))[0]
        offsets[b, k] = corrected - smooth

    for round_ in range(opts.rounds):
        report(round_ + 1)
        for b in range(B):
            for k in range(K):
                correct(b, k)
        pending = []
        for b in range(B):
            device = devices[b % len(devices)]
            args = [jax.device_put(np.asarray(a), device) for a in (x[b], targets[b], scales[b], fulls[b], base_vectors[b], offsets[b], whitens[b])]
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
        if regress:
            for b in range(B):
                best = int(np.argmin(np.where(np.isfinite(round_losses[b]), round_losses[b], np.inf)))
                summary, training[b] = regress_curliness(
                    problem, compiled, jax.random.fold_in(key, 7 + round_), x[b, best], fulls[b], base_vectors[b], targets[b],
                    samples=opts.curl_samples, previous=training[b], around=regressions[b][-1]["curliness"] if regressions[b] else None,
                )
                regressions[b].append(summary)
                fulls[b, NAMES.index("curliness")] = summary["curliness"]
    def final_loss(b, k):
        if not np.isfinite(x[b, k]).all():
            return  # a start that never left NaN keeps an infinite loss
        correct(b, k)
        args = (key, jnp.asarray(targets[b]), jnp.asarray(scales[b]), jnp.asarray(fulls[b]), jnp.asarray(base_vectors[b]), jnp.asarray(offsets[b, k]), jnp.asarray(whitens[b]))
        loss = float(np.mean(np.asarray(compiled.residuals(jnp.asarray(x[b, k]), args)) ** 2))
        losses[b, k] = loss if np.isfinite(loss) else np.inf

    for b in range(B):
        for k in range(K):
            final_loss(b, k)
    return {"x": x, "losses": losses, "steps": steps, "codes": codes, "offsets": offsets, "placements": placements, "regressions": regressions}


#: Curliness regression: the discrete + GL samples' density and thickness are drawn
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


def regress_curliness(problem: Problem, compiled: _Compiled, key, x: np.ndarray, full: np.ndarray, base: np.ndarray, target, *, samples: int = 32, previous=None, around: float | None = None) -> tuple[dict, tuple[np.ndarray, np.ndarray]]:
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


def _correction(problem: Problem, opts: FitOptions) -> str:
    """``opts.correction``, except that GL draws the flat patch only: a furry sphere
    (lighting fits) keeps the collision offset."""
    if opts.correction == "gl" and not all(isinstance(v, PatchView) for v in problem.views):
        return "collisions"
    return opts.correction


def _correction_context(correction: str):
    """The GL context the ``"gl"`` correction draws with (``None`` for the others)."""
    if correction != "gl":
        return None
    from .._errors import NoGLContext
    from ..render._gl import default_context

    try:
        return default_context()
    except NoGLContext as error:
        raise NoGLContext(f"{error}; fit with correction='collisions' (CLI --correction collisions) to work without GL") from None


def gl_renders(problem: Problem, jobs: Sequence[tuple], base: np.ndarray, *, ctx=None) -> np.ndarray:
    """(jobs, views, H, W, 3): for each (key, full) of ``jobs`` the discrete type set
    (``generate_typeset`` with that key, at the fur parameters and variance range of
    ``full``, :meth:`Problem.settings_at`) drawn by
    ``render_patch_gl`` in every view at ``full``/``base``, at the problem's
    supersampling box-filtered to the fit size."""
    from ..model._generator import generate_typeset
    from ..render._gl import render_patch_gl

    images = []
    for key, full in jobs:
        _, views, weights = problem.scenes(jnp.asarray(full), jnp.asarray(base))
        typeset = generate_typeset(key, fur_at(full), settings=problem.settings_at(full))
        weights = jax.tree_util.tree_map(np.asarray, weights)
        views = [jax.tree_util.tree_map(np.asarray, _supersampled(view, problem.supersample)) for view in views]
        images.append([_box_downsample(jnp.asarray(render_patch_gl(typeset, view, weights=weights, bend=problem.bend, ctx=ctx)), problem.supersample) for view in views])
    return np.asarray(images, np.float32)


def gl_pool_renders(problem: Problem, key, full: np.ndarray, base: np.ndarray, *, pools: int | None = None, ctx=None) -> np.ndarray:
    """(pools, views, H, W, 3): :func:`gl_renders` of the fitter's own hair pools
    (``problem.pool_keys(key)``, the soft model's hairs; or ``pools`` keys split from
    ``key``) at ``full`` — the ``"gl"`` correction's images."""
    keys = problem.pool_keys(key) if pools is None else jax.random.split(key, pools)
    return gl_renders(problem, [(pool_key, full) for pool_key in keys], base, ctx=ctx)


def _solve_exposure(problem, compiled, key, full, base: _Base, placements, images: np.ndarray) -> float:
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
    called as the fit goes.

    ``options`` (:class:`FitOptions`): ``starts`` refined starts (the screen's best),
    ``screen`` quasi-random screen points, ``fit_size`` the longest side of the image the
    statistics see, ``steps`` Levenberg–Marquardt steps per round, ``rounds`` rounds (the
    collision correction refreshed before each), ``pools`` hair pools per render,
    ``supersample`` samples per pixel side, ``correction`` what the smooth soft model is
    corrected by each round: ``"gl"`` (default; the fitter's own hair pools through the
    discrete generator and the GL renderer), ``"collisions"`` (the generator's collision
    outcome only, no GL) or ``"none"`` (see :func:`_refine`); ``curl_samples`` the
    discrete + GL samples drawn after each round for the curliness regression, which then
    sets curliness instead of the solver (:func:`regress_curliness`; 0: the solver fits
    it; only with the ``"gl"`` correction on flat patches).

    Raises :class:`~furfit.FitFailed` when every start fails.
    """
    return fit_photos(
        [image], key=key, what=what, fixed=fixed, view=view, weights=weights, crop=crop, fit_view=fit_view,
        settings=settings, progress=progress, **options,
    )[0]


def fit_default_photo(*, key=None, progress: Callable[[str, int, int], None] | None = None, **kwargs) -> FitResult:
    """Fit the default bundled crop (``data/chelsea-crown.png``) — what ``furfit demo`` shows."""
    return fit_photo(bundled_photo(), key=jax.random.key(0) if key is None else key, progress=progress, **kwargs)


# --------------------------------------------------------------------------- renders of a fit


def _render_at(result: FitResult, view: PatchView, render: Callable) -> np.ndarray:
    """``render(view)`` at ``result.problem.supersample`` samples per pixel side, box-filtered to ``view``'s size."""
    s = result.problem.supersample
    big = dataclasses.replace(view, height=view.height * s, width=view.width * s, pixels_per_texel=float(view.pixels_per_texel) * s)
    return np.asarray(_box_downsample(jnp.asarray(render(big)), s), np.float32)


def soft_render(result: FitResult, height: int | None = None, width: int | None = None) -> np.ndarray:
    """The soft render of the fit at the photo crop's scale (default size: the crop's),
    with the fit's first hair pool and its collision outcome."""
    from ..render._soft import soft_shell_maps

    problem = result.problem
    key = problem.pool_keys(result.key)[0]
    placement = jnp.asarray(result.placement[0]) if problem.collisions else None
    maps = with_variance_low(soft_shell_maps(key, result.params, settings=problem.settings, placement=placement), result.values["variance_low"], problem.settings)
    weights = result.weights
    return _render_at(result, result.view(height, width), lambda view: render_maps(maps, view, weights, problem.bend))


def gl_render(typeset, result: FitResult, *, height: int | None = None, width: int | None = None, ctx=None) -> np.ndarray:
    """The GL render (``render_patch_gl``) of ``typeset`` — the discrete type set at the
    fit — in the fitted scene at the photo crop's scale (default size: the crop's)."""
    from ..render._gl import render_patch_gl

    weights = result.weights
    return _render_at(result, result.view(height, width), lambda view: render_patch_gl(typeset, view, weights=weights, bend=result.problem.bend, ctx=ctx))


def loss_slices(result: FitResult, *, points: int = 9, half_width: float = 0.25) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """For each fitted fur parameter, (values, losses): the loss (mean squared residual)
    along that parameter through the fit, everything else held (hair pools and collision
    correction included) — a picture of how well the statistics pin it."""
    compiled = _compiled(result.problem)
    args = (result.key, jnp.asarray(result.target), jnp.asarray(result.scales), jnp.asarray(result.full), jnp.asarray(result.base.vector()), jnp.asarray(result.offset), jnp.asarray(result.whiten))
    slices = {}
    for n, name in enumerate(result.problem.free):
        if name not in FUR:
            continue
        centre = result.values[name]
        values = np.linspace(max(0.01, centre - half_width), min(0.99, centre + half_width), points)
        losses = []
        for value in values:
            x = np.array(result.x, np.float32)
            x[n] = BOUNDS[name].to_free(value)
            losses.append(float(np.mean(np.asarray(compiled.residuals(jnp.asarray(x), args)) ** 2)))
        slices[name] = (values, np.asarray(losses))
    return slices

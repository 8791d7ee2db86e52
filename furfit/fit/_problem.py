"""The fit's problem (everything static about a fit: its size, free names, views, settings)
and its compiled steps: the soft model's statistics, the residuals and the solver, jitted
once per distinct problem."""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._errors import InvalidInput
from ..model._bend import THESIS_BEND, BendCoefficients
from ..model._params import FurParams, GeneratorSettings
from ..render._patch import PatchView
from ..render._shading import LightingWeights
from . import _stats
from ._exported import PersistentStep, prefetch
from ._solver import least_squares_starts
from ._space import BOUNDS, FUR, NAMES, PER_VIEW, fur_at, scene


def render_maps(maps, view, weights: LightingWeights, bend: BendCoefficients = THESIS_BEND):
    """Draw soft maps in ``view``: the flat patch (``render_patch_soft``) for a
    :class:`~furfit.render.PatchView`, the furry sphere (``render_sphere_soft``) otherwise."""
    if isinstance(view, PatchView):
        from ..render._soft import render_patch_soft

        return render_patch_soft(maps, view, weights=weights, bend=bend)
    from ..render._soft_sphere import render_sphere_soft

    return render_sphere_soft(maps, view, weights=weights)


def box_downsample(image, factor: int):
    if factor == 1:
        return image
    h, w, c = image.shape
    return jnp.mean(image.reshape(h // factor, factor, w // factor, factor, c), axis=(1, 3))


def supersampled(view, factor: int):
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


def shell_maps(key, params: FurParams, settings: GeneratorSettings, placement, *, varying: tuple[str, ...] = FUR):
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
    (absolute brightness: needed to fit lighting weights); ``scale_prior`` the sd, in
    log units, of a weak Gaussian prior on the scale when ``pixels_per_texel`` is free
    (0: none; see :meth:`scale_prior_residual`).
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
    scale_prior: float = 0.0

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
        return (self.shape, self.free, self.settings, self.pools, self.steps, self.supersample, self.collisions, self.shading, self._constants, float(self.scale_prior))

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
        maps carry (:func:`shell_maps`), so :meth:`render` and everything built on it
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
        maps = shell_maps(key, params, self.settings, placement, varying=self.varying_fur)
        maps = with_variance_low(maps, full[NAMES.index("variance_low")], self.settings)
        return jnp.stack([box_downsample(render_maps(maps, supersampled(view, self.supersample), weights, self.bend), self.supersample) for view in views])

    def statistics(self, images: Float[Array, "views h w 3"]) -> Float[Array, "n"]:
        """The statistic vector of one image per view, concatenated."""
        return jnp.concatenate([_stats.image_statistics(image, shading=self.shading) for image in images])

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

    @property
    def has_scale_prior(self) -> bool:
        """Whether the residuals end with the scale prior's entry (:meth:`scale_prior_residual`)."""
        return self.scale_prior > 0 and "pixels_per_texel" in self.free

    def scale_prior_residual(self, x: Float[Array, "... f"], full: Float[Array, "p"]) -> Float[Array, "..."]:
        """log(pixels_per_texel at ``x`` / ``full``'s) / :attr:`scale_prior`: a weak Gaussian
        prior pulling the scale towards the convention ``full`` carries (the starting
        vector's: the view's pixels a texel, in fit-image pixels). A photo pins hair width
        and count in pixels only, so along the scale–thickness–density valley the
        statistics match within seed noise at any scale; the prior picks the convention's
        end of it (docs/fitting.md, "A target at the default scale")."""
        i = self.free.index("pixels_per_texel")
        scale = BOUNDS["pixels_per_texel"].to_value(x[..., i])
        return (jnp.log(scale) - jnp.log(full[NAMES.index("pixels_per_texel")])) / self.scale_prior

    def residuals(self, x, args) -> Float[Array, "r"]:
        """whiten · (smooth model + offset − target) / scale at free variables ``x``, then
        the scale prior's entry when there is one (:attr:`has_scale_prior`: r = n + 1);
        ``args`` = (key, target, scales, full, base, offset, whiten) — ``whiten`` (n, n)
        decorrelates the statistics' seed-to-seed noise (identity: none)."""
        key, target, scales, full, base, offset, whiten = args
        return self.statistics_residuals(self.model_statistics(key, self.values(x, full), base) + offset, x, target, scales, full, whiten)

    def statistics_residuals(self, statistics, x, target, scales, full, whiten) -> Float[Array, "r"]:
        """:meth:`residuals` from the corrected model ``statistics`` (n,) at ``x``:
        whiten · (statistics − target) / scale, then the scale prior's entry — the one
        definition, for the solver and for scoring a point whose statistics are known."""
        r = whiten @ ((statistics - target) / scales)
        # A non-finite render must not poison the solve: give it a large, flat residual.
        r = jnp.where(jnp.isfinite(r), r, 1e3)
        if self.has_scale_prior:
            r = jnp.concatenate([r, self.scale_prior_residual(x, full)[None]])
        return r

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



def statistic_names(problem: Problem) -> tuple[tuple[str, str], ...]:
    """(group, name) of each entry of ``problem``'s statistic vector (names prefixed by
    the view's index when there are several views)."""
    per_view = _stats.statistic_names() + (_stats.shading_names() if problem.shading else ())
    if len(problem.views) == 1:
        return per_view
    return tuple((group, f"view{i}_{name}") for i in range(len(problem.views)) for group, name in per_view)


def residual_names(problem: Problem) -> tuple[tuple[str, str], ...]:
    """(group, name) of each entry of ``problem.residuals``: the statistics, then the scale
    prior's entry when there is one."""
    return statistic_names(problem) + ((("prior", "log_pixels_per_texel"),) if problem.has_scale_prior else ())


# --------------------------------------------------------------------------- compiled steps


class CompiledSteps(NamedTuple):
    image_stats: Callable  # (B, H, W, 3) -> (B, n)
    screen: Callable  # (key, xs (N, f), full (p,), base (7,)) -> (N, n) smooth-model statistics
    placed: Callable  # (key, full, base, placements (pools, M)) -> (n,) statistics with collisions
    refine: Callable  # (x0 (K, f), key, target (n,), scale, full, base, offsets (K, n), whiten (n, n)) -> values, losses, steps, codes
    residuals: Callable  # (x (f,), args) -> (n,)
    residual_curve: Callable  # (xs (P, f), args) -> (P, n): residuals at each point, one after another in one call
    render: Callable  # (key, full, base, placement (M,) or None) -> (H, W, 3)
    samples: Callable  # (keys (N,), fulls (N, p), base, placements (N, M)) -> (N, n), each its own pool


@functools.lru_cache(maxsize=16)
def compiled_steps(problem: Problem) -> CompiledSteps:
    """The jitted steps of ``problem``, compiled once per distinct problem (and, with a
    compile cache folder, exported for later processes, and those an earlier process
    exported loaded ahead of their first call: :class:`PersistentStep`, :func:`prefetch`)."""
    def screen(key, xs, full, base):
        return jax.lax.map(lambda x: problem.model_statistics(key, problem.values(x, full), base), xs)

    def refine(x0s, key, target, scales, full, base, offsets, whiten):
        # The starts of one photo under vmap (each its own offset); photos go one after
        # another (each start's Jacobian through the soft renderer holds a few hundred MB).
        # Tolerances on the unconstrained variables: 1e-3 is far below what the statistics resolve.
        args = (key, target, scales, full, base, offsets, whiten)
        values, r, steps, codes = least_squares_starts(
            problem.residuals, x0s, args, max_steps=problem.steps, rtol=1e-3, atol=1e-3, args_axes=(None, None, None, None, None, 0, None)
        )
        return values, jnp.mean(r**2, axis=-1), steps, codes

    identity = repr(problem._key())

    def step(name, function):
        return PersistentStep(name, function, identity)

    steps = CompiledSteps(
        image_stats=step("image_stats", jax.vmap(problem.statistics)),
        screen=step("screen", screen),
        placed=step("placed", problem.model_statistics),
        refine=step("refine", refine),
        residuals=step("residuals", problem.residuals),
        residual_curve=step("residual_curve", lambda xs, args: jax.lax.map(lambda x: problem.residuals(x, args), xs)),
        render=step("render", problem.render),
        samples=step("samples", lambda keys, fulls, base, placements: jax.lax.map(lambda a: problem.statistics(problem.render(a[0], a[1], base, a[2])), (keys, fulls, placements))),
    )
    # What an earlier process exported for this problem loads while the fit starts, in the order a fit first calls them.
    prefetch([steps.image_stats, steps.screen, steps.refine, steps.samples, steps.residuals, steps.render, steps.placed, steps.residual_curve])
    return steps

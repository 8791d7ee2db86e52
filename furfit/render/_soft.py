"""The soft-shell renderer: a differentiable JAX twin of the discrete generator (FurMak,
``furfit.model.generate_typeset``) and of the GL patch renderer (``render_patch_gl``).

Two stages, both pure, ``jit``/``vmap``-able and float32 by default.

**1. Maps** — :func:`soft_shell_maps` turns a key and :class:`~furfit.model.FurParams` into
:class:`SoftMaps`, float twins of a type set's shell and normal maps. The hairs are the
*same draw* as the discrete generator's (``sample_hairs``, table 4.1; ``shellify``, fig.
4.4; taper eq. 3.6) and they are rasterised by the *same rule*: on each shell a hair's
centre is the lattice point ``floor(root) + trunc(offset)`` and its radius
``floor(R(h)·t·max_radius)`` (fig. 4.4 stores both as ``int``); it covers the texels whose
centres lie within that radius of the lattice point. Only what cannot be smooth is
smoothed, each by a small random jitter whose expectation is taken in closed form:

* the count test of eq. 4.1, hair ``i`` present iff ``i + 1 ≤ d·mh·(1 − 0.7t)``, becomes
  the smooth step ``S((count − i − 1)/w)`` (S the smoothstep from 0 at −½ to 1 at +½,
  ``w = count_width`` hairs) — the count jittered by a smoothstep-shaped density of
  width w; density reaches the image through the hair at the boundary;
* the integer radius: a texel at distance ``δ`` from the lattice point is covered iff
  ``R ≥ ⌈δ⌉``; jittering R by width σ gives coverage ``S((R − ⌈δ⌉)/σ)``;
* the truncated offset: where ``|offset|`` is within σ/2 of an integer the coverage is the
  blend of the discs at the two neighbouring lattice points, with the jitter's weights
  (per axis, independently).

So each soft map is the expectation of the discrete one under jitters of width σ (texels)
of the radius and of the path, and σ → 0 is the discrete rule itself. Overlapping hairs
combine as ``alpha = 1 − Π(1 − aᵢ)`` (a scatter-add of log(1 − aᵢ)): the expectation of
the discrete ``min(1, Σ)`` for independent jitters. With ``settings.thin_hairs`` the
generator already draws antialiased float discs; the twin uses its formula as is.

Collision rejection (ch. 4.2.2, fig. 4.5) has no smooth form. Without ``placement`` every
hair uses its first attempt and hairs may overlap; with ``placement`` (``place_hairs``, the
discrete generator's own rejection, a constant under the gradient) every hair uses the
attempt the discrete generator accepted and dropped hairs are absent.
``docs/soft-renderer.md`` measures both.

Variance, dominance and the normal map take the values of the texel's nearest hair, as
the generator's "complete" 1-NN fill does (it matters: bilinear sampling mixes edge
texels with their empty neighbours). To keep them continuous, each hair spreads its
values with weight 1 on its disc and 10⁻⁵, 10⁻¹⁰ on the one and two rings around it,
and each texel takes the weighted mean: the covering hair, else the nearest (equidistant
hairs are averaged where the generator picks one — the image is linear in the variance,
so on average alike). The normal map holds the generator's hair direction (the path's
shift from the shell below against ``settings.stack_height / S``, fig. 4.4).

Memory is bounded: each (hair, shell) entry splats a K × K window (K = 2⌊R_max + σ/2⌋ + 4;
12 at the thesis's 6-texel radius and σ = 0.1), never a pixels × hairs × shells tensor;
shells above the longest possible hair (``settings.length_range``) are empty and skipped,
and shell l only visits the hairs long enough to reach it (a key-only subset, taken
longest first up to a static capacity, see ``_entry_capacities``). The disc of an entry
is two rows of a small table (full rings and the one partial ring) blended with its
copies moved by a lattice step. XLA:CPU fuses cheap-looking producers into every consumer
and into its serial scatter loop; the code materialises intermediates at those points
(``_materialise``), which made it several times faster.

**Coat** (``settings.coat`` or the ``coat`` argument, :class:`~furfit.model.Coat`, beyond
the thesis): the twin follows the generator's coat step by step, differentiably in every
coat value — the coat's guard-hair lengths (every shell is then drawn, each visiting every
hair), the undercoat (its own hairs with the smooth count ``undercoat_density ·
undercoat_hairs``, splatted with fill weights 10⁻³ of a guard hair's, so that a guard hair
owns the texels it covers as in the generator), per-texel colour (the owning hair's
``hair_colour`` at the shell's height; its bytes as their expectation c − ½/255, or straight-through; the bottom layer's one colour between hairs as the generator's byte) and shell 0's
``skin_cover``.

``mode="straight_through"``: the forward pass is the discrete rule (σ → 0, hard count), the
backward pass that of ``"soft"`` — the maps then equal the discrete generator's for the
same hairs.

**2. Render** — :func:`render_patch_soft` draws :class:`SoftMaps` exactly as
``render_patch_gl`` draws a type set (the scene of :mod:`furfit.render._patch`), with the
same ``subshells`` (geometric shells between texture layers, for lying hair).
"""

from __future__ import annotations

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Float, Int, PRNGKeyArray

from .._errors import InvalidInput
from ..model._bend import THESIS_BEND, BendCoefficients, local_bend
from ..model._params import (
    Coat,
    bottom_colour,
    FurParams,
    GeneratorSettings,
    dominance,
    hair_brightness,
    hair_colour,
    hair_count,
    sample_hairs,
    sample_undercoat,
    shell_heights,
    shellify,
    undercoat_colour,
    undercoat_count,
)
from ._patch import PatchView
from ._shading import LightingWeights, bent_hair_direction, decode_normal, fur_light, hair_tangent, normalize, skin_light

MODES = ("soft", "straight_through")
#: Default jitter width σ (texels) of the radius and path; docs/soft-renderer.md measures its bias.
DEFAULT_SIGMA = 0.1
#: Default jitter width (hairs) of the count test.
DEFAULT_COUNT_WIDTH = 1.0
#: Encoded normal of a texel no hair owns: straight along the hair, (0, 0, 1).
_EMPTY_NORMAL = (0.5, 0.5, 1.0)
_ROOT_TAPER = 1.0 - 1.0 / 5.4  # eq. 3.6 at h = 0, in Python so that window sizes are static


class SoftMaps(eqx.Module):
    """Float twins of a type set's shell and normal maps (``TypeSet``'s layout, /255).

    ``alpha``, ``variance``, ``dominance``: (S, H, W) in [0, 1], row y = texel v;
    ``normals``: (S, H, W, 3), the hair direction encoded (n + 1)/2 (x along u, y along v,
    z along the hair); ``density``: eq. 3.4's d (the type set's ``manifest['density']``);
    ``drawn_shells`` (static): shells from this one up hold no hair and are not drawn;
    ``colours`` (S, H, W, 3) in [0, 1]: a coat's hair colour layers (None: the thesis's
    variance multiplier).
    """

    alpha: Float[Array, "shells size size"]
    variance: Float[Array, "shells size size"]
    dominance: Float[Array, "shells size size"]
    normals: Float[Array, "shells size size 3"]
    density: Float[Array, ""]
    drawn_shells: int = eqx.field(static=True)
    colours: Float[Array, "shells size size 3"] | None = None

    @classmethod
    def from_typeset(cls, typeset) -> SoftMaps:
        """The maps of a discrete type set (uint8 ``shells``/``normals``, ``manifest['density']``),
        so that :func:`render_patch_soft` can draw it — the check that the soft and GL
        pipelines agree on identical maps."""
        shells = np.asarray(typeset.shells)
        normals = np.asarray(typeset.normals)
        if shells.ndim != 4 or shells.shape[-1] != 3 or normals.shape != shells.shape:
            raise InvalidInput(f"type set shells and normals must both be (S, H, W, 3), got {shells.shape} and {normals.shape}")
        manifest = getattr(typeset, "manifest", None) or {}
        if "density" not in manifest:
            raise InvalidInput("type set manifest has no 'density'")
        maps = jnp.asarray(shells, jnp.float32) / 255.0
        colours = getattr(typeset, "colours", None)
        return cls(
            alpha=maps[..., 2],
            variance=maps[..., 0],
            dominance=maps[..., 1],
            normals=jnp.asarray(normals, jnp.float32) / 255.0,
            density=jnp.asarray(float(manifest["density"]), jnp.float32),
            drawn_shells=shells.shape[0],
            colours=None if colours is None else jnp.asarray(colours, jnp.float32) / 255.0,
        )


def _check_options(settings, sigma, mode: str, count_width) -> None:
    if not isinstance(settings, GeneratorSettings):
        raise InvalidInput(f"settings must be a GeneratorSettings, got {type(settings).__name__}")
    if mode not in MODES:
        raise InvalidInput(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    if not (isinstance(sigma, (int, float)) and 0.0 < sigma <= 1.0):
        raise InvalidInput(f"sigma must be a number in (0, 1] texels, got {sigma!r}")
    if not (isinstance(count_width, (int, float)) and 0.0 < count_width <= 1e3):
        raise InvalidInput(f"count_width must be a number in (0, 1000] hairs, got {count_width!r}")


def drawn_shell_count(settings: GeneratorSettings, *, coat: bool = False) -> int:
    """Shells l with l/S ≤ the longest hair (``length_range[1]``; with a ``coat``, whose
    lengths may reach the top: every shell), at least 2; the others hold no hair."""
    if coat:
        return settings.shells
    return max(2, int(np.sum(np.arange(settings.shells) / settings.shells <= settings.length_range[1])))


def _undercoat_shells(settings: GeneratorSettings) -> int:
    """Shells an undercoat hair (at most half the stack long) can reach: l/S ≤ ½."""
    return int(np.sum(np.arange(settings.shells) / settings.shells <= 0.5))


def _largest_disc(settings: GeneratorSettings, sigma: float) -> int:
    """The largest integer disc radius with nonzero soft coverage: ⌊R_max + σ/2⌋."""
    return math.floor(settings.max_radius * _ROOT_TAPER + 0.5 * sigma)


def window_size(settings: GeneratorSettings, sigma: float) -> int:
    """K, the side (texels) of the window a hair splats per shell: its disc about either
    neighbouring lattice point plus one texel of fill margin (lattice rule), or every
    texel within R_max + ½ plus one (``thin_hairs``)."""
    if settings.thin_hairs:
        return 2 * math.ceil(settings.max_radius * _ROOT_TAPER + 0.5) + 4
    return 2 * _largest_disc(settings, sigma) + 4


def _smoothstep(x):
    x = jnp.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _step(x, width):
    """Smooth CDF of a jitter of ``width``: 0 below −width/2, 1 above +width/2."""
    return _smoothstep(x / width + 0.5)


def hair_directions(centre: Float[Array, "... levels 2"], spacing: float) -> Float[Array, "... levels 3"]:
    """Unit hair direction per level for the normal maps, as the generator computes it:
    the float centre's shift from the level below (the first level: to the one above),
    z the level spacing in texels."""
    shift = jnp.diff(centre, axis=-2)
    shift = jnp.concatenate([shift[..., :1, :], shift], axis=-2)
    return normalize(jnp.concatenate([shift, jnp.full(shift.shape[:-1] + (1,), spacing, shift.dtype)], axis=-1))


def _select_attempts(hairs, attempt: Int[Array, "n"]):
    """Hairs[attempt[i], i] for each hair i."""
    return jax.tree.map(lambda a: jnp.take_along_axis(a, attempt.reshape((1, -1) + (1,) * (a.ndim - 2)), axis=0)[0], hairs)


def _fold(padded, size: int):
    """Wrap the K-texel overhang of (..., size + K, size + K) maps back onto (..., size, size)."""
    k = padded.shape[-1] - size
    rows = padded[..., :size, :].at[..., :k, :].add(padded[..., size:, :])
    return rows[..., :size].at[..., :k].add(rows[..., size:])


def _lattice_axis(root, offset, sigma: float):
    """Fig. 4.4's quantised centre on one axis: the lattice coordinate floor(root) +
    trunc(offset), the neighbouring lattice coordinate a jitter of the offset could reach
    (step ±1) and the jitter's weight on it (0 unless |offset| is within σ/2 of an integer)."""
    whole = jnp.trunc(lax.stop_gradient(offset))
    frac = jnp.abs(offset) - jnp.abs(whole)  # in [0, 1), differentiable in the offset
    sign = jnp.where(lax.stop_gradient(offset) >= 0, 1.0, -1.0)
    outward = frac > 0.5
    away = _step(frac - 1.0, sigma)  # towards |whole| + 1
    back = (1.0 - _step(frac, sigma)) * (jnp.abs(whole) >= 1)  # towards |whole| − 1 (trunc is flat through 0)
    return jnp.floor(root) + whole, jnp.where(outward, sign, -sign), jnp.where(outward, away, back)


def _pad_shells(a, shells: int, fill):
    empty = shells - a.shape[0]
    return jnp.concatenate([a, jnp.broadcast_to(jnp.asarray(fill, a.dtype), (empty,) + a.shape[1:])], axis=0)


def soft_shell_maps(
    key: PRNGKeyArray,
    params: FurParams,
    *,
    settings: GeneratorSettings = GeneratorSettings(),
    sigma: float = DEFAULT_SIGMA,
    mode: str = "soft",
    placement=None,
    count_width: float = DEFAULT_COUNT_WIDTH,
    coat: Coat | None = None,
) -> SoftMaps:
    """Soft shell maps of the fur ``params`` drawn from ``key`` (see the module docstring).

    ``sigma``: jitter width in texels, in (0, 1] (static); ``mode``: ``"soft"`` or
    ``"straight_through"`` (static); ``placement``: the discrete generator's
    ``place_hairs(key, params, settings=settings)`` (or its ``attempt`` array, (max_hairs,)
    int, −1 = not placed), treated as a constant; ``None`` uses every hair's first
    attempt. ``count_width``: jitter width of eq. 4.1's count in hairs (static).
    ``coat``: the coat, possibly traced (default ``settings.coat``; its
    ``undercoat_hairs`` is static). Returns maps of shape (S, size, size).
    """
    _check_options(settings, sigma, mode, count_width)
    coat = settings.coat if coat is None else coat
    if coat is not None and not isinstance(coat, Coat):
        raise InvalidInput(f"coat must be a Coat or None, got {type(coat).__name__}")
    attempt = None
    if placement is not None:
        attempt = jnp.asarray(getattr(placement, "attempt", placement), jnp.int32)
        if attempt.shape != (settings.max_hairs,):
            raise InvalidInput(f"placement must give one attempt per hair ({settings.max_hairs},), got shape {attempt.shape}")
    return _soft_shell_maps(key, params, attempt, coat, settings=settings.thesis, sigma=float(sigma), mode=mode, count_width=float(count_width))


@functools.partial(jax.jit, static_argnames=("settings", "sigma", "mode", "count_width"))
def _soft_shell_maps(key, params: FurParams, attempt, coat, *, settings: GeneratorSettings, sigma: float, mode: str, count_width: float) -> SoftMaps:
    """:func:`soft_shell_maps` after its checks (jitted once per settings and options;
    ``settings`` without the coat, whose values ``coat`` carries)."""
    S, N, M = settings.shells, settings.size, settings.max_hairs
    drawn = drawn_shell_count(settings, coat=coat is not None)
    K = window_size(settings, sigma)
    soft = mode == "soft"

    count = jnp.asarray(hair_count(params, M))
    hard_count = jnp.floor(lax.stop_gradient(count) + 1e-3)  # the generator's floor(eq. 4.1), float32-safe
    index = jnp.arange(M, dtype=count.dtype)
    if attempt is None:
        hairs = jax.tree.map(lambda a: a[0], sample_hairs(key, params, settings=settings, attempts=1, coat=coat))
        present = jnp.ones(M, bool)
    else:
        attempt = lax.stop_gradient(attempt)
        hairs = _select_attempts(sample_hairs(key, params, settings=settings, attempts=settings.retries + 1, coat=coat), jnp.maximum(attempt, 0))
        # −1 below the count: dropped by collision; above it: never requested (its first
        # attempt stands in, so the soft count can still reach it).
        present = (attempt >= 0) | (index >= hard_count)
    soft_present = _step(count - index - 1.0, count_width)
    hard_present = (index < hard_count).astype(count.dtype)
    presence = soft_present if soft else soft_present + lax.stop_gradient(hard_present - soft_present)
    presence = presence * present

    heights = shell_heights(S)[:drawn]
    centre, radius = shellify(hairs, heights)  # (M, drawn, 2) float texels, (M, drawn)
    direction = hair_directions(centre, settings.stack_height / S)  # (M, drawn, 3)

    # The (hair, shell) entries that can hold a disc: shell l only reaches hairs at least
    # l/S long, a key-only (parameter-free) subset — the longest first, up to a static
    # capacity (see _entry_capacities).
    capacities = _entry_capacities(settings) if coat is None else (M,) * drawn
    by_length = jnp.argsort(-hairs.length, stable=True)
    hair_of = jnp.concatenate([by_length[:cap] for cap in capacities])
    shell_of = jnp.concatenate([jnp.full(cap, l, jnp.int32) for l, cap in enumerate(capacities)])
    # Per entry, the values the fill spreads: variance and dominance as the generator
    # stores them, (int)(value · 255), and the encoded hair direction's x and y (with a
    # coat, then the colour).
    variance = jnp.floor(hairs.variance * 255.0) / 255.0
    hair_dominance = dominance(count, M, settings.dominance_range).astype(count.dtype)
    hair_dominance = hair_dominance + lax.stop_gradient(jnp.floor(hair_dominance * 255.0) / 255.0 - hair_dominance)
    entries = {"centre": centre[hair_of, shell_of], "radius": radius[hair_of, shell_of, None], "direction": direction[hair_of, shell_of], "root": hairs.root[hair_of]}
    entries |= {"presence": presence[hair_of], "variance": variance[hair_of], "dominance": hair_dominance[hair_of]}
    fill_scale = None
    if coat is not None:
        relative = heights[shell_of] / jnp.maximum(hairs.length[hair_of], 1e-6)
        entries["colour"] = hair_colour(coat, relative, hair_brightness(key, coat, M)[hair_of])
        if coat.undercoat_hairs:
            under = _undercoat_entries(key, params, coat, settings, soft, count_width, heights)
            entries = {name: jnp.concatenate([entries[name], under[name]]) for name in entries}
            shell_of = jnp.concatenate([shell_of, under["shell_of"]])
            # A guard hair owns the texels it covers; the undercoat the rest of its own.
            fill_scale = jnp.concatenate([jnp.ones(len(hair_of)), jnp.full(len(under["shell_of"]), _UNDERCOAT_FILL)])[:, None, None]
    # Materialised, or XLA:CPU fuses the draw (threefry, sines) into every per-texel
    # consumer below and recomputes it there.
    centre, radius, direction, root = (_materialise(entries[name]) for name in ("centre", "radius", "direction", "root"))
    radius = radius[:, 0]
    columns = [entries["variance"], entries["dominance"], 0.5 * (direction[:, 0] + 1.0), 0.5 * (direction[:, 1] + 1.0)]
    if coat is not None:
        # The generator stores (int)(colour · 255): its expectation under a jitter of one
        # byte, colour − ½/255, softly; the bytes themselves straight-through.
        colour = entries["colour"]
        hard = jnp.floor(colour * 255.0) / 255.0
        colour = jnp.maximum(colour - 0.5 / 255.0, 0.0) if soft else colour + lax.stop_gradient(hard - colour)
        columns += [colour[:, c] for c in range(3)]
    values = _materialise(jnp.stack(columns, axis=-1))
    presence = entries["presence"][:, None, None]

    if settings.thin_hairs:
        cover, fill, start = _thin_windows(centre, radius, K)
    else:
        cover, fill, start = _lattice_windows(root, centre, radius, K, sigma, soft)
    opacity = presence * cover
    alpha_term = opacity if settings.thin_hairs else jnp.log1p(-opacity * (1.0 - 1e-6))
    # One single-channel scatter per map, each of a materialised window array: XLA:CPU's
    # scatter is a serial loop that would otherwise recompute its fused producers per
    # element (and a multi-channel window scatters slowly).
    fill = presence * fill if fill_scale is None else presence * fill * fill_scale
    alpha_term, fill = _materialise(alpha_term), _materialise(fill)
    channels = [alpha_term, fill] + [fill * values[:, c, None, None] for c in range(values.shape[-1])]
    total = jnp.stack([_fold(_scatter(jnp.zeros((drawn, N + K, N + K), cover.dtype), shell_of, start, channel, N), N) for channel in channels], axis=1)
    alpha = jnp.minimum(total[:, 0], 1.0) if settings.thin_hairs else 1.0 - jnp.exp(total[:, 0])
    weight = total[:, 1]
    owned = weight > 0
    empty = (0.0, 0.0, 0.5, 0.5) if coat is None else jnp.concatenate([jnp.asarray((0.0, 0.0, 0.5, 0.5)), jnp.floor(jnp.asarray(coat.root_colour, cover.dtype) * 255.0) / 255.0])
    filled = jnp.where(owned[:, None], total[:, 2:] / jnp.where(owned, weight, 1.0)[:, None], jnp.asarray(empty, cover.dtype)[:, None, None])
    if coat is not None:
        # The bottom layer: between the hairs the root colour at the mean brightness,
        # pointing straight up (as the generator), blended by the hairs' coverage; and it
        # covers the skin by skin_cover.
        # One colour for every such texel: its byte's rounding does not average out over
        # hairs as theirs does, so softly too it is the generator's byte (a staircase, no
        # gradient; the root colour reaches the image through the hairs' roots).
        base = bottom_colour(coat).astype(cover.dtype)
        base = jnp.floor(base * 255.0) / 255.0 if soft else base + lax.stop_gradient(jnp.floor(base * 255.0) / 255.0 - base)
        base = jnp.concatenate([jnp.asarray((0.5, 0.5), cover.dtype), base])[:, None, None]
        hair = alpha[0][None]
        filled = filled.at[0, 2:].set(hair * filled[0, 2:] + (1.0 - hair) * base)
        alpha = alpha.at[0].set(1.0 - (1.0 - alpha[0]) * (1.0 - coat.skin_cover))
    # The normal's z from x and y: the fill blends unit vectors only between equidistant hairs.
    lean = 2.0 * filled[:, 2:4] - 1.0
    up = jnp.sqrt(jnp.maximum(1.0 - jnp.sum(lean**2, axis=1, keepdims=True), 0.0))
    normals = jnp.moveaxis(jnp.concatenate([filled[:, 2:4], 0.5 * (up + 1.0)], axis=1), 1, -1)
    empty_normal = jnp.asarray(_EMPTY_NORMAL, cover.dtype)
    return SoftMaps(
        alpha=_pad_shells(alpha, S, 0.0),
        variance=_pad_shells(filled[:, 0], S, 0.0),
        dominance=_pad_shells(filled[:, 1], S, 0.0),
        normals=_pad_shells(normals, S, empty_normal),
        density=jnp.asarray(params.density, count.dtype),
        drawn_shells=drawn,
        colours=None if coat is None else _pad_shells(jnp.moveaxis(filled[:, 4:], 1, -1), S, 0.0),
    )


#: The undercoat's fill weight relative to a guard hair's: below a guard disc (1), above
#: its first ring (10⁻⁵), as the generator's ownership rule orders them.
_UNDERCOAT_FILL = 1e-3


def _undercoat_entries(key, params, coat: Coat, settings: GeneratorSettings, soft: bool, count_width: float, heights) -> dict:
    """The undercoat's (hair, shell) entries for the splat: every hair on every shell it
    can reach (:func:`_undercoat_shells`), with its smooth presence (the count
    ``undercoat_count`` jittered like eq. 4.1's; hard forwards unless ``soft``) and the
    values the fill spreads (variance, dominance 1, hair direction, colour)."""
    U = coat.undercoat_hairs
    under = sample_undercoat(key, params, coat, settings=settings)
    shells = _undercoat_shells(settings)
    centre, radius = shellify(under, heights[:shells])
    direction = hair_directions(centre, settings.stack_height / settings.shells)
    count = undercoat_count(coat)
    index = jnp.arange(U, dtype=jnp.float32)
    soft_present = _step(count - index - 1.0, count_width)
    hard_present = (index < jnp.floor(lax.stop_gradient(count) + 1e-3)).astype(jnp.float32)
    presence = soft_present if soft else soft_present + lax.stop_gradient(hard_present - soft_present)
    hair_of = jnp.tile(jnp.arange(U), shells)
    shell_of = jnp.repeat(jnp.arange(shells, dtype=jnp.int32), U)
    return {
        "centre": centre[hair_of, shell_of],
        "radius": radius[hair_of, shell_of, None],
        "direction": direction[hair_of, shell_of],
        "root": under.root[hair_of],
        "presence": presence[hair_of],
        "variance": jnp.floor(under.variance * 255.0)[hair_of] / 255.0,
        "dominance": jnp.ones(U * shells),
        "colour": undercoat_colour(coat, hair_brightness(key, coat, U, undercoat=True))[hair_of],
        "shell_of": shell_of,
    }


def _entry_capacities(settings: GeneratorSettings) -> tuple[int, ...]:
    """Per drawn shell l, how many of the longest hairs are splatted there: all hairs on
    shell 0; above it the hairs reaching s_l = l/S, whose number is Binomial(max_hairs,
    p_l) with p_l = P(length ≥ s_l) for table 4.1's uniform length, bounded by its mean
    + 7 standard deviations + 8 (exceeded with probability below 1e-11 per shell; a hair
    beyond the bound would lose only its disc on that shell, near its tip)."""
    low, high = settings.length_range
    M = settings.max_hairs
    capacities = []
    for l in range(drawn_shell_count(settings)):
        p = min(max((high - l / settings.shells) / max(high - low, 1e-12), 0.0), 1.0)
        capacities.append(M if p >= 1.0 else min(M, math.ceil(M * p + 7.0 * math.sqrt(M * p * (1.0 - p)) + 8)))
    return tuple(capacities)


def _scatter(base, shell, start, windows, size: int):
    """Add each entry's K × K window (``windows`` (H, K, K)) into the padded maps
    ``base`` (drawn, size + K, size + K) of its ``shell`` (H,) at its wrapped start texel
    ``start`` (H, 2) (x, y)."""
    K = windows.shape[-1]
    at = jnp.stack([shell, start[:, 1] % size, start[:, 0] % size], axis=-1)
    numbers = lax.ScatterDimensionNumbers(update_window_dims=(1, 2), inserted_window_dims=(0,), scatter_dims_to_operand_dims=(0, 1, 2))
    return lax.scatter_add(base, at, windows, numbers)


#: Fill weights of a hair on its disc and on the one and two rings around it: far below
#: any coverage, so that they decide only texels no hair covers (the 1-NN fill), yet
#: nonzero, so that the filled values change continuously.
_FILL_WEIGHTS = (1.0, 1e-5, 1e-10)


@functools.lru_cache(maxsize=16)
def _disc_tables(largest: int) -> tuple[np.ndarray, ...]:
    """Window tables (K × K, row y, column x; the window starts largest + 2 texels before
    the lattice point), indexed by m + 1 for m = −1 … largest:

    ``disc[m + 1]``: texels of rings ≤ m (ring k: ⌈δ⌉ = k, δ the distance from the texel
    centre to the lattice point — a disc of integer radius n covers rings ≤ n; δ² = i + ½
    is never a square, so ⌈δ⌉ is exact); ``ring[m + 1]``: ring m + 1; ``fill_disc`` and
    ``fill_ring``: the same dilated by j = 0, 1, 2 rings and summed with ``_FILL_WEIGHTS``.
    """
    K = 2 * largest + 4
    offset = np.arange(K) - (largest + 2) + 0.5
    ring = np.ceil(np.hypot(offset[:, None], offset[None, :]))
    m = np.arange(-1, largest + 1)[:, None, None]

    def within(n):
        return (ring <= n).astype(np.float32)

    def exactly(n):
        return (ring == n).astype(np.float32)

    fill_disc = sum(f * within(m + j) for j, f in enumerate(_FILL_WEIGHTS))
    fill_ring = sum(f * exactly(m + j + 1) for j, f in enumerate(_FILL_WEIGHTS))
    return within(m), exactly(m + 1), fill_disc, fill_ring


def _materialise(x):
    """``x``, computed once: a product with the identity is a fusion boundary that XLA:CPU
    keeps (it drops ``optimization_barrier`` here), so the elementwise work that made
    ``x`` is not fused into — and repeated for every element of — each consumer."""
    return jnp.einsum("...i,ij->...j", x, jnp.eye(x.shape[-1], dtype=x.dtype))


def _shift(x, step, axis: int):
    """``x`` (..., K, K) moved by one texel along ``axis`` (−1: x, −2: y), forwards where
    ``step`` > 0 and backwards elsewhere; texels moved in from outside are 0."""
    K = x.shape[axis]
    ahead, behind = [(0, 0)] * x.ndim, [(0, 0)] * x.ndim
    ahead[axis], behind[axis] = (1, 0), (0, 1)
    forward = jnp.pad(lax.slice_in_dim(x, 0, K - 1, axis=axis), ahead)
    backward = jnp.pad(lax.slice_in_dim(x, 1, K, axis=axis), behind)
    return jnp.where(step > 0, forward, backward)


def _lattice_windows(root, centre, radius, K: int, sigma: float, soft: bool):
    """For the lattice rule: coverage and fill-weight windows (H, K, K) of the entries
    (``root``, ``centre`` (H, 2), ``radius`` (H,)) and window starts (H, 2).

    With σ ≤ 1 at most one ring of a disc is partly covered: rings ≤ m = ⌊R − σ/2⌋ fully,
    ring m + 1 by c = S((R − m − 1)/σ), so the disc about the lattice point is two table
    rows, ``disc[m] + c·ring[m + 1]`` (and likewise the fill weight); the jittered path
    blends it with its copies moved by the neighbouring lattice steps."""
    largest = (K - 4) // 2
    lattice, step, weight = _lattice_axis(root, centre - root, sigma)  # (H, 2) each
    step, weight = _materialise(step), _materialise(weight)
    start = lattice.astype(jnp.int32) - (largest + 2)
    tables = jnp.asarray(np.stack(_disc_tables(largest)), radius.dtype)  # (4, rows, K, K)
    rows = tables.shape[1]

    def pick(index):
        """The table rows of ``index`` (H,) as a one-hot product (a gather of whole rows is
        far slower on XLA:CPU): (H, 4, K, K)."""
        return jnp.einsum("hr,trab->htab", jax.nn.one_hot(index, rows, dtype=radius.dtype), tables)

    inner = jnp.clip(jnp.floor(lax.stop_gradient(radius) - 0.5 * sigma), -1, largest).astype(jnp.int32) + 1
    partial = _step(radius - inner.astype(radius.dtype), sigma)[..., None, None, None]  # ring m + 1 = inner
    picked = pick(inner)
    windows = picked[:, 0::2] + partial * picked[:, 1::2]  # (H, 2, K, K): coverage, fill weight
    if not soft:
        whole = jnp.clip(jnp.floor(lax.stop_gradient(radius)), -1, largest).astype(jnp.int32) + 1
        windows = windows + lax.stop_gradient(pick(whole)[:, 0::2] - windows)
        weight = weight - lax.stop_gradient(weight)  # the hard path does not move
    windows = _materialise(windows)
    wx = weight[..., 0, None, None, None]
    wy = weight[..., 1, None, None, None]
    sx = step[..., 0, None, None, None]
    sy = step[..., 1, None, None, None]
    moved_x = _shift(windows, sx, -1)
    windows = (1 - wy) * ((1 - wx) * windows + wx * moved_x) + wy * ((1 - wx) * _shift(windows, sy, -2) + wx * _shift(moved_x, sy, -2))
    return windows[:, 0], windows[:, 1], start


def _thin_windows(centre, radius, K: int):
    """As :func:`_lattice_windows` for ``thin_hairs``: the generator's float discs,
    coverage clip(r + ½ − δ, 0, 1)·min(1, 4r²)."""
    start = jnp.floor(lax.stop_gradient(centre)).astype(jnp.int32) - (K // 2 - 1)
    steps = jnp.arange(K, dtype=radius.dtype) + 0.5
    dx = start[..., 0, None] + steps - centre[..., 0, None]
    dy = start[..., 1, None] + steps - centre[..., 1, None]
    distance = jnp.sqrt(dy[..., :, None] ** 2 + dx[..., None, :] ** 2 + 1e-12)
    R = radius[..., None, None]
    reach = jnp.minimum(1.0, 4.0 * R * R)
    cover = jnp.clip(R + 0.5 - distance, 0.0, 1.0) * reach
    fill = sum(f * jnp.clip(R + j + 0.5 - distance, 0.0, 1.0) * reach for j, f in enumerate(_FILL_WEIGHTS))
    return cover, fill, start


def sample_wrapped(maps: Float[Array, "shells n n c"], coords: Float[Array, "shells h w 2"]) -> Float[Array, "shells h w c"]:
    """Bilinear, toroidally wrapped sampling (GL_LINEAR, GL_REPEAT) of each shell's map at
    continuous texel coordinates (x, y); texel (x, y) has its centre at (x + ½, y + ½)."""
    n_y, n_x = maps.shape[1], maps.shape[2]
    x = coords[..., 0] - 0.5
    y = coords[..., 1] - 0.5
    x0 = jnp.floor(x)
    y0 = jnp.floor(y)
    fx = (x - x0)[..., None]
    fy = (y - y0)[..., None]
    x0 = x0.astype(jnp.int32) % n_x
    y0 = y0.astype(jnp.int32) % n_y
    x1 = (x0 + 1) % n_x
    y1 = (y0 + 1) % n_y
    shell = jnp.arange(maps.shape[0])[:, None, None]

    def at(rows, cols):
        return maps[shell, rows, cols]

    top = at(y0, x0) * (1.0 - fx) + at(y0, x1) * fx
    bottom = at(y1, x0) * (1.0 - fx) + at(y1, x1) * fx
    return top * (1.0 - fy) + bottom * fy


def check_subshells(subshells) -> int:
    """Geometric shells per texture layer: an integer in [1, 16]."""
    if not isinstance(subshells, (int, np.integer)) or isinstance(subshells, bool) or not 1 <= subshells <= 16:
        raise InvalidInput(f"subshells must be an integer in [1, 16], got {subshells!r}")
    return int(subshells)


def render_patch_soft(
    maps: SoftMaps,
    view: PatchView,
    *,
    weights: LightingWeights = LightingWeights(),
    bend: BendCoefficients = THESIS_BEND,
    density: Float[Array, ""] | float | None = None,
    subshells: int = 1,
) -> Float[Array, "h w 3"]:
    """The flat fur patch of ``view`` drawn from ``maps`` exactly as ``render_patch_gl``
    draws a type set (see its docstring and :mod:`furfit.render._patch`):

    skin ``skin_colour · skin_light((0,0,1), L, α₀) · exposure`` (α₀ the bilinear alpha of
    shell 0), then shells l = 0 … S−1 at u = l/S, each ``fur_colour · fur_light(T_pixel, L,
    V, u, density, weights) · variance · exposure`` blended with its bilinear alpha, T_pixel
    = ``hair_tangent(decode_normal(normal), (1,0,0), (0,1,0), bent_hair_direction(T, b, u,
    Wx, Hx))``. ``density`` (eq. 3.4) defaults to ``maps.density``. Returns (H, W, 3) in
    [0, 1] (float compositing, clipped at the end as the GL read-back does).

    With ``maps.colours`` (a coat) the bilinear colour layer takes the variance's place:
    ``fur_colour · fur_light(…) · colour · exposure``. ``subshells`` m (static, beyond the
    thesis): m geometric shells per texture layer, sub-shell k at u = k/(S·m) translated
    by the bend offset at u and reading layer ⌊k/m⌋ — a lying hair's disc is drawn m
    times along its slab, a streak instead of S separate cross-sections; m = 1 is the
    thesis's drawing.
    """
    return _render_patch_soft(maps, view, weights=weights, bend=bend, density=density, subshells=check_subshells(subshells))


@functools.partial(jax.jit, static_argnames=("subshells",))
def _render_patch_soft(maps: SoftMaps, view: PatchView, *, weights, bend, density, subshells: int):
    S = maps.alpha.shape[0]
    drawn = maps.drawn_shells
    density = maps.density if density is None else density
    layers = [maps.alpha[:drawn, ..., None], maps.variance[:drawn, ..., None], maps.normals[:drawn]]
    if maps.colours is not None:
        layers.append(maps.colours[:drawn])
    stack = jnp.concatenate(layers, axis=-1)
    if subshells == 1:
        offsets = view.shell_offsets(S, bend)
        u = jnp.arange(drawn, dtype=stack.dtype) / S
    else:
        offsets = view.shell_offsets(S * subshells, bend)
        u = jnp.arange(drawn * subshells, dtype=stack.dtype) / (S * subshells)
        stack = jnp.repeat(stack, subshells, axis=0)
    coords = view.shell_texel_coordinates(offsets[: len(u)])  # (drawn·m, h, w, 2)
    texels = sample_wrapped(stack, coords)
    alpha, variance = texels[..., 0], texels[..., 1]

    L = normalize(jnp.asarray(view.light_direction))
    V = view.eye_direction()
    T = view.hair_direction()
    b, force = local_bend(jnp.asarray(view.wind), T)
    wind_end, hair_end = bend.end_point(force)
    bent = bent_hair_direction(T[None], b[None], u, wind_end, hair_end)  # (drawn·m, 3)
    tangent_u = jnp.array([1.0, 0.0, 0.0], alpha.dtype)
    tangent_v = jnp.array([0.0, 1.0, 0.0], alpha.dtype)
    T_pixel = hair_tangent(decode_normal(texels[..., 2:5]), tangent_u, tangent_v, bent[:, None, None, :])
    light = fur_light(T_pixel, L, V, u[:, None, None], density, weights)
    if maps.colours is None:
        fur = jnp.asarray(view.fur_colour) * light * (variance * view.exposure)[..., None]
    else:
        fur = jnp.asarray(view.fur_colour) * light * texels[..., 5:8] * view.exposure

    # Shell 0 lies on the skin (u = 0), so its texel coordinates are the skin's.
    skin = jnp.asarray(view.skin_colour) * skin_light(jnp.array([0.0, 0.0, 1.0], alpha.dtype), L, alpha[0], weights) * view.exposure

    return composite(skin, alpha, fur)


def composite(base: Float[Array, "h w 3"], alpha: Float[Array, "shells h w"], fur: Float[Array, "shells h w 3"]) -> Float[Array, "h w 3"]:
    """Layers blended innermost to outermost over ``base`` with SRC_ALPHA,
    ONE_MINUS_SRC_ALPHA in float, then clipped to [0, 1] (the GL read-back)."""

    def over(colour, layer):
        a, rgb = layer
        return a[..., None] * rgb + (1.0 - a[..., None]) * colour, None

    colour, _ = lax.scan(over, base, (alpha, fur))
    return jnp.clip(colour, 0.0, 1.0)


def soft_render_patch(
    key: PRNGKeyArray,
    params: FurParams,
    view: PatchView,
    *,
    settings: GeneratorSettings = GeneratorSettings(),
    weights: LightingWeights = LightingWeights(),
    bend: BendCoefficients = THESIS_BEND,
    mode: str = "soft",
    sigma: float = DEFAULT_SIGMA,
    placement="generator",
    subshells: int = 1,
    coat: Coat | None = None,
) -> Float[Array, "h w 3"]:
    """:func:`soft_shell_maps` then :func:`render_patch_soft`: the soft twin of
    ``render_patch_gl(generate_typeset(key, params, settings=settings), view)``.

    ``placement``: ``"generator"`` (default) runs the discrete generator's collision
    rejection (``place_hairs``) for this key and these parameters first — on concrete
    values only, as it is numpy work on the host (under ``jit``/``vmap`` pass its
    ``attempt`` array, computed outside, instead); an attempt array uses that one;
    ``None`` leaves collisions out (cheaper, biased for dense fur: see
    ``docs/soft-renderer.md``). ``coat`` (default ``settings.coat``) may be traced;
    ``subshells`` as :func:`render_patch_soft`."""
    if isinstance(placement, str):
        if placement != "generator":
            raise InvalidInput(f"placement must be 'generator', an attempt array or None, got {placement!r}")
        if any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves((key, params))):
            raise InvalidInput(
                "placement='generator' needs a concrete key and parameters; under jit or vmap pass "
                "placement=place_hairs(key, params, settings=settings).attempt computed outside (or None)"
            )
        from ..model._generator import place_hairs

        placement = jnp.asarray(place_hairs(key, params, settings=settings).attempt)
    maps = soft_shell_maps(key, params, settings=settings, sigma=sigma, mode=mode, placement=placement, coat=coat)
    return render_patch_soft(maps, view, weights=weights, bend=bend, subshells=subshells)

"""The soft-shell renderer: a differentiable JAX twin of the discrete generator (FurMak,
``furfit.model.generate_typeset``) and of the GL patch renderer (``render_patch_gl``).

Two stages, both pure, ``jit``/``vmap``-able and float32 by default:

1. :func:`soft_shell_maps` turns a key and :class:`~furfit.model.FurParams` into
   :class:`SoftMaps` — float twins of a type set's shell maps. The hairs are the *same draw*
   as the discrete generator's (``sample_hairs`` then ``shellify``, fig. 4.4, table 4.1,
   eq. 3.6); only what cannot be smooth differs:

   * hair ``i`` is active with weight ``sigmoid((count − ½ − i)/w)`` instead of the test
     ``i < ⌊count⌋`` of eq. 4.1 (``count = d·mh·(1 − 0.7t)``), so density reaches the image
     through the one or two hairs at the count boundary;
   * each hair's disc on each shell has an antialiased edge: coverage ``smoothstep((R − ρ)/σ
     + ½)`` of a texel whose centre is ρ texels from the hair's centre (toroidal), R the
     tapered radius — σ → 0 gives the hard disc; per shell its expected area equals the hard
     disc's up to O(σ²);
   * overlapping hairs combine as alpha = 1 − Π(1 − aᵢ) (a scatter-add of log(1 − aᵢ));
   * collision rejection (ch. 4.2.2) has no smooth form. Without ``placement`` every hair
     uses its first attempt, so hairs may overlap (measured in ``docs/soft-renderer.md``);
     with ``placement`` (from the discrete generator, under stop-gradient) each hair uses the
     attempt the discrete generator accepted and dropped hairs are inactive.

   Variance, dominance and normal maps take the values of the texel's *owner*: the hair
   whose disc edge is nearest (inside a disc: that hair) — the generator's "complete"
   1-NN fill, which matters because bilinear sampling mixes edge texels with their
   neighbours. The owner is piecewise constant; values flow through it (dominance through
   the count, normals through curliness), alpha carries the coverage gradients.

   Memory is bounded: each hair splats a K × K window per shell (K = 2⌈R_max + σ⌉ + 2,
   14 for the thesis's 6-texel radius), never a pixels × hairs × shells tensor. Shells above
   the longest possible hair (``settings.length_range``) are empty and are skipped.

   ``mode="straight_through"``: the forward pass uses the hard disc and the hard count test
   (so the maps equal the discrete generator's for the same hairs), the backward pass the
   soft ones.

2. :func:`render_patch_soft` draws :class:`SoftMaps` exactly as ``render_patch_gl`` draws
   a type set (the scene of :mod:`furfit.render._patch`): skin first, then shells innermost
   to outermost blended SRC_ALPHA / ONE_MINUS_SRC_ALPHA in float, bilinear wrapped sampling
   with texel centres at +½, shading only through :mod:`furfit.render._shading`, clipped to
   [0, 1] at the end.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Float, Int, PRNGKeyArray

from .._errors import InvalidInput
from ..model._bend import THESIS_BEND, BendCoefficients, local_bend
from ..model._params import FurParams, GeneratorSettings, dominance, hair_count, sample_hairs, shell_heights, shellify, shellify_tangent
from ._patch import PatchView
from ._shading import LightingWeights, bent_hair_direction, decode_normal, fur_light, hair_tangent, normalize, skin_light

MODES = ("soft", "straight_through")
#: Default edge width σ (texels) of the soft coverage; see docs/soft-renderer.md for its bias.
DEFAULT_SIGMA = 0.5
#: Default width (hairs) of the soft count test.
DEFAULT_COUNT_WIDTH = 1.0
#: Encoded normal of a texel no hair owns: straight along the hair, (0, 0, 1).
_EMPTY_NORMAL = (0.5, 0.5, 1.0)
# Owner keys pack (quantised distance to the disc, hair index) into one int32 for scatter-max.
_INDEX_BITS = 17
_DISTANCE_STEPS = 1024  # per texel
_DISTANCE_LEVELS = 1 << (31 - _INDEX_BITS)


class SoftMaps(eqx.Module):
    """Float twins of a type set's shell and normal maps (``TypeSet``'s layout, /255).

    ``alpha``, ``variance``, ``dominance``: (S, H, W) in [0, 1], row y = texel v;
    ``normals``: (S, H, W, 3), the hair direction encoded (n + 1)/2 (x along u, y along v,
    z along the hair); ``density``: eq. 3.4's d (the type set's ``manifest['density']``);
    ``drawn_shells`` (static): shells ≥ this hold no hair and are not drawn.
    """

    alpha: Float[Array, "shells size size"]
    variance: Float[Array, "shells size size"]
    dominance: Float[Array, "shells size size"]
    normals: Float[Array, "shells size size 3"]
    density: Float[Array, ""]
    drawn_shells: int = eqx.field(static=True)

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
        return cls(
            alpha=maps[..., 2],
            variance=maps[..., 0],
            dominance=maps[..., 1],
            normals=jnp.asarray(normals, jnp.float32) / 255.0,
            density=jnp.asarray(float(manifest["density"]), jnp.float32),
            drawn_shells=shells.shape[0],
        )


def _check_options(sigma, mode: str, count_width) -> None:
    if mode not in MODES:
        raise InvalidInput(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    for name, value in (("sigma", sigma), ("count_width", count_width)):
        if isinstance(value, (int, float)) and not (math.isfinite(value) and value > 0):
            raise InvalidInput(f"{name} must be a positive number, got {value!r}")


def window_size(settings: GeneratorSettings, sigma: float) -> int:
    """K: the side (texels) of the square window a hair splats per shell — it holds every
    texel within R_max + σ of the centre (R_max = max_radius·R(0), eq. 3.6) plus one texel
    of fill margin."""
    root_taper = 1.0 - 1.0 / 5.4  # eq. 3.6 at h = 0, in Python so that K is static under jit
    reach = settings.max_radius * root_taper + 0.5 * float(sigma)
    return 2 * math.ceil(reach) + 2


def drawn_shell_count(settings: GeneratorSettings) -> int:
    """Shells l with l/S ≤ the longest hair (``length_range[1]``): the others are empty."""
    return int(np.sum(np.arange(settings.shells) / settings.shells <= settings.length_range[1]))


def _smoothstep(x):
    x = jnp.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def hair_normals(hairs, heights: Float[Array, "shells"], shells: int) -> Float[Array, "... n shells 3"]:
    """Unit hair direction per hair and shell for the normal maps: the path's shift per
    shell, d(centre)/ds · (1/S) texels (fig. 4.4's derivative), against a shell spacing of
    one texel along z."""
    lean = shellify_tangent(hairs, heights) / shells
    return normalize(jnp.concatenate([lean, jnp.ones_like(lean[..., :1])], axis=-1))


def _select_attempts(hairs, attempt: Int[Array, "n"]):
    """Hairs[attempt[i], i] for each hair i (attempt clipped to ≥ 0)."""
    index = jnp.maximum(attempt, 0)
    return jax.tree.map(lambda a: jnp.take_along_axis(a, index.reshape((1, -1) + (1,) * (a.ndim - 2)), axis=0)[0], hairs)


def _fold(padded, size: int, combine):
    """Wrap the K-texel overhang of a (S, size + K, size + K) map back onto (S, size, size)."""
    k = padded.shape[1] - size
    rows = getattr(padded[:, :size].at[:, :k], combine)(padded[:, size:])
    return getattr(rows[:, :, :size].at[:, :, :k], combine)(rows[:, :, size:])


def soft_shell_maps(
    key: PRNGKeyArray,
    params: FurParams,
    *,
    settings: GeneratorSettings = GeneratorSettings(),
    sigma: float = DEFAULT_SIGMA,
    mode: str = "soft",
    placement: Int[Array, "max_hairs"] | None = None,
    count_width: float = DEFAULT_COUNT_WIDTH,
) -> SoftMaps:
    """Soft shell maps of the fur ``params`` drawn from ``key`` (see the module docstring).

    ``sigma``: edge width of the coverage in texels (static); ``mode``: ``"soft"`` or
    ``"straight_through"`` (static); ``placement``: per hair the attempt the discrete
    generator accepted, or −1 where it dropped the hair (``place_hairs``; treated as a
    constant), ``None`` to use every hair's first attempt; ``count_width``: width in hairs
    of the soft count test. Returns maps of shape (S, size, size).
    """
    _check_options(sigma, mode, count_width)
    S, N, M = settings.shells, settings.size, settings.max_hairs
    drawn = drawn_shell_count(settings)
    K = window_size(settings, sigma)
    half = K // 2

    if placement is None:
        hairs = jax.tree.map(lambda a: a[0], sample_hairs(key, params, settings=settings, attempts=1))
        placed = jnp.ones(M, bool)
    else:
        placement = lax.stop_gradient(jnp.asarray(placement))
        if placement.shape != (M,):
            raise InvalidInput(f"placement must have one attempt index per hair ({M},), got {placement.shape}")
        hairs = _select_attempts(sample_hairs(key, params, settings=settings, attempts=settings.retries + 1), placement)
        placed = placement >= 0

    heights = shell_heights(S)[:drawn]
    centre, radius = shellify(hairs, heights)  # (M, drawn, 2), (M, drawn)
    normal = hair_normals(hairs, heights, S)  # (M, drawn, 3)

    count = hair_count(params, M)
    index = jnp.arange(M, dtype=radius.dtype)
    soft_active = jax.nn.sigmoid((count - 0.5 - index) / count_width)
    hard_active = (index < jnp.floor(count)).astype(radius.dtype)
    active = soft_active if mode == "soft" else soft_active + lax.stop_gradient(hard_active - soft_active)
    active = active * placed

    # Window texel j (per axis) spans [j, j+1); the window starts so that it holds every
    # texel centre within half - 1 texels of the hair's centre.
    start = jnp.floor(lax.stop_gradient(centre) - 0.5).astype(jnp.int32) - (half - 1)  # (M, drawn, 2)
    steps = jnp.arange(K)
    dx = (start[..., 0, None] + steps + 0.5) - centre[..., 0, None]  # (M, drawn, K) along x
    dy = (start[..., 1, None] + steps + 0.5) - centre[..., 1, None]
    rho = jnp.sqrt(dx[..., None, :] ** 2 + dy[..., :, None] ** 2 + 1e-12)  # (M, drawn, K_y, K_x)
    R = radius[..., None, None]
    exists = R > 0
    soft_cover = jnp.where(exists, _smoothstep((R - rho) / sigma + 0.5), 0.0)
    if mode == "soft":
        cover = soft_cover
    else:
        hard_cover = (exists & (rho <= R)).astype(rho.dtype)
        cover = soft_cover + lax.stop_gradient(hard_cover - soft_cover)
    opacity = active[:, None, None, None] * cover
    log_clear = jnp.log1p(-opacity * (1.0 - 1e-6))

    shell_index = jnp.broadcast_to(jnp.arange(drawn, dtype=jnp.int32), (M, drawn))
    scatter_at = jnp.stack([shell_index, start[..., 1] % N, start[..., 0] % N], axis=-1).reshape(-1, 3)
    numbers = lax.ScatterDimensionNumbers(update_window_dims=(1, 2), inserted_window_dims=(0,), scatter_dims_to_operand_dims=(0, 1, 2))
    padded = lax.scatter_add(jnp.zeros((drawn, N + K, N + K), rho.dtype), scatter_at, log_clear.reshape(-1, K, K), numbers)
    alpha = 1.0 - jnp.exp(_fold(padded, N, "add"))

    # Owner: nearest disc edge (0 inside), ties to the later hair; only hairs that exist.
    gap = lax.stop_gradient(jnp.clip(rho - R, 0.0, (_DISTANCE_LEVELS - 1) / _DISTANCE_STEPS))
    closeness = (_DISTANCE_LEVELS - 1) - jnp.round(gap * _DISTANCE_STEPS).astype(jnp.int32)
    owner_key = (closeness << _INDEX_BITS) | jnp.arange(M, dtype=jnp.int32)[:, None, None, None]
    owns = exists & (lax.stop_gradient(active)[:, None, None, None] > 0.01)
    owner_key = jnp.where(owns, owner_key, -1)
    padded_key = lax.scatter_max(jnp.full((drawn, N + K, N + K), -1, jnp.int32), scatter_at, owner_key.reshape(-1, K, K), numbers)
    owner_key = _fold(padded_key, N, "max")
    owned = owner_key >= 0
    owner = jnp.where(owned, owner_key & ((1 << _INDEX_BITS) - 1), 0)  # (drawn, N, N)

    hair_dominance = dominance(count, M, settings.dominance_range).astype(radius.dtype)
    shell_of = jnp.arange(drawn)[:, None, None]
    variance = jnp.where(owned, hairs.variance[owner], 0.0)
    dominance_map = jnp.where(owned, hair_dominance[owner], 0.0)
    encoded = 0.5 * (normal[owner, shell_of] + 1.0)
    normals = jnp.where(owned[..., None], encoded, jnp.asarray(_EMPTY_NORMAL, encoded.dtype))

    empty = S - drawn

    def pad(a, fill=0.0):
        return jnp.concatenate([a, jnp.broadcast_to(jnp.asarray(fill, a.dtype), (empty,) + a.shape[1:])], axis=0)

    return SoftMaps(
        alpha=pad(alpha),
        variance=pad(variance),
        dominance=pad(dominance_map),
        normals=pad(normals, jnp.asarray(_EMPTY_NORMAL, normals.dtype)),
        density=jnp.asarray(params.density, radius.dtype),
        drawn_shells=drawn,
    )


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


def render_patch_soft(
    maps: SoftMaps,
    view: PatchView,
    *,
    weights: LightingWeights = LightingWeights(),
    bend: BendCoefficients = THESIS_BEND,
    density: Float[Array, ""] | float | None = None,
) -> Float[Array, "h w 3"]:
    """The flat fur patch of ``view`` drawn from ``maps`` exactly as ``render_patch_gl``
    draws a type set (see its docstring and :mod:`furfit.render._patch`):

    skin ``skin_colour · skin_light((0,0,1), L, α₀) · exposure`` (α₀ the bilinear alpha of
    shell 0), then shells l = 0 … S−1 at u = l/S, each ``fur_colour · fur_light(T_pixel, L,
    V, u, density, weights) · variance · exposure`` blended with its bilinear alpha, T_pixel
    = ``hair_tangent(decode_normal(normal), (1,0,0), (0,1,0), bent_hair_direction(T, b, u,
    Wx, Hx))``. ``density`` (eq. 3.4) defaults to ``maps.density``. Returns (H, W, 3) in
    [0, 1] (float compositing, clipped at the end as the GL read-back does).
    """
    S = maps.alpha.shape[0]
    drawn = maps.drawn_shells
    density = maps.density if density is None else density
    offsets = view.shell_offsets(S, bend)
    coords = view.shell_texel_coordinates(offsets[:drawn])  # (drawn, h, w, 2)
    stack = jnp.concatenate([maps.alpha[:drawn, ..., None], maps.variance[:drawn, ..., None], maps.normals[:drawn]], axis=-1)
    texels = sample_wrapped(stack, coords)
    alpha, variance = texels[..., 0], texels[..., 1]

    L = normalize(jnp.asarray(view.light_direction))
    V = view.eye_direction()
    T = view.hair_direction()
    b, force = local_bend(jnp.asarray(view.wind), T)
    wind_end, hair_end = bend.end_point(force)
    u = jnp.arange(drawn, dtype=alpha.dtype) / S
    bent = bent_hair_direction(T[None], b[None], u, wind_end, hair_end)  # (drawn, 3)
    tangent_u = jnp.array([1.0, 0.0, 0.0], alpha.dtype)
    tangent_v = jnp.array([0.0, 1.0, 0.0], alpha.dtype)
    T_pixel = hair_tangent(decode_normal(texels[..., 2:5]), tangent_u, tangent_v, bent[:, None, None, :])
    light = fur_light(T_pixel, L, V, u[:, None, None], density, weights)
    fur = jnp.asarray(view.fur_colour) * light * (variance * view.exposure)[..., None]

    # Shell 0 lies on the skin (u = 0), so its texel coordinates are the skin's.
    skin = jnp.asarray(view.skin_colour) * skin_light(jnp.array([0.0, 0.0, 1.0], alpha.dtype), L, alpha[0], weights) * view.exposure

    def over(colour, layer):
        a, rgb = layer
        return a[..., None] * rgb + (1.0 - a[..., None]) * colour, None

    colour, _ = lax.scan(over, skin, (alpha, fur))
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
    placement: Int[Array, "max_hairs"] | None = None,
) -> Float[Array, "h w 3"]:
    """:func:`soft_shell_maps` then :func:`render_patch_soft`: the soft twin of
    ``render_patch_gl(generate_typeset(key, params, settings=settings), view)``."""
    maps = soft_shell_maps(key, params, settings=settings, sigma=sigma, mode=mode, placement=placement)
    return render_patch_soft(maps, view, weights=weights, bend=bend)

"""The thesis's shading equations: the single definition used by the JAX soft renderer
and mirrored line for line by ``glsl/shading.glsl`` (the GL shaders include that file).

All functions are pure, broadcast over leading axes (vectors on the last axis, length 3),
and take unit vectors: ``T`` hair direction, ``L`` to the light, ``V`` to the eye.
Equation numbers refer to docs/equations.md.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

Vec = Float[Array, "... 3"]
Scalar = Float[Array, "..."]


class LightingWeights(eqx.Module):
    """The "lighting weights" the fitter can fit, defaulting to the appendix listing:
    c = ambient + (0.35·D + 0.20·Lambert + 0.25·S^50)·lightColour·Shadow, with the
    object-over-fur shadow offsets 0.5 (shells) and 0.6 (fins) of eq. 5.1.

    ``pore_darkening`` (not in the thesis's equations) darkens the skin under the lowest
    shell's hairs (ch. 5.2.3). ``occlusion`` (beyond the thesis, default 0 = none) darkens
    the fur from tip to root, see :func:`root_occlusion`.
    """

    ambient: Float[Array, ""] | float = 0.2
    diffuse: Float[Array, ""] | float = 0.35  # Kajiya–Kay, eq. 2.2
    lambert: Float[Array, ""] | float = 0.20  # the listing's "ddiffuse"
    specular: Float[Array, ""] | float = 0.25  # Kajiya–Kay, eq. 2.4
    exponent: Float[Array, ""] | float = 50.0
    shell_shadow_offset: Float[Array, ""] | float = 0.5  # eq. 5.1, shells
    fin_shadow_offset: Float[Array, ""] | float = 0.6  # eq. 5.1, fins
    pore_darkening: Float[Array, ""] | float = 0.5
    occlusion: Float[Array, ""] | float = 0.0  # root-to-tip occlusion, root_occlusion


#: The weights given in fig. 5.9 of the text (the listing's are the defaults).
FIG_5_9_WEIGHTS = LightingWeights(diffuse=0.35, lambert=0.15, specular=0.30)


def _dot(a: Vec, b: Vec) -> Scalar:
    return jnp.sum(a * b, axis=-1)


def normalize(v: Vec, eps: float = 1e-12) -> Vec:
    """``v / |v|``, safe (and with a finite gradient) at zero."""
    return v / jnp.sqrt(jnp.maximum(_dot(v, v), eps))[..., None]


def project_to_normal_plane(L: Vec, T: Vec) -> Vec:
    """Eq. 2.1: N = L − (T·L) T, the light vector in the hair's normal plane."""
    return L - _dot(T, L)[..., None] * T


def kajiya_diffuse(T: Vec, L: Vec) -> Scalar:
    """Eq. 2.2: D = (L − (T·L)T)·L = 1 − (T·L)², clamped at 0."""
    return jnp.maximum(_dot(project_to_normal_plane(L, T), L), 0.0)


def half_vector(L: Vec, V: Vec) -> Vec:
    """Eq. 2.3: H = (L + V)/|L + V|."""
    return normalize(L + V)


def kajiya_specular(T: Vec, H: Vec, exponent: Scalar) -> Scalar:
    """Eq. 2.4 as the listing computes it: S = max((H − (T·H)T)·H, 0)^n = (1 − (T·H)²)^n."""
    base = jnp.maximum(_dot(project_to_normal_plane(H, T), H), 0.0)
    # base**n has an infinite gradient in n at base = 0; exp/log with a floor keeps it finite.
    return jnp.exp(exponent * jnp.log(jnp.maximum(base, 1e-30))) * (base > 0)


def lambert(T: Vec, L: Vec) -> Scalar:
    """The author's added Lambert term ("ddiffuse"): max(T·L, 0)."""
    return jnp.maximum(_dot(T, L), 0.0)


def light_factor(T: Vec, L: Vec) -> Scalar:
    """Eq. 3.3 (listing form): F = 1 − max(T·L, 0)."""
    return 1.0 - jnp.maximum(_dot(T, L), 0.0)


def fur_over_fur_shadow(height: Scalar, density: Scalar, F: Scalar, *, fin: bool = False) -> Scalar:
    """Eq. 3.4: S = ((4h/d) − 3F)/F at height ``h`` ∈ [0, 1] for fur density ``d``,
    clamped to [1 − d, 1] on shells and [0, 1] on fins (listing). F = 0 (light along the
    hair) means no shadow, S = 1."""
    lit = F > 1e-6
    safe_F = jnp.where(lit, F, 1.0)
    raw = jnp.where(lit, (4.0 * height / jnp.maximum(density, 1e-6) - 3.0 * safe_F) / safe_F, 1.0)
    low = 0.0 if fin else 1.0 - density
    return jnp.clip(raw, low, 1.0)


def banks_shadow(height: Scalar, minimum: Scalar) -> Scalar:
    """Eq. 2.5, Banks self-shadowing (the thesis's starting point for eq. 3.4):
    S = (Dcur/Dmax)(1 − Smin) + Smin, light growing linearly from ``minimum`` (Smin) at the
    root to 1 at the tip; Dcur/Dmax is the layer fraction ``height`` ∈ [0, 1]."""
    return height * (1.0 - minimum) + minimum


def object_over_fur_shadow(T: Vec, L: Vec, offset: Scalar) -> Scalar:
    """Eq. 5.1 (listing form): saturate(L·T + offset); offset 0.5 on shells, 0.6 on fins."""
    return jnp.clip(_dot(L, T) + offset, 0.0, 1.0)


def root_occlusion(height: Scalar, strength: Scalar) -> Scalar:
    """Root-to-tip occlusion (beyond the thesis; shell renderers' ambient occlusion of the
    coat, e.g. lerp(1 − occ, 1, layer)): 1 − strength·(1 − h) at layer fraction ``h`` ∈
    [0, 1] — the light reaching a hair at the root is cut by ``strength``, at the top of
    the stack not at all; strength 0 is exactly 1 (the thesis)."""
    return 1.0 - strength * (1.0 - jnp.clip(height, 0.0, 1.0))


def fur_light(
    T: Vec,
    L: Vec,
    V: Vec,
    height: Scalar,
    density: Scalar,
    weights: LightingWeights = LightingWeights(),
    light_colour: Vec = jnp.ones(3),
    *,
    fin: bool = False,
    banks: bool = False,
) -> Vec:
    """The listing's light of a fur fragment (RGB, before the colour map and variance):
    ambient + (w_d·D + w_l·Lambert + w_s·S)·lightColour·min(eq. 3.4, eq. 5.1), all times
    :func:`root_occlusion` (1 with the default ``occlusion`` 0). With ``banks`` the
    fur-over-fur term is eq. 2.5 with Smin = 1 − density (eq. 3.4's floor on shells) instead
    of eq. 3.4 (GLSL: ``#define BANKS_SHADOW``)."""
    D = kajiya_diffuse(T, L)
    S = kajiya_specular(T, half_vector(L, V), weights.exponent)
    shadow = jnp.minimum(
        banks_shadow(height, 1.0 - density) if banks else fur_over_fur_shadow(height, density, light_factor(T, L), fin=fin),
        object_over_fur_shadow(T, L, weights.fin_shadow_offset if fin else weights.shell_shadow_offset),
    )
    direct = weights.diffuse * D + weights.lambert * lambert(T, L) + weights.specular * S
    lit = weights.ambient + (direct * shadow)[..., None] * light_colour
    return lit * root_occlusion(height, weights.occlusion)[..., None]


def skin_light(N: Vec, L: Vec, root_alpha: Scalar, weights: LightingWeights = LightingWeights(), light_colour: Vec = jnp.ones(3)) -> Vec:
    """Light on the bald skin (RGB): ambient plus the sum of the direct weights times
    max(N·L, 0), darkened by ``pore_darkening`` under the lowest shell's hairs."""
    direct = (weights.diffuse + weights.lambert + weights.specular) * jnp.maximum(_dot(N, L), 0.0)
    pores = 1.0 - weights.pore_darkening * jnp.asarray(root_alpha)  # also for a Python float
    return (weights.ambient + direct[..., None] * light_colour) * pores[..., None]


def existence_threshold(existence: Scalar, dominance: Scalar) -> Scalar:
    """Eq. 3.5 (listing form): exist = max(2 − 2(1 − e)/d, 0); a shell texel at layer
    fraction ``u`` is drawn when u ≤ exist (e = 1: full existence)."""
    return jnp.maximum(2.0 - 2.0 * (1.0 - existence) / jnp.maximum(dominance, 1e-6), 0.0)


def hair_tangent(normal_map: Vec, tangent_u: Vec, tangent_v: Vec, hair_direction: Vec) -> Vec:
    """Per-pixel hair direction from a normal-map texel decoded to [-1, 1]³, whose x and y
    are the hair's lean along the fur texture's u and v and z along the hair direction."""
    return normalize(
        normal_map[..., 0:1] * tangent_u + normal_map[..., 1:2] * tangent_v + normal_map[..., 2:3] * hair_direction
    )


def bent_hair_direction(hair_direction: Vec, bend: Vec, u: Scalar, wind_factor: Scalar, hair_factor: Scalar) -> Vec:
    """Direction of a hair bent by eq. 3.16 at layer fraction ``u``: the derivative of
    T·hf(u) + b·wf(u) with hf = Hx·u² + u(1 − u), wf = Wx·u²."""
    u = jnp.asarray(u)  # also for a Python float
    dhf = 2.0 * hair_factor * u + 1.0 - 2.0 * u
    dwf = 2.0 * wind_factor * u
    return normalize(hair_direction * dhf[..., None] + bend * dwf[..., None])


def decode_normal(texel: Float[Array, "... 3"]) -> Vec:
    """The listing's ``expand``: a normal-map texel in [0, 1]³ to a unit vector."""
    return normalize((texel - 0.5) * 2.0)

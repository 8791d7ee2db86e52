"""Fur parameters, generator settings, presets and the per-hair draw shared by the
discrete generator and the soft (differentiable) generator.

Equation numbers refer to docs/equations.md (the thesis restated): eq. 4.1 (hair count),
eq. 3.6 (taper), table 4.1 (per-hair values) and fig. 4.4 (``shellify``).
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from .._errors import InvalidInput, check_range


class FurParams(eqx.Module):
    """The three numbers FurMak turns into a type set (thesis ch. 4.2.2), each in [0, 1].

    Fields are (possibly traced) scalars so that gradients can flow through them; concrete
    values are range-checked on construction.
    """

    density: Float[Array, ""] | float
    thickness: Float[Array, ""] | float
    curliness: Float[Array, ""] | float

    NAMES: ClassVar[tuple[str, ...]] = ("density", "thickness", "curliness")

    def __check_init__(self):
        for name in self.NAMES:
            value = getattr(self, name)
            if isinstance(value, jax.core.Tracer):
                continue
            check_range(name, np.asarray(value).item() if np.ndim(value) == 0 else value, 0.0, 1.0)

    def as_dict(self) -> dict[str, float]:
        return {name: float(getattr(self, name)) for name in self.NAMES}


#: The thesis's fits of real fur (ch. 6.2.1), given there as (thickness, density, curliness).
PRESETS: dict[str, FurParams] = {
    "rabbit": FurParams(density=0.75, thickness=0.45, curliness=0.4),
    "border-collie": FurParams(density=1.0, thickness=0.45, curliness=1.0),
    "chinchilla": FurParams(density=1.0, thickness=0.3, curliness=0.1),
    "synthetic": FurParams(density=1.0, thickness=0.8, curliness=0.45),
    "forearm": FurParams(density=0.15, thickness=0.28, curliness=0.8),
}


def preset(name: str) -> FurParams:
    """The preset called ``name`` (one of :data:`PRESETS`)."""
    try:
        return PRESETS[name]
    except KeyError:
        raise InvalidInput(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}") from None


@dataclasses.dataclass(frozen=True)
class GeneratorSettings:
    """Static settings of the type-set generator, defaulting to the thesis's (ch. 4.2,
    table 4.1). Hashable, so it can be a static argument of jitted functions.

    Lengths are fractions of the shell stack; radii, magnitudes and positions are texels.
    """

    shells: int = 16
    size: int = 256  # shell maps are size x size texels
    fin_height: int = 64  # the fin map is size wide x fin_height high
    max_hairs: int = 1500  # mh in eq. 4.1
    max_radius: float = 6.0  # texels; breadth = thickness * max_radius
    length_range: tuple[float, float] = (0.0, 0.5)
    variance_range: tuple[float, float] = (0.0, 0.8)
    dominance_range: tuple[float, float] = (0.2, 1.0)  # ramps over generation order
    phase1_range: tuple[float, float] = (4.0, 7.141)  # radians
    phase2_range: tuple[float, float] = (2.0, 5.141)  # radians
    retries: int = 100  # re-draws of a colliding hair before it is dropped
    fin_strip: float = 0.06  # central share of x whose hairs make the fin map
    fill: bool = True  # the "complete" texturing: 1-NN fill of variance and dominance
    thin_hairs: bool = False  # keep sub-texel coverage below thickness 0.3 (beyond the thesis)
    clumping: float = 0.0  # 0 = independent hairs (thesis); 1 = hairs follow guide paths
    clump_guides: int = 12  # number of guide paths when clumping > 0
    stack_height: float = 40.0  # texels; the shell-stack height the normal maps assume (PatchView.fur_length's default)

    def __post_init__(self):
        def need(condition: bool, message: str):
            if not condition:
                raise InvalidInput(message)

        need(isinstance(self.shells, int) and self.shells >= 2, f"shells must be an integer >= 2, got {self.shells!r}")
        need(
            isinstance(self.size, int) and self.size >= 16 and self.size & (self.size - 1) == 0,
            f"size must be a power of two >= 16, got {self.size!r}",
        )
        need(isinstance(self.fin_height, int) and self.fin_height >= 2, f"fin_height must be an integer >= 2, got {self.fin_height!r}")
        need(isinstance(self.max_hairs, int) and 1 <= self.max_hairs <= 100_000, f"max_hairs must be an integer in [1, 100000], got {self.max_hairs!r}")
        need(0.0 < self.max_radius <= self.size / 4, f"max_radius must be in (0, size/4], got {self.max_radius!r}")
        need(isinstance(self.retries, int) and 0 <= self.retries <= 1000, f"retries must be an integer in [0, 1000], got {self.retries!r}")
        need(0.0 < self.fin_strip <= 1.0, f"fin_strip must be in (0, 1], got {self.fin_strip!r}")
        need(0.0 <= self.clumping <= 1.0, f"clumping must be in [0, 1], got {self.clumping!r}")
        need(isinstance(self.clump_guides, int) and self.clump_guides >= 1, f"clump_guides must be an integer >= 1, got {self.clump_guides!r}")
        need(0.0 < self.stack_height <= 1e4, f"stack_height must be in (0, 10000] texels, got {self.stack_height!r}")


def hair_count(params: FurParams, max_hairs: int = 1500) -> Float[Array, ""]:
    """Eq. 4.1: hairCount = d · mh · (1 − 0.7 t), as a real number (the discrete
    generator takes its floor)."""
    return params.density * max_hairs * (1.0 - 0.7 * params.thickness)


def taper(h: Float[Array, "..."]) -> Float[Array, "..."]:
    """Eq. 3.6: relative hair radius R(h) = 1 − 1/(5.4 − 4h) at height h ∈ [0, 1] along
    the hair (0.815 at the root, 0.286 at the tip); zero above the tip (h > 1)."""
    h = jnp.asarray(h)
    inside = h <= 1.0
    safe_h = jnp.where(inside, h, 0.0)
    return jnp.where(inside, 1.0 - 1.0 / (5.4 - 4.0 * safe_h), 0.0)


class Hairs(eqx.Module):
    """Per-hair values of table 4.1 for ``n`` hairs (leading axes ``...``).

    Units: ``root`` and magnitudes in texels, ``radius`` in texels (before taper),
    ``length`` as a fraction of the shell stack, phases in radians per unit stack height.
    """

    root: Float[Array, "... n 2"]
    length: Float[Array, "... n"]
    radius: Float[Array, "... n"]
    variance: Float[Array, "... n"]
    phase1: Float[Array, "... n 2"]
    phase2: Float[Array, "... n 2"]
    magnitude1: Float[Array, "... n 2"]
    magnitude2: Float[Array, "... n 2"]


def _uniform(key, shape, bounds):
    low, high = bounds
    return low + (high - low) * jax.random.uniform(key, shape)


def sample_hairs(key: PRNGKeyArray, params: FurParams, *, settings: GeneratorSettings = GeneratorSettings(), attempts: int = 1) -> Hairs:
    """Draw ``attempts`` candidate sets of ``settings.max_hairs`` hairs (table 4.1).

    Candidate ``[j, i]`` is attempt ``j`` of hair ``i``: the discrete generator tries
    attempts in order until one does not collide; the soft generator uses attempt 0.
    All randomness is drawn from ``key`` independently of ``params`` and then scaled by
    them (reparameterisation), so the result is differentiable in thickness and
    curliness and the same ``key`` gives the same hairs in both generators.

    With ``settings.clumping = k > 0`` (beyond the thesis, its proposed extension for
    synthetic and matted fur, ch. 6.2.2) ``settings.clump_guides`` guide hairs are drawn
    from ``fold_in(key, 1)``; every hair's root is pulled towards its nearest guide's
    root (toroidal offset scaled by 1 − k/2) and its phases and magnitudes are blended
    towards the guide's ((1 − k)·own + k·guide), so the hairs of a clump curl together.
    ``clumping = 0`` leaves the draw exactly as above.
    """
    hairs = _draw(key, params, settings, (attempts, settings.max_hairs))
    if settings.clumping > 0.0:
        hairs = _clump(jax.random.fold_in(key, 1), params, hairs, settings)
    return hairs


def _draw(key: PRNGKeyArray, params: FurParams, settings: GeneratorSettings, shape: tuple[int, ...]) -> Hairs:
    """Table 4.1's independent draw of hairs of the given leading ``shape``."""
    keys = jax.random.split(key, 8)
    radius = params.thickness * settings.max_radius * jnp.ones(shape)
    curl = params.curliness * radius
    sign1 = jnp.where(jax.random.bernoulli(keys[6], 0.5, shape + (2,)), 1.0, -1.0)
    sign2 = jnp.where(jax.random.bernoulli(keys[7], 0.5, shape + (2,)), 1.0, -1.0)
    hairs = Hairs(
        root=settings.size * jax.random.uniform(keys[0], shape + (2,)),
        length=_uniform(keys[1], shape, settings.length_range),
        radius=radius,
        variance=_uniform(keys[2], shape, settings.variance_range),
        phase1=_uniform(keys[3], shape + (2,), settings.phase1_range),
        phase2=_uniform(keys[4], shape + (2,), settings.phase2_range),
        # Table 4.1: magnitude 1 = ±U[0,1]·c·r, magnitude 2 = ±(c·r − U[0,1]).
        magnitude1=sign1 * jax.random.uniform(jax.random.fold_in(keys[5], 1), shape + (2,)) * curl[..., None],
        magnitude2=sign2 * (curl[..., None] - jax.random.uniform(jax.random.fold_in(keys[5], 2), shape + (2,))),
    )
    return hairs


def _clump(key: PRNGKeyArray, params: FurParams, hairs: Hairs, settings: GeneratorSettings) -> Hairs:
    """Gather ``hairs`` around guide paths (see :func:`sample_hairs`)."""
    guides = _draw(key, params, settings, (settings.clump_guides,))
    k, size = settings.clumping, settings.size
    offset = hairs.root[..., None, :] - guides.root  # (..., n, guides, 2)
    offset = offset - size * jnp.round(offset / size)  # toroidal: the nearest image
    nearest = jnp.argmin(jnp.sum(offset**2, axis=-1), axis=-1)  # (..., n)
    own_offset = jnp.take_along_axis(offset, nearest[..., None, None], axis=-2)[..., 0, :]

    def blend(own, guide):
        return (1.0 - k) * own + k * guide[nearest]

    return eqx.tree_at(
        lambda h: (h.root, h.phase1, h.phase2, h.magnitude1, h.magnitude2),
        hairs,
        (
            jnp.mod(guides.root[nearest] + (1.0 - 0.5 * k) * own_offset, size),
            blend(hairs.phase1, guides.phase1),
            blend(hairs.phase2, guides.phase2),
            blend(hairs.magnitude1, guides.magnitude1),
            blend(hairs.magnitude2, guides.magnitude2),
        ),
    )


def dominance(count: Float[Array, ""] | float, n: int, bounds: tuple[float, float] = (0.2, 1.0)) -> Float[Array, "n"]:
    """Table 4.1: dominance ramps from 0.2 for the first hair to 1.0 for the last of
    ``count`` hairs, by generation index (hairs past ``count`` continue the ramp)."""
    low, high = bounds
    index = jnp.arange(n, dtype=jnp.float32)
    return low + (high - low) * index / jnp.maximum(jnp.asarray(count, jnp.float32) - 1.0, 1.0)


def shell_heights(shells: int) -> Float[Array, "shells"]:
    """Height s_l = l / L of shell l as a fraction of the stack (fig. 4.4); shell 0 lies
    on the skin."""
    return jnp.arange(shells, dtype=jnp.float32) / shells


def shellify(hairs: Hairs, heights: Float[Array, "shells"]) -> tuple[Float[Array, "... n shells 2"], Float[Array, "... n shells"]]:
    """Fig. 4.4: each hair's centre (texels, not yet wrapped) and radius (texels, tapered
    by eq. 3.6, zero above the hair's length) at each height in ``heights``.

    The thesis truncates centres and radii to integers; that is left to the rasteriser.
    """
    s = heights[:, None]  # (shells, 1) broadcast against the xy axis
    phase1 = hairs.phase1[..., None, :]
    phase2 = hairs.phase2[..., None, :]
    centre = hairs.root[..., None, :] + hairs.magnitude1[..., None, :] * jnp.sin(phase1 * s) + hairs.magnitude2[..., None, :] * jnp.sin(phase2 * s)
    length = hairs.length[..., None]
    relative_height = heights / jnp.maximum(length, 1e-6)
    radius = hairs.radius[..., None] * taper(jnp.where(heights <= length, relative_height, 2.0))
    return centre, radius


def shellify_tangent(hairs: Hairs, heights: Float[Array, "shells"]) -> Float[Array, "... n shells 2"]:
    """The xy derivative of the path of fig. 4.4 with respect to stack height s, in texels
    per unit stack height (the hair's lean, used for the normal maps)."""
    s = heights[:, None]
    return (
        hairs.magnitude1[..., None, :] * hairs.phase1[..., None, :] * jnp.cos(hairs.phase1[..., None, :] * s)
        + hairs.magnitude2[..., None, :] * hairs.phase2[..., None, :] * jnp.cos(hairs.phase2[..., None, :] * s)
    )

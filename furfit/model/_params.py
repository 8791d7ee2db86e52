"""Fur parameters, generator settings, presets and the per-hair draw shared by the
discrete generator and the soft (differentiable) generator.

Equation numbers refer to docs/equations.md (the thesis restated): eq. 4.1 (hair count),
eq. 3.6 (taper), table 4.1 (per-hair values) and fig. 4.4 (``shellify``). :class:`Coat`
(beyond the thesis) adds lengths over the whole stack, an undercoat and per-hair colour;
without it every draw is the thesis's, bit for bit.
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


class Coat(eqx.Module):
    """A coat beyond the thesis (``GeneratorSettings(coat=Coat(...))``); the thesis's draw
    is the special case ``coat=None``. Fields are (possibly traced) scalars or RGB triples,
    so that the soft twin differentiates through every one; concrete values are
    range-checked on construction (one-line errors naming the field).

    * **Lengths over the whole stack** (fractions of it): each guard hair's length is
      ``length_mean + length_spread·(2U − 1)``, U table 4.1's uniform length draw (the
      thesis's U[0, 0.5] is mean 0.25, spread 0.25); ``length_mean + length_spread ≤ 1``.
    * **Undercoat**: a second population of up to ``undercoat_hairs`` (static) hairs, the
      first ``undercoat_density · undercoat_hairs`` of them drawn, each
      ``undercoat_length · (½ + ½U)`` long (≤ half the stack), of radius
      ``undercoat_thickness · max_radius`` (before eq. 3.6's taper), curled like the guard
      hairs; beneath the guard hairs (a guard hair owns every texel it covers) and without
      collision rejection.
    * **Per-hair colour** at relative height r along the hair (0 root, 1 tip): the
      gradient ``root_colour → tip_colour``, a band (agouti) of ``band_colour`` centred at
      ``band_position`` with full width ``band_width`` (profile max(0, 1 − (2(r − p)/w)²);
      width 0: no band), times the hair's brightness ``1 − brightness_spread·U``; undercoat
      hairs take the root colour times their brightness. Stored in the type set's colour
      layers, read by both renderers in place of the variance multiplier.
    * **No bare skin**: shell 0's alpha is ``1 − (1 − α)(1 − skin_cover)``, so where the
      coat is dense (``skin_cover`` 1) the bottom layer is opaque: under a hair its
      colour, between hairs the root colour at the mean brightness (:func:`bottom_colour`).
    * **Locks**: ``clumping`` > 0 gathers the guard hairs into locks around
      ``clump_guides`` guide hairs (0: the settings' count), the thesis's proposed
      clumping (ch. 6.2.2, :func:`sample_hairs`); it becomes the settings' ``clumping``
      (and ``clump_guides``), so every part that draws the coat draws the locks. Traced
      in a coat that names its guides, it is the blend weight k of the soft twin's draw. 0 (the default) leaves the
      settings' own clumping, and writes no key: earlier coats keep their bytes.
    """

    length_mean: Float[Array, ""] | float = 0.25
    length_spread: Float[Array, ""] | float = 0.25
    undercoat_density: Float[Array, ""] | float = 0.0
    undercoat_length: Float[Array, ""] | float = 0.25
    undercoat_thickness: Float[Array, ""] | float = 0.25
    root_colour: Float[Array, "3"] | tuple[float, float, float] = (0.35, 0.25, 0.20)
    tip_colour: Float[Array, "3"] | tuple[float, float, float] = (0.85, 0.70, 0.55)
    band_colour: Float[Array, "3"] | tuple[float, float, float] = (0.95, 0.85, 0.60)
    band_position: Float[Array, ""] | float = 0.75
    band_width: Float[Array, ""] | float = 0.0
    brightness_spread: Float[Array, ""] | float = 0.0
    skin_cover: Float[Array, ""] | float = 1.0
    undercoat_hairs: int = eqx.field(static=True, default=0)
    guard_hairs: int = eqx.field(static=True, default=0)
    clumping: Float[Array, ""] | float = 0.0
    clump_guides: int = eqx.field(static=True, default=0)

    SCALARS: ClassVar[tuple[str, ...]] = (
        "length_mean", "length_spread", "undercoat_density", "undercoat_length", "undercoat_thickness",
        "band_position", "band_width", "brightness_spread", "skin_cover",
    )  # fmt: skip
    COLOURS: ClassVar[tuple[str, ...]] = ("root_colour", "tip_colour", "band_colour")
    #: Closed ranges of the scalars (``length_mean`` must also be > 0).
    RANGES: ClassVar[dict[str, tuple[float, float]]] = {
        "length_mean": (0.0, 1.0), "length_spread": (0.0, 1.0), "undercoat_density": (0.0, 1.0),
        "undercoat_length": (0.0, 0.5), "undercoat_thickness": (0.0, 1.0), "band_position": (0.0, 1.0),
        "band_width": (0.0, 1.0), "brightness_spread": (0.0, 1.0), "skin_cover": (0.0, 1.0),
    }  # fmt: skip

    def __check_init__(self):
        if not isinstance(self.undercoat_hairs, int) or isinstance(self.undercoat_hairs, bool) or not 0 <= self.undercoat_hairs <= 100_000:
            raise InvalidInput(f"undercoat_hairs must be an integer in [0, 100000], got {self.undercoat_hairs!r}")
        if not isinstance(self.guard_hairs, int) or isinstance(self.guard_hairs, bool) or not 0 <= self.guard_hairs <= 100_000:
            raise InvalidInput(f"guard_hairs must be an integer in [0, 100000] (0: the settings' max_hairs), got {self.guard_hairs!r}")
        if not isinstance(self.clump_guides, int) or isinstance(self.clump_guides, bool) or not 0 <= self.clump_guides <= 100_000:
            raise InvalidInput(f"clump_guides must be an integer in [0, 100000] (0: the settings' clump_guides), got {self.clump_guides!r}")
        if not isinstance(self.clumping, jax.core.Tracer):
            if np.ndim(self.clumping) != 0:
                raise InvalidInput(f"clumping must be a number, got shape {np.shape(self.clumping)}")
            check_range("clumping", float(self.clumping), 0.0, 1.0)
        concrete = {}
        for name in self.SCALARS:
            value = getattr(self, name)
            if isinstance(value, jax.core.Tracer):
                continue
            if np.ndim(value) != 0:
                raise InvalidInput(f"{name} must be a number, got shape {np.shape(value)}")
            low, high = self.RANGES[name]
            concrete[name] = check_range(name, float(value), low, high)
        for name in self.COLOURS:
            value = getattr(self, name)
            if isinstance(value, jax.core.Tracer):
                continue
            if np.shape(value) != (3,):
                raise InvalidInput(f"{name} must be an RGB triple, got shape {np.shape(value)}")
            for channel, component in zip("rgb", np.asarray(value, np.float64)):
                check_range(f"{name} {channel}", float(component), 0.0, 1.0)
        if concrete.get("length_mean", 1.0) <= 0.0:
            raise InvalidInput(f"length_mean must be > 0, got {concrete['length_mean']!r}")
        if "length_mean" in concrete and "length_spread" in concrete:
            mean, spread = concrete["length_mean"], concrete["length_spread"]
            if spread > mean + 1e-9 or mean + spread > 1.0 + 1e-9:
                raise InvalidInput(f"length_spread must be <= length_mean and length_mean + length_spread <= 1, got mean {mean!r}, spread {spread!r}")
        if concrete.get("undercoat_density", 0.0) > 0.0 and self.undercoat_hairs == 0:
            raise InvalidInput("undercoat_density > 0 needs undercoat_hairs > 0 (the undercoat's largest hair count)")

    def concrete(self) -> Coat:
        """This coat with Python floats (hashable: a static part of ``GeneratorSettings``)."""
        values = {name: float(getattr(self, name)) for name in self.SCALARS}
        values |= {name: tuple(float(x) for x in np.asarray(getattr(self, name), np.float64)) for name in self.COLOURS}
        return Coat(**values, undercoat_hairs=self.undercoat_hairs, guard_hairs=self.guard_hairs, clumping=float(self.clumping), clump_guides=self.clump_guides)

    def as_dict(self) -> dict:
        """JSON form (the type set manifest's ``settings['coat']``); ``guard_hairs`` and
        the locks (``clumping``, ``clump_guides``) only when set, so coats without them
        keep their manifests' bytes."""
        values = self.concrete()
        lifted = {"guard_hairs": self.guard_hairs} if self.guard_hairs else {}
        lifted |= {"clumping": values.clumping, "clump_guides": self.clump_guides} if values.clumping > 0.0 else {}
        return {name: (list(getattr(values, name)) if name in self.COLOURS else getattr(values, name)) for name in (*self.SCALARS, *self.COLOURS)} | {"undercoat_hairs": self.undercoat_hairs} | lifted

    @classmethod
    def from_dict(cls, data: dict) -> Coat:
        """The inverse of :meth:`as_dict`; unknown keys are an error."""
        if not isinstance(data, dict):
            raise InvalidInput(f"coat must be a mapping of its fields, got {type(data).__name__}")
        names = {*cls.SCALARS, *cls.COLOURS, "undercoat_hairs", "guard_hairs", "clumping", "clump_guides"}
        unknown = sorted(set(data) - names)
        if unknown:
            raise InvalidInput(f"unknown coat fields {unknown}")
        return cls(**{name: tuple(value) if isinstance(value, list) else value for name, value in data.items()})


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
    coat: Coat | None = None  # beyond the thesis (see Coat); None = the thesis's coat, bit for bit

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
        if isinstance(self.coat, dict):  # from a manifest's JSON
            object.__setattr__(self, "coat", Coat.from_dict(self.coat))
        need(self.coat is None or isinstance(self.coat, Coat), f"coat must be a Coat or None, got {type(self.coat).__name__}")
        if self.coat is not None:
            object.__setattr__(self, "coat", self.coat.concrete())  # floats: hashable, a static argument
            if self.coat.guard_hairs:  # the coat's lifted cap is eq. 4.1's mh for every part that reads it
                object.__setattr__(self, "max_hairs", self.coat.guard_hairs)
            if self.coat.clumping > 0.0:  # the coat's locks are the settings' clumping (ch. 6.2.2)
                object.__setattr__(self, "clumping", self.coat.clumping)
                if self.coat.clump_guides:
                    object.__setattr__(self, "clump_guides", self.coat.clump_guides)

    @property
    def thesis(self) -> GeneratorSettings:
        """These settings without the coat (what the jitted draws are compiled for; the
        coat's values travel as traced arguments)."""
        return dataclasses.replace(self, coat=None) if self.coat is not None else self

    def as_dict(self) -> dict:
        """JSON form (a type set manifest's ``settings``); no ``coat`` key for the thesis's
        coat, so thesis type sets keep their exact manifest."""
        data = dataclasses.asdict(dataclasses.replace(self, coat=None))
        data.pop("coat")
        if self.coat is not None:
            data["coat"] = self.coat.as_dict()
        return data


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


def sample_hairs(key: PRNGKeyArray, params: FurParams, *, settings: GeneratorSettings = GeneratorSettings(), attempts: int = 1, coat: Coat | None = None) -> Hairs:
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

    ``coat`` (default ``settings.coat``; pass it explicitly to trace its values) changes
    only the lengths: ``length_mean + length_spread·(2U − 1)`` from the same uniform U.
    """
    coat = settings.coat if coat is None else coat
    hairs = _draw(key, params, settings, (attempts, settings.max_hairs), coat=coat)
    if settings.clumping > 0.0:
        # A coat that names its locks' guides (static) gives its own k, traced where the coat
        # is (the soft twin's); the discrete draw's coat names none and takes the settings'.
        own = coat is not None and coat.clump_guides > 0
        hairs = _clump(jax.random.fold_in(key, 1), params, hairs, settings, coat.clumping if own else settings.clumping)
    return hairs


def _draw(key: PRNGKeyArray, params: FurParams, settings: GeneratorSettings, shape: tuple[int, ...], *, coat: Coat | None = None, undercoat: bool = False) -> Hairs:
    """Table 4.1's independent draw of hairs of the given leading ``shape`` (with a
    ``coat``: its guard-hair lengths, or with ``undercoat`` its undercoat's lengths and
    radius)."""
    keys = jax.random.split(key, 8)
    thickness = coat.undercoat_thickness if undercoat else params.thickness
    radius = thickness * settings.max_radius * jnp.ones(shape)
    if coat is None:
        length = _uniform(keys[1], shape, settings.length_range)
    elif undercoat:
        length = coat.undercoat_length * (0.5 + 0.5 * jax.random.uniform(keys[1], shape))
    else:
        length = coat.length_mean + coat.length_spread * (2.0 * jax.random.uniform(keys[1], shape) - 1.0)
    curl = params.curliness * radius
    sign1 = jnp.where(jax.random.bernoulli(keys[6], 0.5, shape + (2,)), 1.0, -1.0)
    sign2 = jnp.where(jax.random.bernoulli(keys[7], 0.5, shape + (2,)), 1.0, -1.0)
    hairs = Hairs(
        root=settings.size * jax.random.uniform(keys[0], shape + (2,)),
        length=length,
        radius=radius,
        variance=_uniform(keys[2], shape, settings.variance_range),
        phase1=_uniform(keys[3], shape + (2,), settings.phase1_range),
        phase2=_uniform(keys[4], shape + (2,), settings.phase2_range),
        # Table 4.1: magnitude 1 = ±U[0,1]·c·r, magnitude 2 = ±(c·r − U[0,1]).
        magnitude1=sign1 * jax.random.uniform(jax.random.fold_in(keys[5], 1), shape + (2,)) * curl[..., None],
        magnitude2=sign2 * (curl[..., None] - jax.random.uniform(jax.random.fold_in(keys[5], 2), shape + (2,))),
    )
    return hairs


def _clump(key: PRNGKeyArray, params: FurParams, hairs: Hairs, settings: GeneratorSettings, k) -> Hairs:
    """Gather ``hairs`` around guide paths with blend weight ``k`` (see :func:`sample_hairs`)."""
    guides = _draw(key, params, settings, (settings.clump_guides,))
    size = settings.size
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


def sample_undercoat(key: PRNGKeyArray, params: FurParams, coat: Coat, *, settings: GeneratorSettings = GeneratorSettings()) -> Hairs:
    """The coat's ``coat.undercoat_hairs`` undercoat hairs (see :class:`Coat`), drawn
    from ``fold_in(key, 2)`` as table 4.1 draws hairs (roots, phases, curl by
    ``params.curliness``), the first ``undercoat_count`` of them present."""
    return _draw(jax.random.fold_in(key, 2), params, settings, (coat.undercoat_hairs,), coat=coat, undercoat=True)


def undercoat_count(coat: Coat) -> Float[Array, ""]:
    """How many undercoat hairs are present, as a real number: ``undercoat_density ·
    undercoat_hairs`` (the discrete generator takes its floor, as for eq. 4.1)."""
    return coat.undercoat_density * coat.undercoat_hairs


def hair_brightness(key: PRNGKeyArray, coat: Coat, n: int, *, undercoat: bool = False) -> Float[Array, "n"]:
    """Per-hair brightness 1 − ``brightness_spread``·U of ``n`` guard hairs (from
    ``fold_in(key, 3)``; the same for every attempt of a hair) or undercoat hairs
    (``fold_in(key, 4)``)."""
    uniform = jax.random.uniform(jax.random.fold_in(key, 4 if undercoat else 3), (n,))
    return 1.0 - coat.brightness_spread * uniform


def hair_colour(coat: Coat, relative_height: Float[Array, "..."], brightness: Float[Array, "..."]) -> Float[Array, "... 3"]:
    """A guard hair's colour (RGB in [0, 1], before lighting) at ``relative_height`` r
    along it (0 root, 1 tip; clipped): the root → tip gradient with the agouti band of
    :class:`Coat`, times the hair's ``brightness``."""
    r = jnp.clip(jnp.asarray(relative_height), 0.0, 1.0)[..., None]
    root, tip, band = (jnp.asarray(getattr(coat, name)) for name in Coat.COLOURS)
    base = root + (tip - root) * r
    width = jnp.asarray(coat.band_width)
    profile = jnp.maximum(1.0 - (2.0 * (r - coat.band_position) / jnp.maximum(width, 1e-6)) ** 2, 0.0)
    weight = jnp.where(width > 0.0, profile, 0.0)
    return (base + (band - base) * weight) * jnp.asarray(brightness)[..., None]


def bottom_colour(coat: Coat) -> Float[Array, "3"]:
    """The bottom layer's colour between the hairs: the root colour at the mean
    brightness, ``root_colour · (1 − brightness_spread/2)``."""
    return jnp.asarray(coat.root_colour) * (1.0 - 0.5 * jnp.asarray(coat.brightness_spread))


def undercoat_colour(coat: Coat, brightness: Float[Array, "..."]) -> Float[Array, "... 3"]:
    """An undercoat hair's colour: the root colour times its ``brightness``."""
    return jnp.asarray(coat.root_colour) * jnp.asarray(brightness)[..., None]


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

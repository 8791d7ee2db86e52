"""The fitter's parameter space: every fitted value by name, its bounds and the map to the
solver's unconstrained variables, the full parameter vector, and the scene it describes."""

from __future__ import annotations

import dataclasses
import math
from typing import Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._errors import InvalidInput, check_range
from ..model._params import FurParams, GeneratorSettings
from ..render._shading import LightingWeights
from . import _stats

_LUMA = np.asarray(_stats.LUMA)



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
#: The generator settings the fitter assumes by default: the thesis's, but with thin hairs
#: kept (``thin_hairs``) — the thesis's generator draws no fur below thickness ≈ 0.3, so
#: fine fur (and thickness in [0.2, 0.3]) could not be fitted at all.
FIT_SETTINGS = GeneratorSettings(thin_hairs=True)
#: Names accepted in ``fixed`` besides :data:`NAMES`.
VECTOR_FIXES = ("fur_colour", "skin_colour", "light_direction", "exposure")


def polar_azimuth(direction) -> tuple[float, float]:
    d = np.asarray(direction, np.float64)
    d = d / max(np.linalg.norm(d), 1e-12)
    return float(np.arccos(np.clip(d[2], -1.0, 1.0))), float(np.arctan2(d[1], d[0]))


@dataclasses.dataclass(frozen=True)
class Base:
    """Numbers every render needs that are not in the parameter vector: the colours the
    tint and gain act on, and the exposure. ``vector`` is [fur rgb, skin rgb, exposure]."""

    fur_colour: tuple[float, float, float]
    skin_colour: tuple[float, float, float]
    exposure: float

    def vector(self) -> np.ndarray:
        return np.asarray([*self.fur_colour, *self.skin_colour, self.exposure], np.float32)


def default_vector(view, weights: LightingWeights, settings: GeneratorSettings) -> np.ndarray:
    """The full parameter vector at ``view``, ``weights`` and the generator's ``settings``
    (fur parameters at 0.5)."""
    polar, azimuth = polar_azimuth(view.light_direction)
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


def colours(full, base):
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
    :data:`NAMES`) and the base vector of :class:`Base` (traceable). ``view`` is a
    :class:`~furfit.render.PatchView` or a furry-sphere ``SphereView``; only the fields it
    has are set, and none of ``own`` (several views keep their elevation and light)."""
    v = dict(zip(NAMES, full))
    params = FurParams(density=v["density"], thickness=v["thickness"], curliness=v["curliness"])
    fur, skin = colours(full, base)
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


def fur_at(full) -> FurParams:
    """The fur parameters of the full vector ``full``, clipped to [0, 1] (concrete
    floats: what the discrete generator takes)."""
    v = dict(zip(NAMES, np.asarray(full, np.float64)))
    return FurParams(**{name: float(np.clip(v[name], 0.0, 1.0)) for name in FUR})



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


def check_fixed(fixed: Mapping[str, object]) -> dict:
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

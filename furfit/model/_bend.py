"""The closed-form bend of a hair under a force (eqs. 3.14–3.16), as the vertex
shaders compute it, and closer closed-form families beyond the thesis
(``ControlPointBend``, ``PolynomialBend``, ``ExactBend``). The exact summation curves
(eqs. 2.13/2.14) and the refits of these coefficients live in
``furfit.model._dynamics`` and ``furfit.fit``; docs/bend.md compares them.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._errors import InvalidInput


class BendCoefficients(eqx.Module):
    """Coefficients of the end-point approximation, written as the thesis writes them:
    Wx = a·f − b·f² (eq. 3.14) and Hx = 1 − c·f − d·f² (eq. 3.15), f ∈ [0, 1]."""

    a: Float[Array, ""] | float
    b: Float[Array, ""] | float
    c: Float[Array, ""] | float
    d: Float[Array, ""] | float

    def end_point(self, force: Float[Array, "..."]) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
        """(Wx, Hx): the tip of a unit hair along the wind and along the hair (eqs. 3.14, 3.15)."""
        force = jnp.asarray(force)
        return self.a * force - self.b * force**2, 1.0 - self.c * force - self.d * force**2

    def offsets(self, u: Float[Array, "..."], force: Float[Array, "..."]) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
        """(wf, hf) at layer fraction ``u`` ∈ [0, 1]: the shader form of eq. 3.16 with the
        control point halfway along the hair, hf = Hx·u² + u(1 − u), wf = Wx·u²."""
        wind_end, hair_end = self.end_point(force)
        u = jnp.asarray(u)
        return wind_end * u**2, hair_end * u**2 + u * (1.0 - u)

    def as_tuple(self) -> tuple[float, float, float, float]:
        return float(self.a), float(self.b), float(self.c), float(self.d)

    def as_dict(self) -> dict[str, float]:
        return dict(zip("abcd", self.as_tuple()))


#: Eqs. 3.14 and 3.15 as printed: Wx = 0.861986 f − 0.176676 f², Hx = 1 − 0.04743 f − 0.36726 f².
THESIS_BEND = BendCoefficients(a=0.861986, b=0.176676, c=0.04743, d=0.36726)


def local_bend(wind: Float[Array, "... 3"], hair_direction: Float[Array, "... 3"]) -> tuple[Float[Array, "... 3"], Float[Array, "..."]]:
    """The bend direction and force: b = W − (T·W)T (eq. 2.12 against the hair direction
    T), f = min(|b|, 1), b returned as a unit vector.

    Deviation from the listing, on purpose: the thesis's shaders normalise b only when
    f > 1, so below that the tip lands at (f·Wx, Hx) instead of eq. 3.14's (Wx, Hx) — up
    to 0.20 hair lengths off the summation curve near f ≈ 0.5, eight times the
    coefficients' own error (docs/bend.md). Here b is always unit length.
    """
    b = wind - jnp.sum(hair_direction * wind, axis=-1, keepdims=True) * hair_direction
    magnitude = jnp.sqrt(jnp.maximum(jnp.sum(b * b, axis=-1), 1e-24))
    return b / magnitude[..., None], jnp.minimum(magnitude, 1.0)


def bend_offset(
    hair_direction: Float[Array, "... 3"],
    wind: Float[Array, "... 3"],
    u: Float[Array, "..."],
    length: Float[Array, "..."],
    coefficients: BendCoefficients = THESIS_BEND,
) -> Float[Array, "... 3"]:
    """Displacement of a shell vertex at layer fraction ``u`` for a hair of ``length``
    (world units): T·hf·len + b·wf·len (vertex-shader listing, eqs. 3.14–3.16)."""
    b, force = local_bend(wind, hair_direction)
    wf, hf = coefficients.offsets(u, force)
    length = jnp.asarray(length)
    return hair_direction * (hf * length)[..., None] + b * (wf * length)[..., None]


# --- Beyond eq. 3.16: closer closed-form families (issue 4). Every family has
# ``end_point(force)`` and ``offsets(u, force)`` with the meaning of BendCoefficients', so
# ``bend_offset`` and the renderers take any of them. ---


class ControlPointBend(eqx.Module):
    """Eq. 3.16 with its control point free: Q(u) = P1·u² + Pc·2u(1 − u) with the end
    point P1 = (Wx, Hx) of eqs. 3.14/3.15 from ``coefficients`` and
    Pc = (p₁f + p₂f², ½ + q₁f + q₂f²) for ``wind_control`` = (p₁, p₂) and
    ``hair_control`` = (q₁, q₂). With p = q = 0 this is the shader form (Pc halfway)."""

    coefficients: BendCoefficients
    wind_control: Float[Array, "2"]
    hair_control: Float[Array, "2"]

    def end_point(self, force: Float[Array, "..."]) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
        return self.coefficients.end_point(force)

    def offsets(self, u: Float[Array, "..."], force: Float[Array, "..."]) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
        """(wf, hf) at layer fraction ``u``: the quadratic Bézier of eq. 3.16."""
        force, u = jnp.asarray(force), jnp.asarray(u)
        wind_end, hair_end = self.end_point(force)
        control_wind = self.wind_control[0] * force + self.wind_control[1] * force**2
        control_hair = 0.5 + self.hair_control[0] * force + self.hair_control[1] * force**2
        blend = 2.0 * u * (1.0 - u)
        return wind_end * u**2 + control_wind * blend, hair_end * u**2 + control_hair * blend

    def as_dict(self) -> dict:
        a, b, c, d = self.coefficients.as_tuple()
        return {"a": a, "b": b, "c": c, "d": d, "wind_control": _floats(self.wind_control), "hair_control": _floats(self.hair_control)}


class PolynomialBend(eqx.Module):
    """A polynomial in (u, f) that keeps the parity of the exact sums (the wind factor of
    eq. 2.14 is odd in f, the hair factor of eq. 2.13 even) and is straight at f = 0:

        wf(u, f) = Σₘ Σⱼ wind[m, j] · f^(2m+1) · u^(j+1)
        hf(u, f) = u + Σₘ Σⱼ hair[m, j] · f^(2m+2) · u^(j+1)

    for m < M, j < J. Since u is fixed per shell, a shader needs only M weights per factor
    and shell (``force_weights``) and 2M multiply-adds per vertex."""

    wind: Float[Array, "M J"]
    hair: Float[Array, "M J"]

    def force_weights(self, u: Float[Array, "..."]) -> tuple[Float[Array, "... M"], Float[Array, "... M"]]:
        """Per-shell weights (Aₘ(u), Bₘ(u)) with wf = Σ Aₘ f^(2m+1), hf = u + Σ Bₘ f^(2m+2)."""
        u = jnp.asarray(u)[..., None]
        powers = u ** jnp.arange(1, self.wind.shape[1] + 1)
        return powers @ self.wind.T, powers @ self.hair.T

    def offsets(self, u: Float[Array, "..."], force: Float[Array, "..."]) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
        u, force = jnp.broadcast_arrays(jnp.asarray(u, jnp.float32), jnp.asarray(force, jnp.float32))
        wind_weights, hair_weights = self.force_weights(u)
        order = jnp.arange(self.wind.shape[0])
        f = force[..., None]
        return jnp.sum(wind_weights * f ** (2 * order + 1), -1), u + jnp.sum(hair_weights * f ** (2 * order + 2), -1)

    def end_point(self, force: Float[Array, "..."]) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
        return self.offsets(1.0, force)

    def as_dict(self) -> dict:
        return {"wind": _floats(self.wind), "hair": _floats(self.hair)}


class ExactBend(eqx.Module):
    """The summation curve of eqs. 2.13/2.14 itself in closed form, no fitted numbers.

    With δ = f·π/(2N), shell spacing S = 1/N and k = u·N summed terms starting at index
    ``index_base`` (0: i = 0..k−1, 1: i = 1..k), Lagrange's identity gives
    Σ S·(sin iδ, cos iδ) = S · sin(kδ/2)/sin(δ/2) · (sin θ, cos θ), θ = δ·((k − 1)/2 + base):
    one closed-form expression per vertex, so the GPU's lack of loops (ch. 3.4.3) never
    needed an approximation. Exact at u = l/N; in between it interpolates smoothly."""

    shells: Float[Array, ""] | float
    index_base: Float[Array, ""] | float = 1.0

    def __check_init__(self):
        if not isinstance(self.shells, jax.core.Tracer) and not float(self.shells) >= 1.0:
            raise InvalidInput(f"shells must be >= 1, got {self.shells!r}")

    def offsets(self, u: Float[Array, "..."], force: Float[Array, "..."]) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
        u, force = jnp.asarray(u), jnp.asarray(force)
        terms = u * self.shells
        half_step = 0.25 * jnp.pi * force / self.shells  # δ/2
        # sin(kx)/sin(x) → k(1 − (k² − 1)x²/6) as x → 0; the double `where` keeps gradients finite.
        small = jnp.abs(half_step) < 1e-3
        safe = jnp.where(small, 1.0, half_step)
        ratio = jnp.where(small, terms * (1.0 - (terms**2 - 1.0) * half_step**2 / 6.0), jnp.sin(terms * safe) / jnp.sin(safe))
        chord = ratio / self.shells
        angle = 2.0 * half_step * (0.5 * (terms - 1.0) + self.index_base)
        return chord * jnp.sin(angle), chord * jnp.cos(angle)

    def end_point(self, force: Float[Array, "..."]) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
        return self.offsets(1.0, force)

    def as_dict(self) -> dict:
        return {"shells": float(self.shells), "index_base": float(self.index_base)}


#: Any of the bend families: all have ``end_point(force)`` and ``offsets(u, force)``.
BendFamily = BendCoefficients | ControlPointBend | PolynomialBend | ExactBend


def _floats(values) -> list:
    return np.asarray(values, dtype=np.float64).tolist()

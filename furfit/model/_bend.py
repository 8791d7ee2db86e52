"""The closed-form bend of a hair under a force (eqs. 3.14–3.16), as the vertex
shaders compute it. The exact summation curves (eqs. 2.13/2.14) and the refits of these
coefficients live in ``furfit.model._dynamics`` and ``furfit.fit``.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float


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


#: Eqs. 3.14 and 3.15 as printed: Wx = 0.861986 f − 0.176676 f², Hx = 1 − 0.04743 f − 0.36726 f².
THESIS_BEND = BendCoefficients(a=0.861986, b=0.176676, c=0.04743, d=0.36726)


def local_bend(wind: Float[Array, "... 3"], hair_direction: Float[Array, "... 3"]) -> tuple[Float[Array, "... 3"], Float[Array, "..."]]:
    """The listing's bend vector and force: b = W − (T·W)T (eq. 2.12 against the hair
    direction T), f = |b|; where f > 1, b is normalised and f = 1 (b is *not*
    normalised when f ≤ 1, exactly as the shaders do)."""
    b = wind - jnp.sum(hair_direction * wind, axis=-1, keepdims=True) * hair_direction
    force = jnp.sqrt(jnp.maximum(jnp.sum(b * b, axis=-1), 1e-24))
    over = force > 1.0
    b = jnp.where(over[..., None], b / force[..., None], b)
    return b, jnp.minimum(force, 1.0)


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

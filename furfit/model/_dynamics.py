"""Forces on the fur (eqs. 2.12, 3.7–3.13 as the listing of ch. 5.2.1 computes them) and
the exact summation curves that bend a hair under a force (eqs. 2.13/2.14).

The listing (``fVertex::updateForce``) per vertex and frame, with F the lagged force:

    gravity  = (0, −(0.45 + weight/4), 0)                         eq. 3.7
    movement = 1.5 (previous − current position), projected to
               the tangent plane and rescaled to its old length    eq. 3.8 (+ 2.12)
    momentum = movement − F                                        eqs. 3.9–3.11
    F        = 0.85 F + 0.15 (gravity + wind + movement + momentum)  eqs. 3.12, 3.13

Because its momentum subtracts F, the listing's recurrence is F ← 0.7 F + 0.15 C with
C = gravity + wind + 2·movement: a constant applied force C settles at C/2, not at C.

The thesis's wind is a constant Ev (eq. 3.12), so the fur settles in ~20 frames and then
stands still. :func:`gust_wind` adds turbulence beyond the thesis: a seeded sum of
sinusoids with a von Kármán amplitude spectrum (docs/equations.md, "Gusts"), added to Ev.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._errors import InvalidInput

_MOMENTUM_FORMS = ("listing", "equation")


class DynamicsConstants(eqx.Module):
    """Constants of the force model, defaulting to the thesis listing (ch. 5.2.1).

    * ``gravity``, ``gravity_per_weight``: gravity −(gravity + gravity_per_weight·m) along −y
      (listing: 0.45 and 1/4, with m the fur type's weight; eq. 3.7).
    * ``movement_scale``: x of eq. 3.8 (listing 1.5).
    * ``environment``, ``movement``, ``momentum``: a, b, c of eq. 3.12 (listing 1, 1, 1).
    * ``lag``: the previous force's share b of eq. 3.13 per reference frame (listing 0.85;
      a = 1 − lag).
    * ``momentum_form``: ``"listing"`` (momentum = movement − F, as the code does) or
      ``"equation"`` (eq. 3.11, momentum = m (Mv − Mv₋₁)/t with t in reference frames).
    * ``per_second``: ``False`` applies the listing once per call whatever ``dt`` (the
      thesis: its lag and movement are per frame, so fur settles 10× faster at 300 fps
      than at 30 fps). ``True`` makes a call of ``dt`` seconds equal to
      k = dt·``reference_rate`` reference frames: movement becomes a velocity,
      x·(previous − current)/k (eq. 3.8's division by t), and the per-frame affine
      recurrence F ← αF + (1 − lag)C, α = lag − (1 − lag)·c for the listing's momentum
      (α = lag for eq. 3.11), is applied k times in closed form:
      F ← αᵏF + (1 − lag)·C·(1 − αᵏ)/(1 − α). For inputs that are constant over a frame,
      any number of sub-steps then gives the same state as one reference frame; at
      k = 1 it is exactly the listing. Needs α > 0.
    * ``reference_rate``: frames per second at which the listing's numbers hold
      (default 30, the thesis's target frame rate, ch. 1).
    """

    gravity: float = 0.45
    gravity_per_weight: float = 0.25
    movement_scale: float = 1.5
    environment: float = 1.0
    movement: float = 1.0
    momentum: float = 1.0
    lag: float = 0.85
    per_second: bool = eqx.field(static=True, default=False)
    reference_rate: float = 30.0
    momentum_form: str = eqx.field(static=True, default="listing")

    def __check_init__(self):
        if self.momentum_form not in _MOMENTUM_FORMS:
            raise InvalidInput(f"momentum_form must be one of {', '.join(_MOMENTUM_FORMS)}, got {self.momentum_form!r}")
        if not 0.0 <= float(self.lag) < 1.0:
            raise InvalidInput(f"lag must be in [0, 1), got {self.lag!r}")
        if not float(self.reference_rate) > 0.0:
            raise InvalidInput(f"reference_rate must be > 0 frames per second, got {self.reference_rate!r}")
        if not float(self.momentum) >= 0.0:
            raise InvalidInput(f"momentum must be >= 0, got {self.momentum!r}")
        if self.per_second and not float(self.decay_per_frame()) > 0.0:
            raise InvalidInput(
                f"per_second needs a per-frame decay lag - (1 - lag)*momentum > 0, got {float(self.decay_per_frame()):g}; "
                "lower momentum or raise lag"
            )

    def decay_per_frame(self) -> float:
        """α: how much of the lagged force survives one reference frame."""
        feedback = self.momentum if self.momentum_form == "listing" else 0.0
        return self.lag - (1.0 - self.lag) * feedback


class DynamicsState(eqx.Module):
    """Per-vertex dynamics state: the lagged force F (the shader's wind vector, eq. 3.13),
    the position it was last updated at and that update's movement vector (eq. 3.8)."""

    force: Float[Array, "V 3"]
    position: Float[Array, "V 3"]
    movement: Float[Array, "V 3"]

    @classmethod
    def at_rest(cls, positions: Float[ArrayLike, "V 3"]) -> "DynamicsState":
        """No force, no movement, last seen at ``positions``."""
        positions = jnp.asarray(positions, jnp.float32)
        zeros = jnp.zeros_like(positions)
        return cls(force=zeros, position=positions, movement=zeros)


def dynamics_step(
    state: DynamicsState,
    positions: Float[ArrayLike, "V 3"],
    normals: Float[ArrayLike, "V 3"],
    mass: Float[ArrayLike, "V"],
    dt: float | Float[ArrayLike, ""],
    constants: DynamicsConstants = DynamicsConstants(),
    *,
    wind: Float[ArrayLike, "3"] | None = None,
) -> DynamicsState:
    """Advance every vertex's force by one frame of ``dt`` seconds (eqs. 2.12, 3.7–3.13).

    ``positions`` are this frame's vertex positions and ``normals`` their unit normals,
    ``mass`` the weight of each vertex's fur type and ``wind`` the global wind (eq. 3.12's
    Ev), all in one frame whose −y is down; the returned force is in that frame too (the
    listing works in view space, so camera motion made wind; here it does not). Arrays may
    be numpy; one compiled call handles all vertices, and calls with new values of ``dt``,
    ``mass`` or ``wind`` do not recompile.
    """
    if constants.per_second and np.ndim(dt) == 0 and not isinstance(dt, jax.core.Tracer) and not float(dt) > 0.0:
        raise InvalidInput(f"dt must be > 0 seconds with per_second constants, got {dt!r}")
    wind = jnp.zeros(3, jnp.float32) if wind is None else jnp.asarray(wind, jnp.float32)
    return _dynamics_step(
        state,
        jnp.asarray(positions, jnp.float32),
        jnp.asarray(normals, jnp.float32),
        jnp.asarray(mass, jnp.float32),
        jnp.asarray(dt, jnp.float32),
        wind,
        constants,
    )


@eqx.filter_jit
def _dynamics_step(state, positions, normals, mass, dt, wind, constants: DynamicsConstants) -> DynamicsState:
    # Elapsed time in reference frames: t of eqs. 3.8 and 3.11.
    frames = jnp.maximum(dt * constants.reference_rate, 1e-9) if constants.per_second else 1.0
    raw = constants.movement_scale * (state.position - positions) / frames
    tangent = raw - jnp.sum(raw * normals, -1, keepdims=True) * normals  # eq. 2.12
    raw_length = jnp.sqrt(jnp.maximum(jnp.sum(raw * raw, -1, keepdims=True), 1e-30))
    tangent_length = jnp.sqrt(jnp.maximum(jnp.sum(tangent * tangent, -1, keepdims=True), 1e-30))
    # The listing normalises the projection and restores the unprojected length.
    movement = jnp.where(tangent_length > 1e-12, tangent * (raw_length / tangent_length), 0.0)

    down = -(constants.gravity + constants.gravity_per_weight * mass)
    gravity = jnp.zeros_like(positions).at[..., 1].set(down)
    if constants.momentum_form == "listing":
        momentum = movement  # the −F half of "movement − force" is folded into the decay
    else:
        momentum = mass[..., None] * (movement - state.movement) / frames
    applied = gravity + constants.environment * wind + constants.movement * movement + constants.momentum * momentum

    keep = constants.decay_per_frame()
    share = 1.0 - constants.lag
    if constants.per_second:
        decay = keep**frames
        gain = share * (1.0 - decay) / (1.0 - keep)
    else:
        decay, gain = keep, share
    return DynamicsState(force=decay * state.force + gain * applied, position=positions, movement=movement)


def summation_curve(
    force: Float[ArrayLike, "..."], shells: int, *, index_base: int = 1
) -> tuple[Float[Array, "... shells+1"], Float[Array, "... shells+1"]]:
    """The wind-vector bend of eqs. 2.13/2.14 for a unit hair: every shell's position.

    Entry k (k = 0..N, N = ``shells``) is the point reached after k segments of length
    S = 1/N, segment j turned from the hair direction by I·π·i/(2N) with intensity I =
    ``force`` and i = j + ``index_base`` (0: i = 0..N−1, the first segment unbent; 1:
    i = 1..N, the last segment perpendicular at I = 1). Returns (wind, hair) coordinates;
    entry 0 is the root, entry N the tip, and the polyline's length is exactly 1.
    """
    if not isinstance(shells, (int, np.integer)) or isinstance(shells, bool) or shells < 1:
        raise InvalidInput(f"shells must be an integer >= 1, got {shells!r}")
    if index_base not in (0, 1):
        raise InvalidInput(f"index_base must be 0 or 1, got {index_base!r}")
    force = jnp.asarray(force, jnp.float32)[..., None]
    angle = force * (jnp.pi / (2 * shells)) * (jnp.arange(shells, dtype=jnp.float32) + index_base)
    root = jnp.zeros(angle.shape[:-1] + (1,), jnp.float32)
    wind = jnp.concatenate([root, jnp.cumsum(jnp.sin(angle), -1) / shells], -1)
    hair = jnp.concatenate([root, jnp.cumsum(jnp.cos(angle), -1) / shells], -1)
    return wind, hair


# --- gusts (beyond the thesis: its wind Ev of eq. 3.12 is constant) --------------------------

#: The gust band (Hz) and the von Kármán corner frequency (Hz): gusts of a few seconds, with
#: the faster eddies weaker as f^(-5/3) (Kolmogorov's inertial range) up to where the
#: listing's lag (eq. 3.13, a time constant of ~3 frames at 30 fps) smooths them anyway.
GUST_LOW, GUST_HIGH, GUST_CORNER = 0.05, 3.0, 0.3


def von_karman_spectrum(frequency: Float[ArrayLike, "..."], corner: float = GUST_CORNER) -> Float[Array, "..."]:
    """The shape of the von Kármán longitudinal turbulence spectrum, S(f) = (1 + (f/f_c)²)^(−5/6)
    (f in Hz, S relative to S(0) = 1): flat below the corner ``corner`` f_c, f^(−5/3) above."""
    return (1.0 + (jnp.asarray(frequency, jnp.float32) / corner) ** 2) ** (-5.0 / 6.0)


@functools.partial(jax.jit, static_argnames=("components",))
def gust_components(key, *, components: int = 16, low: float = GUST_LOW, high: float = GUST_HIGH, corner: float = GUST_CORNER):
    """The ``components`` sinusoids of :func:`gust_wind` drawn from ``key``: (frequencies
    (K,) Hz, amplitudes (K,), unit directions (K, 3), phases (K,) radians).

    The band [``low``, ``high``] Hz is cut into K equal bins in log frequency; component k
    has a frequency drawn log-uniformly in bin k (so no two gusts repeat in step), an
    amplitude aₖ = √(2 S(fₖ) Δfₖ) with S the von Kármán shape (:func:`von_karman_spectrum`)
    and Δfₖ its bin's width, normalised so that Σ aₖ²/2 = 1, a direction uniform on the
    sphere (small eddies are isotropic) and a phase uniform in [0, 2π)."""
    k_frequency, k_direction, k_phase = jax.random.split(key, 3)
    edges = jnp.geomspace(low, high, components + 1)
    log_frequency = jnp.log(edges[:-1]) + jax.random.uniform(k_frequency, (components,)) * jnp.log(edges[1:] / edges[:-1])
    frequencies = jnp.exp(log_frequency)
    power = von_karman_spectrum(frequencies, corner) * jnp.diff(edges)
    amplitudes = jnp.sqrt(2.0 * power / jnp.sum(power))
    directions = jax.random.normal(k_direction, (components, 3))
    directions = directions / jnp.linalg.norm(directions, axis=-1, keepdims=True)
    phases = jax.random.uniform(k_phase, (components,), maxval=2.0 * jnp.pi)
    return frequencies, amplitudes, directions, phases


@functools.partial(jax.jit, static_argnames=("components",))
def gust_wind(key, time: Float[ArrayLike, "..."], *, strength: Float[ArrayLike, ""] = 1.0, components: int = 16,
              low: float = GUST_LOW, high: float = GUST_HIGH, corner: float = GUST_CORNER) -> Float[Array, "... 3"]:  # fmt: skip
    """A turbulent gust (3,) at ``time`` seconds (any shape: the result is ``time.shape + (3,)``),
    to add to the constant wind Ev of eq. 3.12 before :func:`dynamics_step`.

    g(t) = strength · Σₖ aₖ dₖ sin(2π fₖ t + φₖ), the components of :func:`gust_components`
    drawn from ``key``: a stationary, zero-mean wind whose root-mean-square magnitude over
    time is ``strength`` (world force units, as ``wind``) and whose power spectrum follows
    the von Kármán shape over [``low``, ``high``] Hz. A function of time rather than a state:
    the same gust at 30 or 300 frames per second, any frame can be evaluated alone, and it
    is pure (jit, vmap over keys or times, differentiable in ``strength`` and ``time``)."""
    frequencies, amplitudes, directions, phases = gust_components(key, components=components, low=low, high=high, corner=corner)
    time = jnp.asarray(time, jnp.float32)
    waves = amplitudes * jnp.sin(2.0 * jnp.pi * frequencies * time[..., None] + phases)
    return jnp.asarray(strength, jnp.float32) * (waves @ directions)

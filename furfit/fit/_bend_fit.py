"""Re-deriving eqs. 3.14/3.15: fit a bend family to the exact summation curves
(eqs. 2.13/2.14) with optimistix least squares, and report how far any family is from
those curves. Distances are Euclidean in the (wind, hair) plane of a unit hair with shell
spacing S = 1/N; shell k of the approximation sits at layer fraction u = k/N.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, ArrayLike, Float

from .._errors import InvalidInput
from ..model._bend import THESIS_BEND, BendCoefficients, BendFamily, ControlPointBend, PolynomialBend
from ..model._dynamics import summation_curve
from ._solver import RESULT_NAMES, least_squares_starts, result_item

FAMILIES = ("quadratic", "poly")
OBJECTIVES = ("endpoint", "curve")


def default_forces(count: int = 101) -> np.ndarray:
    """``count`` evenly spaced forces over f ∈ [0, 1] (the shader clamps f to 1)."""
    return np.linspace(0.0, 1.0, count, dtype=np.float32)


@dataclasses.dataclass(frozen=True)
class BendFit:
    """Outcome of :func:`fit_bend_coefficients`: the fitted ``bend``, optimistix's
    ``result`` code, the number of solver ``steps`` and the final ``loss`` (½·Σ residual²).
    Check ``succeeded`` before use: a failed fit is reported here, never as silent NaN."""

    bend: BendFamily
    result: optx.RESULTS
    steps: int
    loss: float

    @property
    def result_name(self) -> str:
        return next((name for name in RESULT_NAMES if bool(self.result == getattr(optx.RESULTS, name))), "unknown")

    @property
    def succeeded(self) -> bool:
        return self.result_name == "successful" and np.isfinite(self.loss)


def _check_curve_choice(shells, index_base) -> None:
    if not isinstance(shells, (int, np.integer)) or isinstance(shells, bool) or not 1 <= shells <= 4096:
        raise InvalidInput(f"shells must be an integer in [1, 4096], got {shells!r}")
    if index_base not in (0, 1):
        raise InvalidInput(f"index_base must be 0 or 1, got {index_base!r}")


def _checked_forces(forces, high: float = 1.0) -> np.ndarray:
    forces = default_forces() if forces is None else np.asarray(forces, dtype=np.float32)
    if forces.ndim != 1 or forces.size < 2 or not np.all(np.isfinite(forces)):
        raise InvalidInput(f"forces must be a 1-D array of at least 2 finite values, got shape {forces.shape}")
    if forces.min() < 0.0 or forces.max() > high:
        raise InvalidInput(f"forces must lie in [0, {high:g}], got [{forces.min():g}, {forces.max():g}]")
    return forces


def _initial(family: str, control_point: bool, terms: tuple[int, int]) -> BendFamily:
    thesis = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), THESIS_BEND)
    if family == "poly":
        return PolynomialBend(wind=jnp.zeros(terms, jnp.float32), hair=jnp.zeros(terms, jnp.float32))
    if control_point:
        return ControlPointBend(coefficients=thesis, wind_control=jnp.zeros(2, jnp.float32), hair_control=jnp.zeros(2, jnp.float32))
    return thesis


def _residuals(bend, args):
    forces, u, target_wind, target_hair = args
    wind, hair = bend.offsets(u, forces[:, None])
    return wind - target_wind, hair - target_hair


@eqx.filter_jit
def _solve(initial, args, max_steps: int, rtol: float, atol: float):
    """The shared solver from the one start ``initial``: (value, result index, steps, ½·Σ residual²)."""
    values, (wind, hair), steps, codes = least_squares_starts(_residuals, jax.tree.map(lambda a: a[None], initial), args, max_steps=max_steps, rtol=rtol, atol=atol)
    return jax.tree.map(lambda a: a[0], values), codes[0], steps[0], 0.5 * (jnp.sum(wind**2) + jnp.sum(hair**2))


def fit_bend_coefficients(
    *,
    shells: int = 16,
    index_base: int = 1,
    forces: Float[ArrayLike, "F"] | None = None,
    objective: str = "endpoint",
    family: str = "quadratic",
    control_point: bool = False,
    terms: tuple[int, int] = (3, 4),
    initial: BendFamily | None = None,
    target: tuple[Float[ArrayLike, "F K"], Float[ArrayLike, "F K"]] | None = None,
    max_steps: int = 256,
    rtol: float = 1e-5,
    atol: float = 1e-7,
) -> BendFit:
    """Least-squares fit of a bend family to the summation curves of ``shells`` shells.

    ``forces`` (default 101 values over [0, 1]; at most 2, though the shader clamps f to 1)
    are the f the curves are sampled at.
    ``objective`` ``"endpoint"`` matches only the tip (what eqs. 3.14/3.15 approximate);
    ``"curve"`` matches every shell k = 0..N at u = k/N. ``family`` ``"quadratic"`` fits
    (a, b, c, d) of eqs. 3.14/3.15 in the shader form of eq. 3.16 (a
    :class:`BendCoefficients`), or with ``control_point`` its control point Pc too (a
    :class:`ControlPointBend`); ``"poly"`` fits a :class:`PolynomialBend` with ``terms`` =
    (M, J). Families with shape freedom along the hair need ``objective="curve"``.
    ``initial`` defaults to the thesis's coefficients (zeros for the extra terms).
    ``target`` replaces the summation curves by other (wind, hair) samples of shape
    (F, N + 1) at u = k/N (e.g. a measured or a known curve). Uses
    optimistix's Levenberg–Marquardt in float32 (tighter ``rtol`` than ~1e-5 stalls on
    rounding noise; the solution then agrees with a float64 linear solve to ~1e-6); the
    outcome is in the returned :class:`BendFit`.
    """
    _check_curve_choice(shells, index_base)
    forces = _checked_forces(forces, high=2.0)
    if objective not in OBJECTIVES:
        raise InvalidInput(f"objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}")
    if family not in FAMILIES:
        raise InvalidInput(f"family must be one of {', '.join(FAMILIES)}, got {family!r}")
    if family == "poly" and (len(terms) != 2 or not all(isinstance(t, int) and 1 <= t <= 8 for t in terms)):
        raise InvalidInput(f"terms must be two integers in [1, 8], got {terms!r}")
    if objective == "endpoint" and (family == "poly" or control_point):
        raise InvalidInput(f"objective 'endpoint' leaves the shape along the hair of family {family!r}"
                           f"{' with control_point' if control_point else ''} undetermined; use objective 'curve'")
    if initial is None:
        initial = _initial(family, control_point, terms)
    if target is None:
        wind, hair = summation_curve(forces, shells, index_base=index_base)
    else:
        wind, hair = (jnp.asarray(a, jnp.float32) for a in target)
        if wind.shape != (forces.size, shells + 1) or hair.shape != wind.shape:
            raise InvalidInput(f"target must be two arrays of shape ({forces.size}, {shells + 1}), got {wind.shape} and {hair.shape}")
    if objective == "endpoint":
        u, wind, hair = jnp.ones(1, jnp.float32), wind[:, -1:], hair[:, -1:]
    else:
        u = jnp.arange(shells + 1, dtype=jnp.float32) / shells
    initial = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), initial)
    value, code, steps, loss = _solve(initial, (jnp.asarray(forces), u, wind, hair), max_steps, rtol, atol)
    return BendFit(bend=value, result=result_item(code), steps=int(steps), loss=float(loss))


@dataclasses.dataclass(frozen=True)
class BendErrors:
    """Errors of a bend family against the summation curves at each of ``forces``:
    ``endpoint`` = |tip − summation tip|, ``curve`` = max over shells k = 0..N of
    |Q(k/N) − P_k|, ``length`` = |polyline length through the N + 1 shells − 1| (the
    summation's length is exactly 1). Arrays of shape (F,), float64."""

    forces: np.ndarray
    endpoint: np.ndarray
    curve: np.ndarray
    length: np.ndarray

    @property
    def max_endpoint_error(self) -> float:
        return float(self.endpoint.max())

    @property
    def rms_endpoint_error(self) -> float:
        return float(np.sqrt(np.mean(self.endpoint**2)))

    @property
    def max_curve_error(self) -> float:
        return float(self.curve.max())

    @property
    def max_length_error(self) -> float:
        return float(self.length.max())

    def summary(self) -> dict[str, float]:
        return {
            "max_endpoint_error": self.max_endpoint_error,
            "rms_endpoint_error": self.rms_endpoint_error,
            "max_curve_error": self.max_curve_error,
            "max_length_error": self.max_length_error,
        }


def bend_curves(bend: BendFamily, forces: Float[ArrayLike, "F"], shells: int) -> tuple[Float[Array, "F K"], Float[Array, "F K"]]:
    """(wind, hair) of ``bend`` at the N + 1 shells u = k/N, k = 0..N, for each force."""
    u = jnp.arange(shells + 1, dtype=jnp.float32) / shells
    return bend.offsets(u, jnp.asarray(forces, jnp.float32)[:, None])


def bend_error_report(
    bend: BendFamily, *, shells: int = 16, index_base: int = 1, forces: Float[ArrayLike, "F"] | None = None
) -> BendErrors:
    """How far ``bend`` is from the summation curves of ``shells`` shells and
    ``index_base`` at ``forces`` (default 101 values over [0, 1]); see :class:`BendErrors`."""
    _check_curve_choice(shells, index_base)
    forces = _checked_forces(forces)
    target = np.stack([np.asarray(a, np.float64) for a in summation_curve(forces, shells, index_base=index_base)], -1)
    approx = np.stack([np.asarray(a, np.float64) for a in bend_curves(bend, forces, shells)], -1)
    wind_end, hair_end = bend.end_point(jnp.asarray(forces))
    tip = np.stack([np.asarray(wind_end, np.float64), np.asarray(hair_end, np.float64)], -1)
    length = np.linalg.norm(np.diff(approx, axis=1), axis=-1).sum(-1)
    return BendErrors(
        forces=forces.astype(np.float64),
        endpoint=np.linalg.norm(tip - target[:, -1], axis=-1),
        curve=np.linalg.norm(approx - target, axis=-1).max(-1),
        length=np.abs(length - 1.0),
    )


@dataclasses.dataclass(frozen=True)
class ThesisMatch:
    """One candidate origin of eqs. 3.14/3.15: the quadratic fitted for ``shells``,
    ``index_base``, forces over ``force_range`` and ``objective``. ``distance`` is the
    largest distance over f ∈ [0, 1] between its tip and the thesis's tip,
    ``coefficient_error`` the largest |Δ| of (a, b, c, d), ``tip_at_one`` the distance
    between the thesis's tip at f = 1 and the summation's tip there."""

    shells: int
    index_base: int
    force_range: tuple[float, float]
    objective: str
    coefficients: BendCoefficients
    distance: float
    coefficient_error: float
    tip_at_one: float

    def as_dict(self) -> dict:
        return {**dataclasses.asdict(self), "coefficients": self.coefficients.as_dict()}


def match_thesis(
    *,
    shells: tuple[int, ...] = tuple(range(2, 33)),
    index_bases: tuple[int, ...] = (0, 1),
    force_ranges: tuple[tuple[float, float], ...] = ((0.0, 0.5), (0.0, 0.75), (0.0, 1.0), (0.0, 1.25), (0.0, 1.5)),
    objectives: tuple[str, ...] = OBJECTIVES,
    samples: int = 101,
    progress=None,
) -> list[ThesisMatch]:
    """Refit the quadratic for every combination of the choices the thesis leaves open
    and rank them by how closely they reproduce its coefficients (nearest first).
    ``progress`` optionally wraps the iterable of combinations (e.g. a tqdm bar)."""
    thesis = np.asarray(THESIS_BEND.as_tuple())
    check = default_forces(samples)
    thesis_tip = np.stack([np.asarray(a, np.float64) for a in THESIS_BEND.end_point(check)], -1)
    combos = [(n, b, r, o) for n in shells for b in index_bases for r in force_ranges for o in objectives]
    matches = []
    for n, base, (low, high), objective in (progress(combos) if progress else combos):
        fit = fit_bend_coefficients(shells=n, index_base=base, forces=np.linspace(low, high, samples), objective=objective)
        if not fit.succeeded:
            continue
        tip = np.stack([np.asarray(a, np.float64) for a in fit.bend.end_point(check)], -1)
        wind_one, hair_one = summation_curve(1.0, n, index_base=base)
        matches.append(ThesisMatch(
            shells=n, index_base=base, force_range=(float(low), float(high)), objective=objective,
            coefficients=fit.bend,
            distance=float(np.linalg.norm(tip - thesis_tip, axis=-1).max()),
            coefficient_error=float(np.abs(np.asarray(fit.bend.as_tuple()) - thesis).max()),
            tip_at_one=float(np.hypot(float(wind_one[-1]) - thesis_tip[-1, 0], float(hair_one[-1]) - thesis_tip[-1, 1])),
        ))
    return sorted(matches, key=lambda m: m.distance)

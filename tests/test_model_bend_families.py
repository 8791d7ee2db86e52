"""Summation curves (eqs. 2.13/2.14) and the closed-form bend families: references,
hand values for N = 4, straightness at f = 0, exact length, jit, vmap and gradients."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from furfit._errors import InvalidInput
from furfit.model import (
    THESIS_BEND,
    BendCoefficients,
    ControlPointBend,
    ExactBend,
    PolynomialBend,
    bend_offset,
    summation_curve,
)

FORCES = np.array([0.0, 0.13, 0.5, 0.77, 1.0], np.float32)


def loop_summation(force: float, shells: int, base: int) -> np.ndarray:
    """Eqs. 2.13/2.14 as a plain float64 loop: (N + 1, 2) points (wind, hair)."""
    points, wind, hair = [(0.0, 0.0)], 0.0, 0.0
    for j in range(shells):
        angle = force * math.pi * (j + base) / (2 * shells)
        wind += math.sin(angle) / shells
        hair += math.cos(angle) / shells
        points.append((wind, hair))
    return np.array(points)


def loop_errors(tip_of, curve_of, shells: int, base: int, forces) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Float64 loops over ``forces``: |tip − summation tip|, max over shells k of
    |curve(f, k/N) − P_k| and |polyline length − 1|, for callables tip_of(f) and curve_of(f, u)."""
    ends, curves, lengths = [], [], []
    for force in forces:
        points = loop_summation(float(force), shells, base)
        approx = [curve_of(float(force), k / shells) for k in range(shells + 1)]
        ends.append(math.dist(tip_of(float(force)), points[-1]))
        curves.append(max(math.dist(p, q) for p, q in zip(approx, points)))
        lengths.append(abs(sum(math.dist(approx[k], approx[k + 1]) for k in range(shells)) - 1.0))
    return np.array(ends), np.array(curves), np.array(lengths)


POLY = PolynomialBend(
    wind=jnp.array([[0.05, 0.78, 0.0], [0.0, 0.01, -0.17]]), hair=jnp.array([[0.0, -0.04, -0.4], [0.0, 0.03, 0.01]])
)
FAMILIES = {
    "thesis": THESIS_BEND,
    "control": ControlPointBend(THESIS_BEND, wind_control=jnp.array([0.01, 0.06]), hair_control=jnp.array([0.01, 0.06])),
    "poly": POLY,
    "exact": ExactBend(shells=16.0, index_base=1.0),
}


@pytest.mark.parametrize("base", [0, 1])
@pytest.mark.parametrize("shells", [4, 16])
def test_summation_matches_loop_and_keeps_length(shells, base):
    wind, hair = summation_curve(FORCES, shells, index_base=base)
    assert wind.shape == hair.shape == (FORCES.size, shells + 1)
    for row, force in enumerate(FORCES):
        reference = loop_summation(float(force), shells, base)
        np.testing.assert_allclose(np.stack([wind[row], hair[row]], -1), reference, atol=3e-7)
    points = np.stack([np.asarray(wind, np.float64), np.asarray(hair, np.float64)], -1)
    np.testing.assert_allclose(np.linalg.norm(np.diff(points, axis=1), axis=-1).sum(-1), 1.0, atol=2e-6)


def test_summation_hand_values_for_four_shells():
    s = math.sin
    c = math.cos
    p = math.pi
    wind, hair = summation_curve(1.0, 4, index_base=1)
    # i = 1..4 at f = 1: angles π/8, π/4, 3π/8, π/2.
    np.testing.assert_allclose(wind[-1], (s(p / 8) + s(p / 4) + s(3 * p / 8) + 1.0) / 4, rtol=1e-6)
    np.testing.assert_allclose(hair[-1], (c(p / 8) + c(p / 4) + c(3 * p / 8) + 0.0) / 4, rtol=1e-6)
    np.testing.assert_allclose(wind[1], s(p / 8) / 4, rtol=1e-6)
    wind, hair = summation_curve(1.0, 4, index_base=0)
    # i = 0..3: the first segment is unbent, the tip mirrors base 1 (sin ↔ cos).
    np.testing.assert_allclose([wind[1], hair[1]], [0.0, 0.25], atol=1e-7)
    np.testing.assert_allclose([wind[-1], hair[-1]], [0.5034174, 0.7534174], atol=1e-6)
    wind, hair = summation_curve(0.5, 4, index_base=1)
    np.testing.assert_allclose(wind[-1], sum(s(0.5 * p * i / 8) for i in range(1, 5)) / 4, rtol=1e-6)


@pytest.mark.parametrize("name", list(FAMILIES))
def test_every_family_is_straight_at_zero_force(name):
    u = jnp.linspace(0.0, 1.0, 9)
    wind, hair = FAMILIES[name].offsets(u, 0.0)
    np.testing.assert_allclose(wind, 0.0, atol=1e-7)
    np.testing.assert_allclose(hair, u, atol=1e-6)
    wind, hair = summation_curve(0.0, 8, index_base=1)
    np.testing.assert_allclose(wind, 0.0, atol=0)
    np.testing.assert_allclose(hair, np.arange(9) / 8, atol=1e-7)


@pytest.mark.parametrize("base", [0, 1])
@pytest.mark.parametrize("shells", [4, 16])
def test_exact_bend_is_the_summation(shells, base):
    bend = ExactBend(shells=float(shells), index_base=float(base))
    u = jnp.arange(shells + 1) / shells
    wind, hair = bend.offsets(u, FORCES[:, None])
    target_wind, target_hair = summation_curve(FORCES, shells, index_base=base)
    np.testing.assert_allclose(wind, target_wind, atol=1e-6)
    np.testing.assert_allclose(hair, target_hair, atol=1e-6)
    tip = np.stack(bend.end_point(FORCES), -1)
    np.testing.assert_allclose(tip, np.stack([target_wind[:, -1], target_hair[:, -1]], -1), atol=1e-6)


def test_polynomial_bend_against_numpy_formula():
    u = np.linspace(0, 1, 7)
    for force in FORCES:
        wind, hair = POLY.offsets(u, force)
        W, H = np.asarray(POLY.wind, np.float64), np.asarray(POLY.hair, np.float64)
        ref_wind = sum(W[m, j] * force ** (2 * m + 1) * u ** (j + 1) for m in range(2) for j in range(3))
        ref_hair = u + sum(H[m, j] * force ** (2 * m + 2) * u ** (j + 1) for m in range(2) for j in range(3))
        np.testing.assert_allclose(wind, ref_wind, atol=1e-6)
        np.testing.assert_allclose(hair, ref_hair, atol=1e-6)
    np.testing.assert_allclose(np.stack(POLY.end_point(FORCES)), np.stack(POLY.offsets(np.ones(5), FORCES)), atol=0)


def test_control_point_bend_with_zero_control_is_the_shader_form():
    plain = ControlPointBend(THESIS_BEND, wind_control=jnp.zeros(2), hair_control=jnp.zeros(2))
    u = jnp.linspace(0, 1, 5)[None, :]
    np.testing.assert_allclose(np.stack(plain.offsets(u, FORCES[:, None])), np.stack(THESIS_BEND.offsets(u, FORCES[:, None])), atol=1e-7)


@pytest.mark.parametrize("name", list(FAMILIES))
def test_families_under_jit_vmap_and_in_bend_offset(name):
    bend = FAMILIES[name]
    u = jnp.linspace(0, 1, 6)
    reference = np.stack([np.stack(bend.offsets(np.asarray(u), float(f))) for f in FORCES[[1, 3]]], 1)
    jitted = jnp.stack(jax.jit(lambda b, f: b.offsets(u[None, :], f[:, None]))(bend, FORCES))
    mapped = jnp.stack(jax.jit(jax.vmap(lambda f: jnp.stack(bend.offsets(u, f)), out_axes=1))(FORCES))
    np.testing.assert_allclose(jitted[:, [1, 3]], reference, atol=1e-6)
    np.testing.assert_allclose(mapped, jitted, atol=1e-6)
    # bend_offset takes any family: T·hf·len + b·wf·len with b the unit wind direction
    # (|W| = f = 0.5; furfit normalises b at every force, unlike the listing).
    T = jnp.array([0.0, 0.0, 1.0])
    wind = jnp.array([0.5, 0.0, 0.0])
    offset, (wf, hf) = jax.jit(lambda b: (bend_offset(T, wind, 0.75, 2.0, b), b.offsets(0.75, 0.5)))(bend)
    np.testing.assert_allclose(offset, [2.0 * wf, 0.0, 2.0 * hf], atol=1e-6)


@pytest.mark.parametrize("name", list(FAMILIES))
def test_gradients_finite_and_match_finite_differences(name):
    bend = FAMILIES[name]

    @jax.jit
    def tip(force):
        wind, hair = bend.offsets(0.6, force)
        return wind + 2.0 * hair

    grad = jax.jit(jax.grad(tip))
    for force in (0.0, 0.4, 0.9):
        slope = grad(jnp.float32(force))
        assert np.isfinite(slope)
        if force > 0:
            numeric = (tip(force + 1e-2) - tip(force - 1e-2)) / 2e-2
            np.testing.assert_allclose(float(slope), float(numeric), rtol=1e-2, atol=1e-3)
    coefficient_grads = jax.jit(jax.grad(lambda b: jnp.sum(jnp.stack(b.offsets(jnp.linspace(0, 1, 5), 0.7)))))(bend)
    assert all(np.all(np.isfinite(leaf)) for leaf in jax.tree.leaves(coefficient_grads))


def test_summation_gradient_matches_finite_difference():
    @jax.jit
    def tip_distance(force):
        wind, hair = summation_curve(force, 16, index_base=0)
        return wind[-1] ** 2 + hair[-1]

    grad = jax.jit(jax.grad(tip_distance))
    for force in (0.0, 0.5):
        numeric = (tip_distance(force + 1e-2) - tip_distance(force - 1e-2)) / 2e-2
        np.testing.assert_allclose(float(grad(jnp.float32(force))), float(numeric), rtol=1e-2, atol=1e-3)


def test_bad_arguments_are_rejected():
    with pytest.raises(InvalidInput, match="shells"):
        summation_curve(0.5, 0)
    with pytest.raises(InvalidInput, match="index_base"):
        summation_curve(0.5, 4, index_base=2)
    with pytest.raises(InvalidInput, match="shells"):
        ExactBend(shells=0.0)
    assert isinstance(THESIS_BEND, BendCoefficients) and THESIS_BEND.as_dict() == dict(zip("abcd", THESIS_BEND.as_tuple()))

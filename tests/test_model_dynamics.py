"""Dynamics (eqs. 2.12, 3.7–3.13, listing of ch. 5.2.1): against a float64 numpy
transcription of ``fVertex::updateForce``, rest and steady states, the per-second form
at 30 and 300 steps per second, vmap over vertices and gradients."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from furfit._errors import InvalidInput
from furfit.model import DynamicsConstants, DynamicsState, dynamics_step

LISTING = DynamicsConstants()
PER_SECOND = DynamicsConstants(per_second=True)


def listing_reference(force, world_pos, current, normal, weight, wind):
    """fVertex::updateForce with identity matrices, one vertex, float64, plain Python."""
    gravity = np.array([0.0, -(0.45 + weight / 4.0), 0.0])
    temp = (world_pos - current) * 1.5
    movement = temp - normal * temp.dot(normal)
    length = np.linalg.norm(movement)
    movement = movement / length * np.linalg.norm(temp) if length > 0 else np.zeros(3)
    momentum = movement - force
    full = gravity + wind + movement + momentum
    return force * 0.85 + full * 0.15


def _vertices(count=5, seed=0):
    rng = np.random.default_rng(seed)
    positions = rng.normal(size=(count, 3)).astype(np.float32)
    normals = rng.normal(size=(count, 3))
    normals = (normals / np.linalg.norm(normals, axis=1, keepdims=True)).astype(np.float32)
    mass = rng.uniform(0.0, 1.0, count).astype(np.float32)
    return positions, normals, mass


def test_matches_listing_transcription():
    positions, normals, mass = _vertices()
    rng = np.random.default_rng(1)
    wind = np.array([0.3, 0.0, -0.2], np.float32)
    state = DynamicsState.at_rest(positions)
    reference = [np.zeros(3) for _ in positions]
    previous = positions.astype(np.float64)
    current = positions
    for _ in range(6):
        current = (current + 0.05 * rng.normal(size=current.shape)).astype(np.float32)
        state = dynamics_step(state, current, normals, mass, 1 / 30, LISTING, wind=wind)
        reference = [
            listing_reference(reference[v], previous[v], current[v].astype(np.float64), normals[v].astype(np.float64), float(mass[v]), wind.astype(np.float64))
            for v in range(len(positions))
        ]
        previous = current.astype(np.float64)
    np.testing.assert_allclose(np.asarray(state.force), np.stack(reference), atol=2e-5)
    np.testing.assert_array_equal(np.asarray(state.position), current)


def test_rest_without_wind_bends_only_down_under_gravity():
    positions, normals, mass = _vertices()
    state = DynamicsState.at_rest(positions)
    for _ in range(120):
        state = dynamics_step(state, positions, normals, mass, 1 / 30, LISTING)
    force = np.asarray(state.force)
    np.testing.assert_array_equal(force[:, [0, 2]], 0.0)
    assert np.all(force[:, 1] < 0.0)
    # The listing's momentum (movement - F) halves the steady force: F* = 0.15 G / (1 - 0.7).
    np.testing.assert_allclose(force[:, 1], -(0.45 + mass / 4.0) / 2.0, rtol=1e-4)


@pytest.mark.parametrize(
    "constants, share",
    [(DynamicsConstants(momentum=0.0), 1.0), (LISTING, 0.5), (DynamicsConstants(momentum_form="equation"), 1.0)],
    ids=["no-momentum", "listing", "eq-3.11"],
)
def test_lagged_force_converges_to_constant_applied_force(constants, share):
    positions, normals, mass = _vertices(3)
    wind = np.array([0.4, 0.1, 0.0], np.float32)
    applied = wind[None, :] + np.stack([np.zeros(3), -(0.45 + mass / 4.0), np.zeros(3)], 1)
    state = DynamicsState.at_rest(positions)
    distances = []
    for _ in range(150):
        state = dynamics_step(state, positions, normals, mass, 1 / 30, constants, wind=wind)
        distances.append(np.abs(np.asarray(state.force) - share * applied).max())
    assert distances[-1] < 1e-5
    assert np.all(np.diff(distances) <= 1e-7)  # the lag approaches monotonically


def _moving_run(rate, seconds, constants):
    positions, normals, mass = _vertices(4, seed=3)
    velocity = np.array([[0.6, -0.2, 0.1]], np.float32)
    wind = np.array([0.0, 0.0, 0.5], np.float32)
    state = DynamicsState.at_rest(positions)
    steps = int(round(seconds * rate))
    for step in range(1, steps + 1):
        state = dynamics_step(state, positions + velocity * (step / rate), normals, mass, 1.0 / rate, constants, wind=wind)
    return state


def test_per_second_form_same_state_at_30_and_300_steps_per_second():
    slow, fast = _moving_run(30, 0.5, PER_SECOND), _moving_run(300, 0.5, PER_SECOND)
    assert np.abs(np.asarray(slow.force)).max() > 0.1  # something happened
    np.testing.assert_allclose(np.asarray(fast.force), np.asarray(slow.force), atol=2e-5)
    np.testing.assert_allclose(np.asarray(fast.position), np.asarray(slow.position), atol=1e-5)
    # The per-frame listing does not have this property: the same motion settles differently.
    assert np.abs(np.asarray(_moving_run(300, 0.1, LISTING).force) - np.asarray(_moving_run(30, 0.1, LISTING).force)).max() > 0.05


def test_per_second_at_reference_rate_is_the_listing():
    per_frame, per_second = _moving_run(30, 0.2, LISTING), _moving_run(30, 0.2, PER_SECOND)
    np.testing.assert_allclose(np.asarray(per_second.force), np.asarray(per_frame.force), atol=1e-5)


def test_vmap_over_vertices_equals_loop_and_batch():
    positions, normals, mass = _vertices(6, seed=5)
    moved = positions + np.float32(0.1)
    wind = jnp.array([0.2, 0.0, 0.1])
    state = DynamicsState(force=jnp.full((6, 3), 0.1), position=jnp.asarray(positions), movement=jnp.zeros((6, 3)))
    batch = dynamics_step(state, moved, normals, mass, 1 / 30, PER_SECOND, wind=wind)

    def one(force, position, movement, new, normal, m):
        return dynamics_step(DynamicsState(force, position, movement), new, normal, m, 1 / 30, PER_SECOND, wind=wind).force

    mapped = jax.vmap(one)(state.force, state.position, state.movement, moved, normals, mass)
    looped = [one(state.force[v : v + 1], state.position[v : v + 1], state.movement[v : v + 1], moved[v : v + 1], normals[v : v + 1], mass[v : v + 1])[0] for v in range(6)]
    np.testing.assert_allclose(np.asarray(mapped), np.stack(looped), atol=1e-6)
    np.testing.assert_allclose(np.asarray(batch.force), np.stack(looped), atol=1e-6)


def test_gradient_matches_finite_difference():
    positions, normals, mass = _vertices(3, seed=7)

    def loss(wind, shift):
        state = DynamicsState.at_rest(positions)
        for step in range(1, 4):
            state = dynamics_step(state, positions + shift * step, normals, mass, 1 / 60, PER_SECOND, wind=wind)
        return jnp.sum(state.force**2)

    wind, shift = jnp.array([0.3, 0.1, -0.2]), jnp.array([0.02, -0.01, 0.03])
    grad_wind, grad_shift = jax.grad(loss, argnums=(0, 1))(wind, shift)
    assert np.all(np.isfinite(grad_wind)) and np.all(np.isfinite(grad_shift))
    for grad, argnum in ((grad_wind, 0), (grad_shift, 1)):
        for axis in range(3):
            step = jnp.zeros(3).at[axis].set(1e-3)
            args = [wind, shift]
            plus, minus = list(args), list(args)
            plus[argnum], minus[argnum] = args[argnum] + step, args[argnum] - step
            numeric = (loss(*plus) - loss(*minus)) / 2e-3
            np.testing.assert_allclose(float(grad[axis]), float(numeric), rtol=2e-2, atol=2e-3)
    # At rest (zero movement) the normalisation in eq. 3.8 must not give NaN gradients.
    assert np.all(np.isfinite(jax.grad(loss, argnums=1)(wind, jnp.zeros(3))))


def test_bad_constants_and_dt_are_rejected():
    with pytest.raises(InvalidInput, match="lag"):
        DynamicsConstants(lag=1.0)
    with pytest.raises(InvalidInput, match="momentum_form"):
        DynamicsConstants(momentum_form="newton")
    with pytest.raises(InvalidInput, match="per_second"):
        DynamicsConstants(per_second=True, lag=0.4)  # 0.4 - 0.6 < 0: the recurrence oscillates
    positions, normals, mass = _vertices(2)
    with pytest.raises(InvalidInput, match="dt"):
        dynamics_step(DynamicsState.at_rest(positions), positions, normals, mass, 0.0, PER_SECOND)

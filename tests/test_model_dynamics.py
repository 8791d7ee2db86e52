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


# --- gusts: a turbulent wind added to eq. 3.12's Ev ------------------------------------------

from furfit.model import gust_components, gust_wind, von_karman_spectrum  # noqa: E402

GUST_KEY = jax.random.key(7)


def test_gust_matches_a_numpy_sum_of_sinusoids():
    frequencies, amplitudes, directions, phases = (np.asarray(a, np.float64) for a in gust_components(GUST_KEY))
    times = np.array([0.0, 0.4, 3.3, 17.0])
    reference = 0.6 * np.sin(2 * np.pi * frequencies * times[:, None] + phases) * amplitudes @ directions
    np.testing.assert_allclose(np.asarray(gust_wind(GUST_KEY, times, strength=0.6)), reference, atol=2e-5)
    assert np.asarray(gust_wind(GUST_KEY, 3.3)).shape == (3,)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1.0, atol=1e-6)
    assert np.all(np.diff(frequencies) > 0) and frequencies[0] >= 0.05 and frequencies[-1] <= 3.0


def test_gust_under_jit_and_vmap_over_keys_and_times():
    keys = jax.random.split(GUST_KEY, 4)
    times = jnp.linspace(0.0, 5.0, 7)
    batched = jax.vmap(lambda key: gust_wind(key, times, strength=0.5))(keys)
    looped = np.stack([np.asarray(gust_wind(key, times, strength=0.5)) for key in keys])
    np.testing.assert_allclose(np.asarray(batched), looped, atol=1e-6)
    over_times = jax.vmap(lambda t: gust_wind(GUST_KEY, t, strength=0.5))(times)
    np.testing.assert_allclose(np.asarray(over_times), np.asarray(gust_wind(GUST_KEY, times, strength=0.5)), atol=1e-6)
    jitted = jax.jit(lambda key, t, s: gust_wind(key, t, strength=s))  # inside another jit, strength traced
    np.testing.assert_allclose(np.asarray(jitted(GUST_KEY, times, 0.5)), np.asarray(gust_wind(GUST_KEY, times, strength=0.5)), atol=1e-6)
    assert not np.allclose(looped[0], looped[1])  # another key, another gust


def test_gust_gradient_matches_finite_difference():
    time, step = 2.5, 1e-3
    derivative = np.asarray(jax.jacfwd(lambda t: gust_wind(GUST_KEY, t, strength=0.8))(time))
    difference = (np.asarray(gust_wind(GUST_KEY, time + step, strength=0.8)) - np.asarray(gust_wind(GUST_KEY, time - step, strength=0.8))) / (2 * step)
    np.testing.assert_allclose(derivative, difference, rtol=2e-2, atol=2e-3)
    by_strength = np.asarray(jax.jacfwd(lambda s: gust_wind(GUST_KEY, time, strength=s))(0.8))
    np.testing.assert_allclose(by_strength, np.asarray(gust_wind(GUST_KEY, time, strength=1.0)), atol=1e-6)  # linear in strength


def test_gust_statistics_rms_mean_and_von_karman_spectrum():
    rate, seconds, strength = 20.0, 2000.0, 0.7
    times = np.arange(0.0, seconds, 1.0 / rate)
    for key in jax.random.split(GUST_KEY, 3):
        gust = np.asarray(gust_wind(key, times, strength=strength), np.float64)
        # the root-mean-square magnitude is the strength, the mean is zero
        assert np.sqrt(np.mean(np.sum(gust**2, axis=1))) == pytest.approx(strength, rel=0.03)
        assert np.all(np.abs(gust.mean(axis=0)) < 0.03 * strength)
        # the periodogram puts the components' share of the power below the corner frequency
        frequencies, amplitudes, directions, _ = (np.asarray(a, np.float64) for a in gust_components(key))
        power = np.abs(np.fft.rfft(gust[:, 0])) ** 2
        bins = np.fft.rfftfreq(len(times), 1.0 / rate)
        measured = power[(bins > 0) & (bins < 0.3)].sum() / power[bins > 0].sum()
        weights = (amplitudes * directions[:, 0]) ** 2
        assert measured == pytest.approx(weights[frequencies < 0.3].sum() / weights.sum(), abs=0.03)
    # power per hertz follows the von Kármán shape: flat below the corner, f^(-5/3) well above it
    frequencies, amplitudes, _, _ = (np.asarray(a, np.float64) for a in gust_components(GUST_KEY, components=32))
    edges = np.geomspace(0.05, 3.0, 33)
    density = amplitudes**2 / 2 / np.diff(edges)
    shape = np.asarray(von_karman_spectrum(frequencies), np.float64)
    np.testing.assert_allclose(density / density[0], shape / shape[0], rtol=1e-4)
    high = frequencies > 1.2
    slope = np.polyfit(np.log(frequencies[high]), np.log(density[high]), 1)[0]
    assert slope == pytest.approx(-5.0 / 3.0, abs=0.15)


def test_a_constant_wind_settles_but_gusts_keep_the_fur_moving_over_100_frames():
    positions, normals, mass = _vertices()
    wind = np.array([0.4, 0.0, 0.2], np.float32)
    forces = {}
    for strength in (0.0, 0.5):
        state = DynamicsState.at_rest(positions)
        history = []
        for frame in range(100):
            gusted = wind + np.asarray(gust_wind(GUST_KEY, frame / 30.0, strength=strength))
            state = dynamics_step(state, positions, normals, mass, 1 / 30, LISTING, wind=gusted)
            history.append(np.asarray(state.force))
        forces[strength] = np.stack(history)
    change = {s: np.abs(np.diff(f[50:], axis=0)).max(axis=(1, 2)) for s, f in forces.items()}
    assert change[0.0].max() < 1e-5  # the thesis's constant wind: still after ~20 frames
    assert np.all(change[0.5][-20:] > 1e-4) and forces[0.5][50:].std(axis=0).mean() > 0.02  # still moving at frame 100

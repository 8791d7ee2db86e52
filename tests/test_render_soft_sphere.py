"""The soft renderer's furry sphere: fur where the sphere (and its shells) are, the
background elsewhere, the lit side brighter, finite gradients for the lighting weights,
jit equal to eager."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from furfit.model import FurParams, GeneratorSettings
from furfit.render import LightingWeights
from furfit.render._soft import soft_shell_maps
from furfit.render._soft_sphere import SphereView, render_sphere_soft

SETTINGS = GeneratorSettings(shells=8, size=32, fin_height=8, max_hairs=200)
VIEW = SphereView(height=40, width=40, radius=14.0, fur_length=6.0, light_direction=jnp.array([1.0, 0.0, 0.3]), background=jnp.array([0.0, 0.0, 1.0]))


@pytest.fixture(scope="module")
def maps():
    return jax.jit(lambda key: soft_shell_maps(key, FurParams(0.9, 0.6, 0.3), settings=SETTINGS))(jax.random.key(1))


def test_sphere_covers_the_disc_and_is_lit_from_the_light(maps):
    image = np.asarray(jax.jit(render_sphere_soft)(maps, VIEW))
    np.testing.assert_allclose(image, np.asarray(render_sphere_soft(maps, VIEW)), atol=2e-6)
    rows, cols = np.mgrid[:40, :40]
    r = np.hypot(cols + 0.5 - 20, rows + 0.5 - 20)
    outside = r > 14 + 6 * math.cos(VIEW.comb_tilt) + 1
    np.testing.assert_allclose(image[outside], np.tile([0.0, 0.0, 1.0], (outside.sum(), 1)))  # background
    inside = r < 12
    assert np.all(image[inside, 2] < 0.9)  # the blue background does not show through the skin
    luminance = image @ np.array([0.2126, 0.7152, 0.0722])
    right, left = inside & (cols > 24), inside & (cols < 16)
    assert luminance[right].mean() > 1.5 * luminance[left].mean()  # light from +x


def test_sphere_gradients_reach_the_lighting_weights(maps):
    names = ("ambient", "diffuse", "lambert", "specular", "exponent", "shell_shadow_offset")

    def loss(values):
        weights = LightingWeights(**dict(zip(names, values)))
        return jnp.mean(render_sphere_soft(maps, VIEW, weights=weights))

    values = jnp.array([0.2, 0.35, 0.2, 0.25, 20.0, 0.5])
    grad = np.asarray(jax.jit(jax.grad(loss))(values))
    eps = 1e-3
    steps = eps * jnp.eye(len(names))
    ends = np.asarray(jax.jit(jax.vmap(loss))(jnp.concatenate([values + steps, values - steps])))
    fd = (ends[: len(names)] - ends[len(names) :]) / (2 * eps)
    assert np.all(np.isfinite(grad)) and np.all(np.abs(grad[:4]) > 1e-4)
    np.testing.assert_allclose(grad, fd, rtol=2e-2, atol=2e-5)

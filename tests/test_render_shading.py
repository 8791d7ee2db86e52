"""The shading equations of ``furfit.render._shading`` against values worked out by hand
from each equation (docs/equations.md: 2.1–2.4, the Lambert and ambient terms, 3.3, 3.4, 5.1,
3.5, the bend direction of 3.16), then under jit, vmap and float64 finite differences."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from furfit.render import _shading as sh

UP = jnp.array([0.0, 0.0, 1.0])
X = jnp.array([1.0, 0.0, 0.0])
L = jnp.array([0.6, 0.0, 0.8])  # unit: T·L = 0.8 for T = UP, 0.6 for T = X


def close(a, b, tol=1e-6):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=tol, atol=tol)


def test_eq_2_1_projection_to_normal_plane():
    close(sh.project_to_normal_plane(L, UP), [0.6, 0.0, 0.0])  # L − 0.8·T
    close(sh.project_to_normal_plane(L, X), [0.0, 0.0, 0.8])  # L − 0.6·T


def test_eq_2_2_kajiya_diffuse_is_one_minus_cos_squared():
    close(sh.kajiya_diffuse(UP, L), 1 - 0.8**2)
    close(sh.kajiya_diffuse(X, L), 1 - 0.6**2)
    close(sh.kajiya_diffuse(UP, jnp.array([0.6, 0.0, -0.8])), 0.36)  # sign of T·L does not matter
    close(sh.kajiya_diffuse(UP, UP), 0.0)  # light along the hair
    close(sh.kajiya_diffuse(UP, jnp.array([0.0, 2.0, 0.0])), 4.0)  # not clamped above: (L − (T·L)T)·L


def test_eq_2_3_half_vector():
    close(sh.half_vector(X, jnp.array([0.0, 1.0, 0.0])), [1 / math.sqrt(2), 1 / math.sqrt(2), 0.0])
    close(sh.half_vector(L, L), L)
    assert np.all(np.isfinite(np.asarray(sh.half_vector(X, -X))))  # L = −V: safe, no NaN


def test_eq_2_4_kajiya_specular():
    H = jnp.array([0.6, 0.0, 0.8])
    close(sh.kajiya_specular(UP, H, 2.0), (1 - 0.64) ** 2)
    close(sh.kajiya_specular(X, H, 3.0), (1 - 0.36) ** 3, tol=1e-5)
    close(sh.kajiya_specular(X, UP, 50.0), 1.0)  # H ⟂ T: full highlight
    close(sh.kajiya_specular(UP, UP, 50.0), 0.0)  # H ∥ T: none (base 0, not NaN)
    close(sh.kajiya_specular(X, H, 0.0), 1.0)  # n = 0 with base > 0


def test_lambert_and_eq_3_3_light_factor():
    close(sh.lambert(UP, L), 0.8)
    close(sh.lambert(-UP, L), 0.0)
    close(sh.light_factor(UP, L), 0.2)  # 1 − max(T·L, 0)
    close(sh.light_factor(-UP, L), 1.0)


@pytest.mark.parametrize(
    "h, d, F, shell, fin",
    [
        (0.35, 0.8, 0.5, 0.5, 0.5),  # raw (4·0.35/0.8 − 1.5)/0.5 = 0.5, inside both ranges
        (0.1, 0.8, 0.5, 0.2, 0.0),  # raw −2: clamped to 1 − d on shells, 0 on fins
        (0.5, 0.8, 0.5, 1.0, 1.0),  # raw 2: clamped to 1
        (0.3, 0.5, 0.0, 1.0, 1.0),  # F = 0: light along the hair, no shadow
    ],
)
def test_eq_3_4_fur_over_fur_shadow(h, d, F, shell, fin):
    close(sh.fur_over_fur_shadow(h, d, F), shell)
    close(sh.fur_over_fur_shadow(h, d, F, fin=True), fin)


def test_eq_5_1_object_over_fur_shadow():
    T = jnp.array([0.0, 0.0, -1.0])
    close(sh.object_over_fur_shadow(UP, jnp.array([0.0, 0.6, -0.8]) * -1, 0.5), 1.0)  # L·T = 0.8: saturate(1.3)
    close(sh.object_over_fur_shadow(T, jnp.array([0.98, 0.0, 0.2]) / math.hypot(0.98, 0.2), 0.5), 0.5 - 0.2 / math.hypot(0.98, 0.2))
    close(sh.object_over_fur_shadow(T, UP, 0.5), 0.0)  # L·T = −1: saturate(−0.5)
    close(sh.object_over_fur_shadow(T, UP, 0.6), 0.0)
    close(sh.object_over_fur_shadow(X, L, 0.6), 1.0)  # 0.6 + 0.6 → 1


def test_fur_light_listing_by_hand():
    # T = x, L = (0.6, 0, 0.8), V = z, exponent 2: D = 0.64, H = (0.6, 0, 1.8)/|·|, T·H = 0.6/√3.6
    # so S = (1 − 0.1)² = 0.81, Lambert 0.6, F = 0.4.
    w = sh.LightingWeights(exponent=2.0)
    direct = 0.35 * 0.64 + 0.20 * 0.6 + 0.25 * 0.81
    # h = 0.35, d = 0.8: eq. 3.4 raw = (1.75 − 1.2)/0.4 = 1.375 → 1; eq. 5.1: saturate(1.1) = 1.
    close(sh.fur_light(X, L, UP, 0.35, 0.8, w), [0.2 + direct] * 3, tol=1e-5)
    # h = 0.1: raw = (0.5 − 1.2)/0.4 → clamped to 1 − d = 0.2 on shells, 0 on fins.
    colour = jnp.array([1.0, 0.5, 0.0])
    close(sh.fur_light(X, L, UP, 0.1, 0.8, w, colour), 0.2 + direct * 0.2 * np.array([1.0, 0.5, 0.0]), tol=1e-5)
    close(sh.fur_light(X, L, UP, 0.1, 0.8, w, colour, fin=True), [0.2] * 3, tol=1e-5)
    # Eq. 5.1 binds: T = −x gives L·T = −0.6, saturate(−0.1) = 0 → ambient only.
    close(sh.fur_light(-X, L, UP, 0.9, 0.8, w), [0.2] * 3, tol=1e-5)


def test_skin_light_by_hand():
    # direct = (0.35 + 0.20 + 0.25)·0.8 = 0.64; pores: 1 − 0.5·0.5
    close(sh.skin_light(UP, L, 0.5), [(0.2 + 0.64) * 0.75] * 3)
    close(sh.skin_light(UP, -L, 0.0), [0.2] * 3)  # light below the skin
    w = sh.LightingWeights(ambient=0.1, pore_darkening=0.0)
    close(sh.skin_light(UP, L, 1.0, w, jnp.array([1.0, 0.0, 0.5])), 0.1 + 0.64 * np.array([1.0, 0.0, 0.5]))


@pytest.mark.parametrize("e, d, expected", [(1.0, 0.5, 2.0), (0.5, 0.5, 0.0), (0.75, 1.0, 1.5), (0.0, 0.5, 0.0), (0.9, 0.4, 1.5)])
def test_eq_3_5_existence_threshold(e, d, expected):
    close(sh.existence_threshold(e, d), expected)


def test_hair_tangent_and_decode_normal():
    close(sh.decode_normal(jnp.array([0.5, 0.5, 1.0])), UP)
    close(sh.decode_normal(jnp.array([0.8, 0.5, 0.9])), [0.6, 0.0, 0.8])  # (0.6, 0, 0.8) already unit
    close(sh.hair_tangent(jnp.array([0.6, 0.0, 0.8]), X, jnp.array([0.0, 1.0, 0.0]), UP), [0.6, 0.0, 0.8])
    # Any frame: z of the texel goes along the hair direction.
    close(sh.hair_tangent(UP, jnp.array([0.0, 1.0, 0.0]), UP, X), X)
    close(sh.hair_tangent(jnp.ones(3), X, jnp.array([0.0, 1.0, 0.0]), UP), np.ones(3) / math.sqrt(3))


def test_bent_hair_direction_eq_3_16_derivative():
    close(sh.bent_hair_direction(UP, X, 0.0, 0.4, 0.8), UP)  # at the root: T
    # u = ½, Hx = 0.8, Wx = 0.4: dhf = 2·0.8·½ + 1 − 1 = 0.8, dwf = 2·0.4·½ = 0.4
    close(sh.bent_hair_direction(UP, X, 0.5, 0.4, 0.8), np.array([0.4, 0.0, 0.8]) / math.hypot(0.4, 0.8))


def test_normalize_is_safe_at_zero():
    close(sh.normalize(jnp.array([3.0, 0.0, 4.0])), [0.6, 0.0, 0.8])
    value, grad = jax.value_and_grad(lambda v: jnp.sum(sh.normalize(v)))(jnp.zeros(3))
    assert np.isfinite(float(value)) and np.all(np.isfinite(np.asarray(grad)))


def _random_inputs(n, seed=0):
    rng = np.random.default_rng(seed)
    unit = lambda: (lambda v: v / np.linalg.norm(v, axis=-1, keepdims=True))(rng.normal(size=(n, 3)))  # noqa: E731
    return unit(), unit(), unit(), rng.uniform(0.0, 1.0, n), rng.uniform(0.2, 1.0, n)


def _fur_light_sum(T, Lv, V, h, d, weights):
    return sh.fur_light(T, Lv, V, h, d, weights) + sh.skin_light(T, Lv, h, weights)


def test_jit_and_vmap_equal_eager():
    T, Lv, V, h, d = (jnp.asarray(a, jnp.float32) for a in _random_inputs(64))
    w = sh.LightingWeights()
    eager = _fur_light_sum(T, Lv, V, h, d, w)
    close(jax.jit(_fur_light_sum)(T, Lv, V, h, d, w), eager, tol=1e-5)
    close(jax.vmap(_fur_light_sum, in_axes=(0, 0, 0, 0, 0, None))(T, Lv, V, h, d, w), eager, tol=1e-5)
    # vmap over the lighting weights too (a batch of fits).
    batch = jax.tree.map(lambda x: jnp.stack([jnp.asarray(x), 1.1 * jnp.asarray(x)]), w)
    both = jax.vmap(lambda ww: _fur_light_sum(T, Lv, V, h, d, ww))(batch)
    close(both[0], eager, tol=1e-5)
    close(both[1], _fur_light_sum(T, Lv, V, h, d, jax.tree.map(lambda x: 1.1 * x, w)), tol=1e-5)
    tangent = jax.vmap(sh.hair_tangent, in_axes=(0, None, None, 0))(V, X, jnp.array([0.0, 1.0, 0.0]), T)
    close(tangent, sh.hair_tangent(V, X, jnp.array([0.0, 1.0, 0.0]), T), tol=1e-6)


def test_gradients_match_central_differences_float64():
    with jax.enable_x64(True):
        T, Lv, V, h, d = (jnp.asarray(a, jnp.float64) for a in _random_inputs(32, seed=1))
        w = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), sh.LightingWeights(exponent=8.0))

        def loss(theta):
            weights = sh.LightingWeights(*theta[:8])
            shade = sh.fur_light(T, Lv, V, h, theta[8] * d, weights, fin=False)
            fin = sh.fur_light(T, Lv, V, h, theta[8] * d, weights, fin=True)
            bent = sh.bent_hair_direction(T, V, h, theta[9], theta[10])
            tangent = sh.hair_tangent(sh.decode_normal(0.5 + 0.4 * Lv), X, jnp.array([0.0, 1.0, 0.0]), bent)
            return jnp.sum(shade**2) + jnp.sum(fin) + jnp.sum(sh.skin_light(UP, Lv, h, weights)) + jnp.sum(tangent * V)

        theta = jnp.array([float(getattr(w, f)) for f in ("ambient", "diffuse", "lambert", "specular", "exponent", "shell_shadow_offset", "fin_shadow_offset", "pore_darkening")] + [1.0, 0.4, 0.8])
        grad = jax.grad(loss)(theta)
        eps = 1e-6
        fd = np.array([(loss(theta.at[i].add(eps)) - loss(theta.at[i].add(-eps))) / (2 * eps) for i in range(theta.size)])
        np.testing.assert_allclose(np.asarray(grad), fd, rtol=1e-5, atol=1e-7)
        assert np.all(np.abs(fd) > 0)  # every weight, density and both bend factors reach the light


def test_root_occlusion_by_hand_and_in_fur_light():
    """Beyond the thesis: 1 − strength·(1 − h), clipped h; strength 0 leaves fur_light's
    bytes as they were (a multiply by exactly 1)."""
    close(sh.root_occlusion(jnp.array([0.0, 0.25, 1.0, 1.5, -1.0]), 0.4), [0.6, 0.7, 1.0, 1.0, 0.6])
    w = sh.LightingWeights(exponent=2.0)
    plain = sh.fur_light(X, L, UP, 0.35, 0.8, w)
    assert np.array_equal(np.asarray(plain), np.asarray(sh.fur_light(X, L, UP, 0.35, 0.8, sh.LightingWeights(exponent=2.0, occlusion=0.0))))
    close(sh.fur_light(X, L, UP, 0.35, 0.8, sh.LightingWeights(exponent=2.0, occlusion=0.5)), np.asarray(plain) * (1 - 0.5 * 0.65), tol=1e-6)
    h = jnp.linspace(0.0, 1.0, 9)
    close(jax.jit(sh.root_occlusion)(h, 0.3), sh.root_occlusion(h, 0.3))
    close(jax.vmap(sh.root_occlusion, in_axes=(0, None))(h, 0.3), sh.root_occlusion(h, 0.3))
    with jax.enable_x64(True):
        hh = jnp.linspace(0.05, 0.95, 7, dtype=jnp.float64)
        grad = jax.grad(lambda s: jnp.sum(sh.root_occlusion(hh, s) ** 2))(jnp.float64(0.3))
        eps = 1e-6
        fd = (jnp.sum(sh.root_occlusion(hh, 0.3 + eps) ** 2) - jnp.sum(sh.root_occlusion(hh, 0.3 - eps) ** 2)) / (2 * eps)
        np.testing.assert_allclose(float(grad), float(fd), rtol=1e-6)

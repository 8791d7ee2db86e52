"""Eq. 2.5, Banks self-shadowing: the JAX definition (reference, jit, vmap, gradient) and
its GLSL mirror (``#define BANKS_SHADOW`` in ``glsl/shading.glsl``), compared as
tests/test_render_shading_glsl.py compares the rest of the shading."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import test_render_shading_glsl as mirror
from furfit.render import _shading as sh

cases = mirror.cases


def test_banks_shadow_is_eq_2_5():
    h, s_min = np.linspace(0.0, 1.0, 9), np.linspace(0.1, 0.9, 9)
    expected = (h / 1.0) * (1.0 - s_min) + s_min  # (Dcur / Dmax)(1 − Smin) + Smin
    np.testing.assert_allclose(sh.banks_shadow(h, s_min), expected, rtol=1e-6)
    np.testing.assert_allclose(jax.jit(sh.banks_shadow)(h, s_min), expected, rtol=1e-6)
    np.testing.assert_allclose(jax.vmap(sh.banks_shadow)(jnp.asarray(h), jnp.asarray(s_min)), expected, rtol=1e-6)
    assert sh.banks_shadow(0.0, 0.3) == pytest.approx(0.3) and sh.banks_shadow(1.0, 0.3) == pytest.approx(1.0)
    grad = jax.grad(lambda x: sh.banks_shadow(x[0], x[1]))(jnp.array([0.4, 0.25]))
    step = 1e-3
    finite = [(sh.banks_shadow(0.4 + step, 0.25) - sh.banks_shadow(0.4 - step, 0.25)) / (2 * step),
              (sh.banks_shadow(0.4, 0.25 + step) - sh.banks_shadow(0.4, 0.25 - step)) / (2 * step)]  # fmt: skip
    np.testing.assert_allclose(grad, finite, rtol=1e-3)


def test_banks_differs_from_eq_3_4_in_fur_light(cases):
    T, L, V, h, d = (jnp.asarray(a) for a in cases)
    eq_3_4 = sh.fur_light(T, L, V, h, d, mirror.WEIGHTS)
    banks = sh.fur_light(T, L, V, h, d, mirror.WEIGHTS, banks=True)
    assert float(jnp.abs(banks - eq_3_4).max()) > 0.05


@pytest.mark.parametrize("fin", [False, True], ids=["shell", "fin"])
def test_banks_glsl_mirror_matches_jax(gl_ctx, cases, fin, monkeypatch):
    monkeypatch.setattr(mirror, "FRAGMENT", mirror.FRAGMENT.replace("{shading}", "#define BANKS_SHADOW\n{shading}"))
    T, L, V, h, d = (jnp.asarray(a) for a in cases)
    expected = np.asarray(sh.fur_light(T, L, V, h, d, mirror.WEIGHTS, jnp.array([1.0, 0.7, 0.4]), fin=fin, banks=True))
    got = mirror._evaluate_glsl(gl_ctx, cases, 1 if fin else 0)[:, :3]
    np.testing.assert_allclose(got, expected, rtol=2e-4, atol=2e-5)
    assert np.ptp(expected) > 0.05

"""The soft-shell renderer (issue 5): its maps against the discrete generator's for the
same hairs, its patch render against the GL renderer on the same maps, jit/vmap against
eager, float64 finite differences for every parameter, and its input checks. Sizes are
small (32×32 maps, 8 shells, 120 hairs, 24×24 images) so that the module stays fast."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from furfit._errors import InvalidInput
from furfit.model import BendCoefficients, FurParams, GeneratorSettings, generate_typeset, place_hairs
from furfit.render import LightingWeights, PatchView
from furfit.render._soft import SoftMaps, drawn_shell_count, render_patch_soft, soft_render_patch, soft_shell_maps, window_size

SETTINGS = GeneratorSettings(shells=8, size=32, fin_height=8, max_hairs=120)
PARAMS = FurParams(density=0.8, thickness=0.6, curliness=0.6)
VIEW = PatchView(height=24, width=24, fur_length=12.0, wind=jnp.array([0.4, 0.2, 0.0]))
KEY = jax.random.key(4)


@pytest.fixture(scope="module")
def discrete():
    """The discrete generator's type set and placement for KEY."""
    return generate_typeset(KEY, PARAMS, settings=SETTINGS), place_hairs(KEY, PARAMS, settings=SETTINGS)


def _maps(typeset):
    shells = np.asarray(typeset.shells, np.float64) / 255.0
    return shells[..., 2], shells[..., 0], np.asarray(typeset.normals, np.float64) / 255.0


def test_straight_through_maps_equal_the_discrete_generators(discrete):
    typeset, placement = discrete
    maps = soft_shell_maps(KEY, PARAMS, settings=SETTINGS, mode="straight_through", placement=placement)
    alpha, variance, normals = _maps(typeset)
    covered = alpha > 0
    assert covered.sum() > 200  # a real test: hundreds of hair texels
    np.testing.assert_allclose(np.asarray(maps.alpha), alpha, atol=2e-6)  # the same discs, texel for texel (alpha ≤ 1 − 1e-6)
    np.testing.assert_allclose(np.asarray(maps.variance)[covered], variance[covered], atol=2e-5)
    np.testing.assert_allclose(np.asarray(maps.normals)[covered], normals[covered], atol=2.5 / 255)
    drawn = maps.drawn_shells
    assert drawn == drawn_shell_count(SETTINGS) and not alpha[drawn:].any()  # upper shells empty in both


def test_soft_maps_converge_to_the_discrete_ones_as_sigma_shrinks(discrete):
    typeset, placement = discrete
    alpha = _maps(typeset)[0]
    widths = (0.8, 0.08, 0.008)
    errors = [float(np.abs(np.asarray(soft_shell_maps(KEY, PARAMS, settings=SETTINGS, sigma=s, count_width=s, placement=placement).alpha) - alpha).mean()) for s in widths]
    assert all(a > b for a, b in zip(errors, errors[1:]))
    # Only entries within σ/2 of a quantisation step differ: the error shrinks like σ.
    assert errors[-1] < 0.02 * errors[0] and errors[-1] < 0.01 * alpha.mean()


def test_soft_render_matches_gl_on_the_same_maps(discrete, gl_ctx):
    from furfit.render._gl import render_patch_gl

    typeset, _ = discrete
    weights = LightingWeights(exponent=20.0, specular=0.4)
    gl = render_patch_gl(typeset, VIEW, weights=weights, ctx=gl_ctx)
    soft = np.asarray(render_patch_soft(SoftMaps.from_typeset(typeset), VIEW, weights=weights))
    assert gl.std() > 0.02  # fur, not a flat image
    # llvmpipe filters with 8-bit weights; the pipelines are otherwise the same.
    assert np.abs(gl - soft).mean() < 2e-3 and np.abs(gl - soft).max() < 0.05


def test_jit_and_vmap_equal_eager():
    keys = jax.random.split(KEY, 2)
    other = FurParams(0.4, 0.9, 0.2)

    def render(key, params):  # collisions left out: the generator's placement is host work
        return soft_render_patch(key, params, VIEW, settings=SETTINGS, placement=None)

    eager = np.asarray(render(keys[1], other))
    jitted = jax.jit(render)
    np.testing.assert_allclose(np.asarray(jitted(keys[1], other)), eager, atol=2e-6)
    # A batch of keys, and of keys and parameters together (FurParams leaves stacked).
    batch = jax.tree.map(lambda a, b: jnp.stack([jnp.asarray(a), jnp.asarray(b)]), PARAMS, other)
    both = np.asarray(jax.vmap(render)(keys, batch))
    np.testing.assert_allclose(both[1], eager, atol=2e-6)
    np.testing.assert_allclose(both[0], np.asarray(jitted(keys[0], PARAMS)), atol=2e-6)


# Every differentiable input of the soft patch render, as (name, getter, setter).
VIEW_FIELDS = ("fur_colour", "skin_colour", "exposure", "fur_length", "comb_tilt", "light_direction")
WEIGHT_FIELDS = ("ambient", "diffuse", "lambert", "specular", "exponent", "shell_shadow_offset", "pore_darkening")


def test_gradients_match_central_differences_float64():
    import equinox as eqx

    with jax.enable_x64(True):
        theta0, unravel = _parameter_vector()
        placement = jnp.asarray(place_hairs(KEY, PARAMS, settings=SETTINGS).attempt)  # a constant, as in the fitter
        rng = np.random.default_rng(0)
        probe = jnp.asarray(rng.uniform(0.5, 1.5, (VIEW.height, VIEW.width, 3)))

        def loss(theta):
            params, view, weights, bend = unravel(theta)
            # Two lights: one from the comb's side, one against it, where eq. 5.1's
            # object-over-fur shadow (and with it its offset) binds.
            against = eqx.tree_at(lambda v: v.light_direction, view, jnp.array([-0.8, 0.0, 0.6]) + 0.0 * view.light_direction)
            return sum(jnp.sum(probe * soft_render_patch(KEY, params, v, settings=SETTINGS, weights=weights, bend=bend, sigma=0.5, placement=placement)) for v in (view, against))

        grad = np.asarray(jax.jit(jax.grad(loss))(theta0))
        eps = 1e-6
        steps = eps * jnp.eye(theta0.size)
        ends = np.asarray(jax.jit(jax.vmap(loss))(jnp.concatenate([theta0 + steps, theta0 - steps])))
        fd = (ends[: theta0.size] - ends[theta0.size :]) / (2 * eps)
        names = _parameter_names()
        for name, g, f in zip(names, grad, fd):
            assert abs(g - f) <= 1e-5 * max(abs(f), 1.0), f"{name}: autodiff {g} vs finite difference {f}"
        # Every fur parameter, lighting weight and bend coefficient reaches the image.
        moved = {name for name, f in zip(names, fd) if abs(f) > 1e-6}
        assert {"density", "thickness", "curliness", "bend.a", "bend.b", "bend.c", "bend.d"} <= moved
        assert {f"weights.{w}" for w in WEIGHT_FIELDS} <= moved


def _parameter_names():
    names = ["density", "thickness", "curliness"]
    for field in VIEW_FIELDS:
        size = np.size(getattr(VIEW, field))
        names += [f"view.{field}"] if size == 1 else [f"view.{field}[{i}]" for i in range(size)]
    return names + [f"weights.{w}" for w in WEIGHT_FIELDS] + ["bend.a", "bend.b", "bend.c", "bend.d"]


def _parameter_vector():
    """All differentiable inputs as one float64 vector and its inverse."""
    import equinox as eqx

    sizes = [int(np.size(getattr(VIEW, f))) for f in VIEW_FIELDS]
    base_weights = LightingWeights(exponent=12.0, specular=0.4)
    bend = BendCoefficients(a=0.86, b=0.18, c=0.05, d=0.37)
    parts = [np.array([PARAMS.density, PARAMS.thickness, PARAMS.curliness])]
    parts += [np.ravel(np.asarray(getattr(VIEW, f), np.float64)) for f in VIEW_FIELDS]
    parts += [np.array([float(getattr(base_weights, w)) for w in WEIGHT_FIELDS]), np.array(bend.as_tuple())]
    theta = jnp.asarray(np.concatenate(parts), jnp.float64)

    def unravel(t):
        params = FurParams(t[0], t[1], t[2])
        at, values = 3, []
        for size in sizes:
            values.append(t[at] if size == 1 else t[at : at + size])
            at += size
        view = eqx.tree_at(lambda v: tuple(getattr(v, f) for f in VIEW_FIELDS), VIEW, tuple(values))
        view = eqx.tree_at(lambda v: v.wind, view, jnp.asarray(VIEW.wind, jnp.float64))
        weights = eqx.tree_at(lambda w: tuple(getattr(w, f) for f in WEIGHT_FIELDS), base_weights, tuple(t[at + i] for i in range(len(WEIGHT_FIELDS))))
        at += len(WEIGHT_FIELDS)
        return params, view, weights, BendCoefficients(t[at], t[at + 1], t[at + 2], t[at + 3])

    return theta, unravel


def test_window_is_bounded_and_options_are_checked():
    assert window_size(GeneratorSettings(), 0.5) == 14  # 2·⌊6·R(0) + σ/2⌋ + 4 texels per side
    assert window_size(GeneratorSettings(), 0.1) == 12
    with pytest.raises(InvalidInput, match="mode"):
        soft_shell_maps(KEY, PARAMS, settings=SETTINGS, mode="hard")
    with pytest.raises(InvalidInput, match="sigma"):
        soft_shell_maps(KEY, PARAMS, settings=SETTINGS, sigma=0.0)
    with pytest.raises(InvalidInput, match="placement"):
        soft_shell_maps(KEY, PARAMS, settings=SETTINGS, placement=np.zeros(7, np.int32))
    with pytest.raises(InvalidInput, match="density"):
        SoftMaps.from_typeset(type("T", (), {"shells": np.zeros((2, 16, 16, 3), np.uint8), "normals": np.zeros((2, 16, 16, 3), np.uint8), "manifest": {}})())


@pytest.mark.slow
def test_bias_against_generator_and_gl_stays_under_the_targets():
    """Issue 5's acceptance on a small grid: |z| of the fitter's statistics, soft render
    (default mode, with the generator's placement) against generator + GL over 8 seeds."""
    from furfit.validate import bias_report, measure_bias

    settings = GeneratorSettings(shells=16, size=64, max_hairs=400)
    view = PatchView(height=48, width=48, fur_length=24.0)
    rows, names = measure_bias([(0.3, 0.8, 0.3), (0.8, 0.3, 0.8)], seeds=8, settings=settings, view=view)
    report = bias_report(rows, names)
    assert report["bias_mean_z"] <= 0.5 and report["bias_max_z"] <= 2.0, report

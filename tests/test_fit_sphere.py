"""Lighting weights fitted to GL furry-sphere targets (furfit.fit._sphere, issue 6).

The fast tests use a 128-texel, 375-hair, 8-shell generator (the thesis's hair density
per texel) and 64×64 spheres of radius 24 pixels; the 6-case validation at the bench's
size is marked slow (``furfit bench fit --lighting sphere``)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from furfit import InvalidInput
from furfit.fit import _sphere as S
from furfit.validate import _sphere as V
from furfit.model import FurParams, GeneratorSettings
from furfit.render import LightingWeights, SphereView

SMALL_SETTINGS = GeneratorSettings(shells=8, size=128, max_hairs=375, thin_hairs=True)
FUR = FurParams(density=0.75, thickness=0.45, curliness=0.4)
BASE = SphereView(height=64, width=64, radius=24.0, pixels_per_texel=0.25, fur_length=8.0, exposure=2.5, skin_colour=jnp.array([0.12, 0.08, 0.06]))
VIEWS = tuple(V._lit(BASE, light) for light in ((0.577, 0.577, 0.577), (0.9, 0.0, 0.44), (0.577, -0.577, 0.577)))
TRUTH = LightingWeights(ambient=0.15, diffuse=0.4, lambert=0.1, specular=0.3, exponent=40.0)


@pytest.fixture(scope="module")
def typeset():
    from furfit.model import generate_typeset

    return generate_typeset(777, FUR, settings=SMALL_SETTINGS)


@pytest.fixture(scope="module")
def targets(_gl_context, typeset):
    """The type set (seed 777, never the fitter's key) drawn by GL under the three lights."""
    from furfit.render._gl import make_current

    make_current(_gl_context)
    return np.stack([V.gl_sphere_target(typeset, view, weights=TRUTH, ctx=_gl_context) for view in VIEWS])


@pytest.fixture(scope="module")
def fit(targets):
    return S.fit_sphere_lighting(targets, FUR, VIEWS, key=jax.random.key(0), settings=SMALL_SETTINGS, pools=2)


def _radius_of_pixels(height, width):
    x = np.arange(width) + 0.5 - width / 2.0
    y = height / 2.0 - np.arange(height) - 0.5
    X, Y = np.meshgrid(x, y)
    return X, Y, np.hypot(X, Y)


def test_region_weights_cover_rings_and_sectors_inside_the_mask():
    R = S.region_weights(64, 64, 24.0)
    assert R.shape == ((len(S.RING_EDGES) - 1) * S.SECTORS, 64 * 64)
    np.testing.assert_allclose(R.sum(axis=1), 1.0, rtol=1e-6)
    X, Y, r = _radius_of_pixels(64, 64)
    used = R.sum(axis=0) > 0
    assert r.reshape(-1)[used].max() < S.MASK_RADIUS * 24.0
    assert used.sum() == int((r < S.MASK_RADIUS * 24.0).sum())  # every masked pixel in exactly one region
    assert ((R > 0).sum(axis=0) <= 1).all()
    # Region 0 (innermost ring, first sector from −π): the explicit mean of its pixels.
    mine = (r < S.RING_EDGES[1] * 24.0) & (np.arctan2(Y, X) < -math.pi + 2 * math.pi / S.SECTORS)
    image = np.random.default_rng(0).random((64, 64, 3)).astype(np.float32)
    stats = np.asarray(S.sphere_statistics(image, R))
    np.testing.assert_allclose(stats[:3], image[mine].mean(axis=0), rtol=1e-5)
    # Under jit and vmap alike.
    batch = np.stack([image, 1.0 - image])
    np.testing.assert_allclose(np.asarray(jax.jit(jax.vmap(lambda im: S.sphere_statistics(im, R)))(batch))[0], stats, rtol=1e-5)


def test_sphere_model_matches_the_view():
    model = V.sphere_model(BASE, SMALL_SETTINGS.size)
    texels_per_unit = 24.0 / 0.25
    np.testing.assert_allclose(model.length, 8.0 / texels_per_unit, rtol=1e-5)
    normals = np.asarray(model.normals, np.float64)
    direction = np.asarray(model.direction, np.float64)
    off_pole = np.abs(normals[:, 1]) < 0.99
    np.testing.assert_allclose(np.einsum("ij,ij->i", normals, direction)[off_pole], math.cos(float(BASE.comb_tilt)), atol=1e-5)
    tangential = direction - math.cos(float(BASE.comb_tilt)) * normals
    assert (tangential[off_pole, 1] < 0).all()  # combed down (azimuth −π/2)
    # Fur texels per world unit at the +z face's centre: fur uv (repeats) × size per unit.
    tex = np.asarray(model.tex_coords, np.float64)
    faces, face_tex = np.asarray(model.faces), np.asarray(model.face_tex)
    centre = np.argmin(np.linalg.norm(np.asarray(model.positions)[faces].mean(axis=1) - [0, 0, 1], axis=1))
    p = np.asarray(model.positions, np.float64)[faces[centre]]
    uv = tex[face_tex[centre], 2:4] * SMALL_SETTINGS.size
    scale = np.linalg.norm(uv[1] - uv[0]) / np.linalg.norm((p[1] - p[0])[:2])
    np.testing.assert_allclose(scale, texels_per_unit, rtol=0.02)


def test_gl_sphere_target_is_a_lit_sphere(gl_ctx, typeset):
    image = V.gl_sphere_target(typeset, VIEWS[1], weights=TRUTH, ctx=gl_ctx)  # light from +x
    assert image.shape == (64, 64, 3) and image.dtype == np.float32
    assert np.isfinite(image).all() and image.min() >= 0.0 and image.max() <= 1.0
    X, Y, r = _radius_of_pixels(64, 64)
    lum = image.sum(axis=-1)
    fur_reach = 24.0 + 8.0 * 0.25 + 1.5  # skin radius + fur length in pixels + a pixel of edge
    assert (lum[r > fur_reach] == 0).all()  # black background outside the furry sphere
    assert (lum[r < 0.8 * 24.0] > 0).mean() > 0.95  # the disc is covered (skin or fur)
    disc = r < S.MASK_RADIUS * 24.0
    assert lum[disc & (X > 8)].mean() > 1.5 * lum[disc & (X < -8)].mean()  # the lit side is brighter


def test_fit_recovers_known_weights_on_a_gl_target(fit):
    assert fit.result == "successful", fit.starts
    assert np.isfinite(fit.loss)
    for name in ("ambient", "diffuse", "lambert", "specular"):
        assert abs(fit.values[name] - float(getattr(TRUTH, name))) <= 0.05, (name, fit.values)
    assert S.EXPONENT_BOUND[0] <= fit.values["exponent"] <= S.EXPONENT_BOUND[1]
    assert fit.weights.diffuse == pytest.approx(fit.values["diffuse"])
    assert fit.weights.shell_shadow_offset == LightingWeights().shell_shadow_offset  # unfitted ones kept
    assert len(fit.starts) == len(S.EXPONENT_STARTS)
    assert all(np.isfinite(s["loss"]) for s in fit.starts)


def test_residual_jacobian_matches_finite_differences(targets):
    maps = S._pooled_maps(jax.random.key(1), FUR, SMALL_SETTINGS, 1)
    base = jax.tree.map(jnp.asarray, LightingWeights())
    args = S._residual_args(targets, maps, VIEWS, base)
    _, jacobian, residuals = S._solver(S.WEIGHT_NAMES, 4, True)
    values = jnp.asarray([0.2, 0.3, 0.15, 0.25, 30.0])
    J = np.asarray(jacobian(values, args))
    assert J.shape == (targets.shape[0] * args[2].shape[0] * 3, 5)
    for i, step in enumerate((1e-2, 1e-2, 1e-2, 1e-2, 1.0)):
        e = jnp.zeros(5).at[i].set(step)
        fd = (np.asarray(residuals(values + e, args), np.float64) - np.asarray(residuals(values - e, args), np.float64)) / (2 * step)
        np.testing.assert_allclose(J[:, i], fd, rtol=0.05, atol=0.02 * np.abs(fd).max() + 1e-4)


def test_a_stopped_solve_reports_its_result_and_no_nan(targets):
    short = S.fit_sphere_lighting(targets, FUR, VIEWS, key=jax.random.key(0), settings=SMALL_SETTINGS, pools=1, max_steps=1, exponent_starts=(30.0,))
    assert short.result == "nonlinear_max_steps_reached"
    assert short.steps == 1
    assert np.isfinite(short.loss) and all(np.isfinite(v) for v in short.values.values())
    assert short.as_dict()["result"] == short.result


def test_bad_input_raises_naming_the_argument(targets, typeset):
    def fit(images=targets, views=VIEWS, **kw):
        return S.fit_sphere_lighting(images, FUR, views, key=jax.random.key(0), settings=SMALL_SETTINGS, **kw)

    with pytest.raises(InvalidInput, match="images must have shape"):
        fit(targets[:, :32])
    with pytest.raises(InvalidInput, match="images must have shape"):
        fit(targets[:2])  # two images, three views
    with pytest.raises(InvalidInput, match="NaN"):
        fit(np.where(targets > 0.5, np.nan, targets))
    with pytest.raises(InvalidInput, match="radius"):
        SphereView(radius=-3.0)
    with pytest.raises(InvalidInput, match="view.fur_length"):
        V.gl_sphere_target(typeset, V._lit(BASE.__class__(fur_length=-1.0), (0, 0, 1)))
    with pytest.raises(InvalidInput, match="view must be a SphereView"):
        V.gl_sphere_target(typeset, "front")
    with pytest.raises(InvalidInput, match="pools"):
        fit(pools=0)
    with pytest.raises(InvalidInput, match="fit_light"):
        fit(fit_light=True)
    with pytest.raises(InvalidInput, match="exponent_starts"):
        fit(exponent_starts=(1000.0,))
    with pytest.raises(InvalidInput, match="share height, width and radius"):
        fit(views=(VIEWS[0], V._lit(SphereView(height=64, width=64, radius=20.0), (0, 0, 1)), VIEWS[2]))
    with pytest.raises(InvalidInput, match="fur must be"):
        S.fit_sphere_lighting(targets, "rabbit", VIEWS, key=jax.random.key(0))


@pytest.mark.slow
def test_sphere_validation_every_weight_within_005():
    table = V.validate_sphere_lighting(cases=6)
    assert table["all_within_0.05"] == 1.0, V.format_sphere_lighting(table)
    assert table["results"] == ["successful"]
    # One light does not identify the weights; three do (Cramér–Rao, same noise model).
    assert table["single_light"]["cramer_rao_sd"]["specular"] > 2 * table["cramer_rao_sd"]["specular"]

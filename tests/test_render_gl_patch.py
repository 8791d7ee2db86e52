"""The GL render of a flat fur patch (``render_patch_gl``) against the numpy/JAX reference
of its documented conventions, and its basic contract."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from furfit import InvalidInput
from furfit.model import BendCoefficients
from furfit.render import LightingWeights, PatchView
from furfit.render._gl import render_patch_gl
from _gl_helpers import reference_patch, synthetic_typeset

# Stated tolerance of GL against the float64 reference: llvmpipe filters RGBA8 textures with
# 8-bit sub-texel weights, so single pixels at hair edges differ by up to ~1/64; the mean
# absolute error stays two orders of magnitude below the image's mean.
MAX_ERROR, P99_ERROR, MEAN_ERROR = 0.05, 0.01, 2e-3


@pytest.fixture(scope="module")
def typeset():
    return synthetic_typeset()


VIEWS = {
    "default-close": PatchView(height=40, width=48, fur_length=10.0, pixels_per_texel=2.0),
    "wind-oblique": PatchView(height=40, width=48, fur_length=20.0, pixels_per_texel=0.7, view_elevation=1.0,
                              comb_azimuth=2.0, wind=jnp.array([0.5, 0.3, 0.0])),  # fmt: skip
    "overhead-exposed": PatchView(height=40, width=48, fur_length=6.0, pixels_per_texel=1.5, view_elevation=0.0,
                                  comb_tilt=0.3, exposure=1.6, light_direction=jnp.array([-0.3, 0.2, 0.9])),  # fmt: skip
}


@pytest.mark.parametrize("name", list(VIEWS))
def test_patch_matches_reference(gl_ctx, typeset, name):
    view = VIEWS[name]
    image = render_patch_gl(typeset, view, ctx=gl_ctx)
    expected = reference_patch(typeset, view)
    assert image.shape == (view.height, view.width, 3) and image.dtype == np.float32
    error = np.abs(image - expected)
    assert error.max() <= MAX_ERROR and np.percentile(error, 99) <= P99_ERROR and error.mean() <= MEAN_ERROR, (
        error.max(), np.percentile(error, 99), error.mean())
    # Not trivially equal: the fur must be visible over the skin.
    assert expected.std() > 0.02


def test_patch_weights_and_bend_are_used(gl_ctx, typeset):
    view = VIEWS["wind-oblique"]
    weights = LightingWeights(ambient=0.4, specular=0.6, exponent=10.0)
    bend = BendCoefficients(a=0.3, b=0.0, c=0.5, d=0.0)
    image = render_patch_gl(typeset, view, weights=weights, bend=bend, ctx=gl_ctx)
    expected = reference_patch(typeset, view, weights=weights, bend=bend)
    assert np.abs(image - expected).mean() <= MEAN_ERROR
    assert np.abs(image - render_patch_gl(typeset, view, ctx=gl_ctx)).mean() > 0.01


def test_wind_bends_the_patch(gl_ctx, typeset):
    still = PatchView(height=40, width=48, fur_length=20.0, comb_tilt=0.2)
    windy = PatchView(height=40, width=48, fur_length=20.0, comb_tilt=0.2, wind=jnp.array([0.8, 0.0, 0.0]))
    assert np.abs(render_patch_gl(typeset, still, ctx=gl_ctx) - render_patch_gl(typeset, windy, ctx=gl_ctx)).mean() > 0.01


def test_patch_default_context_and_range(typeset):
    image = render_patch_gl(typeset, PatchView(height=8, width=12, exposure=5.0))
    assert image.shape == (8, 12, 3) and 0.0 <= image.min() and image.max() <= 1.0
    assert image.max() == 1.0  # exposure 5 saturates, clipped only when read


def test_patch_rejects_bad_maps(gl_ctx, typeset):
    import types

    bad = types.SimpleNamespace(**{**vars(typeset), "shells": typeset.shells.astype(np.float32)})
    with pytest.raises(InvalidInput, match="shells"):
        render_patch_gl(bad, PatchView(height=8, width=8), ctx=gl_ctx)
    from furfit.model import THESIS_BEND, ControlPointBend

    family = ControlPointBend(THESIS_BEND, jnp.zeros(2), jnp.array([0.0, 0.5]))
    with pytest.raises(InvalidInput, match="BendCoefficients"):
        render_patch_gl(typeset, PatchView(height=8, width=8), bend=family, ctx=gl_ctx)
    no_density = types.SimpleNamespace(**{**vars(typeset), "manifest": {}})
    with pytest.raises(InvalidInput, match="density"):
        render_patch_gl(no_density, PatchView(height=8, width=8), ctx=gl_ctx)

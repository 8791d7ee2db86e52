"""The photo fitter's comb-direction start: stroke orientation of an image, the comb
azimuths that project onto it, and how screen points and starts use them."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from furfit.fit import _problem, _screen, _space, _strokes
from furfit.render import LightingWeights, PatchView
from furfit.model import FurParams, generate_typeset


def stripes(angle: float, size: int = 96, period: float = 7.0) -> np.ndarray:
    """Grey stripes running along ``angle`` (from screen right towards screen up)."""
    rows, cols = np.mgrid[0:size, 0:size].astype(np.float64)
    x, y = cols, -rows  # screen coordinates: right, up
    across = -math.sin(angle) * x + math.cos(angle) * y
    grey = 0.5 + 0.4 * np.sin(2 * math.pi * across / period)
    return np.repeat(grey[..., None], 3, axis=-1)


@pytest.mark.parametrize("angle", [0.0, 0.4, 1.2, math.pi / 2, 2.6])
def test_stroke_orientation_of_stripes(angle):
    found, coherence = _strokes.stroke_orientation(stripes(angle))
    assert abs(math.remainder(found - angle, math.pi)) < 0.02
    assert coherence > 0.9


def test_stroke_orientation_of_noise_is_incoherent():
    noise = np.random.default_rng(0).random((96, 96, 3))
    assert _strokes.stroke_orientation(noise)[1] < 0.1
    assert _strokes.stroke_orientation(np.full((32, 32, 3), 0.5)) == (pytest.approx(math.pi / 2), 0.0)


def _screen_vector(view, tilt, length, azimuth):
    """Reference: the hair's top shell from its root, on screen (right, up), in numpy."""
    scene = dataclasses.replace(view, comb_tilt=tilt, fur_length=length, comb_azimuth=azimuth)
    right, up, _ = (np.asarray(v, np.float64) for v in scene.camera_basis())
    top = np.asarray(scene.shell_offsets(16)[-1], np.float64)
    return np.array([top @ right, top @ up])


def test_comb_azimuth_candidates_project_onto_the_stroke_both_ways():
    """Against a brute-force numpy search of the same azimuth grid; where the stroke is
    reachable both ways (tilts 1.0 and 1.4: not a low tilt, whose parallax keeps every
    projection in a sector) the candidates lie along it, tips either way."""
    view = PatchView(height=64, width=64, view_elevation=0.6)
    tilts, lengths, stroke = np.array([0.5, 1.0, 1.4]), np.array([40.0, 30.0, 60.0]), 0.9
    candidates = _strokes.comb_azimuth_candidates(view, tilts, lengths, stroke)
    assert candidates.shape == (3, 2)
    grid = _strokes.AZIMUTH_GRID
    step = 2 * math.pi / len(grid)
    line, normal = np.array([math.cos(stroke), math.sin(stroke)]), np.array([-math.sin(stroke), math.cos(stroke)])
    for tilt, length, pair in zip(tilts, lengths, candidates):
        vectors = np.array([_screen_vector(view, tilt, length, a) for a in grid])
        directions = vectors / np.linalg.norm(vectors, axis=1, keepdims=True)
        for way, azimuth in zip((1.0, -1.0), pair):
            reference = grid[np.argmin(np.where(way * directions @ line > 0, np.abs(directions @ normal), np.inf))]
            assert abs(math.remainder(azimuth - reference, 2 * math.pi)) <= step + 1e-9
            if tilt >= 1.0:
                direction = _screen_vector(view, tilt, length, azimuth)
                direction /= np.linalg.norm(direction)
                assert abs(direction @ normal) < 2 * step and way * (direction @ line) > 0.99


def test_strokes_of_a_gl_render_recover_its_comb_azimuth():
    """Discrete generator + GL (the targets' pipeline): one of the two candidates read
    off the render's strokes is its comb azimuth."""
    from furfit.render import create_context
    from furfit.render._gl import render_patch_gl

    typeset = generate_typeset(jax.random.key(2), FurParams(0.6, 0.6, 0.3), settings=_space.FIT_SETTINGS)
    for azimuth in (0.0, 1.0, -2.0):
        view = PatchView(height=96, width=96, pixels_per_texel=0.5, comb_azimuth=azimuth)
        stroke, coherence = _strokes.stroke_orientation(render_patch_gl(typeset, view, ctx=create_context()))
        assert coherence > _strokes.STROKE_COHERENCE
        pair = _strokes.comb_azimuth_candidates(view, np.array([1.0]), np.array([view.fur_length]), stroke)[0]
        assert min(abs(math.remainder(c - azimuth, 2 * math.pi)) for c in pair) < 0.3


def test_screen_points_place_the_azimuth_on_a_side_and_starts_take_both():
    problem = _problem.Problem(shape=(32, 32), free=("density", "comb_tilt", "comb_azimuth"), views=(PatchView(height=32, width=32),))
    full = _space.default_vector(problem.view, LightingWeights(), problem.settings)
    plain, sides = _screen.screen_points(problem, 16, 3, full)
    assert (sides == 0).all() and np.ptp(plain[:, 2]) > 3  # azimuths spread over the circle
    xs, sides = _screen.screen_points(problem, 16, 3, full, stroke=0.5)
    np.testing.assert_array_equal(xs[:, :2], plain[:, :2])  # the other coordinates unchanged
    tilts = np.asarray(_space.BOUNDS["comb_tilt"].to_value(jnp.asarray(xs[:, 1])))
    candidates = _strokes.comb_azimuth_candidates(problem.view, tilts, np.full(17, full[_space.NAMES.index("fur_length")]), 0.5)
    wrapped = np.remainder(xs[:, 2] - candidates[np.arange(17), sides] + math.pi, 2 * math.pi) - math.pi
    np.testing.assert_allclose(wrapped, 0.0, atol=1e-5)
    assert sides[0] == 0 and 0 < sides.sum() < 16
    losses = np.array([5.0, 1.0, 2.0, 3.0, 0.5, 4.0])
    np.testing.assert_array_equal(_screen.pick_starts(losses[:4], np.array([0, 0, 0, 1]), 2), [1, 3])
    np.testing.assert_array_equal(_screen.pick_starts(losses[:4], np.array([0, 0, 0, 0]), 2), [1, 2])
    # Sides in turn, the side with the better best point first, then the rest by loss.
    np.testing.assert_array_equal(_screen.pick_starts(losses, np.array([0, 0, 0, 1, 1, 1]), 4), [4, 1, 3, 2])
    np.testing.assert_array_equal(_screen.pick_starts(losses, np.array([0, 1, 0, 0, 0, 0]), 4), [4, 1, 2, 3])


def test_screen_points_hold_the_variance_low_and_search_the_rest():
    """A free variance_low is held at its screen value in every point (its thesis value 0
    is the bound, where the solver could not move it); the other free parameters are
    searched as if it were not there."""
    view = PatchView(height=32, width=32)
    free = ("density", "comb_tilt", "variance_low", "fur_length")
    held = _problem.Problem(shape=(32, 32), free=free, views=(view,))
    searched = _problem.Problem(shape=(32, 32), free=("density", "comb_tilt", "fur_length"), views=(view,))
    full = _space.default_vector(view, LightingWeights(), held.settings)
    xs, _ = _screen.screen_points(held, 16, 3, full)
    low = np.asarray(_space.BOUNDS["variance_low"].to_value(jnp.asarray(xs[:, 2])))
    np.testing.assert_allclose(low, _screen.SCREEN_HELD["variance_low"], rtol=1e-5)
    others, _ = _screen.screen_points(searched, 16, 3, full)
    np.testing.assert_array_equal(xs[:, [0, 1, 3]], others)
    assert np.ptp(others, axis=0).min() > 0.5

"""Texture statistics of the photo fitter (furfit.fit._stats): each group against a
reference, exposure invariance, jit/vmap, finite gradients and a float64 finite-difference
check."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from furfit import InvalidInput
from furfit.fit import _stats as S

N = 32


@pytest.fixture(scope="module")
def image():
    rng = np.random.default_rng(0)
    return jnp.asarray(0.2 + 0.6 * rng.random((N, N, 3)), jnp.float32)


@pytest.fixture(scope="module")
def flat_stats():
    return jax.jit(lambda im: S.flatten_statistics(S.texture_statistics(im)))


#: Jitted once for the module (eager op-by-op dispatch is ~100x slower).
grouped = jax.jit(S.texture_statistics)


def test_names_match_the_vector(image, flat_stats):
    stats = grouped(image)
    assert set(stats) == set(S.GROUPS)
    names = S.statistic_names()
    assert flat_stats(image).shape == (len(names),)
    assert len(set(names)) == len(names)
    assert [g for g, _ in names] == [g for g in S.GROUPS for _ in range(stats[g].shape[0])]
    assert np.array_equal(np.bincount(S.group_index()), [stats[g].shape[0] for g in S.GROUPS])


def test_exposure_cannot_pose_as_anything(image, flat_stats):
    """Multiplying the image by a constant (exposure) changes no statistic."""
    a, b = np.asarray(flat_stats(image)), np.asarray(flat_stats(image * 0.37))
    np.testing.assert_allclose(a, b, atol=2e-4, rtol=1e-4)


def test_colour_and_luminance_against_numpy(image):
    stats = grouped(image)
    img = np.asarray(image, np.float64)
    y = img @ np.asarray(S.LUMA)
    np.testing.assert_allclose(stats["colour"][:3], img.mean(axis=(0, 1)) / y.mean(), rtol=1e-5)
    np.testing.assert_allclose(stats["colour"][3:], img.std(axis=(0, 1)) / y.mean(), rtol=1e-4)
    # Quantiles of luminance over its least-squares plane (≈ its mean for this image).
    rows, cols = np.meshgrid((np.arange(N) - (N - 1) / 2) / N, (np.arange(N) - (N - 1) / 2) / N, indexing="ij")
    design = np.stack([np.ones_like(rows), rows, cols], -1).reshape(-1, 3)
    coef, *_ = np.linalg.lstsq(design, y.reshape(-1), rcond=None)
    relative = y / (design @ coef).reshape(N, N)
    np.testing.assert_allclose(stats["luminance"][: len(S.QUANTILES)], np.quantile(relative, S.QUANTILES), rtol=1e-4)
    np.testing.assert_allclose(stats["luminance"][len(S.QUANTILES)], relative.std(), rtol=1e-4)


def test_spectrum_and_autocorrelation_of_a_grating():
    """A vertical-stripe grating (intensity changes along x) puts its power in wedge 0
    (orientation 0) of the ring holding its frequency, and its autocorrelation along the
    rows follows cos(2π f lag) times the Hann window's own autocorrelation."""
    f = 1 / 8
    x = np.arange(N)
    grating = 0.5 + 0.3 * np.cos(2 * np.pi * f * x)[None, :] * np.ones((N, 1))
    stats = grouped(jnp.asarray(np.repeat(grating[..., None], 3, -1), jnp.float32))
    spectrum = np.asarray(stats["spectrum"]).reshape(6, 4)
    edges = np.geomspace(2.0 / N, 0.5 * np.sqrt(2), 7)
    ring = np.searchsorted(edges, f) - 1
    assert np.unravel_index(np.argmax(spectrum), spectrum.shape) == (ring, 0)
    auto = np.asarray(stats["autocorrelation"]).reshape(len(S.AUTOCORRELATION_LAGS), 4)
    row_lags = auto[:, 0]  # lags along a row: (0, k)
    lags = np.asarray(S.AUTOCORRELATION_LAGS)
    w = np.hanning(N)
    window = np.array([np.sum(w * np.roll(w, -lag)) for lag in lags]) / np.sum(w * w)
    np.testing.assert_allclose(row_lags, np.cos(2 * np.pi * f * lags) * window, atol=0.05)
    np.testing.assert_allclose(auto[:, 1], window, atol=0.02)  # along a column only the window varies


def test_filter_energy_follows_orientation():
    """An oriented grating excites the log-Gabor filter of its orientation most, and its
    magnitude correlations are finite and in [-1, 1]."""
    yy, xx = np.mgrid[0:N, 0:N]
    for orientation, (fx, fy) in enumerate([(1, 0), (1, 1), (0, 1), (-1, 1)]):
        phase = 2 * np.pi * 0.25 * (fx * xx + fy * yy) / np.hypot(fx, fy)
        img = np.repeat((0.5 + 0.3 * np.cos(phase))[..., None], 3, -1)
        stats = grouped(jnp.asarray(img, jnp.float32))
        energy = np.asarray(stats["filters"][:12]).reshape(3, 4)
        assert np.argmax(energy[0]) == orientation
        corr = np.asarray(stats["correlation"])
        assert np.all(np.abs(corr) <= 1.0 + 1e-4)


def test_shading_statistics_are_block_means(image):
    blocks = np.asarray(S.shading_statistics(image, blocks=4)).reshape(4, 4, 3)
    expected = np.asarray(image).reshape(4, N // 4, 4, N // 4, 3).mean(axis=(1, 3))
    np.testing.assert_allclose(blocks, expected, rtol=1e-5)
    assert len(S.shading_names(blocks=4)) == blocks.size


def test_jit_and_vmap_equal_eager(image, flat_stats):
    small = image[:16, :16]  # eager dispatch is slow: the smallest allowed image
    eager = np.asarray(S.flatten_statistics(S.texture_statistics(small)))
    np.testing.assert_allclose(np.asarray(flat_stats(small)), eager, rtol=1e-5, atol=1e-5)
    batch = jnp.stack([image, image[::-1], image * 0.5])
    batched = np.asarray(jax.vmap(lambda im: S.flatten_statistics(S.texture_statistics(im)))(batch))
    looped = np.stack([np.asarray(flat_stats(im)) for im in batch])
    np.testing.assert_allclose(batched, looped, rtol=1e-5, atol=1e-5)


def test_flat_image_has_finite_statistics_and_gradients(flat_stats):
    """No arctan2 of image gradients, no 0/0: a flat image (zero gradients everywhere)
    gives finite statistics and a finite gradient."""
    flat = jnp.full((N, N, 3), 0.4)
    assert np.isfinite(np.asarray(flat_stats(flat))).all()
    grad = jax.jit(jax.grad(lambda im: jnp.sum(S.flatten_statistics(S.texture_statistics(im)))))(flat)
    assert np.isfinite(np.asarray(grad)).all()


def test_gradient_against_finite_differences(image):
    """d(w · statistics(base + s·pattern))/ds in float64 against central differences."""
    rng = np.random.default_rng(1)
    with jax.enable_x64(True):
        base = jnp.asarray(np.asarray(image), jnp.float64)
        pattern = jnp.asarray(rng.normal(size=base.shape) * 0.05)
        w = jnp.asarray(rng.normal(size=len(S.statistic_names())))

        def f(s):
            return jnp.dot(w, S.flatten_statistics(S.texture_statistics(base + s * pattern)))

        f = jax.jit(f)
        analytic = float(jax.jit(jax.grad(f))(0.0))
        h = 1e-5
        numeric = (float(f(h)) - float(f(-h))) / (2 * h)
    assert analytic == pytest.approx(numeric, rel=1e-4, abs=1e-6)


def test_statistic_scales_recover_noise_and_floor():
    rng = np.random.default_rng(2)
    points, seeds, n = 6, 40, 5
    noise = np.array([0.1, 0.2, 0.0, 0.05, 0.3])
    centres = rng.normal(size=(points, 1, n)) * 3.0
    samples = centres + rng.normal(size=(points, seeds, n)) * noise
    groups = np.array([0, 0, 0, 1, 1])
    scales = np.asarray(S.statistic_scales(jnp.asarray(samples), groups=groups, noise_floor=0.5, spread_floor=0.0))
    np.testing.assert_allclose(scales[[0, 1, 3, 4]], np.sqrt(noise[[0, 1, 3, 4]] ** 2 + (0.5 * np.array([0.1, 0.1, 0.175, 0.175])) ** 2), rtol=0.2)
    assert scales[2] == pytest.approx(0.5 * 0.1, rel=0.2)  # zero noise: the group's floor


def test_group_medians_are_each_group_s_median_in_one_compilation():
    """The scales' group medians (``_group_medians``) are each statistic's group median of
    the noise and the spread, the same numbers as eager per-group medians, and any values
    of one group layout share one compilation (eager, each group size was a compilation in
    every new process)."""
    rng = np.random.default_rng(5)
    groups = S.group_index()
    layout = tuple(int(g) for g in groups)
    compilations = []
    for trial in range(2):
        noise, spread = (jnp.asarray(rng.uniform(0.01, 3.0, len(groups)), jnp.float32) for _ in range(2))
        group_noise, group_spread = S._group_medians(noise, spread, groups=layout)
        for g in np.unique(groups):
            member = groups == g
            np.testing.assert_array_equal(np.asarray(group_noise)[member], np.asarray(jnp.median(noise[member])))
            np.testing.assert_array_equal(np.asarray(group_spread)[member], np.asarray(jnp.median(spread[member])))
        compilations.append(S._group_medians._cache_size())
    assert compilations[1] == compilations[0]


def test_bad_shapes_are_clear_errors():
    with pytest.raises(InvalidInput, match="shape"):
        S.texture_statistics(jnp.zeros((32, 32)))
    with pytest.raises(InvalidInput, match="at least 16"):
        S.texture_statistics(jnp.zeros((8, 32, 3)))
    with pytest.raises(InvalidInput, match="seeds >= 2"):
        S.statistic_scales(jnp.zeros((3, 1, 109)))

"""The amortised start (furfit.fit._amortised): the shipped regressor loads only with this
code's feature definition, predicts held-out discrete + GL samples better than the prior,
and a fit from it (slow) ends no worse than the point it predicted."""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np
import pytest

import jax.numpy as jnp

from furfit.fit import FIT_SETTINGS, _amortised, _fit, _input, _space, image_statistics, reference_images
from furfit.model import FurParams
from furfit.render import PatchView

#: Seeds of this test's samples: outside bench/amortised_training.py's training
#: (600 000 + i) and held-out (700 000 + i) ranges.
TEST_SEED = 800_000


def draw(seed):
    design = _amortised.sample_design(seed)
    settings = dataclasses.replace(FIT_SETTINGS, variance_range=(design["variance_low"], 0.8))
    image = reference_images(seed, FurParams(design["density"], design["thickness"], design["curliness"]), [_amortised.sample_scene(design)], settings=settings, supersample=design["supersample"])[0]
    return image, design


def test_the_shipped_regressor_matches_the_feature_definition():
    start = _amortised.load_regressor()
    assert start.weights.shape == (len(start.mean), len(_amortised.TARGETS))
    assert start.spread.shape == start.mean.shape and np.isfinite(start.spread).all()
    assert set(start.sd) == set(_amortised.STRUCTURE) | {"comb_azimuth"}
    # The seeds it was trained and measured on are written down, apart.
    train, held = start.info["train_seeds"], start.info["held_out_seeds"]
    assert train[1] < held[0] or held[1] < train[0]


def test_a_regressor_with_other_features_is_refused_by_name(tmp_path, monkeypatch):
    start = _amortised.load_regressor()
    arrays = {name: getattr(start, name) for name in ("mean", "scale", "weights", "intercept")}
    path = tmp_path / "r.npz"
    _amortised.save_regressor(path, arrays, sd=start.sd, spread=start.spread, info=start.info)
    assert _amortised.load_regressor(str(path)).weights.shape == start.weights.shape
    monkeypatch.setattr(_amortised, "VERSION", _amortised.VERSION + 1)  # the code's definition moves on
    _amortised.load_regressor.cache_clear()
    with pytest.raises(_amortised.RegressorMismatch, match="other features.*amortised_training"):
        _amortised.load_regressor(str(path))
    with pytest.raises(_amortised.RegressorMismatch, match="missing"):
        _amortised.load_regressor(str(tmp_path / "none.npz"))
    _amortised.load_regressor.cache_clear()


def test_a_fit_the_regressor_does_not_cover_screens_and_says_why():
    views = (PatchView(height=32, width=32),)
    regressor, note = _amortised_start(views, settings=dataclasses.replace(FIT_SETTINGS, shells=8))
    assert regressor is None and note["start"] == "screen" and "generator settings" in note["why"]
    regressor, note = _amortised_start((PatchView(view_elevation=0.2),))
    assert regressor is None and "view elevation" in note["why"]
    regressor, note = _amortised_start(views)
    assert regressor is not None and note == {"start": "amortised"}


def _amortised_start(views, settings=FIT_SETTINGS):
    return _fit._amortised_start(views, "fur", _fit.free_parameters("fur"), _fit.LightingWeights(), settings)


def test_options_left_out_take_their_starts_defaults():
    assert _fit.FitOptions().start == "screen"  # the amortised start lost density accuracy on the one-view bench
    for start, defaults in _fit.START_DEFAULTS.items():
        opts = _fit.FitOptions(start=start)
        assert {name: getattr(opts, name) for name in defaults} == defaults
    assert _fit.FitOptions(start="screen", rounds=3).rounds == 3
    with pytest.raises(_fit.InvalidInput, match="start"):
        _fit.FitOptions(start="guess")


def test_held_out_gl_samples_are_predicted_better_than_by_the_prior():
    """On discrete + GL samples of seeds it never saw, the regressor's density, thickness
    and scale errors are below the training design's spread (what always answering its
    middle would make)."""
    start = _amortised.load_regressor()
    samples = [draw(TEST_SEED + i) for i in range(6)]
    for name in ("density", "thickness", "pixels_per_texel"):
        guess = np.array([start.values(_amortised.features(image))[name] for image, _ in samples])
        truth = np.array([design[name] for _, design in samples])
        low, high = _amortised.DESIGN[name]
        prior = np.mean(np.abs(truth - (math.sqrt(low * high) if name == "pixels_per_texel" else (low + high) / 2)))
        assert np.mean(np.abs(guess - truth)) < prior, name


def test_features_are_the_statistics_at_the_feature_size():
    """Whatever the crop's size, the features are the statistic vector of the crop
    downsampled to FEATURE_SIZE on its longer side (aspect kept)."""
    image, _ = draw(TEST_SEED + 10)
    crop = np.concatenate([image, image[:32]], axis=0)  # 96 × 64
    small = _input.downsample(crop, (_amortised.FEATURE_SIZE, round(_amortised.FEATURE_SIZE * 64 / 96)))
    np.testing.assert_allclose(_amortised.features(crop), np.asarray(image_statistics(jnp.asarray(small))), rtol=1e-4, atol=1e-5)  # jit against eager
    assert _amortised.features(crop).shape == _amortised.load_regressor().mean.shape


def test_amortised_points_put_the_prediction_first_and_each_way_along_the_strokes():
    start = _amortised.load_regressor()
    image, _ = draw(TEST_SEED + 11)
    free = _fit.free_parameters("fur")
    full = _space.default_vector(PatchView(), _fit.LightingWeights(), FIT_SETTINGS)
    xs, sides, predicted = _amortised.amortised_points(start, _amortised.features(image), free, full, zoom=2.0, view=PatchView(), stroke=0.3, count=4, seed=0)
    known = tuple(name for name in free if name != "comb_azimuth")
    assert len(_amortised.amortised_points(start, _amortised.features(image), known, full, zoom=2.0, view=PatchView(), stroke=None, count=4, seed=0)[0]) == 5  # the prediction once
    assert xs.shape == (6, len(free)) and list(sides) == [0, 1, 0, 1, 0, 1]
    ppt = free.index("pixels_per_texel")
    value = float(_space.BOUNDS["pixels_per_texel"].to_value(xs[0, ppt]))
    assert value == pytest.approx(predicted["pixels_per_texel"], rel=1e-4)
    assert value == pytest.approx(2.0 * start.values(_amortised.features(image))["pixels_per_texel"], rel=1e-4)  # in fit-image pixels
    azimuth = free.index("comb_azimuth")
    assert abs(np.angle(np.exp(1j * (xs[0, azimuth] - xs[1, azimuth])))) > 0.5  # the two ways differ
    np.testing.assert_array_equal(np.delete(xs[0], azimuth), np.delete(xs[1], azimuth))


@pytest.mark.slow
def test_a_fit_from_the_amortised_start_improves_on_its_prediction():
    """A 32² GL target (default view, the fitter's generator): the amortised fit's loss is
    no worse than that of its starting point (the refinement keeps the best point it
    reached). Not asserted: that it ends nearer the truth than the prediction — at 32²
    it did not (density + thickness error 0.069 predicted, 0.137 fitted, 17 Dec 2026)."""
    truth = FurParams(0.6, 0.7, 0.4)
    view = PatchView(height=32, width=32, pixels_per_texel=0.5)
    image = reference_images(TEST_SEED + 20, truth, [view], settings=FIT_SETTINGS)[0]
    result = _fit.fit_photo(image, key=jax.random.key(0), start="amortised", fixed={"pixels_per_texel": 0.5}, fit_size=32, steps=3, screen=2, curl_samples=12, coat=False)
    assert result.start["start"] == "amortised"
    assert result.loss <= result.screen_loss
    assert set(result.start["predicted"]) >= {"density", "thickness", "curliness"}

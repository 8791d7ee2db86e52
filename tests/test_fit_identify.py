"""What the statistics identify (furfit.fit._identify.identifiability): the Cramér–Rao
bound from the discrete-generator + GL ensemble, on a tiny generator and view."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from furfit import InvalidInput
from furfit.validate import _bench, _identify
from furfit.model import FurParams, GeneratorSettings

TINY_SETTINGS = GeneratorSettings(size=64, max_hairs=400, shells=8, thin_hairs=True)
TINY_VIEW = dataclasses.replace(_bench.BENCH_VIEW, height=32, width=32)


@pytest.fixture(scope="module")
def thin(_gl_context):
    from furfit.render._gl import make_current

    make_current(_gl_context)
    return _identify.identifiability(FurParams(0.55, 0.2, 0.55), view=TINY_VIEW, seeds=6, settings=TINY_SETTINGS, ctx=_gl_context)


def test_the_bound_is_a_positive_information(thin, gl_ctx):
    information = np.asarray(thin["information"])
    np.testing.assert_allclose(information, information.T, rtol=1e-6, atol=1e-9)
    assert not thin["unbounded"] and thin["condition"] >= 1.0
    # The bound is the square root of the diagonal of the inverse information.
    np.testing.assert_allclose([thin["sd"][n] for n in thin["free"]], np.sqrt(np.diag(np.linalg.inv(information))), rtol=1e-6)
    for name in thin["free"]:
        # Each parameter alone is known at least as well as with the others unknown.
        assert 0 < thin["sd_others_known"][name] <= thin["sd"][name] * (1 + 1e-6)


def test_thin_hairs_hide_their_curl(thin, gl_ctx):
    """Table 4.1 scales the curl magnitudes by the radius (c·r texels): thin hairs barely
    wander, so curliness is far less identified than thickness (docs/fitting.md)."""
    assert thin["sd"]["curliness"] > 3 * thin["sd"]["thickness"]


@pytest.fixture
def ridge_fits(monkeypatch):
    """([(features, targets) of every ridge_loo call], the real ridge_loo): the calls
    recorded while a test runs."""
    fits = []
    real = _identify.ridge_loo

    def recording(features, targets, **kwargs):
        fits.append((np.array(features), np.array(targets)))
        return real(features, targets, **kwargs)

    monkeypatch.setattr(_identify, "ridge_loo", recording)
    return fits, real


def test_curliness_regression_error_is_a_leave_one_out_error(gl_ctx, ridge_fits):
    """The measured curliness error: leave-one-out errors of the ridge regression on the
    samples' statistics (reference: ridge_loo on the same samples, recomputed here), and
    on fur of thickness 0.6 seen straight down (the bench's generator) it beats always
    answering the mean."""
    fits, real = ridge_fits
    view = dataclasses.replace(_bench.TOP_VIEW, height=96, width=96, pixels_per_texel=0.75)
    measured = _identify.curliness_regression_error(FurParams(0.55, 0.6, 0.5), view=view, samples=40, ctx=gl_ctx)
    features, curl = fits[0]
    assert features.shape[0] == 40 and np.all((curl > 0.02) & (curl < 0.98))
    np.testing.assert_array_equal(np.floor((curl - 0.02) / 0.96 * 40), np.arange(40))
    reference = np.abs(np.clip(real(features, curl).loo, 0, 1) - curl)
    assert measured["mae"] == pytest.approx(reference.mean()) and measured["rmse"] >= measured["mae"]
    assert measured["mae"] < 0.8 * measured["prior_mae"]


def test_curliness_regression_curve_fits_prefixes_of_a_shuffled_design(gl_ctx, ridge_fits):
    """curve=(n, …): the regression on the first n samples alone, whose curliness strata
    come in random order (a prefix covers the whole range); the full count is ``mae``."""
    fits, real = ridge_fits
    view = dataclasses.replace(_bench.TOP_VIEW, height=64, width=64, pixels_per_texel=0.75)
    with pytest.raises(InvalidInput, match="curve"):
        _identify.curliness_regression_error(FurParams(0.55, 0.6, 0.5), view=view, samples=12, curve=(20,), ctx=gl_ctx)
    measured = _identify.curliness_regression_error(FurParams(0.55, 0.6, 0.5), view=view, samples=12, curve=(6, 12), ctx=gl_ctx)
    (full, curl), (first, first_curl), (again, _) = fits
    np.testing.assert_array_equal(first, full[:6])
    np.testing.assert_array_equal(again, full)
    np.testing.assert_array_equal(np.sort(np.floor((curl - 0.02) / 0.96 * 12)), np.arange(12))
    assert not np.all(np.diff(curl) > 0)  # shuffled
    assert measured["curve"][12] == pytest.approx(measured["mae"])
    assert measured["curve"][6] == pytest.approx(np.abs(np.clip(real(first, first_curl).loo, 0, 1) - first_curl).mean())


def test_bench_known_nuisance_values_are_checked_before_any_work(monkeypatch):
    """validate(known=...) names what it cannot give, and wants the nuisance fitted;
    both before a target is drawn (reference_images would be the first work)."""
    monkeypatch.setattr(_bench, "reference_images", lambda *a, **k: pytest.fail("work started"))
    with pytest.raises(InvalidInput, match="scale not among the nuisance values"):
        _bench.validate(count=1, nuisance=True, known=("scale",))
    with pytest.raises(InvalidInput, match="needs nuisance=True"):
        _bench.validate(count=1, known=("pixels_per_texel",))
    assert set(_bench.NUISANCE_CHECKED) <= set(_bench.NUISANCE_KNOWABLE)


def test_bench_nuisance_errors_wrap_the_comb_azimuth():
    rows = [{"nuisance": {"comb_tilt": [1.1, 1.0], "comb_azimuth": [3.1, -3.1], "fur_length": [30.0, 40.0], "pixels_per_texel": [0.4, 0.5], "variance_low": [0.1, 0.0]}},
            {"nuisance": {"comb_tilt": [0.8, 1.0], "comb_azimuth": [0.5, 0.0], "fur_length": [45.0, 40.0], "pixels_per_texel": [0.5, 0.5], "variance_low": [0.0, 0.0]}}]
    errors = _bench._nuisance_errors(rows)
    assert errors["comb_azimuth"] == pytest.approx((2 * np.pi - 6.2 + 0.5) / 2)
    assert errors["comb_tilt"] == pytest.approx(0.15) and errors["fur_length"] == pytest.approx(7.5) and errors["pixels_per_texel"] == pytest.approx(0.05)
    assert errors["variance_low"] == pytest.approx(0.05)

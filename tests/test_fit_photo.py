"""The photo fitter (furfit.fit._photo) on a tiny problem: bounded parameters, input
checks, the screen → Levenberg–Marquardt pipeline, failed starts, results and renders.

The fits here use a 64-texel, 150-hair, 8-shell generator and 32×32 images so that one
compilation (shared through the module's fixture and with tests/test_cli_fit.py) stays
small; the real validation is ``furfit bench fit`` (tests marked slow)."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from furfit import FitFailed, InvalidInput
from furfit.fit import _curliness, _fit, _input, _noise, _problem, _reference, _refine, _renders, _space, _stats, _strokes
from furfit.render import LightingWeights, PatchView
from furfit.model import FurParams, GeneratorSettings

#: The tiny generator and options every fast fit test shares (one compilation).
TINY_SETTINGS = GeneratorSettings(size=64, max_hairs=150, shells=8, thin_hairs=True)
TINY = dict(starts=2, screen=3, steps=2, rounds=1, fit_size=32, curl_samples=12)
TRUTH = FurParams(density=0.7, thickness=0.6, curliness=0.3)


def soft_target(params=TRUTH, seed=123, size=32):
    """A target drawn by the soft renderer with its own key (a solver test: the no-inverse-
    crime validation with discrete + GL targets is furfit bench fit)."""
    view = PatchView(height=size, width=size, pixels_per_texel=0.5)
    key = jax.random.key(seed)
    from furfit.model import place_hairs
    from furfit.render import soft_render_patch

    placement = place_hairs(key, params, settings=TINY_SETTINGS).attempt
    return np.asarray(soft_render_patch(key, params, view, settings=TINY_SETTINGS, placement=jnp.asarray(placement)))


@pytest.fixture(scope="module")
def fits():
    images = [soft_target(), soft_target(FurParams(0.4, 0.8, 0.7), seed=7)]
    return images, _fit.fit_photos(images, key=jax.random.key(0), settings=TINY_SETTINGS, scale_prior=_fit.SCALE_PRIOR_SD, **TINY)


def test_bounds_round_trip():
    for name, bound in _space.BOUNDS.items():
        low, high = bound.screen_range()
        values = np.linspace(low, high, 7)[1:-1]
        back = np.asarray(bound.to_value(jnp.asarray(bound.to_free(values), jnp.float32)))
        np.testing.assert_allclose(back, values, rtol=1e-4, atol=1e-4, err_msg=name)
        if bound.kind != "angle":  # any real x maps inside the bounds
            extreme = np.asarray(bound.to_value(jnp.asarray([-1e3, 1e3], jnp.float32)))
            tolerance = 1e-6 * max(abs(low), abs(high))
            assert low - tolerance <= extreme.min() and extreme.max() <= high + tolerance


def test_free_parameters_follow_what_and_fixed():
    assert _space.free_parameters("fur")[:3] == _space.FUR
    fur = _space.free_parameters("fur", {"fur_colour": (0.5, 0.4, 0.3), "pixels_per_texel": 0.5})
    assert "fur_tint_red" not in fur and "pixels_per_texel" not in fur and "skin_gain" in fur
    assert _space.free_parameters("lighting", {"light_direction": (0, 0, 1)}) == ("ambient", "diffuse", "lambert", "specular", "exponent")
    assert "view_elevation" in _space.free_parameters("fur", fit_view=True)
    assert "variance_low" in _space.free_parameters("fur") and "variance_low" not in _space.free_parameters("fur", {"variance_low": 0.2})
    with pytest.raises(InvalidInput, match="what must be"):
        _space.free_parameters("hair")


@pytest.mark.parametrize(
    "fixed, message",
    [({"colour": 1}, "unknown parameter"), ({"density": 1.5}, "density"), ({"fur_colour": (1, 2)}, "three"), ({"light_direction": (0, 0, 0)}, "zero"), ({"exposure": -1}, "exposure")],
)
def test_bad_fixed_values(fixed, message):
    with pytest.raises(InvalidInput, match=message):
        _space.check_fixed(fixed)


def test_crop_checks():
    image = np.random.default_rng(0).random((40, 50, 3)).astype(np.float32)
    assert _input.crop_image(image, (10, 5, 20, 30)).shape == (30, 20, 3)
    with pytest.raises(InvalidInput, match="outside"):
        _input.crop_image(image, (40, 0, 20, 20))
    with pytest.raises(InvalidInput, match="at least 16"):
        _input.crop_image(image, (0, 0, 10, 30))
    with pytest.raises(InvalidInput, match="flat"):
        _input.crop_image(np.full((32, 32, 3), 0.5, np.float32), None)
    with pytest.raises(InvalidInput, match=r"\[0, 1\]"):
        _input.as_image(np.full((32, 32, 3), 2.0))
    with pytest.raises(InvalidInput, match="shape"):
        _input.as_image(np.zeros((32, 32)))


def test_options_are_checked():
    with pytest.raises(InvalidInput, match="starts"):
        _fit.FitOptions(starts=0)
    with pytest.raises(InvalidInput, match="must not exceed"):
        _fit.FitOptions(starts=5, screen=2)
    with pytest.raises(InvalidInput, match="supersample"):
        _fit.FitOptions(supersample=True)
    with pytest.raises(InvalidInput, match="correction"):
        _fit.FitOptions(correction="soft")


def test_fit_returns_complete_results(fits):
    images, results = fits
    assert len(results) == 2
    for result in results:
        assert set(_space.FUR) <= set(result.values) and all(0 <= result.values[n] <= 1 for n in _space.FUR)
        assert math.isfinite(result.loss) and result.loss >= 0
        assert result.result in ("successful", "nonlinear_max_steps_reached")
        assert result.steps >= 1 and len(result.starts) == TINY["starts"]
        assert result.starts[0]["loss"] == pytest.approx(min(s["loss"] for s in result.starts))
        assert len(result.residuals) == len(_problem.residual_names(result.problem)) == len(_problem.statistic_names(result.problem)) + 1  # + the scale prior
        d = result.as_dict()
        for key in ("density", "thickness", "curliness", "loss", "seconds", "result"):
            assert key in d
        assert result.values["exposure"] > 0 and len(result.values["fur_colour"]) == 3


def test_refinement_improves_on_the_screen(fits):
    """The refined loss (of the model with collisions) is no worse than the screen's
    best (of the smooth model) by more than the collision correction can explain, and
    the result moves from the screen's start."""
    _, results = fits
    for result in results:
        assert result.loss <= 3.0 * result.screen_loss + 1.0
        assert result.starts[0]["values"] != {}


def test_exposure_is_solved_not_fitted(fits, gl_ctx):
    """The statistics ignore exposure; the fit matches the mean luminance afterwards — in
    the render the fit ships (``render.png``: the fitted type set through GL, with the coat
    stage's colours, which are solved against GL renders)."""
    from furfit.model import generate_typeset

    images, results = fits
    result = results[0]
    typeset = generate_typeset(0, result.params, settings=result.settings)
    render = _renders.gl_render(typeset, result, height=32, width=32, ctx=gl_ctx)
    luma = np.asarray(_stats.LUMA)
    assert float(np.mean(render @ luma)) == pytest.approx(float(np.mean(images[0] @ luma)), rel=0.15)


def test_a_failed_start_does_not_poison_the_batch(fits):
    """A start at NaN comes back ranked last with a non-finite loss; the other start of
    the same batch is unaffected."""
    _, results = fits
    result = results[0]
    problem = result.problem
    compiled = _problem.compiled_steps(problem)
    x0 = np.stack([result.x, np.full_like(result.x, np.nan)])[None]
    fit = _refine.refine_rounds(problem, compiled, _fit.FitOptions(**TINY), result.key, x0, result.target[None], result.scales[None], result.whiten[None], result.full[None], result.base.vector()[None], False, lambda stage, done, total: None)
    assert np.isfinite(fit["losses"][0, 0]) and not np.isfinite(fit["losses"][0, 1])


def test_a_point_met_again_reuses_its_correction(fits, monkeypatch):
    """Two starts at one point: the GL correction there is drawn once, not once per start
    and again when the points are scored (no point is drawn twice), and a scored loss,
    read off the corrected statistics, is the compiled residuals' at that point and
    offset (the scale prior's entry included)."""
    _, results = fits
    result = results[0]
    problem = result.problem
    compiled = _problem.compiled_steps(problem)
    drawn = []
    real = _refine.gl_pool_renders

    def counted(problem, key, full, base, **kwargs):
        drawn.append(np.asarray(full).tobytes())
        return real(problem, key, full, base, **kwargs)

    monkeypatch.setattr(_refine, "gl_pool_renders", counted)
    x0 = np.stack([result.x, result.x])[None]
    fit = _refine.refine_rounds(problem, compiled, _fit.FitOptions(**TINY), result.key, x0, result.target[None], result.scales[None], result.whiten[None], result.full[None], result.base.vector()[None], False, lambda stage, done, total: None)
    assert len(drawn) == len(set(drawn))
    assert len(drawn) <= 3  # the shared start, then at most one per start's round point
    for k in range(2):
        args = (result.key, *(jnp.asarray(a) for a in (result.target, result.scales, result.full, result.base.vector(), fit["offsets"][0, k], result.whiten)))
        loss = float(np.mean(np.asarray(compiled.residuals(jnp.asarray(fit["x"][0, k]), args)) ** 2))
        assert problem.has_scale_prior and fit["losses"][0, k] == pytest.approx(loss, rel=1e-4)


def test_every_start_failing_raises(fits, monkeypatch):
    """When no start has a finite loss the fit raises FitFailed naming the results,
    never returns a NaN."""
    images, _ = fits
    real = _refine.refine_rounds

    def all_failed(*args):
        fit = real(*args)
        fit["losses"][:] = np.inf
        return fit

    monkeypatch.setattr(_fit, "refine_rounds", all_failed)
    with pytest.raises(FitFailed, match="every one of the 2 starts failed"):
        _fit.fit_photos(images[:1], key=jax.random.key(0), settings=TINY_SETTINGS, **TINY)


def test_loss_slices_have_their_minimum_near_the_fit(fits):
    _, results = fits
    slices = _renders.loss_slices(results[0], points=5, half_width=0.2)
    # Curliness is regressed on samples, not fitted by the solver: no slice.
    assert set(slices) == {"density", "thickness"}
    regressions = results[0].curl_regression
    assert len(regressions) == TINY["rounds"] and regressions[-1]["samples"] == TINY["rounds"] * TINY["curl_samples"]
    assert results[0].values["curliness"] == pytest.approx(regressions[-1]["curliness"], abs=1e-6)
    assert results[0].as_dict()["curliness_sd"] == pytest.approx(regressions[-1]["sd"])
    for name, (values, losses) in slices.items():
        assert np.isfinite(losses).all() and len(values) == 5


def test_loss_slices_batched_equal_the_sequential_residuals(fits):
    """The loss figure's slices come from one compiled call over every point
    (``residual_curve``, lax.map); each point's loss equals the one-point ``residuals``
    step's, evaluated one after another as the figure did before, to float32 rounding (the
    loop's body is fused as its own program: about 1e-6 relative, far below the figure's
    resolution)."""
    _, results = fits
    result = results[0]
    compiled = _problem.compiled_steps(result.problem)
    args = result.residual_args()
    slices = _renders.loss_slices(result, points=4, half_width=0.2)
    assert set(slices) == {"density", "thickness"}
    for name, (values, losses) in slices.items():
        n = result.problem.free.index(name)
        sequential = []
        for value in values:
            x = np.array(result.x, np.float32)
            x[n] = _space.BOUNDS[name].to_free(value)
            sequential.append(float(np.mean(np.asarray(compiled.residuals(jnp.asarray(x), args)) ** 2)))
        np.testing.assert_allclose(losses, sequential, rtol=1e-5, atol=0, err_msg=name)
        assert losses.dtype == np.float64 and len(set(losses.tolist())) > 1  # the slice moves


def test_bundled_photos_load():
    from furfit._images import load_image

    for name in _input.BUNDLED_PHOTOS:
        image = load_image(_input.bundled_photo(name))
        assert image.ndim == 3 and image.shape[-1] == 3 and min(image.shape[:2]) >= 64
    with pytest.raises(InvalidInput, match="unknown bundled photo"):
        _input.bundled_photo("dog")


def test_whitening_against_a_reference():
    """W·C·W = I for the shrunk correlation C of the deviations (reference: numpy's
    corrcoef), W symmetric; with no shared noise W is the identity up to sampling."""
    rng = np.random.default_rng(0)
    mixing = rng.normal(size=(5, 5))
    deviations = rng.normal(size=(400, 5)) @ mixing
    deviations -= deviations.mean(axis=0)
    W = _noise.whitening(deviations, dof=399, shrink=0.25)
    C = 0.75 * np.corrcoef(deviations.T) + 0.25 * np.eye(5)
    np.testing.assert_allclose(W @ C @ W, np.eye(5), atol=1e-4)
    np.testing.assert_allclose(W, W.T, atol=1e-6)
    independent = _noise.whitening(rng.normal(size=(4000, 5)), dof=4000)
    np.testing.assert_allclose(independent, np.eye(5), atol=0.05)


def test_gl_correction_is_the_discrete_gl_render_of_the_fitters_hairs(fits):
    """With the default correction the offset at the fit is exactly (statistics of the
    fitter's own hair pools through generate_typeset + render_patch_gl) − (smooth model),
    so the reported loss is that of the discrete GL pipeline."""
    _, results = fits
    result = results[0]
    problem, compiled = result.problem, _problem.compiled_steps(result.problem)
    renders = _reference.gl_pool_renders(problem, result.key, result.full, result.base.vector())
    assert renders.shape == (problem.pools, 1, *result.fit_shape, 3)
    gl = np.asarray(compiled.image_stats(jnp.asarray(renders))).mean(axis=0)
    smooth = np.asarray(compiled.screen(result.key, jnp.asarray(result.x[None]), jnp.asarray(result.full), jnp.asarray(result.base.vector())))[0]
    np.testing.assert_allclose(result.offset, gl - smooth, rtol=1e-4, atol=1e-4 * np.abs(gl).max())
    whitened = result.whiten @ ((smooth + result.offset - result.target) / result.scales)
    assert result.scale["statistics_loss"] == pytest.approx(float(np.mean(whitened**2)), rel=1e-3)  # the loss less the scale prior's entry


def test_gl_renders_draw_every_job_in_order(fits):
    """gl_renders gives, job by job and in job order, what generate_typeset then
    render_patch_gl give for each job's key and parameters."""
    from furfit.model import generate_typeset
    from furfit.render._gl import render_patch_gl

    _, results = fits
    result = results[0]
    problem, base = result.problem, result.base.vector()
    curl, low = _space.NAMES.index("curliness"), _space.NAMES.index("variance_low")
    jobs = [(jax.random.key(seed), result.full.copy()) for seed in (5, 6, 7)]
    for (_, full), c, v in zip(jobs, (0.1, 0.5, 0.9), (0.0, 0.3, 0.6)):
        full[curl], full[low] = c, v
    images = _reference.gl_renders(problem, jobs, base)
    assert images.shape == (3, 1, *result.fit_shape, 3)
    params, views, weights = problem.scenes(jnp.asarray(result.full), jnp.asarray(base))
    for (key, full), image in zip(jobs, images):
        settings = problem.settings_at(full)
        assert settings.variance_range == (pytest.approx(full[low]), problem.settings.variance_range[1])
        typeset = generate_typeset(key, FurParams(params.density, params.thickness, full[curl]), settings=settings)
        s = problem.supersample
        reference = _problem.box_downsample(jnp.asarray(render_patch_gl(typeset, _problem.supersampled(views[0], s), weights=weights, bend=problem.bend)), s)
        np.testing.assert_allclose(image[0], reference, atol=1e-6)
    assert np.abs(images[0] - images[2]).max() > 0.05


def test_without_gl_the_gl_correction_says_what_to_do(monkeypatch):
    from furfit import NoGLContext
    from furfit.render import _gl

    monkeypatch.setenv("FURFIT_NO_GL", "1")
    monkeypatch.setattr(_gl, "_DEFAULT_CONTEXT", None)
    with pytest.raises(NoGLContext, match="correction='collisions'"):
        _fit.fit_photos([soft_target()], key=jax.random.key(0), settings=TINY_SETTINGS, **TINY)


def test_curliness_regression_draws_stratified_samples_around_the_fit(fits):
    """regress_curliness draws one sample per curliness stratum of [0.02, 0.98], density
    and thickness within CURL_JITTER of the fit, everything else at the fit, each with its
    own hair pool and that pool's collision outcome; pools the previous round's samples;
    and answers the ridge regression of curliness on their statistics, applied to the
    target (clipped to [0, 1])."""
    from furfit.fit._regression import ridge_loo
    from furfit.model import place_hairs

    _, results = fits
    result = results[0]
    problem, real = result.problem, _problem.compiled_steps(result.problem)
    drawn = []

    def recording(keys, fulls, base, placements):
        drawn.extend(np.asarray(fulls))
        for k, full, placement in zip(keys, np.asarray(fulls), np.asarray(placements)):
            np.testing.assert_array_equal(placement, place_hairs(k, _space.fur_at(full), settings=problem.settings).attempt)
        assert len({tuple(np.asarray(jax.random.key_data(k)).ravel()) for k in keys}) == len(keys)
        return real.samples(keys, fulls, base, placements)

    compiled = real._replace(samples=recording)
    first, training = _curliness.regress_curliness(problem, compiled, jax.random.key(3), result.x, result.full, result.base.vector(), result.target, samples=8)
    drawn, first_draws = [], np.asarray(drawn)
    point = np.asarray(problem.values(jnp.asarray(result.x), jnp.asarray(result.full)))
    c = first_draws[:, _space.NAMES.index("curliness")]
    np.testing.assert_array_equal(np.sort(np.floor((c - 0.02) / 0.96 * 8)), np.arange(8))
    for name in ("density", "thickness"):
        i = _space.NAMES.index(name)
        assert np.all(np.abs(first_draws[:, i] - point[i]) <= _curliness.CURL_JITTER + 1e-6) and np.ptp(first_draws[:, i]) > 0
    others = [i for i, name in enumerate(_space.NAMES) if name not in _space.FUR]
    np.testing.assert_allclose(first_draws[:, others], np.broadcast_to(point[others], (8, len(others))), rtol=1e-6)
    expected = float(np.clip(ridge_loo(*training).predict(result.target), 0, 1))
    assert first["curliness"] == pytest.approx(expected) and first["samples"] == 8 and first["sd"] > 0
    second, pooled = _curliness.regress_curliness(problem, compiled, jax.random.key(4), result.x, result.full, result.base.vector(), result.target, samples=8, previous=training)
    assert second["samples"] == 16 and pooled[0].shape[0] == 16
    np.testing.assert_array_equal(pooled[0][:8], training[0])


def test_curliness_regression_tells_curly_from_straight_fur():
    """On the discrete + GL pipeline (never the soft renderer), fur of thickness 0.55 drawn at
    curliness 0.15 and 0.85 by seeds the regression never saw is told apart: the
    regression's answers are ordered and each within 0.3 of the truth."""
    view = PatchView(height=128, width=128, pixels_per_texel=0.5, view_elevation=0.0)
    problem = _problem.Problem(shape=(128, 128), free=("density", "thickness"), views=(view,), settings=_space.FIT_SETTINGS)
    compiled = _problem.compiled_steps(problem)
    full = _space.default_vector(view, LightingWeights(), _space.FIT_SETTINGS)
    full[:3] = (0.55, 0.55, 0.5)
    base = _space.Base(tuple(np.asarray(view.fur_colour, float)), tuple(np.asarray(view.skin_colour, float)), 1.0)
    x = np.asarray([_space.BOUNDS[name].to_free(full[_space.NAMES.index(name)]) for name in problem.free], np.float32)
    answers = []
    for truth, seed in ((0.15, 11), (0.85, 12)):
        point = full.copy()
        point[_space.NAMES.index("curliness")] = truth
        target = np.asarray(compiled.image_stats(jnp.asarray(_reference.gl_pool_renders(problem, jax.random.key(seed), point, base.vector(), pools=1))))[0]
        # As the fitter's two rounds: the whole range, then a window around the first answer.
        first, training = _curliness.regress_curliness(problem, compiled, jax.random.key(0), x, full, base.vector(), target, samples=32)
        second, _ = _curliness.regress_curliness(problem, compiled, jax.random.key(1), x, full, base.vector(), target, samples=32, previous=training, around=first["curliness"])
        answers.append(second["curliness"])
    print(answers, first, second["sd"])
    assert answers[0] < answers[1]
    assert abs(answers[0] - 0.15) < 0.3 and abs(answers[1] - 0.85) < 0.3

def test_variance_low_maps_soft_maps_onto_those_of_its_range():
    """with_variance_low (table 4.1's variance U[low, 0.8] from the same uniforms) against
    soft maps drawn with that range, under jit and vmap, and its derivative in low
    against a central difference."""
    import dataclasses

    from furfit.render._soft import soft_shell_maps

    key = jax.random.key(3)
    maps = soft_shell_maps(key, TRUTH, settings=TINY_SETTINGS)
    remap = jax.jit(lambda m, low: _problem.with_variance_low(m, low, TINY_SETTINGS))
    hair = np.asarray(maps.alpha) > 0
    lows = (0.0, 0.3, 0.6)
    for low in lows:
        reference = soft_shell_maps(key, TRUTH, settings=dataclasses.replace(TINY_SETTINGS, variance_range=(low, 0.8)))
        remapped = remap(maps, jnp.float32(low))
        np.testing.assert_array_equal(remapped.alpha, maps.alpha)
        # Both store (int)(v·255)/255, one before the map and one after: a byte apart at most.
        np.testing.assert_allclose(np.asarray(remapped.variance)[hair], np.asarray(reference.variance)[hair], atol=1.01 / 255)
    np.testing.assert_array_equal(remap(maps, jnp.float32(0.0)).variance, maps.variance)
    batched = jax.vmap(lambda low: _problem.with_variance_low(maps, low, TINY_SETTINGS).variance)(jnp.asarray(lows))
    np.testing.assert_allclose(batched[1], remap(maps, jnp.float32(0.3)).variance, rtol=1e-6)
    shade = lambda low: jnp.sum(maps.alpha * _problem.with_variance_low(maps, low, TINY_SETTINGS).variance)  # noqa: E731
    h = 1e-2
    numeric = (shade(0.3 + h) - shade(0.3 - h)) / (2 * h)
    assert float(jax.grad(shade)(0.3)) == pytest.approx(float(numeric), rel=1e-3)
    with pytest.raises(InvalidInput, match="variance_range"):
        _problem.with_variance_low(maps, 0.3, dataclasses.replace(TINY_SETTINGS, variance_range=(0.5, 0.5)))


@pytest.mark.parametrize("placed", [False, True])
def test_the_maps_forward_rule_gives_the_plain_derivatives(placed):
    """_shell_maps' custom forward rule (one tangent per fur parameter) against plain
    forward and reverse mode through soft_shell_maps, under jit and vmap over tangents,
    with every hair's first attempt and with the generator's collision outcome; with only
    some parameters varying, their columns and none for the rest."""
    from furfit.model import place_hairs
    from furfit.render._soft import soft_shell_maps

    key = jax.random.key(2)
    placement = jnp.asarray(place_hairs(key, TRUTH, settings=TINY_SETTINGS).attempt) if placed else None

    def through(maps_fn):
        def scalar(v):
            params = FurParams(v[0], v[1], v[2])
            maps = maps_fn(params)
            return jnp.stack([jnp.sum(maps.alpha * maps.variance), jnp.sum(maps.normals[..., 0] ** 2), jnp.sum(maps.dominance)])
        return scalar

    ruled = through(lambda p: _problem.shell_maps(key, p, TINY_SETTINGS, placement))
    plain = through(lambda p: soft_shell_maps(key, p, settings=TINY_SETTINGS, placement=placement))
    v = jnp.asarray([0.6, 0.7, 0.4])
    np.testing.assert_allclose(jax.jit(ruled)(v), plain(v), rtol=1e-6)
    expected = jax.jacfwd(plain)(v)
    np.testing.assert_allclose(jax.jit(jax.jacfwd(ruled))(v), expected, rtol=1e-4, atol=1e-4 * np.abs(expected).max())
    np.testing.assert_allclose(jax.jacrev(ruled)(v), expected, rtol=1e-4, atol=1e-4 * np.abs(expected).max())
    # A tangent that is a combination of parameters, and tangents batched under vmap.
    tangents = jnp.asarray([[1.0, 0.0, 0.0], [0.3, -0.2, 0.5]])
    pushed = jax.vmap(lambda t: jax.jvp(ruled, (v,), (t,))[1])(tangents)
    np.testing.assert_allclose(pushed, tangents @ expected.T, rtol=1e-4, atol=1e-4 * np.abs(expected).max())
    # Only the solver's fur parameters varying: their columns, and none for the others.
    varying = through(lambda p: _problem.shell_maps(key, p, TINY_SETTINGS, placement, varying=("density", "thickness")))
    restricted = jax.jit(jax.jacfwd(varying))(v)
    np.testing.assert_allclose(restricted[:, :2], expected[:, :2], rtol=1e-4, atol=1e-4 * np.abs(expected).max())
    assert np.all(restricted[:, 2] == 0.0) and np.any(expected[:, 2] != 0.0)


def test_regression_samples_are_soft_renders_with_their_own_pools(fits):
    """The compiled regression samples (lax.map over keys, parameters and collision
    outcomes) against the soft statistics of each sample computed alone, under jit."""
    from furfit.model import place_hairs

    _, results = fits
    result = results[0]
    problem, compiled = result.problem, _problem.compiled_steps(result.problem)
    fulls = np.repeat(np.asarray(result.full, np.float32)[None], 2, axis=0)
    fulls[1, _space.NAMES.index("curliness")] = 0.9
    keys = jax.random.split(jax.random.key(5), 2)
    placements = np.stack([place_hairs(k, _space.fur_at(f), settings=problem.settings).attempt for k, f in zip(keys, fulls)])
    base = jnp.asarray(result.base.vector())
    batched = np.asarray(compiled.samples(keys, jnp.asarray(fulls), base, jnp.asarray(placements)))
    one = jax.jit(lambda k, f, p: problem.statistics(problem.render(k, f, base, p)))
    for i in range(2):
        np.testing.assert_allclose(batched[i], one(keys[i], jnp.asarray(fulls[i]), jnp.asarray(placements[i])), rtol=1e-4, atol=1e-5)
    assert not np.allclose(batched[0], batched[1])


def test_a_curliness_regression_without_finite_samples_fails_clearly(fits):
    """Renders whose statistics are all non-finite give FitFailed naming the count, never
    a NaN curliness."""
    _, results = fits
    result = results[0]
    problem = result.problem
    broken = _problem.compiled_steps(problem)._replace(samples=lambda keys, *_: np.full((len(keys), len(result.target)), np.nan))
    with pytest.raises(FitFailed, match="only 0 of 8 samples"):
        _curliness.regress_curliness(problem, broken, jax.random.key(0), result.x, result.full, result.base.vector(), result.target, samples=8)


def check_strokes(image, result):
    """The result reports the stroke angle and coherence of ``image`` and whether they
    placed the screen's comb azimuths (the comb is free)."""
    angle, coherence = _strokes.stroke_orientation(image)
    assert result.strokes == {"angle": pytest.approx(angle), "coherence": pytest.approx(coherence), "placed_comb_azimuth": coherence >= _strokes.STROKE_COHERENCE}
    assert 0 <= result.strokes["angle"] < math.pi and "comb_azimuth" in result.free
    assert result.as_dict()["strokes"] == result.strokes


def test_results_report_the_photos_strokes(fits):
    """Each result says the strokes of its photo (the first view) and whether they placed
    the screen's comb azimuths."""
    images, results = fits
    for image, result in zip(images, results):
        check_strokes(image, result)


def test_strokes_are_read_from_the_crop_at_full_size():
    """A crop bigger than the fit size gives its strokes at its own size: downsampling
    blurs them (the bundled grass: coherence 0.17 at 96 pixels, 0.10 at the fit's 64)."""
    image = np.kron(soft_target(), np.ones((2, 2, 1)))  # 64 × 64, fitted at 32 × 32 (the shared compilation)
    result = _fit.fit_photos([image], key=jax.random.key(0), settings=TINY_SETTINGS, **TINY)[0]
    assert result.fit_shape == (32, 32)
    check_strokes(image, result)
    assert result.strokes["coherence"] != pytest.approx(_strokes.stroke_orientation(_input.downsample(image, (32, 32)))[1], rel=0.05)


def test_the_fit_is_never_worse_than_a_point_it_evaluated(fits):
    """The returned loss is at most the screen's best point's on the same (final)
    objective, and the outcome says in words how the fit ended (issue 21)."""
    _, results = fits
    for result in results:
        # (up to the closed-form exposure solved after the choice, which the statistics are blind to)
        assert np.isfinite(result.screen_loss) and result.loss <= result.screen_loss * (1 + 1e-3) + 1e-6
        assert result.loss <= min(s["loss"] for s in result.starts if s["loss"] is not None) * (1 + 1e-3) + 1e-6
        assert f"loss {result.loss:.3g}" in result.outcome
        assert result.seed_floor is not None and result.seed_floor > 0 and "seed-to-seed floor" in result.outcome
        assert result.outcome.split(";")[0] in ("converged", f"stopped at the step limit ({TINY['rounds']} rounds of {TINY['steps']} Levenberg–Marquardt steps, the fit's budget)")


def test_refinement_keeps_an_earlier_point_when_the_last_round_is_worse(fits, monkeypatch):
    """A round that moves every start somewhere worse (here: far out of the box) is undone:
    each start returns its best evaluated point, and the outcome says which it kept."""
    images, _ = fits
    real = _problem.compiled_steps

    def wandering(problem):
        steps = real(problem)

        def refine(x0s, *args):
            x, losses, n, codes = steps.refine(x0s, *args)
            return x + 6.0, losses, n, codes  # six logits away: the box's corners

        return steps._replace(refine=refine)

    monkeypatch.setattr(_fit, "compiled_steps", wandering)
    result = _fit.fit_photos(images[:1], key=jax.random.key(0), settings=TINY_SETTINGS, **TINY)[0]
    assert "kept the screen's point" in result.outcome
    assert result.loss <= result.screen_loss * (1 + 1e-3) + 1e-6


def test_every_fitted_value_reports_a_standard_deviation(fits):
    """sd by name for each free parameter (curliness: the regression's), positive and at
    most its bound's spread; the scale note says what was left open (issue 17)."""
    _, results = fits
    for result in results:
        summary = result.as_dict()
        assert set(summary["sd"]) == set(result.free)
        for name, sd in summary["sd"].items():
            assert np.isfinite(sd) and sd > 0, name
            if name in _space.BOUNDS and name != "pixels_per_texel":
                low, high = _space.BOUNDS[name].screen_range()
                assert sd <= (high - low) / math.sqrt(12) + 1e-9, name
        from furfit.fit._uncertainty import CURLINESS_SD_CALIBRATION

        assert summary["sd"]["curliness"] == pytest.approx(min(CURLINESS_SD_CALIBRATION * result.curl_regression[-1]["sd"], 1 / math.sqrt(12)))
        assert summary["scale"]["given"] is False and "--pixels-per-texel" in summary["scale"]["note"]
        assert summary["weakest_direction"]["components"]


def test_gauss_newton_sd_of_a_linear_problem_is_the_textbook_one():
    """For residuals r = A·x − b (logistic-bounded values in value space, here near the
    middle) the sd is √diag(s²(JᵀJ)⁻¹) mapped through the bound's slope."""
    from furfit.fit import _uncertainty

    rng = np.random.default_rng(0)
    A = rng.normal(size=(40, 2))
    b = rng.normal(size=40)
    out = _uncertainty.gauss_newton(lambda x: A @ x - b, np.zeros(2), ("density", "thickness"), calibration=1.0)
    r = -b
    s2 = r @ r / (40 - 2)
    slope = 0.25  # d sigmoid / dx at 0, density and thickness in [0, 1]
    expected = slope * np.sqrt(np.diag(s2 * np.linalg.inv(A.T @ A)))
    np.testing.assert_allclose([out["sd"]["density"], out["sd"]["thickness"]], expected, rtol=0.05)


def test_gauss_newton_takes_the_residuals_at_the_fit_it_already_has():
    """``at``: the residuals at x the fit computed for its loss; the same answer from one
    evaluation fewer (f, not f + 1)."""
    from furfit.fit import _uncertainty

    rng = np.random.default_rng(2)
    A = rng.normal(size=(40, 2))
    b = rng.normal(size=40)
    calls = []

    def residuals(x):
        calls.append(x)
        return A @ x - b

    plain = _uncertainty.gauss_newton(residuals, np.zeros(2), ("density", "thickness"))
    given = _uncertainty.gauss_newton(residuals, np.zeros(2), ("density", "thickness"), at=residuals(np.zeros(2)))
    assert given == plain
    assert len(calls) == 3 + 1 + 2  # f + 1 without at; then the caller's one and f


def test_gauss_newton_calibration_factors_are_per_parameter():
    """A mapping scales each value's sd by its own factor (the bench calibrates density and
    thickness apart: SD_CALIBRATION); names it lacks take SD_CALIBRATION_OTHER."""
    from furfit.fit import _uncertainty

    rng = np.random.default_rng(1)
    A = rng.normal(size=(40, 3)) * 30.0  # well pinned: no sd reaches its cap
    b = rng.normal(size=40)
    names = ("density", "thickness", "comb_tilt")
    plain = _uncertainty.gauss_newton(lambda x: A @ x - b, np.zeros(3), names, calibration=1.0)["sd"]
    scaled = _uncertainty.gauss_newton(lambda x: A @ x - b, np.zeros(3), names, calibration={"density": 2.0, "thickness": 3.0})["sd"]
    assert scaled["density"] == pytest.approx(2.0 * plain["density"], rel=1e-6)
    assert scaled["thickness"] == pytest.approx(3.0 * plain["thickness"], rel=1e-6)
    assert scaled["comb_tilt"] == pytest.approx(_uncertainty.SD_CALIBRATION_OTHER * plain["comb_tilt"], rel=1e-6)
    default = _uncertainty.gauss_newton(lambda x: A @ x - b, np.zeros(3), names)["sd"]
    assert default["density"] == pytest.approx(_uncertainty.SD_CALIBRATION["density"] * plain["density"], rel=1e-6)


def test_unknown_fit_options_name_the_option():
    with pytest.raises(InvalidInput, match="unknown fit option 'stepz'"):
        _fit.fit_photo(soft_target(), key=jax.random.key(0), stepz=3)


def test_progress_reports_real_counts_per_stage(fits):
    """progress(stage, done, total) gets the screen points, solver steps and curliness
    samples with their totals, each stage ending at its total."""
    images, _ = fits
    seen: dict = {}
    _fit.fit_photos(images[:1], key=jax.random.key(0), settings=TINY_SETTINGS, progress=lambda stage, done, total: seen.setdefault(stage, []).append((done, total)), **TINY)
    assert seen["screen points"][-1] == (TINY["screen"] + 1, TINY["screen"] + 1)
    assert seen["solver steps"][-1] == (TINY["rounds"] * TINY["steps"],) * 2
    assert seen["curliness samples"][-1] == (TINY["rounds"] * TINY["curl_samples"],) * 2
    assert seen["photos"][-1] == (1, 1)


def test_the_scale_prior_pulls_an_unidentified_scale_to_the_convention(fits):
    """Issue 17 item 4: with the statistics blind to everything (zero whitening: every
    statistic residual 0) only the scale prior's entry is left, and Gauss–Newton on the
    fit's compiled residuals takes the scale from three times the view's convention back
    to it; without the prior nothing would move it (the residuals have no such entry).
    The result names the convention and the prior."""
    _, results = fits
    result = results[0]
    problem = result.problem
    assert _fit.FitOptions().scale_prior == 0.0  # off by default (docs/fitting.md: the judge on real photos); the fixture asks for it
    assert problem.has_scale_prior and problem.scale_prior == _fit.SCALE_PRIOR_SD
    assert not dataclasses.replace(problem, scale_prior=0.0).has_scale_prior
    assert not dataclasses.replace(problem, free=tuple(n for n in problem.free if n != "pixels_per_texel")).has_scale_prior
    assert result.scale["convention"] == pytest.approx(float(PatchView().pixels_per_texel))
    compiled = _problem.compiled_steps(problem)
    args = result.residual_args()
    assert float(np.mean(np.asarray(compiled.residuals(jnp.asarray(result.x), args)) ** 2)) == pytest.approx(result.loss, rel=1e-4)
    convention = float(args[3][_space.NAMES.index("pixels_per_texel")])  # fit-image pixels a texel
    assert convention == pytest.approx(result.scale["convention"] * problem.shape[1] / result.crop_shape[1])
    i = problem.free.index("pixels_per_texel")
    x0 = np.array(result.x)
    x0[i] = _space.BOUNDS["pixels_per_texel"].to_free(3.0 * convention)
    n = len(result.target)
    args = args[:5]
    r = np.asarray(compiled.residuals(jnp.asarray(x0), args + (jnp.asarray(result.offset), jnp.zeros((n, n)))))
    assert r.shape == (n + 1,) and np.all(r[:n] == 0)
    assert r[n] == pytest.approx(math.log(3.0) / _fit.SCALE_PRIOR_SD, rel=1e-4)
    # Gauss–Newton steps (the solver's model of the problem) on the compiled residuals,
    # J by forward differences: only the scale's column is non-zero, and it walks home.
    blind = args + (jnp.asarray(result.offset), jnp.zeros((n, n)))
    x = x0.astype(np.float64)
    for _ in range(6):
        r = np.asarray(compiled.residuals(jnp.asarray(x, jnp.float32), blind), np.float64)
        J = np.stack([(np.asarray(compiled.residuals(jnp.asarray(x + 1e-2 * e, jnp.float32), blind), np.float64) - r) / 1e-2 for e in np.eye(len(x))], axis=1)
        assert np.all(J[:, np.arange(len(x)) != i] == 0) and J[n, i] != 0
        x = x - np.linalg.pinv(J) @ r
    scale = float(_space.BOUNDS["pixels_per_texel"].to_value(jnp.asarray(x[i])))
    assert scale == pytest.approx(convention, rel=0.02)
    assert x[np.arange(len(x)) != i] == pytest.approx(x0[np.arange(len(x)) != i])
    # The fit reports the prior: its entry among the residuals, the sd, the statistics' own loss.
    summary = result.as_dict()
    assert "prior/log_pixels_per_texel" in summary["residuals"]
    assert summary["scale"]["prior_sd"] == _fit.SCALE_PRIOR_SD and "convention" in summary["scale"]["note"]
    assert summary["scale"]["statistics_loss"] == pytest.approx((result.loss * (n + 1) - summary["residuals"]["prior/log_pixels_per_texel"] ** 2) / n, rel=1e-3)


def test_the_scale_prior_ranks_the_screen():
    """The screen's starts are ranked on the statistics plus the prior's entry: of two
    points with the same statistics the one at the view's convention is the start, not
    the first (the order a tie keeps without the prior; issue 17 item 4)."""
    from furfit.fit import _screen

    problem = _problem.Problem(shape=(32, 32), free=("density", "pixels_per_texel"), views=(PatchView(height=32, width=32),), settings=TINY_SETTINGS, scale_prior=0.1)
    full = _space.default_vector(problem.view, LightingWeights(), TINY_SETTINGS)
    xs = np.stack([[0.0, _space.BOUNDS["pixels_per_texel"].to_free(s)] for s in (2.0, 1.0)]).astype(np.float32)
    n = len(_problem.statistic_names(problem))
    target = np.linspace(1.0, 2.0, n)
    pools = iter([0.0, 0.01])  # the screen's pool, then the repeat's: statistics blind to the scale

    class Steps:
        @staticmethod
        def screen(key, points, full, base):
            return np.tile(target + next(pools) * np.cos(np.arange(n)), (len(points), 1))

    opts = _fit.FitOptions(starts=1, screen=2, correction="none", curl_samples=0)
    x0s, *_ = _screen.screen_starts(
        problem, Steps, opts, jax.random.key(0), jax.random.key(1), 0, target[None], full[None], np.zeros((1, 7), np.float32), [None], lambda j: None,
        points=[(xs, np.zeros(2, np.int64))],
    )
    assert x0s[0][0] == pytest.approx(xs[1])

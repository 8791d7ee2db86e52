"""The coat stage of a photo fit (furfit.fit._coat, issue 18 item 2): the closed-form
colour solve, the GL renders' linearity in the coat's colours it rests on, and a fit
carrying its coat into the result, the bundle and the GL render."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from furfit.fit import _coat
from furfit.model import Coat, FurParams, generate_typeset
from furfit.render import PatchView
from furfit.render._gl import render_patch_gl


def _bases(rng, shape=(40, 48)):
    """Four grey basis images like a coat's: root-heavy, tip-heavy, a sparse band, skin."""
    grey = rng.random((4, *shape)) ** np.array([1.0, 2.0, 6.0, 3.0])[:, None, None]
    return np.repeat(grey[..., None], 3, axis=-1) * 0.4


def test_solve_colours_recovers_the_colours_of_a_render_of_its_bases():
    rng = np.random.default_rng(3)
    bases = _bases(rng)
    truth = np.array([[0.6, 0.4, 0.3], [1.2, 0.9, 0.5], [0.5, 0.3, 0.15], [0.3, 0.2, 0.2]])  # one coat's hues, brown to cream
    photo = np.einsum("khwc,kc->hwc", bases, truth)
    solved = _coat.solve_colours(bases, photo)
    render = np.einsum("khwc,kc->hwc", bases, solved)
    # The solve matches distributions (quantiles and mean), not pixels: check those.
    for c in range(3):
        inner = _coat.LEVELS[2:-2]  # the tails of a 2048-pixel subsample are noisy
        np.testing.assert_allclose(np.quantile(render[..., c], inner), np.quantile(photo[..., c], inner), atol=0.01)
        assert abs(render[..., c].mean() - photo[..., c].mean()) < 0.003
    assert solved.min() >= 0.0 and solved.max() <= _coat.MAX_COLOUR


def test_solve_colours_keeps_every_colour_on_the_photo_s_hues():
    """Each solved colour's chromaticity (channel over luminance) lies in the range the
    photo's pixels span (chromaticity_range). Root and band bases alike in distribution
    let channels matched each on its own trade one for the other (red into the root, blue
    into the band: a hue no pixel has, the brow's lilac tips); here that solve leaves the
    range by 0.08."""
    rng = np.random.default_rng(2)
    grey = rng.random((4, 40, 48)) ** np.array([1.0, 2.0, 1.0, 3.0])[:, None, None]
    bases = np.repeat(grey[..., None], 3, axis=-1) * 0.4
    truth = np.array([[0.5, 0.3, 0.2], [1.1, 0.8, 0.5], [0.5, 0.3, 0.2], [0.3, 0.2, 0.15]])
    photo = np.clip(np.einsum("khwc,kc->hwc", bases, truth), 0.0, 1.0)
    solved = _coat.solve_colours(bases, photo)
    low, high = _coat.chromaticity_range(photo.reshape(-1, 3))
    chroma = solved / (solved @ np.asarray(_coat._LUMA))[:, None]
    assert np.all(chroma >= low - 0.01) and np.all(chroma <= high + 0.01)
    np.testing.assert_allclose(np.einsum("khwc,kc->hwc", bases, solved).reshape(-1, 3).mean(axis=0), photo.reshape(-1, 3).mean(axis=0), atol=0.005)


def test_a_grey_photo_gets_grey_colours_and_a_black_one_no_hue_bound():
    rng = np.random.default_rng(6)
    bases = _bases(rng)
    grey = np.repeat(np.einsum("khw,k->hw", bases[..., 0], [0.6, 1.1, 0.3, 0.3])[..., None], 3, axis=-1)
    solved = _coat.solve_colours(bases, grey)
    np.testing.assert_allclose(solved, solved[:, :1].repeat(3, axis=1), atol=1e-6)
    low, high = _coat.chromaticity_range(np.zeros((10, 3)))  # no pixel as bright as CHROMA_DARKEST
    assert np.all(low == 0.0) and np.all(high == _coat.MAX_COLOUR)


def test_solve_colours_ignores_an_empty_basis_and_keeps_within_bounds():
    rng = np.random.default_rng(4)
    bases = _bases(rng)
    bases[2] = 0.0  # no band
    photo = np.clip(rng.random((30, 30, 3)) * 0.2 + 0.7, 0, 1)  # brighter than the bases reach at colour 1
    solved = _coat.solve_colours(bases, photo)
    assert np.all(solved[2] == 0.0)
    assert solved.max() <= _coat.MAX_COLOUR and solved.min() >= 0.0


@pytest.mark.usefixtures("gl_ctx")
def test_a_coat_render_is_linear_in_its_colours(gl_ctx):
    """What the stage's closed form rests on: the GL render of a coat with colours
    (root, tip, band) equals the channel bases combined with those colours, within the
    colour layers' byte rounding."""
    from furfit.fit import FIT_SETTINGS

    structure = dict(length_mean=0.5, length_spread=0.3, brightness_spread=0.4, band_width=0.4, band_position=0.6, skin_cover=0.5)
    settings = dataclasses.replace(FIT_SETTINGS, size=64, max_hairs=200)
    params = FurParams(0.8, 0.5, 0.3)
    view = PatchView(height=48, width=48, pixels_per_texel=0.75, fur_length=30.0)
    basis_set = generate_typeset(0, params, settings=dataclasses.replace(settings, coat=Coat(**structure, root_colour=(1, 0, 0), tip_colour=(0, 1, 0), band_colour=(0, 0, 1))))
    hair = render_patch_gl(basis_set, dataclasses.replace(view, fur_colour=np.ones(3, np.float32), skin_colour=np.zeros(3, np.float32)), ctx=gl_ctx)
    skin = render_patch_gl(basis_set, dataclasses.replace(view, fur_colour=np.zeros(3, np.float32), skin_colour=np.ones(3, np.float32)), ctx=gl_ctx)[..., 0]
    colours = np.array([[0.8, 0.5, 0.3], [0.9, 0.8, 0.6], [0.2, 0.2, 0.1], [0.4, 0.3, 0.3]])
    coloured = generate_typeset(0, params, settings=dataclasses.replace(settings, coat=Coat(**structure, root_colour=tuple(colours[0]), tip_colour=tuple(colours[1]), band_colour=tuple(colours[2]))))
    direct = render_patch_gl(coloured, dataclasses.replace(view, fur_colour=np.ones(3, np.float32), skin_colour=np.asarray(colours[3], np.float32)), ctx=gl_ctx)
    bases = np.stack([np.repeat(g[..., None], 3, -1) for g in (hair[..., 0], hair[..., 1], hair[..., 2], skin)])
    composed = np.einsum("khwc,kc->hwc", bases, colours)
    assert np.abs(direct).max() > 0.05
    np.testing.assert_allclose(composed, direct, atol=4 / 255)


@pytest.mark.usefixtures("gl_ctx")
def test_a_coat_render_is_linear_in_its_brightness_spread(gl_ctx):
    """What the stage's brightness round rests on (``fit_coat``): a hair's colour layer is
    colour · (1 − s·U), the bottom layer root · (1 − s/2), so the render at spread s is the
    renders at s₀ and 1 interpolated, within the layers' byte rounding."""
    from furfit.fit import FIT_SETTINGS

    settings = dataclasses.replace(FIT_SETTINGS, size=64, max_hairs=200)
    params = FurParams(0.8, 0.5, 0.3)
    view = PatchView(height=48, width=48, pixels_per_texel=0.75, fur_length=30.0, fur_colour=np.ones(3, np.float32), skin_colour=np.zeros(3, np.float32))

    def render(spread):
        coat = Coat(length_mean=0.5, length_spread=0.3, brightness_spread=spread, band_width=0.35, root_colour=(1, 0, 0), tip_colour=(0, 1, 0), band_colour=(0, 0, 1))
        return render_patch_gl(generate_typeset(0, params, settings=dataclasses.replace(settings, coat=coat)), view, ctx=gl_ctx)

    low, top = render(0.4), render(1.0)
    for spread in (0.0, 0.7):
        direct = render(spread)
        assert np.abs(direct - low).max() > 0.05  # the spread shows
        np.testing.assert_allclose(low + (spread - 0.4) / 0.6 * (top - low), direct, atol=4 / 255)


@pytest.fixture(scope="module")
def coat_fit():
    """A tiny fit of a real photo crop (the bundled crown, its top-left 32 × 32) with the
    coat stage, and the crop."""
    import jax

    from furfit.fit import bundled_photo, fit_photo
    from furfit._images import load_image
    from furfit.model import GeneratorSettings

    photo = load_image(bundled_photo())[:32, :32]
    settings = GeneratorSettings(size=64, max_hairs=150, shells=8, thin_hairs=True)
    result = fit_photo(photo, key=jax.random.key(0), settings=settings, starts=1, screen=2, steps=2, rounds=1, fit_size=32, curl_samples=0)
    return photo, result


def test_a_fit_carries_its_coat_into_the_result_and_the_gl_render(coat_fit, gl_ctx):
    import json

    from furfit.fit import _judge, gl_render

    photo, result = coat_fit
    assert result.coat is not None and result.settings.coat == result.coat
    record = result.coat_fit
    assert record["loss"] == min(c["loss"] for c in record["candidates"])
    # One candidate a change, the brightness round one a spread (the chosen one's is tried already).
    assert len(record["candidates"]) == 1 + sum(len(_coat.SPREADS) - 1 if r == _coat.BRIGHTNESS else len(r) for r in _coat.ROUNDS)
    assert record["chosen"] in [c["values"] for c in record["candidates"]]
    # The fit's sd is of the structural values; the record says whether the drawn ones are those.
    assert record["drawn"] == {name: result.values[name] for name in ("density", "thickness", "curliness", "fur_length")}
    redraws = any(record["chosen"][name] != 1.0 for name in ("thickness_factor", "density_factor", "hair_cap_factor", "fur_length_factor")) or {"density", "thickness", "curliness"} & set(record["chosen"])
    assert record["sd_describes"] == ("structural" if redraws and record["drawn"] != record["structural"] else "drawn")
    summary = json.loads(json.dumps(result.as_dict()))  # JSON-able, coat and all
    assert Coat.from_dict(summary["values"]["coat"]) == result.coat
    assert summary["values"]["exposure"] == 1.0 and min(summary["values"]["fur_colour"]) >= 1.0
    assert max(summary["values"]["skin_colour"]) > 0.0  # hidden under skin cover 1: kept as the fit drew it, not black
    # The GL render of the fitted type set (the stage's seed) has the photo's mean colour:
    # the colours solved in closed form are those the discrete type set and GL draw.
    render = gl_render(generate_typeset(0, result.params, settings=result.settings), result, ctx=gl_ctx)
    assert render.shape == photo.shape
    assert _judge.colour_delta_e(photo, render) < 1.5


@pytest.mark.parametrize("change", [{"guard_hairs": 600}, {"clumping": 0.9, "clump_guides": 150}], ids=["lifted-cap", "locks"])
def test_a_fit_wearing_a_lifted_hair_cap_or_locks_draws_its_soft_render(coat_fit, change):
    """A coat with eq. 4.1's cap lifted (Coat.guard_hairs, the fine-guard candidate) or with
    locks (Coat.clumping, ch. 6.2.2) draws other hairs than the fit's collision outcome is
    of: compare.png's soft panel draws it without that outcome, at the crop's size."""
    from furfit.fit import soft_render
    from furfit.fit._renders import collision_outcome

    photo, result = coat_fit
    changed = dataclasses.replace(result, coat=dataclasses.replace(result.coat, **change))
    plain = dataclasses.replace(result.coat, guard_hairs=0, clumping=0.0)
    assert (collision_outcome(result, dataclasses.replace(result.problem.settings, coat=plain)) is not None) == result.problem.collisions
    assert collision_outcome(changed, dataclasses.replace(result.problem.settings, coat=changed.coat)) is None
    assert (changed.settings.max_hairs, changed.settings.clumping) == (change.get("guard_hairs", result.problem.settings.max_hairs), change.get("clumping", result.coat.clumping))
    render = soft_render(changed)
    assert render.shape == photo.shape and np.isfinite(render).all() and render.max() > 0.0


def test_the_locks_candidate_draws_a_coat_with_the_settings_clumping():
    """The locks round's values (``_coat.LOCKS``) make a Coat whose clumping and guides the
    generator settings take (ch. 6.2.2's clumping); a candidate without them makes a coat
    that writes no such key (earlier coats keep their bytes)."""
    from furfit.model import GeneratorSettings

    values = {**_coat.DRAWING, **_coat.START}
    plain = _coat._coat(values, _coat.UNIT, 1500)
    assert plain.clumping == 0.0 and "clumping" not in plain.as_dict()
    locks = _coat._coat({**values, **_coat.LOCKS}, _coat.UNIT, 1500)
    settings = GeneratorSettings(coat=locks)
    assert (locks.clumping, locks.clump_guides) == (_coat.LOCKS["clumping"], _coat.LOCKS["clump_guides"])
    assert (settings.clumping, settings.clump_guides) == (locks.clumping, locks.clump_guides)
    assert Coat.from_dict(locks.as_dict()) == locks


def test_the_coat_option_is_on_by_default_and_checked():
    from furfit import InvalidInput
    from furfit.fit import FitOptions

    assert FitOptions().coat is True and FitOptions(coat=False).coat is False
    with pytest.raises(InvalidInput, match="coat"):
        FitOptions(coat=1)


def test_bench_fit_reports_a_coat_targets_values_fitted_against_true():
    """``furfit bench fit --coat`` (issue 18 item 5): colours as drawn (coat colour × gain ×
    exposure), mean hair length in texels, brightness spread and band, each (fitted, true)."""
    from types import SimpleNamespace

    from furfit.validate import _bench

    truth = Coat(length_mean=0.5, length_spread=0.3, root_colour=(0.2, 0.2, 0.2), tip_colour=(0.8, 0.6, 0.4), brightness_spread=0.3)
    fitted = Coat(length_mean=0.25, length_spread=0.25, root_colour=(0.1, 0.1, 0.1), tip_colour=(0.5, 0.3, 0.2), brightness_spread=0.4, band_width=0.35)
    result = SimpleNamespace(coat=fitted, values={"fur_colour": [2.0, 2.0, 2.0], "exposure": 1.0, "fur_length": 40.0})
    view = PatchView(fur_length=20.0, fur_colour=np.ones(3), exposure=1.0)
    errors = _bench._coat_errors(result, truth, view)
    np.testing.assert_allclose(errors["root_colour"][0], [0.2, 0.2, 0.2])
    np.testing.assert_allclose(errors["tip_colour"][0], [1.0, 0.6, 0.4])
    assert errors["mean_length_texels"] == [10.0, 10.0]
    assert errors["brightness_spread"] == pytest.approx([0.4, 0.3]) and errors["band_width"] == [0.35, 0.0]
    mae = _bench._coat_mae([{"coat": errors}])
    assert mae["root_colour"] == pytest.approx(0.0, abs=1e-7) and mae["tip_colour"] == pytest.approx(0.2 / 3) and mae["band_width"] == pytest.approx(0.35)


def test_the_batch_table_has_the_coat_columns(coat_fit):
    """``furfit batch``'s table (furfit.fit._batch): the coat stage's colours, structural
    values and seconds beside the fitted parameters; empty without a coat."""
    from furfit.fit import _batch

    _, result = coat_fit
    columns = _batch._result_columns(result)
    assert columns["root_colour_r"] == pytest.approx(result.coat.root_colour[0]) and columns["length_mean"] == pytest.approx(result.coat.length_mean)
    assert columns["coat_seconds"] == pytest.approx(result.coat_fit["seconds"])
    assert set(_batch.COAT_COLUMNS) <= set(columns) and set(_batch.COAT_COLUMNS) <= set(_batch.table_columns([columns]))
    bare = _batch._result_columns(dataclasses.replace(result, coat=None, coat_fit=None))
    assert not set(_batch.COAT_COLUMNS) & set(bare)


def _wearing(result, density, thickness):
    """``result`` (the crown's tiny fit) with its structure set to ``density`` and ``thickness``."""
    return dataclasses.replace(result, values={**result.values, "density": density, "thickness": thickness})


def _structure_target(result, seed, ctx):
    """A target of known structure in the crown fit's own scene: the coat stage's first
    candidate's coat (the thesis's lengths, skin cover 1, brown roots, light tips) on
    density 0.7, thickness 0.35, drawn by the discrete generator (``seed``) through GL;
    and ``result`` with its statistics re-targeted to it."""
    from furfit.fit import gl_render
    from furfit.fit._input import downsample

    truth = _wearing(result, 0.7, 0.35)
    colours = {"root_colour": (0.35, 0.25, 0.18), "tip_colour": (0.9, 0.8, 0.6), "band_colour": (0.9, 0.8, 0.6)}
    coat = _coat._coat({**_coat.DRAWING, **_coat.START}, colours, result.problem.settings.max_hairs)
    settings = dataclasses.replace(result.problem.settings, coat=coat)
    scene = dataclasses.replace(result.view(), fur_colour=np.ones(3, np.float32), exposure=np.float32(1.0), fur_length=np.float32(result.values["fur_length"]))
    image = gl_render(generate_typeset(seed, truth.params, settings=settings), truth, ctx=ctx, view=scene)
    target = result.statistics(downsample(image, result.fit_shape)[None, None])[0]
    return image, dataclasses.replace(result, target=target, coat=None, coat_fit=None)


def test_the_structure_re_screen_moves_a_wrong_structure_towards_the_truth(coat_fit, gl_ctx):
    """The structural fit chose density under the thesis's colour model; drawn afresh
    wearing the coat, density and thickness over their ranges (``STRUCTURE``) find the
    target's (0.7, 0.35) (another seed than the stage's) from a fit at (0.1, 0.85) — and
    the stage's loss drops."""
    import jax

    image, result = _structure_target(coat_fit[1], 7, gl_ctx)
    start = _coat.fit_coat(_wearing(result, 0.1, 0.85), image, seed=jax.random.key(0), ctx=gl_ctx, rounds=())
    moved = _coat.fit_coat(_wearing(result, 0.1, 0.85), image, seed=jax.random.key(0), ctx=gl_ctx, rounds=_coat.STRUCTURE)
    drawn = moved.coat_fit["drawn"]
    assert abs(drawn["density"] - 0.7) <= 0.2 and abs(drawn["thickness"] - 0.35) <= 0.25
    assert moved.coat_fit["loss"] < start.coat_fit["loss"] and moved.values["density"] == drawn["density"]
    assert moved.coat_fit["sd_describes"] == "structural" and moved.coat_fit["structural"]["density"] == 0.1


def test_the_structure_re_screen_keeps_a_structure_that_is_right(coat_fit, gl_ctx):
    """A structure is kept unless a candidate's loss is lower: on a target the stage's own
    draw (seed 0) reproduces at the fit's structure, none is. (Drawn on another seed, the
    tiny type set's seed noise moves (0.7, 0.35) by a refining step.)"""
    import jax

    image, result = _structure_target(coat_fit[1], jax.random.key(0), gl_ctx)
    kept = _coat.fit_coat(_wearing(result, 0.7, 0.35), image, seed=jax.random.key(0), ctx=gl_ctx, rounds=_coat.STRUCTURE)
    assert (kept.values["density"], kept.values["thickness"]) == (0.7, 0.35)
    assert kept.coat_fit["sd_describes"] == "drawn"

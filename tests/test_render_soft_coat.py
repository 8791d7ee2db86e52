"""The soft twin of a coat (beyond the thesis, ``furfit.model.Coat``): its maps against the
discrete generator's for the same hairs, its render against GL on the same maps (with
sub-shells and root-to-tip occlusion), float64 finite differences for every coat value,
and sub-shells drawing a lying hair as one stroke. Small sizes, as test_render_soft.py."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import ndimage

from furfit._errors import InvalidInput
from furfit.model import Coat, FurParams, GeneratorSettings, generate_typeset, place_hairs
from furfit.render import LightingWeights, PatchView
from furfit.render._soft import SoftMaps, render_patch_soft, soft_render_patch, soft_shell_maps

COAT = Coat(
    length_mean=0.55, length_spread=0.35, undercoat_density=0.6, undercoat_hairs=150, undercoat_thickness=0.3, undercoat_length=0.3,
    root_colour=(0.45, 0.3, 0.2), tip_colour=(0.9, 0.8, 0.6), band_colour=(0.2, 0.15, 0.1), band_position=0.6, band_width=0.3,
    brightness_spread=0.3, skin_cover=0.8,
)  # fmt: skip
SETTINGS = GeneratorSettings(shells=8, size=32, fin_height=8, max_hairs=120, coat=COAT)
PARAMS = FurParams(density=0.8, thickness=0.6, curliness=0.6)
VIEW = PatchView(height=24, width=24, fur_length=12.0, comb_tilt=1.2, fur_colour=jnp.ones(3))
KEY = jax.random.key(4)


@pytest.fixture(scope="module")
def discrete():
    return generate_typeset(KEY, PARAMS, settings=SETTINGS), place_hairs(KEY, PARAMS, settings=SETTINGS)


def test_straight_through_coat_maps_equal_the_discrete_generators(discrete):
    typeset, placement = discrete
    maps = soft_shell_maps(KEY, PARAMS, settings=SETTINGS, mode="straight_through", placement=placement)
    alpha = typeset.shells[..., 2] / 255.0
    assert maps.drawn_shells == SETTINGS.shells and alpha[-1].any()  # the coat's lengths reach the top shell
    np.testing.assert_allclose(np.asarray(maps.alpha), alpha, atol=3e-3)  # shell 0's skin cover is a rounded byte
    # Hair texels (shell 0: those a hair covers, not only the skin cover); as for the
    # variance, the fill of texels far from every hair is the generator's alone.
    covered = alpha > 0
    covered[0] = typeset.shells[0, ..., 2] == 255
    assert covered.sum() > 500
    colours = typeset.colours[covered] / 255.0
    soft = np.asarray(maps.colours)[covered]
    # Where a guard and an undercoat hair both cover a texel the twin mixes them 1000 : 1;
    # where two undercoat hairs overlap (they are not collision-rejected) it takes their
    # mean colour, the generator the later hair's (3 % of the hair texels here).
    close = np.abs(soft - colours).max(axis=-1) <= 1.5 / 255
    assert close.mean() > 0.95, close.mean()
    assert np.abs(soft - colours).mean() < 3e-3, np.abs(soft - colours).mean()


def test_soft_render_of_a_coat_matches_gl_on_the_same_maps(discrete, gl_ctx):
    from furfit.render._gl import render_patch_gl

    typeset, _ = discrete
    weights = LightingWeights(occlusion=0.4)
    for subshells in (1, 3):
        gl = render_patch_gl(typeset, VIEW, weights=weights, ctx=gl_ctx, subshells=subshells)
        soft = np.asarray(render_patch_soft(SoftMaps.from_typeset(typeset), VIEW, weights=weights, subshells=subshells))
        assert gl.std() > 0.02
        assert np.abs(gl - soft).mean() < 2e-3 and np.abs(gl - soft).max() < 0.05, subshells
    # The colour layers, not the variance, colour the coat: a red tip turns the render red.
    red = dataclasses.replace(typeset, colours=np.broadcast_to(np.array([255, 0, 0], np.uint8), typeset.colours.shape).copy())
    image = render_patch_gl(red, dataclasses.replace(VIEW, skin_colour=jnp.array([1.0, 0.0, 0.0])), weights=weights, ctx=gl_ctx)
    assert image[..., 1:].max() < 1e-6 and image[..., 0].mean() > 0.1


COAT_FIELDS = Coat.SCALARS + Coat.COLOURS


def test_gradients_of_every_coat_value_match_central_differences_float64(discrete):
    _, placement = discrete
    placement = jnp.asarray(placement.attempt)
    with jax.enable_x64(True):
        sizes = [int(np.size(getattr(COAT, name))) for name in COAT_FIELDS]
        theta0 = jnp.asarray(np.concatenate([np.ravel(np.asarray(getattr(COAT, name), np.float64)) for name in COAT_FIELDS] + [[0.3]]))
        probe = jnp.asarray(np.random.default_rng(1).uniform(0.5, 1.5, (VIEW.height, VIEW.width, 3)))

        def loss(theta):
            values, at = {}, 0
            for name, size in zip(COAT_FIELDS, sizes):
                values[name] = theta[at] if size == 1 else theta[at : at + size]
                at += size
            coat = Coat(**values, undercoat_hairs=COAT.undercoat_hairs)
            image = soft_render_patch(KEY, PARAMS, VIEW, settings=SETTINGS, sigma=0.5, placement=placement, coat=coat, weights=LightingWeights(occlusion=theta[at]), subshells=2)
            return jnp.sum(probe * image)

        grad = np.asarray(jax.jit(jax.grad(loss))(theta0))
        eps = 1e-6
        steps = eps * jnp.eye(theta0.size)
        ends = np.asarray(jax.jit(jax.vmap(loss))(jnp.concatenate([theta0 + steps, theta0 - steps])))
        fd = (ends[: theta0.size] - ends[theta0.size :]) / (2 * eps)
    names = [n if s == 1 else f"{n}[{i}]" for n, s in zip(COAT_FIELDS, sizes) for i in range(s)] + ["weights.occlusion"]
    for name, g, f in zip(names, grad, fd):
        assert abs(g - f) <= 1e-5 * max(abs(f), 1.0), f"{name}: autodiff {g} vs finite difference {f}"
    moved = {name for name, f in zip(names, fd) if abs(f) > 1e-6}
    assert set(names) <= moved  # every coat value reaches the image


def test_subshells_draw_a_lying_hair_as_one_stroke(gl_ctx):
    from furfit.render._gl import render_patch_gl

    coat = Coat(length_mean=0.9, length_spread=0.05, skin_cover=0.0, root_colour=(1.0, 1.0, 1.0), tip_colour=(1.0, 1.0, 1.0))
    settings = GeneratorSettings(shells=8, size=64, fin_height=8, max_hairs=12, coat=coat)
    typeset = generate_typeset(2, FurParams(1.0, 0.4, 0.0), settings=settings)
    view = PatchView(height=64, width=64, fur_length=24.0, comb_tilt=1.4, fur_colour=jnp.ones(3), skin_colour=jnp.zeros(3), light_direction=jnp.array([0.0, 0.0, 1.0]))
    pieces = []
    for subshells in (1, 4):
        image = render_patch_gl(typeset, view, ctx=gl_ctx, subshells=subshells)
        luminance = image.mean(axis=-1)
        pieces.append(ndimage.label(luminance > 0.5 * np.percentile(luminance, 99))[1])
    # 80° from the normal a 24-texel hair moves 2.9 texels a shell, more than its width:
    # separate dots with one geometric shell a layer, strokes with four.
    assert pieces[1] * 2 < pieces[0], pieces


def test_subshells_and_coat_options_are_checked():
    maps = soft_shell_maps(KEY, PARAMS, settings=dataclasses.replace(SETTINGS, coat=None))
    np.testing.assert_array_equal(np.asarray(render_patch_soft(maps, VIEW, subshells=1)), np.asarray(render_patch_soft(maps, VIEW)))
    for bad in (0, 17, 2.0, True):
        with pytest.raises(InvalidInput, match="subshells"):
            render_patch_soft(maps, VIEW, subshells=bad)
    with pytest.raises(InvalidInput, match="coat"):
        soft_shell_maps(KEY, PARAMS, settings=SETTINGS, coat={"length_mean": 0.5})


def test_every_renderer_draws_the_root_colour_beneath_and_the_tip_on_top(tmp_path, gl_ctx):
    """Shell 0 holds the root, the top shells the tips, in the generator, the ``.fts``, the
    GL patch renderer, the soft renderer on those maps, the soft twin drawn from the
    parameters, and the model renderer wearing the fit folder: upright hairs seen from
    straight above, root red and tip green, over an opaque bottom layer. Every renderer
    shows the same share of green (tips) pixels; a stack drawn upside down would show the
    opaque bottom layer only (no green), a hair coloured tip to root the complement."""
    import json

    from test_render_fitted import _PatchCamera, _quad

    from furfit.model import load_typeset, save_typeset
    from furfit.render import apply_fitted, load_fitted, render_patch_gl

    coat = Coat(length_mean=0.6, length_spread=0.0, root_colour=(1.0, 0.0, 0.0), tip_colour=(0.0, 1.0, 0.0), brightness_spread=0.0, skin_cover=1.0)
    settings = GeneratorSettings(shells=8, size=32, fin_height=8, max_hairs=120, thin_hairs=True, coat=coat)
    params = FurParams(density=0.8, thickness=0.6, curliness=0.0)
    save_typeset(generate_typeset(KEY, params, settings=settings), tmp_path / "fitted.fts")
    typeset = load_typeset(tmp_path / "fitted.fts")
    top = typeset.colours[4][typeset.shells[4, ..., 2] > 0] / 255.0  # shell 4 of 8 at 0.5 / 0.6 of each hair
    np.testing.assert_array_equal(typeset.colours[0, 0, 0], [255, 0, 0])
    np.testing.assert_allclose(top.mean(axis=0), [1 / 6, 5 / 6, 0.0], atol=0.01)
    values = {"fur_length": 12.0, "pixels_per_texel": 1.5, "comb_tilt": 0.0, "comb_azimuth": 0.0, "fur_colour": [1.0, 1.0, 1.0], "skin_colour": [0.0, 0.0, 1.0],
              "light_direction": [0.0, 0.0, 1.0], "exposure": 1.0, "ambient": 0.3, "diffuse": 0.4, "lambert": 0.15, "specular": 0.2, "exponent": 30.0}  # fmt: skip
    (tmp_path / "fitted.json").write_text(json.dumps({"density": 0.8, "values": values}))
    fitted = load_fitted(tmp_path)
    view = PatchView(height=48, width=48, pixels_per_texel=1.5, fur_length=fitted.fur_length, comb_tilt=fitted.comb_tilt, comb_azimuth=fitted.comb_azimuth,
                     light_direction=jnp.asarray(fitted.light_direction), fur_colour=jnp.asarray(fitted.fur_colour), skin_colour=jnp.asarray(fitted.skin_colour))  # fmt: skip
    renders = {
        "gl patch": render_patch_gl(typeset, view, weights=fitted.weights, ctx=gl_ctx),
        "soft on the maps": render_patch_soft(SoftMaps.from_typeset(typeset), view, weights=fitted.weights),
        "soft twin": soft_render_patch(KEY, params, view, settings=settings, weights=fitted.weights, mode="straight_through"),
    }
    direction = np.asarray(view.hair_direction(), np.float64)
    scene = apply_fitted(_quad(32, direction=direction / np.linalg.norm(direction)), fitted)
    renderer = scene.renderer(gl_ctx, dynamics=False, camera=_PatchCamera(view), lod=False)
    try:
        renderer.show_fins = False
        renderer.background = (0.0, 0.0, 0.0)
        renderer.step()
        renders["model"] = renderer.render_image((view.width, view.height))
    finally:
        renderer.release()
    share = {name: float((np.asarray(image)[..., 1] > np.asarray(image)[..., 0]).mean()) for name, image in renders.items()}
    assert all(0.2 < s < 0.6 for s in share.values()), share  # tips on top of the root-coloured bottom layer
    assert max(share.values()) - min(share.values()) < 0.03, share
    assert all(np.asarray(image)[..., 2].max() < 1e-3 for image in renders.values())  # no skin shows through the opaque bottom layer

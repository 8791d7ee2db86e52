"""The fitted-fur bundle (``furfit.render.load_fitted`` / ``apply_fitted``): a fit folder
validated (missing, partial and corrupt folders are clear errors), and a flat furred quad
drawn by the model renderer from the patch's view wearing the bundle, whose texture
statistics lie within the seed-to-seed noise of the fitted patch render."""

from __future__ import annotations

import json
import math

import jax.numpy as jnp
import numpy as np
import pytest

from furfit import CorruptFile, InvalidInput
from furfit.model import Coat, FurModel, FurParams, GeneratorSettings, generate_typeset, save_typeset
from furfit.render import LightingWeights, PatchView, apply_fitted, load_fitted, render_patch_gl, world_per_texel

SETTINGS = GeneratorSettings(shells=8, size=32, fin_height=8, max_hairs=120, thin_hairs=True,
                             coat=Coat(length_mean=0.5, length_spread=0.3, root_colour=(0.5, 0.35, 0.25), tip_colour=(0.9, 0.8, 0.6), brightness_spread=0.3))  # fmt: skip
PARAMS = FurParams(0.8, 0.4, 0.4)
#: What ``furfit fit`` writes in ``fitted.json``'s ``values`` (the fitted scene).
VALUES = {
    "density": 0.8, "thickness": 0.4, "curliness": 0.4, "comb_tilt": 1.1, "comb_azimuth": 0.7, "fur_length": 14.0,
    "pixels_per_texel": 1.5, "ambient": 0.3, "diffuse": 0.4, "lambert": 0.15, "specular": 0.2, "exponent": 30.0,
    "fur_colour": [0.9, 0.85, 0.8], "skin_colour": [0.4, 0.3, 0.25], "light_direction": [0.3, 0.5, 0.81], "exposure": 1.4,
}  # fmt: skip


def _write_fit(folder, values=VALUES, seed=0):
    folder.mkdir(parents=True, exist_ok=True)
    save_typeset(generate_typeset(seed, PARAMS, settings=SETTINGS), folder / "fitted.fts")
    (folder / "fitted.json").write_text(json.dumps({"density": 0.8, "values": values}))
    return folder


def _view(fitted, size=48):
    v = VALUES
    return PatchView(height=size, width=size, pixels_per_texel=v["pixels_per_texel"], fur_length=fitted.fur_length, comb_tilt=fitted.comb_tilt,
                     comb_azimuth=fitted.comb_azimuth, light_direction=jnp.asarray(fitted.light_direction), fur_colour=jnp.asarray(fitted.fur_colour),
                     skin_colour=jnp.asarray(fitted.skin_colour), exposure=fitted.exposure)  # fmt: skip


def test_load_fitted_reads_every_value(tmp_path):
    fitted = load_fitted(_write_fit(tmp_path / "fit"))
    assert fitted.fur_length == 14.0 and fitted.comb_tilt == 1.1 and fitted.exposure == 1.4 and fitted.subshells == 1
    assert fitted.weights == LightingWeights(ambient=0.3, diffuse=0.4, lambert=0.15, specular=0.2, exponent=30.0)
    np.testing.assert_allclose(np.linalg.norm(fitted.light_direction), 1.0)
    assert fitted.typeset.colours is not None


@pytest.mark.parametrize(
    ("damage", "error", "message"),
    [
        (lambda d: d.rename(d.with_name("elsewhere")), InvalidInput, "does not exist"),
        (lambda d: (d / "fitted.fts").unlink(), CorruptFile, "incomplete: no fitted.fts"),
        (lambda d: (d / "fitted.json").unlink(), CorruptFile, "incomplete: no fitted.json"),
        (lambda d: (d / "fitted.json").write_text("{\"values\": {"), CorruptFile, "not valid JSON"),
        (lambda d: (d / "fitted.json").write_text("[1, 2]"), CorruptFile, "not a JSON object"),
        (lambda d: (d / "fitted.json").write_text(json.dumps({"values": {**VALUES, "fur_length": -3.0}})), CorruptFile, "fur_length"),
        (lambda d: (d / "fitted.json").write_text(json.dumps({"values": {k: v for k, v in VALUES.items() if k != "exposure"}})), CorruptFile, "lacks 'exposure'"),
        (lambda d: (d / "fitted.json").write_text(json.dumps({"values": {**VALUES, "fur_colour": [0.5, "red", 0.1]}})), CorruptFile, "fur_colour"),
        (lambda d: (d / "fitted.fts").write_bytes((d / "fitted.fts").read_bytes()[:500]), CorruptFile, "fitted.fts"),
    ],
    ids=["missing", "no-fts", "no-json", "bad-json", "not-object", "length", "no-exposure", "colour", "truncated-fts"],
)
def test_missing_partial_and_corrupt_fit_folders_are_clear_errors(tmp_path, damage, error, message):
    folder = _write_fit(tmp_path / "fit")
    damage(folder)
    with pytest.raises(error, match=message) as caught:
        load_fitted(folder)
    assert "\n" not in str(caught.value)


def test_a_multi_photo_fit_folder_names_its_fits(tmp_path):
    _write_fit(tmp_path / "fits" / "crown")
    with pytest.raises(CorruptFile, match="several fits.*crown"):
        load_fitted(tmp_path / "fits")


def _quad(size: int, half: float = 400.0, direction=(0.0, 0.0, 1.0), length=3.0) -> FurModel:
    """A flat square of side 2·half in z = 0, fur texture repeating every ``size`` world
    units (one world unit per texel), combed along ``direction``."""
    corners = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]], np.float32)
    tex = np.zeros((4, 4), np.float32)
    tex[:, 2:] = corners[:, :2] / size
    return FurModel(positions=corners, normals=np.tile([0.0, 0.0, 1.0], (4, 1)), length=np.full(4, length, np.float32), fur_type=np.ones(4, np.int8),
                    tex_coords=tex, faces=np.array([[0, 1, 2], [0, 2, 3]], np.int32), face_tex=np.array([[0, 1, 2], [0, 2, 3]], np.int32),
                    direction=np.tile(np.asarray(direction, np.float32), (4, 1)))  # fmt: skip


class _PatchCamera:
    """The patch's orthographic camera in the model renderer's camera interface."""

    orthographic = True

    def __init__(self, view: PatchView):
        self.view = view

    def rotation(self) -> np.ndarray:
        """Rows: the screen's axes; row 2 points to the eye (what culling reads)."""
        back = np.asarray(self.view.eye_direction(), np.float64)
        side = np.cross((0.0, 1.0, 0.0), back)
        side /= np.linalg.norm(side)
        return np.stack([side, np.cross(back, side), back])

    def view_projection(self, aspect: float) -> np.ndarray:
        return self.view.view_projection()

    def eye_uniform(self) -> np.ndarray:
        return np.append(np.asarray(self.view.eye_direction(), np.float64), 0.0)


def test_world_per_texel_and_the_applied_length_and_comb(tmp_path):
    fitted = load_fitted(_write_fit(tmp_path / "fit"))
    model = _quad(32, direction=(1.0, 0.0, 0.0))
    assert world_per_texel(model, 32) == pytest.approx(1.0)
    assert world_per_texel(_quad(16), 32) == pytest.approx(0.5)  # two repeats per 32 units: a texel is half a unit
    scene = apply_fitted(model, fitted)
    np.testing.assert_allclose(scene.model.length, 14.0)
    np.testing.assert_allclose(scene.model.direction, [[math.sin(1.1), 0.0, math.cos(1.1)]] * 4, atol=1e-6)  # the model's azimuth, the fit's tilt
    assert scene.typesets == [fitted.typeset] and scene.light[3] == 0.0


def test_a_quad_wearing_the_bundle_renders_like_the_fitted_patch(tmp_path, gl_ctx):
    from furfit.fit import _stats

    fitted = load_fitted(_write_fit(tmp_path / "fit"))
    view = _view(fitted)
    direction = np.asarray(view.hair_direction(), np.float64)
    scene = apply_fitted(_quad(32, direction=direction / np.linalg.norm(direction)), fitted)
    renderer = scene.renderer(gl_ctx, dynamics=False, camera=_PatchCamera(view), lod=False)  # every layer, as the patch
    try:
        renderer.show_fins = False
        renderer.background = (0.0, 0.0, 0.0)
        renderer.step()
        model_image = renderer.render_image((view.width, view.height))
    finally:
        renderer.release()

    def statistics(image):
        return np.asarray(_stats.flatten_statistics(_stats.texture_statistics(jnp.asarray(image))), np.float64)

    patch = [render_patch_gl(fitted.typeset if seed == 0 else generate_typeset(seed, PARAMS, settings=SETTINGS), view, weights=fitted.weights, ctx=gl_ctx) for seed in range(4)]
    seeds = np.stack([statistics(image) for image in patch])
    noise = np.maximum(seeds.std(axis=0, ddof=1), 1e-3 * (1.0 + np.abs(seeds.mean(axis=0))))
    z = (statistics(model_image) - seeds[0]) / noise
    assert model_image.std() > 0.02  # fur, not a flat image
    assert np.abs(z).max() < 2.0 and np.abs(z).mean() < 0.5, (np.abs(z).max(), np.abs(z).mean())
    assert np.abs(model_image.mean(axis=(0, 1)) - patch[0].mean(axis=(0, 1))).max() < 0.02


def _cli(argv):
    from furfit._cli import _render, _view
    from furfit._cli._common import FurfitArgumentParser, run_command

    parser = FurfitArgumentParser(prog="furfit")
    subparsers = parser.add_subparsers(dest="command", parser_class=FurfitArgumentParser)
    _render.add_parser(subparsers)
    _view.add_parser(subparsers)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_info:
        return exit_info.code
    return run_command(args)


@pytest.fixture
def sphere(tmp_path, monkeypatch):
    from _gl_helpers import synthetic_model

    from furfit._cli import _render

    path = tmp_path / "m.fo"
    path.write_text("placeholder")
    monkeypatch.setattr(_render, "load_model", lambda p: synthetic_model(subdivisions=1))
    return path


def test_render_model_with_fit_wears_the_fitted_coat(sphere, tmp_path, capsys):
    from PIL import Image

    fit = _write_fit(tmp_path / "fit")
    out = tmp_path / "coat.png"
    assert _cli(["render", str(sphere), "--fit", str(fit), "--size", "48x40", "--no-fins", "-o", str(out), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["lighting"] == "pixel" and result["types"] >= 1
    assert np.asarray(Image.open(out)).std() > 2


@pytest.mark.parametrize("command", ["render", "view"])
def test_a_bad_fit_folder_is_one_line_exit_2_and_writes_nothing(sphere, tmp_path, capsys, command):
    partial = tmp_path / "partial"
    partial.mkdir()
    (partial / "fitted.json").write_text(json.dumps({"values": VALUES}))
    out = tmp_path / "never.png"
    argv = [command, str(sphere), "--fit", str(partial)] + (["-o", str(out)] if command == "render" else [])
    assert _cli(argv) == 2
    error = capsys.readouterr().err.strip()
    assert "incomplete: no fitted.fts" in error and len(error.splitlines()) == 1
    assert not out.exists()
    assert _cli(["render", str(sphere), "--fit", str(partial), "--types", str(sphere), "-o", str(out)]) == 2
    assert "not both" in capsys.readouterr().err

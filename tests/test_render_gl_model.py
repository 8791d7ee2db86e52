"""The model renderer: geometry preparation, fin selection (eq. 3.1), type transitions
(eq. 3.5), wind/dynamics, whiskers, and a tolerant comparison with a stored reference."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from furfit import InvalidInput
from furfit.render._gl_model import ModelGeometry, ModelRenderer, OrbitCamera, select_fins, surface_tangents
from _gl_helpers import flat_strip, synthetic_model, synthetic_typeset, types_ns

DATA = Path(__file__).parent / "data"
REFERENCE = DATA / "gl_model_sphere.png"


@pytest.fixture(scope="module")
def model():
    return synthetic_model(subdivisions=2)


@pytest.fixture(scope="module")
def typesets():
    return [synthetic_typeset(shells=8, size=64, hairs=120, seed=s) for s in range(3)]


@pytest.fixture
def renderer(gl_ctx, model, typesets):
    renderer = ModelRenderer(gl_ctx, model, typesets, dynamics=False, lod=False)  # every layer: the reference's
    renderer.camera = OrbitCamera.framing(renderer.geometry.center, renderer.geometry.radius, yaw=0.4, pitch=0.3)
    yield renderer
    renderer.release()


def changed(image, background=1.0):
    return np.abs(image - background).max(axis=-1) > 0.02


# --- geometry --------------------------------------------------------------------


def test_geometry_corners_tangents_and_types(model):
    geometry = ModelGeometry(model)
    assert geometry.triangles.shape == (len(model.faces), 3)
    fur = geometry.fur_vertices[: len(geometry.skin_vertices)]
    normals = geometry.skin_vertices["normal"]
    for name in ("tangent_u", "tangent_v"):
        np.testing.assert_allclose(np.linalg.norm(fur[name], axis=1), 1.0, atol=1e-5)
        assert np.abs(np.einsum("gi,gi->g", fur[name], normals)).max() < 1e-5
    # Every face of a type's pass has a vertex of that type; every face with one is in it.
    for k in (1, 2, 3):
        has = (model.fur_type[model.faces] == k).any(axis=1)
        np.testing.assert_array_equal(np.flatnonzero(has), geometry.type_faces[k - 1])
    # Fins: 4 vertices per edge, 6 indices (two triangles, drawn with culling off).
    assert geometry.fin_indices.shape == (len(geometry.edges), 6)
    assert len(geometry.fur_vertices) == len(fur) + 4 * len(geometry.edges)


def test_surface_tangents_follow_the_uv_gradient():
    # A plane z = 0 whose u runs along world (cos a, sin a) and v perpendicular.
    a = 0.7
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float64)
    xy = uv @ R.T
    positions = np.concatenate([xy, np.zeros((4, 1))], axis=1)
    normals = np.tile([0.0, 0.0, 1.0], (4, 1))
    tu, tv = surface_tangents(positions, uv, normals, np.array([[0, 1, 2], [0, 2, 3]]))
    np.testing.assert_allclose(tu, np.tile([math.cos(a), math.sin(a), 0.0], (4, 1)), atol=1e-6)
    np.testing.assert_allclose(tv, np.tile([-math.sin(a), math.cos(a), 0.0], (4, 1)), atol=1e-6)


def test_fin_selection_is_eq_3_1_sorted_far_to_near(model):
    geometry = ModelGeometry(model)
    camera = OrbitCamera(distance=5.0, yaw=0.3, pitch=0.2)
    chosen = select_fins(geometry, camera)
    eye = camera.eye_position()
    to_eye = eye - geometry.edge_tips
    to_eye /= np.linalg.norm(to_eye, axis=1, keepdims=True)
    n1, n2 = geometry.edge_normals
    silhouette = np.einsum("ei,ei->e", n1, to_eye) * np.einsum("ei,ei->e", n2, to_eye) < 0.3
    assert set(chosen) <= set(np.flatnonzero(silhouette)) and 0 < len(chosen) < len(geometry.edges) / 2
    distance = np.linalg.norm(geometry.edge_tips[chosen] - eye, axis=1)
    assert np.all(np.diff(distance) <= 1e-9)
    # Face-on edges (normal towards the eye) never get a fin.
    facing = np.einsum("ei,ei->e", n1, to_eye) > 0.9
    assert not set(chosen) & set(np.flatnonzero(facing))


def test_bad_models_and_typesets(gl_ctx, model, typesets):
    with pytest.raises(InvalidInput, match="one to three"):
        ModelRenderer(gl_ctx, model, typesets * 2)
    with pytest.raises(InvalidInput, match="same number of shells"):
        ModelRenderer(gl_ctx, model, [typesets[0], synthetic_typeset(shells=4, size=32)])
    bad = types_ns(**{**vars(model), "fur_type": np.full(len(model.positions), 5, np.int8)})
    with pytest.raises(InvalidInput, match="fur_type"):
        ModelGeometry(bad)
    bad = types_ns(**{**vars(model), "faces": model.faces + len(model.positions)})
    with pytest.raises(InvalidInput, match="faces"):
        ModelGeometry(bad)


# --- images ------------------------------------------------------------------------


def test_fins_at_silhouettes_not_face_on(renderer):
    renderer.camera = OrbitCamera(distance=4.0, yaw=0.2, pitch=0.1, orthographic=True, near=0.5, far=10.0)
    renderer.show_skin = renderer.show_shells = renderer.show_whiskers = False
    image = renderer.render_image((96, 96))
    assert renderer.last_fin_count > 0
    ys, xs = np.nonzero(changed(image))
    # Orthographic, half-height 4·tan(20°) = 1.456 world units over 48 pixels: the sphere's
    # silhouette (radius 1) is a circle of 33 pixels about the centre.
    radius = np.hypot(xs + 0.5 - 48, ys + 0.5 - 48) / (48 / (4.0 * math.tan(math.radians(20))))
    assert len(radius) > 100
    assert radius.min() > 0.8 and np.median(radius) > 0.95


def test_transition_thins_hairs_as_eq_3_5(gl_ctx):
    # One layer of hair at u = 2/4 with dominance uniform in [0, 1] (blocks of 4 texels):
    # eq. 3.5 draws it where 0.5 <= 2 - 2(1 - e)/d, i.e. d >= 4(1 - e)/3.
    rng = np.random.default_rng(1)
    size, shells = 64, 4
    maps = np.zeros((shells, size, size, 3), np.uint8)
    dominance = np.kron(rng.uniform(0.02, 1.0, (size // 4, size // 4)), np.ones((4, 4)))
    maps[2, ..., 0], maps[2, ..., 1], maps[2, ..., 2] = 255, np.round(dominance * 255), 255
    typeset = synthetic_typeset(shells=shells, size=size, normals="flat")
    typeset.shells = maps
    strip = flat_strip(types=(1, 1, 0), repeats=4.0)
    renderer = ModelRenderer(gl_ctx, strip, [typeset], dynamics=False, background=(0.0, 0.0, 0.0))
    try:
        renderer.show_skin = renderer.show_fins = renderer.show_whiskers = False
        renderer.camera = OrbitCamera(target=(1.0, 0.0, 0.5), distance=3.0, yaw=0.0, pitch=math.pi / 2,
                                      fov_y=2 * math.atan(0.55 / 3.0), orthographic=True, near=0.1, far=10.0)  # fmt: skip
        image = renderer.render_image((440, 220))
    finally:
        renderer.release()
    # Columns: world x = 1 + (j + ½ − 220)/200; over x in [1, 2] existence e = 2 − x.
    covered = changed(image, background=0.0)[20:200].mean(axis=0)
    x = 1.0 + (np.arange(440) + 0.5 - 220) / 200.0
    left = covered[(x > 0.55) & (x < 0.95)].mean()
    assert left > 0.97  # e = 1: every texel of the layer exists
    e = 2.0 - x
    inside = (x > 1.05) & (x < 1.95)
    expected = np.clip(1.0 - 4.0 * (1.0 - e[inside]) / 3.0, 0.0, 1.0)
    # Averaged over windows of 0.1 world units (~100 dominance blocks each).
    window = 20
    got = np.convolve(covered[inside], np.ones(window) / window, mode="valid")
    want = np.convolve(expected, np.ones(window) / window, mode="valid")
    error = np.abs(got - want)
    assert error.mean() < 0.05 and error.max() < 0.15, (error.mean(), error.max())
    assert covered[(x > 1.8) & (x < 1.95)].mean() < 0.03  # e < 0.2: all hair gone


def test_wind_bends_the_fur_and_only_the_fur(renderer):
    renderer.show_whiskers = False
    still = renderer.render_image((96, 72))
    renderer.wind = np.array([0.9, 0.0, 0.0])
    renderer.step()
    windy = renderer.render_image((96, 72))
    assert np.abs(still - windy).mean() > 0.005
    renderer.show_shells = renderer.show_fins = False
    renderer.wind = np.zeros(3)
    renderer.step()
    skin_still = renderer.render_image((96, 72))
    renderer.wind = np.array([0.9, 0.0, 0.0])
    renderer.step()
    np.testing.assert_array_equal(skin_still, renderer.render_image((96, 72)))


def test_dynamics_step_moves_the_force(gl_ctx, model, typesets):
    renderer = ModelRenderer(gl_ctx, model, typesets, dynamics=True)
    try:
        assert renderer.dynamics
        before = renderer.render_image((64, 48))
        for _ in range(5):
            renderer.step(1.0 / 30.0)
        assert np.linalg.norm(renderer.forces, axis=1).max() > 0.05  # gravity builds up
        assert np.abs(renderer.render_image((64, 48)) - before).mean() > 0.002
    finally:
        renderer.release()


def test_whiskers_are_drawn_near_their_roots(renderer, model):
    renderer.camera = OrbitCamera(distance=4.0, yaw=0.0, pitch=0.0, orthographic=True, near=0.5, far=10.0)
    renderer.show_skin = renderer.show_shells = renderer.show_fins = False
    image = renderer.render_image((96, 96))
    ys, xs = np.nonzero(changed(image))
    assert len(xs) > 20
    scale = 48 / (4.0 * math.tan(math.radians(20)))
    roots = model.positions[model.whiskers["vertex"]]
    root_px = np.stack([48 + roots[:, 0] * scale, 48 - roots[:, 1] * scale], axis=1)
    nearest = np.min(np.hypot(xs[:, None] - root_px[None, :, 0], ys[:, None] - root_px[None, :, 1]), axis=1)
    assert nearest.min() < 3  # strips start at the roots
    renderer.show_whiskers = False
    assert not changed(renderer.render_image((96, 96))).any()


def test_render_matches_stored_reference(renderer):
    from PIL import Image
    from skimage.metrics import structural_similarity

    image = renderer.render_image((96, 72))
    if os.environ.get("FURFIT_UPDATE_REFERENCES") == "1":
        DATA.mkdir(exist_ok=True)
        Image.fromarray(np.round(image * 255).astype(np.uint8)).save(REFERENCE)
    reference = np.asarray(Image.open(REFERENCE), dtype=np.float32) / 255.0
    assert np.abs(image - reference).mean() < 0.02
    assert structural_similarity(image, reference, channel_axis=2, data_range=1.0) > 0.9
    # The comparison can fail: a different light changes the picture beyond the tolerance.
    renderer.light = np.array([-10.0, -10.0, 10.0, 1.0])
    dark = renderer.render_image((96, 72))
    assert np.abs(dark - reference).mean() > 0.02 or structural_similarity(dark, reference, channel_axis=2, data_range=1.0) < 0.9


def test_renders_on_its_own_context_when_another_is_current(renderer, gl_ctx):
    """ModernGL sends calls to the current context: a second context made current between
    frames (the process's default one, as a default-context patch render leaves it) must
    not catch the renderer's calls, which would name objects that do not exist there; and
    releasing the renderer must not leave a released framebuffer bound."""
    from furfit.render._gl import default_context, make_current

    before = renderer.render_image((96, 72))
    other = default_context()
    assert other is not gl_ctx
    make_current(other)
    after = renderer.render_image((96, 72))
    assert gl_ctx.error == "GL_NO_ERROR"
    np.testing.assert_array_equal(after, before)
    renderer.render(renderer.framebuffer((96, 72)))  # its own framebuffer left bound
    make_current(other)
    renderer.release()  # frees on gl_ctx, and unbinds the framebuffer it frees
    assert other.error == "GL_NO_ERROR" and gl_ctx.error == "GL_NO_ERROR"
    make_current(gl_ctx)
    gl_ctx.fbo.use()  # what the next user of the context re-binds is still a framebuffer


def test_vertex_and_pixel_lighting_differ_only_in_shading(gl_ctx, model):
    """The default path (lit per vertex, the appendix listing) and per-pixel Kajiya–Kay draw
    the same fur: unlit (exposure 0) the images are identical (same geometry, alpha test and
    blending); lit they differ only where fur is; the vertex path never reads the normal
    maps, the pixel path does, and with flat normal maps (T_pixel = the bent hair direction)
    the two differ only by interpolating the light across triangles."""
    images = {}
    for normals in ("flat", "random"):
        typesets = [synthetic_typeset(shells=8, size=64, hairs=120, seed=s, normals=normals) for s in range(3)]
        renderer = ModelRenderer(gl_ctx, model, typesets, dynamics=False, wind=(0.5, 0.2, 0.0), lod=False)
        renderer.camera = OrbitCamera.framing(renderer.geometry.center, renderer.geometry.radius, yaw=0.4, pitch=0.3)
        try:
            for exposure in (0.0, 1.0):
                renderer.exposure = exposure
                for per_pixel in (False, True):
                    renderer.per_pixel_lighting = per_pixel
                    images[normals, exposure, per_pixel] = renderer.render_image((128, 96))
            renderer.show_shells = renderer.show_fins = False
            images[normals, "skin"] = renderer.render_image((128, 96))
        finally:
            renderer.release()
    for normals in ("flat", "random"):
        np.testing.assert_array_equal(images[normals, 0.0, False], images[normals, 0.0, True])
    np.testing.assert_array_equal(images["flat", 1.0, False], images["random", 1.0, False])
    fur = np.abs(images["flat", 1.0, False] - images["flat", "skin"]).max(axis=-1) > 1.5 / 255
    assert fur.sum() > 1000
    mean = {}
    for normals in ("flat", "random"):
        difference = np.abs(images[normals, 1.0, False] - images[normals, 1.0, True]).max(axis=-1)
        assert difference[~fur].max() <= 1.5 / 255  # skin and background alike in both
        mean[normals] = difference[fur].mean()
    assert mean["flat"] < 0.01
    assert mean["random"] > 2.0 * mean["flat"]


def test_empty_layers_are_skipped_without_changing_a_pixel(gl_ctx, model):
    """Shells above the last one with hair, sub-fins above the fin map's last hair row and
    the zero-height sub-fins of layer 0 are dropped in the vertex program: the image equals
    the one that draws every layer."""
    typesets = [synthetic_typeset(shells=8, size=64, fin_height=16, hairs=120, seed=s) for s in range(3)]
    for t in typesets:
        t.shells[5:] = 0  # hair in shells 0..4; the fin map's rows 0..7 reach sub-fin layer 5
    renderer = ModelRenderer(gl_ctx, model, typesets, wind=(0.6, 0.0, 0.3), lod=False)
    try:
        assert [(t.shell_layers, t.fin_layers, t.layers) for t in renderer.textures] == [(5, 6, 6)] * 3
        renderer.step(0.1)
        for per_pixel in (False, True):
            renderer.per_pixel_lighting = per_pixel
            for t in renderer.textures:
                t.shell_layers, t.fin_layers, t.layers = 5, 6, 6
            used = renderer.render_image((128, 96))
            for t in renderer.textures:
                t.shell_layers = t.fin_layers = t.layers = 8
            everything = renderer.render_image((128, 96))
            np.testing.assert_array_equal(used, everything)
            assert renderer.last_fin_count > 0 and changed(used).mean() > 0.1
    finally:
        renderer.release()


def test_a_fresh_render_process_reuses_what_the_last_one_compiled(tmp_path):
    """``furfit render`` keeps JAX's compiled functions (the back-face test's jit …) in the
    persistent compile cache, as ``furfit fit`` does (the command line turns it on for every
    command before JAX is imported; FURFIT_NO_CACHE=1 is the one switch): a first process
    writes them, a second one loads them and compiles nothing new."""
    from furfit.model import FurParams, GeneratorSettings, demo_creature, generate_typeset, save_fo, save_typeset

    save_fo(demo_creature(), tmp_path / "m.fo")
    save_typeset(generate_typeset(0, FurParams(0.7, 0.5, 0.3), settings=GeneratorSettings(size=32, max_hairs=40, shells=4)), tmp_path / "a.fts")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1]), "JAX_PLATFORMS": "cpu", "XDG_CACHE_HOME": str(tmp_path / "cache")}
    for name in ("FURFIT_NO_CACHE", "JAX_COMPILATION_CACHE_DIR"):
        env.pop(name, None)
    command = [sys.executable, "-m", "furfit", "render", str(tmp_path / "m.fo"), "--types", str(tmp_path / "a.fts"), "--size", "64x48", "-o", str(tmp_path / "out.png")]
    entries = []
    for _ in range(2):
        result = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
        assert result.returncode == 0, result.stderr
        entries.append(sorted(path.name for path in (tmp_path / "cache" / "furfit" / "jax").iterdir()))
    assert entries[0] and entries[1] == entries[0]


def test_faces_are_drawn_in_surface_order(model):
    """The faces' drawing order (a Z-order curve over their centres, for llvmpipe's vertex
    cache) is a permutation of the faces in which consecutive faces lie close together."""
    from furfit.render._gl_model import morton_order

    geometry = ModelGeometry(model)
    order = geometry.face_order
    np.testing.assert_array_equal(np.sort(order), np.arange(geometry.face_count))
    np.testing.assert_array_equal(order[geometry.face_rank], np.arange(geometry.face_count))
    centres = geometry.positions[model.faces].mean(axis=1)
    step = np.linalg.norm(np.diff(centres[order], axis=0), axis=1).mean()
    shuffled = np.linalg.norm(np.diff(centres[np.random.default_rng(0).permutation(len(centres))], axis=0), axis=1).mean()
    assert step < 0.3 * shuffled
    points = np.array([[0.9, 0.9, 0.9], [0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [1.0, 1.0, 1.0]])
    np.testing.assert_array_equal(morton_order(points), [1, 2, 0, 3])

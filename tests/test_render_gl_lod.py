"""What the model renderer leaves out (issue 19): triangles that add no pixel (per-face
layer clipping, predicted back faces), level of detail (layers by projected size, coverage
kept, blended transitions, the coarse mesh for fins and upper shells), alpha-to-coverage
with MSAA, and eq. 2.5 (Banks) in the viewer."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from furfit import InvalidInput
from furfit.render._gl import TypeSetTextures
from furfit.render._gl_model import LOD_BLEND, CoarseMesh, ModelGeometry, ModelRenderer, OrbitCamera, cluster_vertices, lod_level, lod_plan
from _gl_helpers import synthetic_model, synthetic_typeset


@pytest.fixture(scope="module")
def model():
    return synthetic_model(subdivisions=3)


@pytest.fixture(scope="module")
def typesets():
    return [synthetic_typeset(shells=8, size=64, hairs=40, seed=s) for s in range(3)]


def _renderer(ctx, model, typesets, **kwargs):
    renderer = ModelRenderer(ctx, model, typesets, wind=(0.6, 0.0, 0.3), **kwargs)
    renderer.camera = OrbitCamera.framing(renderer.geometry.center, renderer.geometry.radius, yaw=0.4, pitch=0.3)
    renderer.step(0.1)
    return renderer


def _both_ways(renderer, toggle: str, size) -> tuple[dict, dict]:
    """{False: image, True: image} and the triangles submitted, ``renderer``'s ``toggle``
    off and then on (left on)."""
    images, triangles = {}, {}
    for on in (False, True):
        setattr(renderer, toggle, on)
        images[on] = renderer.render_image(size)
        triangles[on] = renderer.last_triangles
    return images, triangles

def _largest_step(steps: list, *, least: float) -> float:
    """The largest mean |Δ| between neighbouring images of ``steps``, as a fraction of the
    whole change from the first to the last (itself more than ``least``): small where nothing pops."""
    whole = np.abs(steps[-1] - steps[0]).mean()
    assert whole > least
    return max(np.abs(b - a).mean() for a, b in zip(steps, steps[1:])) / whole

def test_face_layers_match_a_direct_count(gl_ctx):
    """Per face, one more than the highest layer with hair in the uv box (widened a texel,
    wrapped), counted directly over the texels of each box."""
    typeset = synthetic_typeset(shells=8, size=32, hairs=12, seed=4)
    textures = TypeSetTextures(gl_ctx, typeset)
    try:
        rng = np.random.default_rng(0)
        uv = rng.uniform(-2.0, 2.0, (200, 1, 2)) + rng.uniform(0.0, 0.3, (200, 3, 2))
        got = textures.face_layers(uv)
        hair = typeset.shells[..., 2] > 0
        for face, corners in enumerate(uv * 32):
            low = np.floor(corners.min(axis=0)).astype(int) - 1
            high = np.ceil(corners.max(axis=0)).astype(int) + 1
            rows = np.arange(low[1], high[1]) % 32
            cols = np.arange(low[0], high[0]) % 32
            has = hair[:, rows[:, None], cols[None, :]].any(axis=(1, 2))[: textures.shell_layers]
            assert got[face] == (np.flatnonzero(has)[-1] + 1 if has.any() else 0)
        assert len(np.unique(got)) > 3 and got.max() == textures.shell_layers  # faces that clip some layers, all, none
    finally:
        textures.release()


def test_culling_drops_triangles_and_no_pixel(gl_ctx, model, typesets):
    """Layer clipping per face and the predicted back faces change no pixel, and draw
    fewer triangles, with wind bending the fur."""
    renderer = _renderer(gl_ctx, model, typesets, lod=False)
    try:
        for yaw in (0.4, 2.0):
            renderer.camera.yaw = yaw
            images, triangles = _both_ways(renderer, "cull_hidden", (128, 96))
            np.testing.assert_array_equal(images[True], images[False])
            assert triangles[True] < 0.7 * triangles[False]
            assert np.abs(images[True] - 1.0).max(axis=-1).mean() > 0.05  # something drawn
    finally:
        renderer.release()


def test_lod_plan_levels_and_blend():
    # Level 0: every layer, as without level of detail.
    span, plan = lod_plan(0.0, 6, 7)
    assert span == 1 and plan == [(layer, 1.0) for layer in range(7)]
    # Level 1: every second layer, each standing for two (coverage 2); sub-fins span 2.
    span, plan = lod_plan(1.0, 6, 7)
    assert span == 2 and plan == [(0, 2.0), (2, 2.0), (4, 2.0), (6, 2.0)]
    # Nothing pops: the coverages are continuous across the level's end...
    below, above = dict(lod_plan(2.0 - 1e-6, 8, 8)[1]), dict(lod_plan(2.0, 8, 8)[1])
    for layer in range(8):
        assert below.get(layer, 0.0) == pytest.approx(above.get(layer, 0.0), abs=1e-4)
    # ...and within it only the last LOD_BLEND fraction blends.
    assert dict(lod_plan(1.0 + 0.9 * (1.0 - LOD_BLEND), 8, 8)[1]) == dict(lod_plan(1.0, 8, 8)[1])
    assert lod_level(100.0) == 0.0 and lod_level(1.5) == pytest.approx(1.0) and lod_level(1e-9) == 3.0


def test_lod_keeps_coverage_and_does_not_pop(gl_ctx, model, typesets):
    """Close up the level is 0 and the image is exactly the full one; far away fewer
    triangles are drawn while the fur's coverage stays close; crossing a level boundary
    changes the image by little."""
    renderer = _renderer(gl_ctx, model, typesets)
    size = (160, 120)
    try:
        fov = renderer.camera.fov_y
        renderer.camera.fov_y = fov / 6.0  # a close-up: the fur many pixels long
        renderer.fade_edge_on = False  # (the silhouette's slivers fade even close up: tested below)
        near = renderer.render_image(size)
        assert max(renderer.last_lod) == 0.0
        renderer.lod = False
        np.testing.assert_array_equal(renderer.render_image(size), near)
        renderer.fade_edge_on = True
        renderer.camera.fov_y = fov
        full = renderer.render_image(size)
        full_triangles = renderer.last_triangles
        renderer.lod = True
        reduced = renderer.render_image(size)
        assert min(renderer.last_lod[:3]) >= 1.0 and renderer.last_triangles < 0.7 * full_triangles
        renderer.show_skin = renderer.show_shells = False  # from level 1 on a fin is one quad: 2 triangles
        renderer.render_image(size)
        assert renderer.last_fin_count > 0 and renderer.last_triangles == 2 * renderer.last_fin_count
        renderer.show_skin = renderer.show_shells = True
        renderer.show_shells = renderer.show_fins = False
        skin = renderer.render_image(size)
        renderer.show_shells = renderer.show_fins = True
        fur = np.abs(full - skin).max(axis=-1) > 0.02
        darkening = lambda image: float((skin - image)[fur].mean())  # noqa: E731
        assert abs(darkening(reduced) - darkening(full)) < 0.25 * abs(darkening(full))
        # Step the level across a whole level boundary (geometry fixed): each step changes
        # the image by a fraction of what the whole step from level 1 to 2 changes.
        renderer.camera.zoom(0.5)
        renderer.render_image(size)
        base = renderer.last_lod[0]
        steps = []
        for level in np.linspace(1.0, 2.0, 11):
            renderer.lod_bias = level - base
            steps.append(renderer.render_image(size))
        assert renderer.last_lod[0] == pytest.approx(2.0)
        assert _largest_step(steps, least=0.002) < 0.5
    finally:
        renderer.release()


def test_msaa_alpha_to_coverage(gl_ctx, model, typesets):
    with pytest.raises(InvalidInput, match="msaa"):
        ModelRenderer(gl_ctx, model, typesets, msaa=3)
    images = {}
    for msaa in (0, 4):
        renderer = _renderer(gl_ctx, model, typesets, msaa=msaa)
        try:
            renderer.show_shells = renderer.show_fins = False
            skin = renderer.render_image((96, 72))
            renderer.show_shells = renderer.show_fins = True
            images[msaa] = (skin, renderer.render_image((96, 72)))
        finally:
            renderer.release()

    def edge(image):  # pixels part skin, part background: under half the skin's usual darkening
        darkening = (1.0 - image).max(axis=-1)
        return int(((darkening > 0.01) & (darkening < 0.5 * np.median(darkening[darkening > 0.05]))).sum())

    assert edge(images[4][0]) > edge(images[0][0])  # the skin's silhouette is antialiased
    assert np.abs(images[4][1] - images[0][1]).mean() < 0.03  # the same fur, coverage instead of blending


def test_banks_shadow_darkens_roots_not_skin(gl_ctx, model, typesets):
    images = {}
    for banks in (False, True):
        renderer = _renderer(gl_ctx, model, typesets, banks_shadow=banks, lod=False)
        try:
            images[banks] = renderer.render_image((96, 72))
            renderer.show_shells = renderer.show_fins = False
            images[banks, "skin"] = renderer.render_image((96, 72))
        finally:
            renderer.release()
    np.testing.assert_array_equal(images[True, "skin"], images[False, "skin"])
    assert np.abs(images[True] - images[False]).max() > 0.05


def test_shadow_map_darkens_floor_and_skin_only(gl_ctx, model, typesets):
    """The key light's shadow map: the model casts onto the floor beside it, the body onto
    itself; shadows only darken, and without casters the floor is evenly lit."""
    renderer = _renderer(gl_ctx, model, typesets, shadows=True, lod=False)
    renderer.light = np.array([*(renderer.geometry.center + np.array([6.0, 10.0, -4.0]) * renderer.geometry.radius), 1.0])
    size = (128, 96)
    try:
        lit = renderer.render_image(size)
        renderer.show_skin = renderer.show_shells = renderer.show_fins = False
        empty_floor = renderer.render_image(size)  # nothing casts
        renderer.shadows = False
        background = renderer.render_image(size)
        renderer.show_skin = renderer.show_shells = renderer.show_fins = True
        unshadowed = renderer.render_image(size)
    finally:
        renderer.release()
    floor = np.abs(empty_floor - background).max(axis=-1) > 0.05
    model_pixels = np.abs(unshadowed - background).max(axis=-1) > 0.02
    assert floor.sum() > 2000 and np.ptp(empty_floor[floor & ~model_pixels].mean(axis=-1)) < 0.25
    cast = floor & ~model_pixels & ((empty_floor - lit).mean(axis=-1) > 0.1)
    assert cast.sum() > 30  # the model's shadow on the floor
    on_model = model_pixels & (np.abs(lit - unshadowed).max(axis=-1) > 0.05)
    assert on_model.sum() > 10  # the body shadows its own skin and fur
    assert (lit[model_pixels] - unshadowed[model_pixels]).max() <= 2.0 / 255.0  # shadows never brighten


def test_fur_programs_link_only_what_their_draws_read(gl_ctx, model, typesets):
    """A coat's colour layers and the level of detail's raised coverage are link-time
    choices (llvmpipe runs both sides of a uniform branch on every fragment group): a thesis
    type set's program never declares the colour layers, a coat's does and its colours show;
    layers standing for exactly one (level 0) are drawn without the coverage term, layers
    standing for more with it."""
    coat = copy.copy(typesets[0])
    coat.colours, coat.fin_colours = np.zeros_like(coat.shells), np.zeros_like(coat.fin)
    coat.colours[..., 0] = coat.fin_colours[..., 0] = 255  # every hair pure red
    redness = []
    for sets in (typesets, [coat, *typesets[1:]]):
        renderer = _renderer(gl_ctx, model, sets)
        try:
            fov = renderer.camera.fov_y
            renderer.camera.fov_y = fov / 6.0  # close up: level 0
            renderer.render_image((160, 120))
            assert max(renderer.last_lod) == 0.0
            fur_keys = [key for key in renderer._vaos if key[0] == "fur"]
            assert fur_keys and not any("LOD_COVERAGE" in key[3] for key in fur_keys)
            for key in fur_keys:
                assert ("colour_layers" in renderer._vaos[key].program) == (sets[key[1]] is coat)
            renderer.camera.fov_y = fov
            image = renderer.render_image((160, 120))
            assert min(renderer.last_lod[:3]) >= 1.0
            assert any("LOD_COVERAGE" in key[3] for key in renderer._vaos if key[0] == "fur")
            redness.append(float((image[..., 0] - image[..., 1:].max(axis=-1)).max()))
        finally:
            renderer.release()
    assert redness[1] > redness[0] + 0.15  # the red coat shows


def test_front_faces_match_a_float64_reference(gl_ctx, model, typesets):
    """The predicted back faces (one compiled float32 call) are those of a direct float64
    evaluation: back-facing by more than CULL_MARGIN at the skin, halfway up and at the tips
    under the frame's forces (eq. 3.16's bend), perspective and orthographic."""
    from furfit.model._bend import bend_offset
    from furfit.render._gl_model import _CULL_HEIGHTS, CULL_MARGIN, front_faces

    renderer = _renderer(gl_ctx, model, typesets)
    try:
        geometry = renderer.geometry
        corners = geometry.skin_vertices["position"].astype(np.float64)
        vertex = geometry.fur_vertices["vertex"][: len(corners)]
        args = (geometry.direction[vertex], renderer.forces[vertex], geometry.length[vertex])
        up = [np.asarray(bend_offset(*args[:2], u, args[2], renderer.bend), np.float64) for u in _CULL_HEIGHTS]
        p = np.stack([corners, *(corners + d for d in up)])[:, geometry.triangles]  # (heights, F, 3 corners, 3)
        normal = np.cross(p[:, :, 1] - p[:, :, 0], p[:, :, 2] - p[:, :, 0])
        for orthographic in (False, True):
            renderer.camera.orthographic = orthographic
            eye = renderer.camera.rotation()[2] if orthographic else renderer.camera.eye_position()
            to_eye = np.broadcast_to(eye, normal.shape) if orthographic else eye - p.mean(axis=2)
            cosine = np.einsum("hfi,hfi->hf", normal, to_eye) / np.linalg.norm(normal, axis=-1) / np.linalg.norm(to_eye, axis=-1)
            want = (cosine > -CULL_MARGIN).any(axis=0)
            got = front_faces(corners, *args, geometry.triangles, eye, renderer.bend, orthographic=orthographic)
            borderline = (np.abs(cosine + CULL_MARGIN) < 1e-4).any(axis=0)
            np.testing.assert_array_equal(got[~borderline], want[~borderline])
            assert 0.2 < want.mean() < 0.9
    finally:
        renderer.release()


def test_back_face_rows_reach_the_top_shell_drawn():
    """The back-face test's rows a type's shells need (the skin, then each test height up to
    the first at or above (top + 1)/S): layers without hair or at coverage 0 do not count."""
    from furfit.render._gl_model import _CULL_HEIGHTS, back_face_rows

    assert _CULL_HEIGHTS == (0.5, 1.0)
    assert back_face_rows([(0, 1.0), (2, 1.0)], shell_layers=8, shell_count=16) == 2  # top 2: 3/16 up
    assert back_face_rows([(0, 1.0), (7, 1.0)], shell_layers=8, shell_count=16) == 2  # 8/16: halfway
    assert back_face_rows([(0, 1.0), (8, 1.0)], shell_layers=9, shell_count=16) == 3  # 9/16: the tips
    assert back_face_rows([(0, 1.0), (8, 1.0)], shell_layers=8, shell_count=16) == 2  # layer 8 has no hair
    assert back_face_rows([(0, 2.0), (8, 0.0)], shell_layers=9, shell_count=16) == 2  # faded out
    assert back_face_rows([], shell_layers=8, shell_count=16) == 2


def test_fur_writes_no_depth(gl_ctx, model, typesets):
    """The fur is drawn without depth writes (fig. 5.7): with the skin left out, a frame full
    of fur leaves the depth buffer cleared, so fur behind other fur still blends in."""
    renderer = _renderer(gl_ctx, model, typesets)
    try:
        renderer.show_skin = renderer.show_whiskers = False
        image = renderer.render_image((160, 120))
        assert (np.abs(image - 1.0).max(axis=-1) > 0.05).mean() > 0.1  # fur drawn
        depth = np.frombuffer(renderer._own_fbo.read(attachment=-1, components=1, dtype="f4"), np.float32)
        assert depth.min() == 1.0
        renderer.show_skin = True
        renderer.render_image((160, 120))
        assert np.frombuffer(renderer._own_fbo.read(attachment=-1, components=1, dtype="f4"), np.float32).min() < 1.0  # the skin writes
    finally:
        renderer.release()


def test_edge_on_shells_fade_out_without_popping(gl_ctx, model, typesets, monkeypatch):
    """Shells above the skin fade out where the surface is seen edge-on at less than a few
    pixels' width (``EDGE_ON_FADE``): fewer triangles; the faces left out are exactly those
    that would draw nothing; the fade is continuous (stepping its band changes the image a
    little at a time); the light's shadow map does not depend on it; it changes little."""
    import furfit.render._gl_model as gm

    renderer = _renderer(gl_ctx, model, typesets)
    size = (160, 120)
    try:
        images, triangles = _both_ways(renderer, "fade_edge_on", size)
        assert triangles[True] < 0.97 * triangles[False]
        renderer.lod = False  # --lod off draws every shell, fade or not
        every_shell = renderer.render_image(size)
        renderer.fade_edge_on = False
        np.testing.assert_array_equal(renderer.render_image(size), every_shell)
        renderer.lod = renderer.fade_edge_on = True
        fur = np.abs(images[False] - 1.0).max(axis=-1) > 0.02
        assert 0.0 < np.abs(images[True] - images[False]).max(axis=-1)[fur].mean() < 0.01
        fade = renderer._shell_fade(size[1])
        assert fade.min() == 0.0 and fade.max() == 1.0 and ((fade > 0) & (fade < 1)).any()
        # What is left out would have drawn nothing.
        monkeypatch.setattr(gm, "faded_out", lambda fade, corners: np.zeros(len(corners), bool))
        np.testing.assert_array_equal(renderer.render_image(size), images[True])
        assert renderer.last_triangles == triangles[False]
        monkeypatch.undo()
        # Continuous: the band stepped from nothing faded to twice the default's.
        low, high = gm.EDGE_ON_FADE
        steps = []
        for scale in np.linspace(0.0, 2.0, 11):
            monkeypatch.setattr(gm, "EDGE_ON_FADE", (scale * low - 1e-6, scale * high))
            steps.append(renderer.render_image(size))
        monkeypatch.undo()
        assert _largest_step(steps, least=0.001) < 0.3
        # The shadow map is the light's view: the eye's fade does not touch it.
        renderer.shadows = True
        maps = []
        for fade in (False, True):
            renderer.fade_edge_on = fade
            renderer.render_image(size)
            maps.append(np.frombuffer(renderer._shadow_map.texture.read(), np.float32).copy())
        np.testing.assert_array_equal(maps[0], maps[1])
    finally:
        renderer.release()


def test_vertex_lit_fur_blends_alpha_0_out_instead_of_discarding(gl_ctx, model, typesets, monkeypatch):
    """With no depth writes a fragment of alpha 0 blends to no change, so the vertex-lit fur
    programs leave out eq. 3.5's ``discard`` (``ALPHA_BLENDS_OUT``; llvmpipe runs them
    faster): the same image as with it, with MSAA's alpha-to-coverage too; the shadow pass
    (which writes depth) and per-pixel lighting keep the discard."""
    import furfit.render._gl as gl

    renderer = _renderer(gl_ctx, model, typesets)
    try:
        for msaa in (0, 4):
            renderer.msaa = msaa
            renderer.shadows = True
            blended = renderer.render_image((160, 120))
            keys = [key for key in renderer._vaos if key[0] in ("fur", "fur_depth")]
            assert all(("ALPHA_BLENDS_OUT" in key[3]) == (key[0] == "fur") for key in keys)
            source = gl.glsl_source
            with monkeypatch.context() as patch:
                patch.setattr(gl, "glsl_source", lambda name, defines=(): source(name, tuple(d for d in defines if d != "ALPHA_BLENDS_OUT")))
                gl._PROGRAMS.pop(gl_ctx, None)
                for vao in renderer._vaos.values():
                    vao.release()
                renderer._vaos.clear()
                np.testing.assert_array_equal(renderer.render_image((160, 120)), blended)
            gl._PROGRAMS.pop(gl_ctx, None)
            for vao in renderer._vaos.values():
                vao.release()
            renderer._vaos.clear()
        renderer.msaa, renderer.shadows, renderer.per_pixel_lighting = 0, False, True
        renderer.render_image((160, 120))
        assert not any("ALPHA_BLENDS_OUT" in key[3] for key in renderer._vaos if key[0] == "fur")
    finally:
        renderer.release()


def _block_difference(image: np.ndarray, reference: np.ndarray, fur: np.ndarray) -> float:
    """Mean over the 8×8-pixel blocks mostly in ``fur`` (H, W) of the largest channel's |Δ|
    between the blocks' means of ``image`` and ``reference`` (H, W, 3): the coverage, not
    where each strand lies."""
    blocks = lambda a: a.reshape(a.shape[0] // 8, 8, a.shape[1] // 8, 8, -1).mean(axis=(1, 3))  # noqa: E731
    return float(np.abs(blocks(image) - blocks(reference)).max(axis=-1)[blocks(fur[..., None].astype(float))[..., 0] > 0.5].mean())

def test_cluster_vertices_match_a_direct_grouping():
    """The coarse mesh's vertex clustering: vertices share a representative exactly when they
    share a grid cell and their normals' dominant signed axis, and it is the member nearest
    the cluster's mean (the first such on a tie)."""
    rng = np.random.default_rng(3)
    positions, normals = rng.uniform(-1.0, 1.0, (400, 3)), rng.normal(size=(400, 3))
    rep = cluster_vertices(positions, normals, 0.5)
    cell = np.floor((positions - positions.min(axis=0)) / 0.5).astype(int)
    axis = np.argmax(np.abs(normals), axis=1)
    side = 2 * axis + (normals[np.arange(400), axis] < 0)
    groups: dict = {}
    for v in range(400):
        groups.setdefault((*cell[v], side[v]), []).append(v)
    assert 20 < len(groups) < 400 and len(np.unique(rep)) == len(groups)
    for members in groups.values():
        offsets = positions[members] - positions[members].mean(axis=0)
        assert (rep[members] == members[int(np.argmin((offsets**2).sum(axis=1)))]).all()


def test_coarse_mesh_keeps_the_model_s_vertices_coordinates_and_sag(model):
    """The coarse mesh: about a third of the faces, on model vertices (so the fur reads
    the model's force and fade there) with the model's fur coordinates (one chart on the
    test sphere), wound outwards; its sag is a ray cast down each vertex's normal onto
    the coarse surface (brute force over every coarse face here); an edit of the fur alone
    keeps the clustering."""
    geometry = ModelGeometry(model)
    coarse = CoarseMesh.of(geometry)
    mesh = coarse.geometry
    assert 0.15 * geometry.face_count < len(mesh.triangles) < 0.5 * geometry.face_count
    vertex = coarse.corner_vertex
    np.testing.assert_array_equal(mesh.corner_positions, geometry.positions[vertex])
    np.testing.assert_array_equal(mesh.fur_vertices["fur_uv"][: len(vertex)], np.asarray(model.tex_coords)[vertex, 2:])
    assert np.isin(mesh.fur_vertices["vertex"], coarse.vertex).all()
    centre = mesh.positions[mesh._faces].mean(axis=1)
    assert (np.einsum("fi,fi->f", mesh.face_normals, centre) > 0).all()
    # the ray from the sphere's centre through each vertex meets the convex coarse surface once
    q = mesh.positions[mesh._faces].astype(np.float64)
    n = np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0])
    d = geometry.positions / np.linalg.norm(geometry.positions, axis=1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.einsum("fi,fi->f", q[:, 0], n)[None] / (d @ n.T)  # (V, Fc)
        x = t[..., None] * d[:, None]
        weights = [np.einsum("vfi,fi->vf", np.cross(q[None, :, (c + 1) % 3] - x, q[None, :, (c + 2) % 3] - x), n) for c in range(3)]
    inside = (np.min(weights, axis=0) >= -1e-9) & (t > 0)
    direct = 1.0 - np.where(inside, t, np.inf).min(axis=1)
    error = np.abs(coarse.sag - np.maximum(direct, 0.0))
    assert coarse.sag.max() > 0.01 and np.quantile(error, 0.95) < 1e-5 and error.max() < 0.1 * coarse.sag.max()
    assert [coarse.first_layer(geometry, k, 8) for k in (1, 2, 3)] == [2, 2, 2]  # sag/length up to 0.17: from layer 2 of 8
    # An edit of the fur keeps the clustering and reads the new fur; a moved surface clusters anew.
    edited = copy.copy(model)
    edited.length = np.asarray(model.length) * 2.0
    again = CoarseMesh.of(ModelGeometry(edited), previous=coarse)
    assert again.vertex is coarse.vertex
    np.testing.assert_allclose(again.geometry.length, 2.0 * mesh.length)
    edited.positions = np.asarray(model.positions) * 1.5
    assert CoarseMesh.of(ModelGeometry(edited), previous=coarse).vertex is not coarse.vertex


def test_coarse_fur_stays_close_and_cross_fades_without_popping(gl_ctx, model, typesets, monkeypatch):
    """Where the model's faces are small on screen the fins and the shells above the skin
    are drawn on the coarse mesh: fewer triangles; the fur's darkening within 15 % of the
    model's and its image, averaged over 8×8-pixel blocks, within 0.04 (mean over the fur,
    full scale 1) of ``lod`` off's (the strands themselves lie elsewhere);
    with the blend at 0, and with ``lod`` off, bit for bit the model's alone; the blend is
    linear in the median edge's pixels, and stepping it from 0 to 1 changes the image by a
    fraction of the whole change at each step (no pop)."""
    import furfit.render._gl_model as gm

    renderer = _renderer(gl_ctx, model, typesets)
    size = (160, 120)
    try:
        edge_pixels = renderer._median_edge * renderer._pixels_per_unit(size[1])
        assert edge_pixels < gm.COARSE_EDGE_PIXELS[0] and renderer._coarse_blend(size[1]) == 1.0
        images, triangles = _both_ways(renderer, "coarse_fur", size)
        assert renderer.last_coarse == 1.0
        assert triangles[True] < 0.7 * triangles[False]
        renderer.lod = False
        off = renderer.render_image(size)
        assert renderer.last_coarse == 0.0
        renderer.coarse_fur = False
        np.testing.assert_array_equal(renderer.render_image(size), off)  # --lod off: the model's fur alone
        renderer.lod = renderer.coarse_fur = True
        renderer.show_shells = renderer.show_fins = False
        skin = renderer.render_image(size)
        renderer.show_shells = renderer.show_fins = True
        fur = np.abs(off - skin).max(axis=-1) > 0.02
        darkening = {key: float((skin - image)[fur].mean()) for key, image in images.items()}
        assert abs(darkening[True] - darkening[False]) < 0.15 * darkening[False]
        assert _block_difference(images[True], off, fur) < 0.04  # the model's level of detail: 0.03
        # The blend: linear in the edge's pixels across COARSE_EDGE_PIXELS.
        low, high = gm.COARSE_EDGE_PIXELS
        for pixels, blend in ((high + 1.0, 0.0), (high, 0.0), (0.75 * low + 0.25 * high, 0.75), (low, 1.0)):
            monkeypatch.setattr(gm, "COARSE_EDGE_PIXELS", (low * edge_pixels / pixels, high * edge_pixels / pixels))
            assert renderer._coarse_blend(size[1]) == pytest.approx(blend)
        monkeypatch.setattr(gm, "COARSE_EDGE_PIXELS", (low * edge_pixels / (high + 1.0), high * edge_pixels / (high + 1.0)))
        np.testing.assert_array_equal(renderer.render_image(size), images[False])  # blend 0: the model's fur alone
        steps = []
        for blend in np.linspace(0.0, 1.0, 11):
            pixels = high - blend * (high - low)  # the edge seen at this many pixels gives this blend
            monkeypatch.setattr(gm, "COARSE_EDGE_PIXELS", (low * edge_pixels / pixels, high * edge_pixels / pixels))
            steps.append(renderer.render_image(size))
            assert renderer.last_coarse == pytest.approx(blend)
        monkeypatch.undo()
        np.testing.assert_array_equal(steps[0], images[False])
        np.testing.assert_array_equal(steps[-1], images[True])
        assert _largest_step(steps, least=0.002) < 0.3
    finally:
        renderer.release()


def test_the_bunny_s_coarse_fur_stays_close_to_lod_off(gl_ctx, typesets, bunny_path):
    """The Stanford bunny as the viewer bench prepares it, 320×240: the coarse mesh takes
    over (its median edge ~2 px), the frame submits under 75 % of the triangles, the fur
    darkens the skin within 15 % of the model's level of detail, and over 8×8-pixel blocks
    the image is within 0.04 of ``lod`` off's (full scale 1; the model's level of detail
    0.034, the coarse 0.026 when written)."""
    from furfit._cli._view import _bench_models

    bunny = next(m for name, m, _ in _bench_models(bunny_path) if name == "stanford bunny")
    renderer = ModelRenderer(gl_ctx, bunny, typesets, wind=(0.6, 0.0, 0.2))
    size = (320, 240)
    try:
        renderer.step(0.1)
        assert renderer._coarse_blend(size[1]) == 1.0
        renderer.lod = False
        off = renderer.render_image(size)
        renderer.lod = True
        images, triangles = _both_ways(renderer, "coarse_fur", size)
        assert triangles[True] < 0.75 * triangles[False]
        renderer.show_shells = renderer.show_fins = False
        skin = renderer.render_image(size)
        fur = np.abs(off - skin).max(axis=-1) > 0.02
        darkening = {key: float((skin - image)[fur].mean()) for key, image in images.items()}
        assert abs(darkening[True] - darkening[False]) < 0.15 * darkening[False]
        assert _block_difference(images[True], off, fur) < 0.04
    finally:
        renderer.release()


def test_the_viewer_bench_s_fins_are_its_first_frame_s(gl_ctx, model, typesets, monkeypatch):
    """``furfit bench viewer``'s ``fins`` column is the count of the row's first frame (the
    camera turned once from its framing), not of a frame some rounds later (the camera
    orbits, so eq. 3.1 picks other edges)."""
    import argparse

    from furfit._cli import _view

    monkeypatch.setattr(_view, "_bench_models", lambda bunny: iter([("synthetic", model, None)]))
    monkeypatch.setattr(_view, "_bench_typesets", lambda types: typesets)
    monkeypatch.setattr(_view, "_bench_configs", lambda quick: [((160, 120), 1.0, True, 0, False)])
    row = _view.run_bench(argparse.Namespace(types=None, bunny=None, quick=True, per_pixel=False, frames=8, rounds=3))["rows"][0]
    renderer = ModelRenderer(gl_ctx, model, typesets, wind=(0.6, 0.0, 0.2))
    try:
        renderer.camera = OrbitCamera.framing(renderer.geometry.center, renderer.geometry.radius, distance=3.2)
        counts = []
        for _ in range(2 + 2 + 3 * 2 * 8):  # the first frame, the warm-up, the rounds (full and floor)
            renderer.camera.rotate(0.02, 0.0)
            renderer.step(1.0 / 30.0)
            renderer.render_image((160, 120))
            counts.append(renderer.last_fin_count)
        assert row["fins"] == counts[0]
        assert len(set(counts)) > 1  # a later frame's count would differ
    finally:
        renderer.release()

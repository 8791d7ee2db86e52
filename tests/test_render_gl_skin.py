"""Skinning in the model renderer (issue 19): the shaders' linear blend skinning of the
shipped creature against the CPU-skinned mesh drawn static, the fins' eq. 3.1 test per
frame, and the animation's motion driving the dynamics (eqs. 3.8–3.11)."""

from __future__ import annotations

import numpy as np
import pytest

from furfit import InvalidInput
from furfit.model import animated_creature, skin_vertices
from furfit.render._gl_model import ModelRenderer, OrbitCamera, select_fins
from _gl_helpers import synthetic_model, synthetic_typeset

SIZE = (200, 150)


@pytest.fixture(scope="module")
def creature():
    return animated_creature()


@pytest.fixture(scope="module")
def typesets():
    return [synthetic_typeset(shells=8, size=64, hairs=120, seed=s) for s in range(3)]


def _camera(renderer):
    return OrbitCamera.framing(renderer.geometry.center, renderer.geometry.radius, yaw=0.9, pitch=0.2)


def _posed(model, clip, time):
    rig = model.rig
    positions, direction, normals = skin_vertices(rig.joint_matrices(clip, time), rig.joints, rig.weights, model.positions, model.direction, normals=model.normals)
    return model.replace(positions=positions, normals=normals, direction=direction, rig=None)


@pytest.mark.parametrize("clip, time", [("hop", 0.45), ("ear_twitch", 0.08), ("breathe", 0.5)])
def test_gl_skinning_matches_the_cpu_skinned_mesh_drawn_static(gl_ctx, creature, typesets, clip, time):
    skinned = ModelRenderer(gl_ctx, creature, typesets, dynamics=False, lod=False, animation=clip)
    static = ModelRenderer(gl_ctx, _posed(creature, clip, time), typesets, dynamics=False, lod=False)
    bind = ModelRenderer(gl_ctx, creature, typesets, dynamics=False, lod=False)
    try:
        images = []
        for renderer in (skinned, static, bind):
            renderer.camera = _camera(skinned)
            renderer.step(0.0)
            images.append(renderer.render_image(SIZE))
        skinned.set_animation(clip, time)  # step(0) posed at 0 s; pose at the test's time
        skinned.step(0.0)
        images[0] = skinned.render_image(SIZE)
        assert skinned.last_fin_count == static.last_fin_count  # eq. 3.1 on the same pose
    finally:
        for renderer in (skinned, static, bind):
            renderer.release()
    gl, cpu, rest = images
    difference = np.abs(gl - cpu).max(axis=-1)
    # Float rounding of GPU and CPU skinning only: a few 1/255 steps at a few pixels.
    assert difference.mean() < 2e-3 and np.quantile(difference, 0.999) < 0.05
    assert np.abs(gl - rest).max(axis=-1).mean() > 10 * difference.mean()  # the pose is not the bind pose


def test_fins_are_selected_on_each_frames_pose(gl_ctx, creature, typesets):
    renderer = ModelRenderer(gl_ctx, creature, typesets, dynamics=False, animation="hop")
    try:
        renderer.camera = _camera(renderer)
        bind = select_fins(renderer.geometry, renderer.camera)
        renderer.set_animation("hop", 0.45)
        posed = renderer.frame_geometry
        np.testing.assert_allclose(posed.positions, _posed(creature, "hop", 0.45).positions)
        chosen = select_fins(posed, renderer.camera)
        assert set(chosen.tolist()) != set(bind.tolist())
        renderer.step(0.0)
        renderer.coarse_fur = False
        renderer.render_image(SIZE)
        assert renderer.last_fin_count == sum(int(edges[chosen].sum()) for edges in renderer.geometry.type_edges)  # per type drawn
        renderer.coarse_fur = True  # the coarse mesh's fins, on the same pose
        renderer.render_image(SIZE)
        assert renderer.last_coarse == 1.0
        coarse = renderer.coarse.posed(posed)
        coarse_chosen = select_fins(coarse, renderer.camera)
        assert set(coarse_chosen.tolist()) != set(select_fins(renderer.coarse.geometry, renderer.camera).tolist())
        assert renderer.last_fin_count == sum(int(edges[coarse_chosen].sum()) for edges in coarse.type_edges)
    finally:
        renderer.release()


def _forces_over_hop(gl_ctx, model, typesets, animation, frames, dt):
    renderer = ModelRenderer(gl_ctx, model, typesets, animation=animation)
    renderer.camera = _camera(renderer)
    try:
        history = []
        for _ in range(frames):
            renderer.step(dt)
            history.append((renderer.forces.copy(), renderer.frame_geometry.positions.copy()))
        return history
    finally:
        renderer.release()


def test_a_hop_bends_the_hair_against_the_motion(gl_ctx, creature, typesets):
    # Eq. 3.8: movement = 1.5 (previous − current) position, lagged by eq. 3.13: rising, the
    # fur is pushed down (beyond gravity's pull at rest); falling, up.
    dt = 1.0 / 30.0
    animated = _forces_over_hop(gl_ctx, creature, typesets, "hop", 23, dt)
    still = _forces_over_hop(gl_ctx, creature, typesets, None, 23, dt)
    for frame in (8, 22):  # rising (0.27 s; the top is at 0.45 s) and falling (0.73 s)
        force, positions = animated[frame]
        velocity = (positions - animated[frame - 1][1]) / dt
        moving = np.linalg.norm(velocity, axis=1) > 0.2
        extra = force - still[frame][0]
        assert moving.sum() > 100
        along = np.einsum("vi,vi->v", extra[moving], velocity[moving])
        assert (along < 0).mean() > 0.9, frame
    # At rest the force is gravity's alone: the same in both.
    np.testing.assert_allclose(animated[0][0], still[0][0], atol=1e-6)


def test_animation_errors(gl_ctx, creature, typesets):
    renderer = ModelRenderer(gl_ctx, creature, typesets, dynamics=False)
    try:
        with pytest.raises(InvalidInput, match="no animation 'jump'; the model has 'breathe', 'ear_twitch', 'hop'"):
            renderer.set_animation("jump")
        renderer.set_animation("hop")
        renderer.set_animation(None)  # back to the bind pose, unskinned
        assert renderer.pose is None and renderer.frame_geometry is renderer.geometry
    finally:
        renderer.release()
    with pytest.raises(InvalidInput, match="no skeleton"):
        ModelRenderer(gl_ctx, synthetic_model(subdivisions=1), typesets, animation="hop")


@pytest.mark.parametrize("options", [{"shadows": True}, {"per_pixel_lighting": True}, {"msaa": 4}, {"lod": True}])
def test_skinning_with_every_renderer_option(gl_ctx, creature, typesets, options):
    # The shadow pass, per-pixel lighting (skinned tangents), alpha-to-coverage and LOD all
    # draw the pose: the hop's top is above the bind pose, the fixture checks ctx.error.
    renderer = ModelRenderer(gl_ctx, creature, typesets, dynamics=False, **{"lod": False, **options})
    try:
        renderer.camera = OrbitCamera.framing(renderer.geometry.center, renderer.geometry.radius, yaw=1.57, pitch=0.0)
        renderer.step(0.0)
        rest = renderer.render_image(SIZE)
        renderer.set_animation("hop", 0.45)
        renderer.step(0.0)
        top = renderer.render_image(SIZE)
    finally:
        renderer.release()
    rows = lambda image: np.flatnonzero((np.abs(image - 1.0).max(axis=-1) > 0.1).any(axis=1))  # noqa: E731
    assert rows(top)[0] < rows(rest)[0] - 5  # the ears higher on screen (row 0 at the top; the floor fills the bottom)


def test_the_viewer_plays_the_animation(gl_ctx, creature, typesets, tmp_path):
    from furfit.render import _viewer as vw

    app = vw.ViewerApp(gl_ctx, creature, typesets, save_path=tmp_path / "saved.fo", renderer_options={"animation": "hop", "lod": False})
    try:
        for _ in range(3):
            app.frame(0.05)
        renderer = app.renderer
        assert renderer.animation.name == "hop" and renderer.animation_time == pytest.approx(0.15)
        np.testing.assert_allclose(renderer.frame_geometry.positions, _posed(creature, "hop", 0.10).positions, atol=1e-6)
        renderer.set_model(creature.replace(length=creature.length * 1.5))  # an edit keeps the clip and its pose
        assert renderer.pose is not None and renderer.animation.name == "hop"
    finally:
        app.release()


def test_the_viewer_cycles_animations_and_picks_on_the_pose(gl_ctx, creature, typesets, tmp_path):
    from furfit.render import _viewer as vw

    app = vw.ViewerApp(gl_ctx, creature, typesets, save_path=tmp_path / "saved.fo", renderer_options={"lod": False})
    try:
        renderer, controls = app.renderer, app.controls
        said = []
        for _ in range(4):
            assert controls.key("A")
            said.append(renderer.animation.name if renderer.animation is not None else None)
        assert said == ["breathe", "ear_twitch", "hop", None]
        controls.key("A"), controls.key("A"), controls.key("A")  # hop
        renderer.set_animation("hop", 0.45)
        np.testing.assert_array_equal(vw.drawn_positions(renderer, renderer.geometry), renderer.pose.positions)
    finally:
        app.release()


def _radius(model) -> float:
    return float(np.linalg.norm(model.positions - model.positions.mean(axis=0), axis=1).max())


def _squash(model, factor=0.35):
    """Every joint's skinning matrix a squash to ``factor`` of the height about the model's
    lowest point, with a turn about y: a non-uniform scale, where normals need the inverse
    transpose; the feet stay on the floor."""
    center = 0.5 * (model.positions.min(axis=0) + model.positions.max(axis=0))
    center[1] = model.positions[:, 1].min()
    c, s = np.cos(0.4), np.sin(0.4)
    linear = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]) @ np.diag([1.0, factor, 1.0])
    matrix = np.eye(4)
    matrix[:3, :3], matrix[:3, 3] = linear, center - linear @ center
    return np.tile(matrix, (len(model.rig.names), 1, 1))


def test_skinned_normals_light_the_skin_as_the_cpu_pose_does(gl_ctx, creature, typesets):
    """Under a strong squash the shaders' normals (skin.vert: the skin matrix's cofactor,
    glsl/skinning.glsl) light the skin as the CPU's inverse-transpose normals do; turned by
    the skin matrix itself they would be tilted towards the squash axis."""
    matrices = _squash(creature)
    rig = creature.rig
    positions, direction, normals = skin_vertices(matrices, rig.joints, rig.weights, creature.positions, creature.direction, normals=creature.normals)
    skinned = ModelRenderer(gl_ctx, creature, typesets, dynamics=False, lod=False)
    static = ModelRenderer(gl_ctx, creature.replace(positions=positions, normals=normals, direction=direction, rig=None), typesets, dynamics=False, lod=False)
    try:
        images = []
        for renderer in (skinned, static):
            renderer.camera = _camera(skinned)
            renderer.show_shells = renderer.show_fins = renderer.show_whiskers = False
            renderer.step(0.0)
        skinned.set_joint_matrices(matrices)
        images = [renderer.render_image(SIZE) for renderer in (skinned, static)]
        skinned.set_joint_matrices(np.tile(np.eye(4), (len(matrices), 1, 1)))
        rest = skinned.render_image(SIZE)
    finally:
        skinned.release()
        static.release()
    difference = np.abs(images[0] - images[1]).max(axis=-1)
    assert difference.mean() < 1e-3 and np.quantile(difference, 0.999) < 0.05
    assert np.abs(images[0] - rest).max(axis=-1).mean() > 20 * difference.mean()


def test_the_shadow_of_a_posed_creature_follows_the_pose(gl_ctx, creature, typesets):
    """The shadow pass skins too: the squashed creature's shadow on the floor is the
    CPU-posed mesh's (drawn static), not the bind pose's."""
    matrices = _squash(creature)
    rig = creature.rig
    positions, direction, normals = skin_vertices(matrices, rig.joints, rig.weights, creature.positions, creature.direction, normals=creature.normals)
    posed = creature.replace(positions=positions, normals=normals, direction=direction, rig=None)
    cast, model_pixels = {}, {}
    for name, model in (("skinned", creature), ("static", posed), ("bind", creature)):
        renderer = ModelRenderer(gl_ctx, model, typesets, dynamics=False, lod=False, shadows=True)
        try:
            center = creature.positions.mean(axis=0)  # the same camera and light for all three
            renderer.camera = OrbitCamera.framing(center, 1.2 * _radius(creature), yaw=0.3, pitch=0.6)
            renderer.light = np.array([*(center + np.array([3.0, 6.0, -2.0])), 1.0])
            renderer.step(0.0)
            if name == "skinned":
                renderer.set_joint_matrices(matrices)
            lit = renderer.render_image(SIZE)
            renderer.show_skin = renderer.show_shells = renderer.show_fins = renderer.show_whiskers = False
            empty_floor = renderer.render_image(SIZE)  # nothing casts
            renderer.shadows, renderer.show_skin, renderer.show_shells, renderer.show_fins = False, True, True, True
            model_pixels[name] = np.abs(renderer.render_image(SIZE) - 1.0).max(axis=-1) > 0.02  # on the white background
        finally:
            renderer.release()
        cast[name] = (empty_floor - lit).mean(axis=-1) > 0.1
    floor_only = ~(model_pixels["skinned"] | model_pixels["static"] | model_pixels["bind"])
    iou = lambda a, b: (a & b & floor_only).sum() / max((a | b)[floor_only].sum(), 1)  # noqa: E731
    assert (cast["skinned"] & floor_only).sum() > 30
    assert iou(cast["skinned"], cast["static"]) > 0.8 > 0.6 > iou(cast["skinned"], cast["bind"])

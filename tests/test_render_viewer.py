"""The interactive viewer without a window (issue 7, thesis ch. 5.4): picking by ray
(eqs. 5.2, 5.3), the edits of edit and whisker mode, the key and mouse dispatch acting on a
real ModelRenderer (headless EGL), the overlay, and ``furfit view`` failing in one line
where there is no display."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from furfit import InvalidInput
from furfit.model import FurModel, load_fo, save_fo
from furfit.render import _viewer as vw
from furfit.render._gl_model import OrbitCamera

from _gl_helpers import synthetic_model, synthetic_typeset

REPO = Path(__file__).resolve().parent.parent


def _fur_model(subdivisions=2) -> FurModel:
    """The GL helpers' icosphere (radius 1, types 1, 2, 3 banded by height) as a FurModel,
    with two whiskers."""
    m = synthetic_model(subdivisions=subdivisions, whiskers=False)
    front = np.argsort(-m.positions[:, 2])[:2]
    return FurModel(positions=m.positions, normals=m.normals, length=m.length, fur_type=m.fur_type, direction=m.direction,
                    mass=m.mass, tex_coords=m.tex_coords, faces=m.faces, face_tex=m.face_tex,
                    whiskers=np.stack([front, np.full(2, 0.5)], axis=1))  # fmt: skip


@pytest.fixture(scope="module")
def model() -> FurModel:
    return _fur_model()


def _project(view_projection, point, width, height):
    """World point -> window pixel (x, y), origin top left (the inverse of pick_ray)."""
    clip = np.asarray(view_projection, np.float64) @ np.append(point, 1.0)
    ndc = clip[:3] / clip[3]
    return (ndc[0] + 1.0) / 2.0 * width - 0.5, (1.0 - ndc[1]) / 2.0 * height - 0.5


CAMERA = OrbitCamera(distance=4.0, yaw=0.3, pitch=0.2, near=0.5, far=10.0)
SIZE = (320, 240)


# --- imports -----------------------------------------------------------------------------


def test_imports_without_display_and_an_unreachable_display_is_one_no_gl_error():
    """In a subprocess (pyglet connects to the X server when imported): the viewer and its
    command import without a display and without importing pyglet or moderngl-window;
    then, with DISPLAY naming no server, window creation fails as NoGLContext carrying
    the hint."""
    if Path("/tmp/.X11-unix/X9731").exists():
        pytest.skip("display :9731 exists here")
    code = (
        "import os, sys\n"
        "import furfit.render._viewer as vw, furfit._cli._view\n"
        "from furfit import NoGLContext\n"
        "loaded = [m for m in ('pyglet', 'moderngl_window') if m in sys.modules]\n"
        "print('loaded', loaded)\n"
        "os.environ['DISPLAY'] = ':9731'\n"
        "try:\n    vw.open_window(title='t', size=(64, 64), vsync=False, hint='use furfit render')\n"
        "except NoGLContext as error:\n    print('NoGLContext', error, '|', error.hint)\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0] == "loaded []"
    assert lines[1].startswith("NoGLContext cannot open a window on display ':9731'") and lines[1].endswith("| use furfit render")


# --- picking (eqs. 5.2, 5.3) ---------------------------------------------------------------


def test_pick_ray_spans_near_to_far_plane_through_the_pixel():
    vp = CAMERA.view_projection(SIZE[0] / SIZE[1]).astype(np.float64)
    point = np.array([0.3, -0.2, 0.4])
    x, y = _project(vp, point, *SIZE)
    origin, direction = vw.pick_ray(vp, x, y, *SIZE)
    for i, depth in ((0.0, -1.0), (1.0, 1.0)):  # eq. 5.2 at i = 0 and 1: nearPos, farPos
        clip = vp @ np.append(origin + i * direction, 1.0)
        assert clip[2] / clip[3] == pytest.approx(depth, abs=1e-6)
    off = np.cross(point - origin, direction) / np.linalg.norm(direction)
    assert np.linalg.norm(off) < 1e-6


def test_pick_ray_flips_y_and_works_orthographic():
    camera = OrbitCamera(distance=4.0, yaw=0.0, pitch=0.0, orthographic=True)
    vp = camera.view_projection(1.0)
    top, _ = vw.pick_ray(vp, 50, 0, 100, 100)
    bottom, _ = vw.pick_ray(vp, 50, 99, 100, 100)
    assert top[1] > 0 > bottom[1]  # window row 0 is the top of the view
    _, d1 = vw.pick_ray(vp, 10, 10, 100, 100)
    _, d2 = vw.pick_ray(vp, 90, 70, 100, 100)
    np.testing.assert_allclose(d1, d2, atol=1e-9)  # parallel rays
    with pytest.raises(InvalidInput):
        vw.pick_ray(vp, 0, 0, 0, 10)


def test_discriminant_hand_values_and_geometry():
    origin, direction = np.zeros(3), np.array([1.0, 0.0, 0.0])
    # centre (5, 0.5, 0), r = 1: a = 1, b = -10, c = 25.25 - 1 -> 100 - 97 = 3
    # centre (5, 1.5, 0): c = 26.25 - 1 -> 100 - 105 = -5
    got = vw.ray_sphere_discriminant(origin, direction, np.array([[5.0, 0.5, 0.0], [5.0, 1.5, 0.0]]), 1.0)
    np.testing.assert_allclose(got, [3.0, -5.0])
    rng = np.random.default_rng(1)
    o, d, centres = rng.normal(size=3), rng.normal(size=3), rng.normal(size=(500, 3)) * 2
    distance = np.linalg.norm(np.cross(centres - o, d), axis=1) / np.linalg.norm(d)
    disc = vw.ray_sphere_discriminant(o, d, centres, 0.7)
    clear = np.abs(distance - 0.7) > 1e-9
    np.testing.assert_array_equal((disc >= 0)[clear], (distance <= 0.7)[clear])  # meets the line


def test_a_ray_through_a_vertex_picks_it(model):
    vp = CAMERA.view_projection(SIZE[0] / SIZE[1])
    eye = CAMERA.eye_position()
    positions = model.positions.astype(np.float64)
    facing = np.einsum("vi,vi->v", model.normals, eye - positions) > 0.3 * np.linalg.norm(eye - positions, axis=1)
    radius = vw.typical_edge_length(model)
    targets = np.flatnonzero(facing)
    assert len(targets) > 20
    for vertex in targets:
        origin, direction = vw.pick_ray(vp, *_project(vp, positions[vertex], *SIZE), *SIZE)
        assert vw.pick_vertex(positions, origin, direction, radius) == vertex


def test_pick_takes_the_front_surface_and_misses_outside(model):
    vp = CAMERA.view_projection(SIZE[0] / SIZE[1])
    eye = CAMERA.eye_position()
    radius = vw.typical_edge_length(model)
    origin, direction = vw.pick_ray(vp, *_project(vp, np.zeros(3), *SIZE), *SIZE)  # through the centre
    vertex = vw.pick_vertex(model.positions, origin, direction, radius)
    assert vertex >= 0 and np.dot(model.normals[vertex], eye) > 0  # front, not the far side
    assert vw.pick_vertex(model.positions, *vw.pick_ray(vp, 2, 2, *SIZE), radius) == -1
    # spheres behind the eye (i < 0) do not count
    assert vw.pick_vertex(np.array([[0.0, 0.0, -1.0]]), np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.5) == -1
    with pytest.raises(InvalidInput):
        vw.pick_vertex(model.positions, origin, np.zeros(3), radius)


# --- edits ---------------------------------------------------------------------------------


def test_brush_vertices(model):
    assert vw.brush_vertices(model.positions, 7, 0.0).tolist() == [7]
    near = vw.brush_vertices(model.positions, 7, 0.5)
    distance = np.linalg.norm(model.positions - model.positions[7], axis=1)
    assert near.tolist() == np.flatnonzero(distance <= 0.5).tolist() and 7 in near
    with pytest.raises(InvalidInput):
        vw.brush_vertices(model.positions, len(model.positions), 0.1)


def test_edits_change_the_arrays_and_round_trip_through_fo(model, tmp_path):
    picked = np.array([3, 5, 8])
    edited = vw.change_length(model, picked, 0.05)
    np.testing.assert_allclose(edited.length[picked], model.length[picked] + 0.05, rtol=1e-6)
    others = np.setdiff1d(np.arange(model.vertex_count), picked)
    np.testing.assert_array_equal(edited.length[others], model.length[others])
    assert (vw.change_length(model, picked, -10.0).length[picked] == 0.0).all()  # clipped at 0

    edited = vw.set_fur_type(edited, picked, 2)
    assert (edited.fur_type[picked] == 2).all() and edited.fur_type[0] == model.fur_type[0]
    push = np.array([1.0, 0.0, 0.0])
    edited = vw.comb(edited, picked, push)
    d = edited.direction[picked].astype(np.float64)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-6)
    before = model.direction[picked].astype(np.float64)
    assert ((d - before) @ push > 0.1).all()  # turned towards the push
    edited, added = vw.toggle_whisker(edited, 11, 0.4)
    assert added and 11 in edited.whiskers["vertex"].tolist()
    edited = vw.change_whisker_length(edited, 11, 0.1)

    path = save_fo(edited, tmp_path / "edited.fo")
    back = load_fo(path)
    for name in ("length", "fur_type", "direction", "normals", "positions"):
        np.testing.assert_array_equal(getattr(back, name), getattr(edited, name), err_msg=name)
    at = back.whiskers["vertex"] == 11
    assert back.whiskers["length"][at][0] == pytest.approx(0.5)
    removed, added = vw.toggle_whisker(back, 11, 0.4)
    assert not added and 11 not in removed.whiskers["vertex"].tolist() and len(removed.whiskers) == len(back.whiskers) - 1
    assert vw.change_whisker_length(removed, 11, 1.0) is removed  # no whisker: unchanged


def test_comb_keeps_hair_above_the_skin_and_resets(model):
    picked = np.arange(model.vertex_count)
    into_skin = vw.comb(model, picked, -5.0 * model.normals.mean(axis=0) - 3.0 * np.array([0.0, 1.0, 0.0]))
    cosine = np.einsum("vi,vi->v", into_skin.direction, model.normals)
    assert cosine.min() >= vw.MIN_COMB_COSINE - 1e-5
    back = vw.reset_comb(into_skin, picked)
    np.testing.assert_allclose(back.direction, model.normals, atol=1e-6)


def test_edit_inputs_are_checked(model):
    with pytest.raises(InvalidInput):
        vw.set_fur_type(model, [0], 4)
    with pytest.raises(InvalidInput):
        vw.change_length(model, [model.vertex_count], 0.1)
    with pytest.raises(InvalidInput):
        vw.comb(model, [0], [np.nan, 0.0, 0.0])


# --- controls on a real renderer -------------------------------------------------------------


@pytest.fixture(scope="module")
def typesets():
    return [synthetic_typeset(shells=4, size=32, fin_height=8, hairs=20, seed=s) for s in range(3)]


@pytest.fixture
def app(gl_ctx, model, typesets, tmp_path):
    app = vw.ViewerApp(gl_ctx, model, typesets, save_path=tmp_path / "saved.fo")
    app.renderer.camera = OrbitCamera(**{f.name: getattr(CAMERA, f.name) for f in CAMERA.__dataclass_fields__.values()})
    app.controls.size = SIZE
    yield app
    app.release()


def test_key_names_reverse_a_keys_class():
    class Keys:
        ACTION_PRESS, B, LEFT, NUMBER_1, PAGE_UP, F1 = 1, 66, 300, 49, 301, "undefined"

    assert vw.key_names(Keys) == {66: "B", 300: "LEFT", 49: "NUMBER_1", 301: "PAGE_UP"}


def test_view_keys_toggle_the_renderer_flags(app):
    controls, renderer = app.controls, app.renderer
    for key, flag in (("B", "show_skin"), ("S", "show_shells"), ("F", "show_fins"), ("V", "show_whiskers"), ("D", "dynamics"), ("P", "per_pixel_lighting"),
                      ("O", "lod"), ("H", "shadows")):
        before = getattr(renderer, flag)
        assert controls.key(key)
        assert getattr(renderer, flag) is (not before), key
        controls.key(key)
        assert getattr(renderer, flag) is before
    assert not controls.key("X")
    assert controls.key("S", ctrl=False) and not renderer.show_shells  # S alone: shells, not save


def test_wind_keys(app):
    controls, renderer = app.controls, app.renderer
    right, up, back = renderer.camera.rotation()
    controls.key("RIGHT")
    strength = vw.WIND_STRENGTHS[controls.wind_level]
    np.testing.assert_allclose(renderer.wind, strength * right, atol=1e-12)
    controls.key("G")
    np.testing.assert_allclose(renderer.wind, vw.WIND_STRENGTHS[controls.wind_level] * right, atol=1e-12)
    assert vw.WIND_STRENGTHS[controls.wind_level] != strength
    controls.key("PAGE_UP")
    np.testing.assert_allclose(renderer.wind / np.linalg.norm(renderer.wind), -back, atol=1e-12)
    controls.key("PAGE_UP")  # the same key again: off
    assert not renderer.wind.any()
    controls.key("DOWN")
    controls.key("SPACE")
    assert not renderer.wind.any() and controls.wind_key is None


def test_mouse_moves_the_camera_in_view_mode(app):
    controls, camera = app.controls, app.renderer.camera
    yaw, pitch, roll, distance = camera.yaw, camera.pitch, camera.roll, camera.distance
    controls.press(10, 10, vw.LEFT_BUTTON)
    controls.drag(30, 15, 20, 5)
    assert camera.yaw == pytest.approx(yaw - 20 * vw.ROTATE_PER_PIXEL) and camera.pitch == pytest.approx(pitch + 5 * vw.ROTATE_PER_PIXEL)
    controls.release(30, 15, vw.LEFT_BUTTON)
    controls.press(10, 10, vw.LEFT_BUTTON, ctrl=True)
    controls.drag(20, 10, 10, 0)
    assert camera.roll == pytest.approx(roll + 10 * vw.ROTATE_PER_PIXEL)
    controls.press(10, 10, vw.RIGHT_BUTTON)
    controls.drag(10, 0, 0, -10)  # drag up: closer
    assert camera.distance < distance
    assert controls.edits == 0  # view mode edits nothing
    home = controls.home_camera
    assert app.renderer.camera != home
    controls.key("R")
    assert app.renderer.camera == home and app.renderer.camera is not home


def _click_vertex(app, vertex, button=vw.LEFT_BUTTON):
    vp = app.renderer.camera.view_projection(SIZE[0] / SIZE[1])
    x, y = _project(vp, app.controls.model.positions[vertex], *SIZE)
    app.controls.press(x, y, button)
    return x, y


def _front_vertex(app):
    eye = app.renderer.camera.eye_position()
    positions = app.controls.model.positions
    return int(np.argmax(np.einsum("vi,vi->v", app.controls.model.normals, eye - positions) / np.linalg.norm(eye - positions, axis=1)))


def test_edit_mode_select_length_type_comb_and_save(app, tmp_path):
    controls, renderer = app.controls, app.renderer
    vertex = _front_vertex(app)
    assert controls.key("EQUAL") is False or controls.mode == vw.VIEW  # view mode: no length edit
    assert controls.edits == 0
    controls.key("E")
    assert controls.mode == vw.EDIT
    x, y = _click_vertex(app, vertex)
    assert controls.selected == vertex and controls.selection.tolist() == [vertex]
    length = float(controls.model.length[vertex])
    controls.key("EQUAL")
    assert controls.model.length[vertex] == pytest.approx(length + vw.LENGTH_STEP * controls.fur_step)
    controls.key("NUMBER_3")
    assert controls.model.fur_type[vertex] == 3
    controls.key("NUMBER_0")
    assert controls.model.fur_type[vertex] == 0
    controls.key("NUMBER_2")
    direction = controls.model.direction[vertex].copy()
    controls.drag(x + 30, y, 30, 0)  # left drag combs towards the screen's right
    right = renderer.camera.rotation()[0]
    assert (controls.model.direction[vertex] - direction) @ right > 0.05
    controls.key("C")
    np.testing.assert_allclose(controls.model.direction[vertex], controls.model.normals[vertex], atol=1e-6)
    controls.release(x + 30, y, vw.LEFT_BUTTON)
    controls.press(x, y, vw.RIGHT_BUTTON)
    before = float(controls.model.length[vertex])
    controls.drag(x, y - 20, 0, -20)  # right drag up: longer
    assert controls.model.length[vertex] > before
    # the renderer gets the edits at the next frame
    assert controls.sync() and renderer.geometry.fur_type[vertex] == 2
    assert renderer.geometry.length[vertex] == pytest.approx(float(controls.model.length[vertex]))
    assert not controls.sync()
    assert controls.unsaved and "unsaved" in controls.status(12.0) and "12.0 fps" in controls.status(12.0)
    assert controls.key("S", ctrl=True)
    assert not controls.unsaved
    saved = load_fo(tmp_path / "saved.fo")
    np.testing.assert_array_equal(saved.length, controls.model.length)
    np.testing.assert_array_equal(saved.fur_type, controls.model.fur_type)
    controls.key("ESCAPE")
    assert controls.mode == vw.VIEW and not controls.quit
    controls.key("ESCAPE")
    assert controls.quit


def test_brush_and_type_limits(gl_ctx, model, typesets):
    app = vw.ViewerApp(gl_ctx, model, typesets[:1])  # one type set: types 2 and 3 refused
    try:
        app.renderer.camera = OrbitCamera(distance=4.0, yaw=0.3, pitch=0.2, near=0.5, far=10.0)
        app.controls.size = SIZE
        controls = app.controls
        controls.key("E")
        controls.key("NUMBER_1")  # nothing selected: nothing changes
        assert controls.edits == 0
        vertex = _front_vertex(app)
        _click_vertex(app, vertex)
        controls.key("NUMBER_2")
        assert controls.edits == 0 and "type set 2" in controls.message
        controls.key("RIGHT_BRACKET")
        controls.key("RIGHT_BRACKET")
        assert controls.brush == pytest.approx(2.0 * controls.pick_radius * vw.BRUSH_FACTOR)
        assert len(controls.selection) > 1 and vertex in controls.selection
        controls.key("NUMBER_0")
        assert (controls.model.fur_type[controls.selection] == 0).all()
        assert (controls.model.fur_type != 0).sum() == (model.fur_type != 0).sum() - (model.fur_type[controls.selection] != 0).sum()
        for _ in range(3):
            controls.key("LEFT_BRACKET")
        assert controls.brush == 0.0 and controls.selection.tolist() == [vertex]
        assert controls.save() is None  # no save path: says so, writes nothing
    finally:
        app.release()


def test_whisker_mode_adds_lengthens_and_removes(app):
    controls = app.controls
    vertex = _front_vertex(app)
    assert vertex not in controls.model.whiskers["vertex"].tolist()
    count = len(controls.model.whiskers)
    controls.key("W")
    assert controls.mode == vw.WHISKER
    x, y = _click_vertex(app, vertex)
    assert len(controls.model.whiskers) == count + 1
    at = lambda: controls.model.whiskers["length"][controls.model.whiskers["vertex"] == vertex][0]  # noqa: E731
    assert at() == pytest.approx(controls.whisker_length)
    controls.key("EQUAL")
    assert at() == pytest.approx(controls.whisker_length * (1 + vw.LENGTH_STEP))
    controls.release(x, y, vw.LEFT_BUTTON)
    controls.press(x, y, vw.RIGHT_BUTTON)
    controls.drag(x, y + 10, 0, 10)  # right drag down: shorter
    assert at() < controls.whisker_length * (1 + vw.LENGTH_STEP)
    controls.release(x, y, vw.RIGHT_BUTTON)
    controls.sync()
    assert vertex in app.renderer.whiskers.vertex.tolist()
    _click_vertex(app, vertex)
    assert len(controls.model.whiskers) == count and "whisker" in controls.status()


def test_frame_steps_and_draw_marks_the_selection(app):
    from furfit.render._gl import read_rgb

    controls, renderer = app.controls, app.renderer
    controls.key("E")
    vertex = _front_vertex(app)
    x, y = _click_vertex(app, vertex)
    app.frame(1.0 / 30.0)
    assert app.frames == 1
    fbo = renderer.framebuffer(SIZE)
    app.draw(fbo, SIZE)
    image = read_rgb(fbo)
    pixel = image[int(round(y)), int(round(x))]
    np.testing.assert_allclose(pixel, vw.SELECTION_COLOUR, atol=2 / 255)
    controls.key("E")
    app.draw(fbo, SIZE)  # view mode: no overlay
    assert np.abs(read_rgb(fbo)[int(round(y)), int(round(x))] - vw.SELECTION_COLOUR).max() > 0.1


# --- the command without a display ---------------------------------------------------------


@pytest.fixture
def view_files(model, tmp_path):
    fo = save_fo(model, tmp_path / "ball.fo")
    fts = tmp_path / "a.fts"
    fts.write_bytes(b"never read: the display is checked first")
    return fo, fts


def test_view_without_display_exits_2_in_one_line(view_files, monkeypatch, capsys):
    from furfit._cli import main

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    fo, fts = view_files
    assert main(["view", str(fo), "--types", str(fts)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "no display" in err and "furfit render" in err and "--gif" in err and str(fo) in err


def test_display_problem():
    from furfit._display import display_problem

    assert display_problem({"DISPLAY": ":0"}) is None
    if sys.platform not in ("win32", "darwin", "cygwin"):
        assert "DISPLAY" in display_problem({})
        assert "XWayland" in display_problem({"WAYLAND_DISPLAY": "wayland-0"})


def test_docs_list_every_control():
    text = (REPO / "docs" / "viewer.md").read_text(encoding="utf-8")
    for keys, mode, action in vw.CONTROLS:
        assert f"| {keys} | {mode} | {action} |" in text, keys


@pytest.mark.parametrize("extra", [["--types", "a", "b", "c", "d"], ["--save", "out.obj"], ["--screenshot", "shot.jpg"], ["--types", "missing.fts"]])
def test_view_refuses_bad_arguments_before_anything_else(view_files, monkeypatch, capsys, extra):
    from furfit._cli import main

    monkeypatch.setenv("DISPLAY", ":9731")  # would be tried only after the checks
    fo, fts = view_files
    argv = ["view", str(fo), "--types", str(fts), *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and ("--types" in err or "--save" in err or "--screenshot" in err or "no such file" in err), err

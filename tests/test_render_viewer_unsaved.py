"""The viewer's unsaved-edit count (issue 21): quitting reports the edits made since the
last save, not every edit of the session. No GL: ViewerControls edits the model alone."""

from __future__ import annotations

import types

import numpy as np

from furfit.model import FurModel, load_fo
from furfit.render import _viewer as vw
from furfit.render._gl_model import OrbitCamera

from _gl_helpers import synthetic_model


def _controls(tmp_path):
    m = synthetic_model(subdivisions=1, whiskers=False)
    model = FurModel(positions=m.positions, normals=m.normals, length=m.length, fur_type=m.fur_type, direction=m.direction,
                     mass=m.mass, tex_coords=m.tex_coords, faces=m.faces, face_tex=m.face_tex)  # fmt: skip
    renderer = types.SimpleNamespace(camera=OrbitCamera(distance=4.0), wind=np.zeros(3), set_model=lambda model: None)
    controls = vw.ViewerControls(renderer, model, save_path=tmp_path / "saved.fo")
    controls.key("E")
    controls.select(int(np.argmax(model.positions[:, 2])))
    return controls


def test_two_edits_a_save_and_one_edit_leave_one_unsaved(tmp_path):
    controls = _controls(tmp_path)
    controls.key("EQUAL")
    controls.key("EQUAL")
    assert (controls.edits, controls.unsaved_edits) == (2, 2)
    assert controls.unsaved_message().startswith("2 edits were not saved")
    assert controls.key("S", ctrl=True) and (tmp_path / "saved.fo").is_file()
    assert controls.unsaved_edits == 0 and not controls.unsaved
    controls.key("MINUS")
    assert (controls.edits, controls.unsaved_edits) == (3, 1) and controls.unsaved
    assert controls.unsaved_message() == "1 edit was not saved (Ctrl+S saves)"
    # the file holds the state of the save: two steps longer, not the third edit
    vertex = controls.selected
    saved = load_fo(tmp_path / "saved.fo")
    assert saved.length[vertex] > controls.model.length[vertex]


def test_a_failed_save_keeps_the_count(tmp_path):
    controls = _controls(tmp_path)
    controls.save_path = tmp_path / "missing-folder" / "saved.fo"
    controls.key("EQUAL")
    controls.key("S", ctrl=True)
    assert controls.unsaved_edits == 1 and controls.unsaved

"""The interactive window of ``furfit view`` (thesis ch. 5.4, FurGLe's three interfaces):
view mode (5.4.1), edit mode (5.4.2) and whisker mode (5.4.3), on top of
:class:`~furfit.render._gl_model.ModelRenderer`.

The module has three layers, so that everything but the window itself runs without a
display (and is tested so):

* pure functions on numpy arrays and :class:`~furfit.model.FurModel`: the pick ray of
  eq. 5.2 (:func:`pick_ray`), the ray–sphere test of eq. 5.3 over all vertices at once
  (:func:`ray_sphere_discriminant`, :func:`pick_vertex`), and the edits (:func:`brush_vertices`,
  :func:`change_length`, :func:`comb`, :func:`reset_comb`, :func:`set_fur_type`,
  :func:`toggle_whisker`, :func:`change_whisker_length`), each returning a new model;
* :class:`ViewerControls`, the key and mouse dispatch of :data:`CONTROLS` acting on a
  renderer and a model, with keys named as moderngl-window's ``Keys`` attributes name them
  (``"B"``, ``"LEFT"``, ``"NUMBER_1"``, ...), and :class:`MarkerOverlay` (the selection and
  the force lines drawn over the frame, as FurGLe's edit mode showed them);
* :func:`run_viewer`, which checks for a display, opens a moderngl-window (pyglet) window
  and runs the frame loop. moderngl-window and pyglet are imported there only: pyglet
  connects to the X server on import.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from .._display import display_problem, leave_headless_context
from .._errors import FurfitError, InvalidInput, NoGLContext

VIEW, EDIT, WHISKER = "view", "edit", "whisker"
#: Mouse buttons as moderngl-window numbers them.
LEFT_BUTTON, RIGHT_BUTTON, MIDDLE_BUTTON = 1, 2, 3

#: Wind strengths cycled by G (world force units; the listing's gravity is 0.45–0.7, eq. 3.7).
WIND_STRENGTHS = (0.25, 0.5, 1.0, 2.0)
#: Camera: radians per dragged pixel (rotate, spin) and zoom factor exp(k·pixels).
ROTATE_PER_PIXEL = 0.01
ZOOM_PER_PIXEL = 0.005
ZOOM_PER_SCROLL = 0.1
#: Combing: world push per dragged pixel, and per I/J/K/L press (a unit push tilts ~45°).
COMB_PER_PIXEL = 0.01
COMB_PER_KEY = 0.2
#: Hair is kept at least this cosine above the skin's tangent plane when combed (~3°):
#: a hair combed into the skin would put the shells inside the mesh.
MIN_COMB_COSINE = 0.05
#: +/- change the fur length by this fraction of the model's typical length (the median
#: non-zero length); a right-drag by 1 % of it per pixel. Whiskers likewise, of the
#: default whisker length, which is WHISKER_LENGTH_FACTOR typical fur lengths (the demo
#: creature's 0.35 whiskers over 0.06 fur).
LENGTH_STEP = 0.1
LENGTH_PER_PIXEL = 0.01
WHISKER_LENGTH_FACTOR = 6.0
#: [ and ] scale the brush radius by this factor; below 2 pick radii it is 0 (one vertex).
BRUSH_FACTOR = 1.5
#: The window title (frames per second readout) is refreshed this often, seconds.
TITLE_INTERVAL = 0.5
MESSAGE_SECONDS = 3.0

#: The controls: (keys or mouse, modes, action). Dispatch in :class:`ViewerControls`;
#: ``docs/viewer.md`` and ``furfit view --help`` show this table.
CONTROLS = (
    ("left drag", "view", "rotate (yaw, pitch)"),
    ("Ctrl + left drag", "view", "spin about the view axis"),
    ("right drag", "view", "zoom (drag up: closer)"),
    ("middle drag", "all", "rotate (also in edit and whisker mode)"),
    ("scroll", "all", "zoom (up: closer)"),
    ("B / S / F / V", "all", "toggle base (skin), shells, fins, whiskers"),
    ("D", "all", "toggle dynamics (off: the wind alone bends the fur)"),
    ("P", "all", "toggle per-pixel lighting from the normal maps (off: lit per vertex, as the thesis's listing)"),
    ("O / H", "all", "toggle level of detail (off: every layer), the key light's shadow map"),
    ("A", "all", "a skinned model's next animation (after the last: none, the bind pose)"),
    ("arrows", "all", "wind towards the screen's left/right/top/bottom (again: off)"),
    ("Page Up / Page Down", "all", "wind away from / towards the viewer (again: off)"),
    ("G", "all", f"cycle wind strength {', '.join(f'{s:g}' for s in WIND_STRENGTHS)}"),
    ("Space", "all", "no wind"),
    ("R", "all", "reset the camera"),
    ("E", "all", "edit mode on/off"),
    ("W", "all", "whisker mode on/off"),
    ("left click", "edit", "select the vertex under the cursor (eqs. 5.2, 5.3)"),
    ("left drag", "edit", "comb the selection along the drag"),
    ("I / J / K / L", "edit", "comb the selection up / left / down / right on screen"),
    ("C", "edit", "comb the selection back along the normal"),
    ("right drag", "edit", "fur length of the selection (drag up: longer)"),
    ("+ / -", "edit", "fur length of the selection up / down one step"),
    ("0 / 1 / 2 / 3", "edit", "fur type of the selection: bald, type set 1, 2, 3"),
    ("[ / ]", "edit", "brush radius smaller / larger (0: the vertex alone)"),
    ("left click", "whisker", "add a whisker at the vertex, or remove its whisker"),
    ("right drag, + / -", "whisker", "length of the selected vertex's whisker"),
    ("Ctrl + S", "all", "save the model (atomically) to --save or the input .fo"),
    ("Esc", "all", "leave edit/whisker mode; in view mode quit (Q quits too)"),
)


# --- picking (ch. 5.4.2) ---------------------------------------------------------------


def pick_ray(view_projection, x: float, y: float, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """The ray through window pixel (x, y) (origin at the top left, as windows report it),
    eq. 5.2: nearPos + i (farPos − nearPos).

    ``view_projection (4, 4)`` row-major (``OrbitCamera.view_projection``), perspective
    or orthographic. Returns ``origin`` = nearPos (3,) and ``direction`` = farPos − nearPos
    (3,), world units, so that i ∈ [0, 1] spans the view volume. The y flip is the one the
    thesis makes before ``gluUnProject`` (GL's window y runs upwards).
    """
    if not (width >= 1 and height >= 1):
        raise InvalidInput(f"window size must be at least 1x1 pixels, got {width}x{height}")
    inverse = np.linalg.inv(np.asarray(view_projection, dtype=np.float64))
    ndc_x = 2.0 * (x + 0.5) / width - 1.0
    ndc_y = 1.0 - 2.0 * (y + 0.5) / height
    ends = inverse @ np.array([[ndc_x, ndc_y, -1.0, 1.0], [ndc_x, ndc_y, 1.0, 1.0]]).T
    near, far = (ends[:3] / ends[3]).T
    return near, far - near


def ray_sphere_discriminant(origin, direction, centres, radius) -> np.ndarray:
    """Eq. 5.3's b² − 4ac for the ray ``origin + i·direction`` and spheres of ``radius``
    around each of ``centres (V, 3)``: a = |dir|², b = 2 dir·(o − c), c = |o − c|² − r².
    The ray's line meets sphere v where the result is ≥ 0. Returns (V,) float64."""
    o = np.asarray(origin, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    oc = o - np.asarray(centres, dtype=np.float64)
    a = d @ d
    b = 2.0 * (oc @ d)
    c = np.einsum("vi,vi->v", oc, oc) - float(radius) ** 2
    return b * b - 4.0 * a * c


def pick_vertex(positions, origin, direction, radius: float) -> int:
    """The vertex a click picks, or −1: each vertex has a selection sphere of ``radius``
    (world units) and the ray of :func:`pick_ray` is tested against all at once (eq. 5.3).

    Only spheres that meet the ray between the near (i = 0) and far (i = 1) planes count.
    The thesis (fig. 5.13) takes the hit nearest to nearPos; furfit takes, among the hits
    within one sphere diameter of that nearest depth, the one closest to the ray, so that a
    click picks the vertex under the cursor rather than a neighbour whose sphere bulges
    nearer to the eye, and never one on the far side of the surface.
    """
    positions = np.asarray(positions, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    a = float(d @ d)
    if not (a > 0.0 and radius > 0.0) or len(positions) == 0:
        raise InvalidInput("pick_vertex needs a non-zero ray direction, a radius > 0 and vertices")
    disc = ray_sphere_discriminant(origin, d, positions, radius)
    oc = np.asarray(origin, dtype=np.float64) - positions
    b = 2.0 * (oc @ d)
    root = np.sqrt(np.maximum(disc, 0.0))
    hit = (disc >= 0.0) & ((-b + root) / (2.0 * a) >= 0.0) & ((-b - root) / (2.0 * a) <= 1.0)
    if not hit.any():
        return -1
    depth = np.linalg.norm(oc, axis=1)  # the listing's vertexDist
    front = hit & (depth <= depth[hit].min() + 2.0 * radius)
    # squared distance from the ray's line: |o − c|² − (d·(o − c))²/|d|²
    off_ray = np.einsum("vi,vi->v", oc, oc) - (b * b) / (4.0 * a)
    return int(np.flatnonzero(front)[np.argmin(off_ray[front])])


def typical_edge_length(model) -> float:
    """The median edge length of ``model`` (world units): the default pick radius, so that
    every point of the surface lies within a pick sphere."""
    edges = np.asarray(model.edges)[:, :2]
    positions = np.asarray(model.positions, dtype=np.float64)
    if len(edges) == 0:
        return 1e-3
    return float(np.median(np.linalg.norm(positions[edges[:, 0]] - positions[edges[:, 1]], axis=1))) or 1e-3


def typical_fur_length(model) -> float:
    """The median non-zero fur length (world units), or 2 % of the model's size when the
    model is bald: the step of the length edits."""
    length = np.asarray(model.length)
    furry = length[length > 0]
    if len(furry):
        return float(np.median(furry))
    extent = np.ptp(np.asarray(model.positions, dtype=np.float64), axis=0).max()
    return 0.02 * float(extent) or 1e-3


# --- edits (ch. 5.4.2, 5.4.3): each returns a new FurModel -------------------------------


def brush_vertices(positions, vertex: int, radius: float) -> np.ndarray:
    """Indices (sorted) of the vertices within ``radius`` (world units) of vertex
    ``vertex``, which is always one of them; radius 0 is the vertex alone."""
    positions = np.asarray(positions, dtype=np.float64)
    if not 0 <= vertex < len(positions):
        raise InvalidInput(f"vertex must be in [0, {len(positions)}), got {vertex}")
    if radius <= 0.0:
        return np.array([vertex])
    near = np.flatnonzero(np.linalg.norm(positions - positions[vertex], axis=1) <= radius)
    return np.union1d(near, [vertex])


def _vertices(model, vertices) -> np.ndarray:
    index = np.asarray(vertices, dtype=np.int64).reshape(-1)
    if index.size and (index.min() < 0 or index.max() >= model.vertex_count):
        raise InvalidInput(f"vertices must be in [0, {model.vertex_count})")
    return index


def change_length(model, vertices, delta: float):
    """``model`` with the fur length of ``vertices`` changed by ``delta`` world units
    (clipped at 0)."""
    index = _vertices(model, vertices)
    length = np.array(model.length, dtype=np.float32)
    length[index] = np.maximum(length[index] + np.float32(delta), 0.0)
    return model.replace(length=length)


def _keep_above_skin(direction: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Unit directions at least :data:`MIN_COMB_COSINE` above the tangent plane of the
    unit ``normal`` (rows); those below are tilted up in their own azimuth."""
    direction = direction / np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
    cosine = np.einsum("vi,vi->v", direction, normal)
    tangent = direction - cosine[:, None] * normal
    size = np.linalg.norm(tangent, axis=1, keepdims=True)
    low = (cosine < MIN_COMB_COSINE)[:, None]
    flat = np.sqrt(1.0 - MIN_COMB_COSINE**2) * tangent / np.maximum(size, 1e-12) + MIN_COMB_COSINE * normal
    raised = np.where(size > 1e-9, flat, normal)  # straight into the skin: back to the normal
    return np.where(low, raised, direction)


def comb(model, vertices, push):
    """``model`` with the hair of ``vertices`` combed: direction ← unit(direction + push),
    ``push`` (3,) a world vector (a unit push turns a hair ~45°), kept above the skin."""
    index = _vertices(model, vertices)
    push = np.asarray(push, dtype=np.float64)
    if push.shape != (3,) or not np.isfinite(push).all():
        raise InvalidInput(f"push must be a finite 3-vector, got {push!r}")
    direction = np.array(model.direction, dtype=np.float64)
    normal = np.asarray(model.normals, dtype=np.float64)[index]
    direction[index] = _keep_above_skin(direction[index] + push, normal)
    return model.replace(direction=direction.astype(np.float32))


def reset_comb(model, vertices):
    """``model`` with the hair of ``vertices`` along the vertex normal again."""
    index = _vertices(model, vertices)
    direction = np.array(model.direction, dtype=np.float32)
    direction[index] = model.normals[index]
    return model.replace(direction=direction)


def set_fur_type(model, vertices, fur_type: int):
    """``model`` with ``vertices`` of fur type ``fur_type`` (0 bald, 1–3 the type sets)."""
    if fur_type not in (0, 1, 2, 3):
        raise InvalidInput(f"fur_type must be 0 (bald), 1, 2 or 3, got {fur_type!r}")
    index = _vertices(model, vertices)
    types = np.array(model.fur_type, dtype=np.int8)
    types[index] = fur_type
    return model.replace(fur_type=types)


def toggle_whisker(model, vertex: int, length: float):
    """As FurGLe's whisker mode: remove the whisker at ``vertex`` if there is one, else add
    one of ``length`` world units (it grows along the vertex's hair direction). Returns
    (new model, True if a whisker was added)."""
    _vertices(model, [vertex])
    whiskers = np.asarray(model.whiskers)
    at = whiskers["vertex"] == vertex
    if at.any():
        return model.replace(whiskers=whiskers[~at]), False
    added = np.zeros(1, whiskers.dtype)
    added["vertex"], added["length"] = vertex, max(float(length), 0.0)
    return model.replace(whiskers=np.concatenate([whiskers, added])), True


def change_whisker_length(model, vertex: int, delta: float):
    """``model`` with the whisker at ``vertex`` ``delta`` longer (clipped at 0); unchanged
    when the vertex has none."""
    whiskers = np.array(model.whiskers)
    at = whiskers["vertex"] == vertex
    if not at.any():
        return model
    whiskers["length"][at] = np.maximum(whiskers["length"][at] + np.float32(delta), 0.0)
    return model.replace(whiskers=whiskers)


def screen_push(camera, dx: float, dy: float, scale: float) -> np.ndarray:
    """The world vector of a drag by (dx, dy) window pixels (y down), times ``scale``:
    along the camera's right and up axes."""
    rotation = camera.rotation()
    return scale * (dx * rotation[0] - dy * rotation[1])


# --- controls ----------------------------------------------------------------------------

#: Arrow and page keys: the wind direction as (right, up, back) weights of the camera axes.
_WIND_KEYS = {
    "LEFT": (-1.0, 0.0, 0.0),
    "RIGHT": (1.0, 0.0, 0.0),
    "UP": (0.0, 1.0, 0.0),
    "DOWN": (0.0, -1.0, 0.0),
    "PAGE_UP": (0.0, 0.0, -1.0),
    "PAGE_DOWN": (0.0, 0.0, 1.0),
}
_TOGGLES = {"B": "show_skin", "S": "show_shells", "F": "show_fins", "V": "show_whiskers", "D": "dynamics", "P": "per_pixel_lighting", "O": "lod", "H": "shadows"}
_COMB_KEYS = {"I": (0.0, -1.0), "J": (-1.0, 0.0), "K": (0.0, 1.0), "L": (1.0, 0.0)}  # screen (dx, dy)
_TYPE_KEYS = {f"{prefix}_{k}": k for prefix in ("NUMBER", "NUMPAD") for k in range(4)}


def next_animation(renderer) -> str:
    """Play the renderer's model's next clip (none after the last); what it now plays."""
    rig = getattr(renderer.geometry, "rig", None)
    if rig is None or not rig.animations:
        return "no animations (the model has no skeleton)"
    names = [animation.name for animation in rig.animations]
    current = None if renderer.animation is None else names.index(renderer.animation.name)
    following = names[0] if current is None else (names[current + 1] if current + 1 < len(names) else None)
    renderer.set_animation(following)
    return f"animation {following or 'none (bind pose)'}"


def drawn_positions(renderer, fallback) -> np.ndarray:
    """The model vertices where this frame draws them: posed while an animation plays
    (so picking and the overlay follow the motion), else ``fallback.positions``."""
    pose = getattr(renderer, "pose", None)
    return (fallback if pose is None else pose).positions


def key_names(keys) -> dict:
    """A backend's ``Keys`` class (moderngl-window) as {key code: name}."""
    names = {}
    for name in dir(keys):
        if name.isupper() and not name.startswith("ACTION"):
            value = getattr(keys, name)
            if value != "undefined":
                names.setdefault(value, name)
    return names


class ViewerControls:
    """The viewer's state and its key and mouse dispatch (:data:`CONTROLS`), without a
    window: ``renderer`` is a :class:`~furfit.render._gl_model.ModelRenderer` (or anything
    with its ``camera``, ``wind``, ``show_*``/``dynamics`` flags and ``set_model``),
    ``model`` the :class:`~furfit.model.FurModel` it draws, ``save_path`` where Ctrl+S
    writes it, ``type_count`` how many type sets the renderer has (fur types above it
    cannot be set). Mouse coordinates are window pixels, origin top left.

    Edits replace ``model`` and are handed to the renderer once per frame by :meth:`sync`
    (a drag sends many events per frame; ``set_model`` rebuilds the GL buffers).
    """

    def __init__(self, renderer, model, *, save_path: Path | None = None, type_count: int | None = None,
                 pick_radius: float | None = None):  # fmt: skip
        self.renderer = renderer
        self.model = model
        self.save_path = None if save_path is None else Path(save_path)
        self.type_count = 3 if type_count is None else int(type_count)
        self.pick_radius = float(pick_radius) if pick_radius else typical_edge_length(model)
        self.fur_step = typical_fur_length(model)
        self.whisker_length = WHISKER_LENGTH_FACTOR * self.fur_step
        self.home_camera = dataclasses.replace(renderer.camera)
        self.mode = VIEW
        self.selected = -1
        self.selection = np.zeros(0, np.int64)
        self.brush = 0.0
        self.wind_key: str | None = None
        self.wind_direction = np.zeros(3)
        self.wind_level = 1
        self.edits = 0
        self.unsaved = False
        self.unsaved_edits = 0  # since the last save: what quitting would lose
        self.saved_to: list[str] = []
        self.quit = False
        self.message = ""
        self._message_until = 0.0
        self._dirty = False
        self._button: int | None = None
        self._ctrl = False
        self.size = (1, 1)

    # --- state changes --------------------------------------------------------------
    def say(self, text: str) -> None:
        """Show ``text`` in the title for a few seconds."""
        self.message = text
        self._message_until = time.monotonic() + MESSAGE_SECONDS

    def _edit(self, model) -> None:
        if model is not self.model:
            self.model = model
            self.edits += 1
            self.unsaved_edits += 1
            self.unsaved = True
            self._dirty = True

    def sync(self) -> bool:
        """Hand an edited model to the renderer (once per frame); True if it did."""
        if not self._dirty:
            return False
        self.renderer.set_model(self.model)
        self._dirty = False
        return True

    def select(self, vertex: int) -> None:
        self.selected = int(vertex)
        brush = self.brush if self.mode == EDIT else 0.0  # a whisker grows from one vertex
        self.selection = brush_vertices(self.model.positions, vertex, brush) if vertex >= 0 else np.zeros(0, np.int64)

    def _set_wind(self) -> None:
        self.renderer.wind = self.wind_direction * WIND_STRENGTHS[self.wind_level]

    def save(self) -> Path | None:
        """Write the model to ``save_path`` atomically (``save_fo``); the error, if any,
        goes to the title and stderr, the window stays open."""
        from ..model import save_fo

        if self.save_path is None:
            self.say("nowhere to save: give --save PATH")
            return None
        try:
            path = save_fo(self.model, self.save_path)
        except FurfitError as error:
            self.say(f"save failed: {error}")
            print(f"furfit view: save failed: {error}", file=sys.stderr)
            return None
        self.unsaved, self.unsaved_edits = False, 0
        self.saved_to.append(str(path))
        self.say(f"saved {path}")
        print(f"furfit view: saved {path}", file=sys.stderr)
        return path

    def unsaved_message(self) -> str:
        """What quitting now loses: the edits since the last save (not all edits)."""
        count = self.unsaved_edits
        return f"{count} edit{'' if count == 1 else 's'} {'was' if count == 1 else 'were'} not saved (Ctrl+S saves)"

    # --- keys -----------------------------------------------------------------------
    def key(self, name: str, *, ctrl: bool = False, shift: bool = False) -> bool:
        """Dispatch a key press named as moderngl-window's ``Keys`` names it; True if the
        key did something."""
        renderer = self.renderer
        if ctrl:
            if name == "S":
                self.save()
                return True
            return False
        if name in _TOGGLES:
            setattr(renderer, _TOGGLES[name], not getattr(renderer, _TOGGLES[name]))
            self.say(f"{_TOGGLES[name].replace('show_', '').replace('_', ' ')} {'on' if getattr(renderer, _TOGGLES[name]) else 'off'}")
            return True
        if name in _WIND_KEYS:
            if self.wind_key == name:
                self.wind_key, self.wind_direction = None, np.zeros(3)
            else:
                self.wind_key = name
                self.wind_direction = np.asarray(_WIND_KEYS[name]) @ renderer.camera.rotation()
            self._set_wind()
            return True
        if name == "SPACE":
            self.wind_key, self.wind_direction = None, np.zeros(3)
            self._set_wind()
            return True
        if name == "G":
            self.wind_level = (self.wind_level + 1) % len(WIND_STRENGTHS)
            self._set_wind()
            self.say(f"wind strength {WIND_STRENGTHS[self.wind_level]:g}")
            return True
        if name == "R":
            renderer.camera = dataclasses.replace(self.home_camera)
            return True
        if name == "A":
            self.say(next_animation(renderer))
            return True
        if name in ("E", "W"):
            mode = EDIT if name == "E" else WHISKER
            self.mode = VIEW if self.mode == mode else mode
            return True
        if name in ("ESCAPE", "Q"):
            if name == "ESCAPE" and self.mode != VIEW:
                self.mode = VIEW
            else:
                self.quit = True
            return True
        if self.mode == EDIT:
            return self._edit_key(name)
        if self.mode == WHISKER and name in ("EQUAL", "MINUS") and self.selected >= 0:
            step = LENGTH_STEP * self.whisker_length * (1.0 if name == "EQUAL" else -1.0)
            self._edit(change_whisker_length(self.model, self.selected, step))
            return True
        return False

    def _edit_key(self, name: str) -> bool:
        if name in ("LEFT_BRACKET", "RIGHT_BRACKET"):
            if name == "RIGHT_BRACKET":
                self.brush = max(self.brush * BRUSH_FACTOR, 2.0 * self.pick_radius)
            else:
                self.brush = self.brush / BRUSH_FACTOR if self.brush / BRUSH_FACTOR >= 2.0 * self.pick_radius else 0.0
            if self.selected >= 0:
                self.select(self.selected)
            self.say(f"brush radius {self.brush:.3g}")
            return True
        if self.selected < 0:
            if name in _TYPE_KEYS or name in _COMB_KEYS or name in ("EQUAL", "MINUS", "C"):
                self.say("select a vertex first (left click)")
                return True
            return False
        if name in ("EQUAL", "MINUS"):
            self._edit(change_length(self.model, self.selection, LENGTH_STEP * self.fur_step * (1.0 if name == "EQUAL" else -1.0)))
            return True
        if name in _TYPE_KEYS:
            fur_type = _TYPE_KEYS[name]
            if fur_type > self.type_count:
                self.say(f"fur type {fur_type} needs a type set {fur_type} (--types gives {self.type_count})")
            else:
                self._edit(set_fur_type(self.model, self.selection, fur_type))
            return True
        if name in _COMB_KEYS:
            dx, dy = _COMB_KEYS[name]
            self._edit(comb(self.model, self.selection, screen_push(self.renderer.camera, dx, dy, COMB_PER_KEY)))
            return True
        if name == "C":
            self._edit(reset_comb(self.model, self.selection))
            return True
        return False

    # --- mouse ----------------------------------------------------------------------
    def pick(self, x: float, y: float) -> int:
        """The vertex under window pixel (x, y) (eqs. 5.2, 5.3), or −1."""
        width, height = self.size
        origin, direction = pick_ray(self.renderer.camera.view_projection(width / max(height, 1)), x, y, width, height)
        return pick_vertex(drawn_positions(self.renderer, self.model), origin, direction, self.pick_radius)

    def press(self, x: float, y: float, button: int, *, ctrl: bool = False) -> None:
        self._button, self._ctrl = button, ctrl
        if button != LEFT_BUTTON or self.mode == VIEW:
            return
        vertex = self.pick(x, y)
        self.select(vertex)
        if vertex < 0:
            self.say("no vertex there")
        elif self.mode == WHISKER:
            model, added = toggle_whisker(self.model, vertex, self.whisker_length)
            self._edit(model)
            self.say(f"whisker {'added at' if added else 'removed from'} vertex {vertex}")

    def release(self, x: float, y: float, button: int) -> None:
        if button == self._button:
            self._button = None

    def drag(self, x: float, y: float, dx: float, dy: float) -> None:
        """A mouse move with a button held (dy > 0: downwards)."""
        camera, button = self.renderer.camera, self._button
        if button == MIDDLE_BUTTON or (button == LEFT_BUTTON and self.mode == VIEW and not self._ctrl):
            camera.rotate(-ROTATE_PER_PIXEL * dx, ROTATE_PER_PIXEL * dy)
        elif button == LEFT_BUTTON and self.mode == VIEW:
            camera.spin(ROTATE_PER_PIXEL * dx)
        elif button == RIGHT_BUTTON and self.mode == VIEW:
            camera.zoom(math.exp(ZOOM_PER_PIXEL * dy))
        elif self.selected < 0:
            return
        elif button == LEFT_BUTTON and self.mode == EDIT:
            self._edit(comb(self.model, self.selection, screen_push(camera, dx, dy, COMB_PER_PIXEL)))
        elif button == RIGHT_BUTTON and self.mode == EDIT:
            self._edit(change_length(self.model, self.selection, -dy * LENGTH_PER_PIXEL * self.fur_step))
        elif button == RIGHT_BUTTON and self.mode == WHISKER:
            self._edit(change_whisker_length(self.model, self.selected, -dy * LENGTH_PER_PIXEL * self.whisker_length))

    def scroll(self, dy: float) -> None:
        self.renderer.camera.zoom(math.exp(-ZOOM_PER_SCROLL * dy))

    # --- readout --------------------------------------------------------------------
    def status(self, fps: float | None = None) -> str:
        """The window title: frames per second, mode, selection, wind, message."""
        parts = [] if fps is None else [f"{fps:.1f} fps"]
        parts.append(f"{self.mode} mode")
        if self.mode != VIEW and self.selected >= 0:
            v = self.selected
            text = f"vertex {v}: type {int(self.model.fur_type[v])}, length {float(self.model.length[v]):.3g}"
            if self.mode == WHISKER:
                at = self.model.whiskers["vertex"] == v
                text += f", whisker {float(self.model.whiskers['length'][at][0]):.3g}" if at.any() else ", no whisker"
            if self.brush > 0:
                text += f" (+{len(self.selection) - 1} in brush {self.brush:.3g})"
            parts.append(text)
        if self.wind_key is not None:
            parts.append(f"wind {self.wind_key.lower().replace('_', ' ')} {WIND_STRENGTHS[self.wind_level]:g}")
        if self.unsaved:
            parts.append("unsaved (Ctrl+S)")
        if self.message and time.monotonic() < self._message_until:
            parts.append(self.message)
        return " | ".join(parts)


# --- overlay -----------------------------------------------------------------------------

_MARKER_VERTEX = """
#version 330
uniform mat4 view_projection;
in vec3 in_position;
void main() { gl_Position = view_projection * vec4(in_position, 1.0); }
"""
_MARKER_FRAGMENT = """
#version 330
uniform vec3 colour;
out vec4 frag_colour;
void main() { frag_colour = vec4(colour, 1.0); }
"""
SELECTION_COLOUR = (0.1, 0.9, 0.2)
FORCE_COLOUR = (0.9, 0.15, 0.1)
SELECTION_POINT_SIZE = 7.0


class MarkerOverlay:
    """Points and lines of one colour drawn over a frame: the edit modes' selection (always
    visible) and force lines (depth-tested against the skin), as FurGLe's edit mode drew
    the per-vertex forces (ch. 5.3)."""

    def __init__(self, ctx):
        from ._gl import make_current

        self.ctx = ctx
        make_current(ctx)
        self.program = ctx.program(vertex_shader=_MARKER_VERTEX, fragment_shader=_MARKER_FRAGMENT)
        self._buffer = None
        self._vao = None

    def draw(self, points: np.ndarray, view_projection, colour, *, lines: bool = False, depth: bool = False) -> None:
        """Draw ``points (N, 3)`` world positions (pairs of line ends with ``lines``) into
        the bound framebuffer."""
        import moderngl

        from ._gl import make_current, set_uniform

        data = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
        if len(data) == 0:
            return
        make_current(self.ctx)
        if self._buffer is None or self._buffer.size < data.nbytes:
            self._release_buffer()
            self._buffer = self.ctx.buffer(reserve=max(data.nbytes, 1024), dynamic=True)
            self._vao = self.ctx.vertex_array(self.program, [(self._buffer, "3f", "in_position")])
        self._buffer.write(data.tobytes())
        set_uniform(self.program, "view_projection", view_projection)
        set_uniform(self.program, "colour", colour)
        ctx = self.ctx
        ctx.disable(moderngl.BLEND)
        if depth:
            ctx.enable(moderngl.DEPTH_TEST)
        else:
            ctx.disable(moderngl.DEPTH_TEST)
        ctx.point_size = SELECTION_POINT_SIZE
        self._vao.render(moderngl.LINES if lines else moderngl.POINTS, vertices=len(data))
        ctx.enable(moderngl.DEPTH_TEST)

    def _release_buffer(self) -> None:
        for thing in (self._vao, self._buffer):
            if thing is not None:
                thing.release()
        self._vao = self._buffer = None

    def release(self) -> None:
        from ._gl import make_current

        make_current(self.ctx)
        self._release_buffer()
        self.program.release()


class _Target:
    """A framebuffer seen at ``size``: the window's default framebuffer keeps the size it
    had when the context was made, so after a resize the renderer is told the window's."""

    def __init__(self, fbo, size: tuple[int, int]):
        self.fbo, self.size = fbo, tuple(size)

    def use(self) -> None:
        self.fbo.use()

    def clear(self, *args, **kwargs) -> None:
        self.fbo.clear(*args, **kwargs)


class ViewerApp:
    """The window's content: a :class:`ModelRenderer`, its :class:`ViewerControls` and the
    :class:`MarkerOverlay`, drawn into any framebuffer (the window's, or an offscreen one in
    tests). ``frame(dt)`` once per frame, then ``draw(fbo, size)``."""

    def __init__(self, ctx, model, typesets: Sequence, *, save_path: Path | None = None, wind=None, gust=None, pick_radius: float | None = None,
                 renderer_options: dict | None = None):  # fmt: skip
        from ._gl_model import ModelRenderer

        self.renderer = ModelRenderer(ctx, model, typesets, **(renderer_options or {}))
        self.renderer.gust = gust
        self.controls = ViewerControls(self.renderer, model, save_path=save_path, type_count=len(self.renderer.textures), pick_radius=pick_radius)
        if wind is not None:
            self.renderer.wind = np.asarray(wind, dtype=np.float64)
        self.overlay = MarkerOverlay(ctx)
        self.frames = 0
        self._clock = time.perf_counter()
        self._counted = 0
        self.fps: float | None = None

    def frame(self, dt: float) -> bool:
        """Apply pending edits and step the dynamics by ``dt`` seconds; True when the
        frames-per-second readout was refreshed."""
        self.controls.sync()
        self.renderer.step(dt)
        self.frames += 1
        self._counted += 1
        now = time.perf_counter()
        if now - self._clock >= TITLE_INTERVAL:
            self.fps = self._counted / (now - self._clock)
            self._clock, self._counted = now, 0
            return True
        return False

    def draw(self, fbo, size: tuple[int, int]) -> None:
        renderer, controls = self.renderer, self.controls
        controls.size = tuple(size)
        renderer.render(_Target(fbo, size))
        if controls.mode == VIEW:
            return
        view_projection = renderer.camera.view_projection(size[0] / max(size[1], 1))
        positions = drawn_positions(renderer, renderer.geometry)
        furry = np.flatnonzero(renderer.geometry.fur_type > 0)
        if len(furry):
            ends = positions[furry] + 2.0 * controls.fur_step * np.asarray(renderer.forces, np.float32)[furry]
            self.overlay.draw(np.stack([positions[furry], ends], axis=1), view_projection, FORCE_COLOUR, lines=True, depth=True)
        if len(controls.selection):
            self.overlay.draw(positions[controls.selection], view_projection, SELECTION_COLOUR)

    def title(self, name: str) -> str:
        return f"furfit view {name} | {self.controls.status(self.fps)}"

    def release(self) -> None:
        self.overlay.release()
        self.renderer.release()


# --- the window --------------------------------------------------------------------------


def open_window(*, title: str, size: tuple[int, int], vsync: bool, hint: str | None = None, visible: bool = True, samples: int = 0):
    """A moderngl-window (pyglet) window with a GL 3.3 context, or :class:`NoGLContext`
    saying why not and, as its hint, what to run instead."""
    problem = display_problem()
    if problem is not None:
        raise NoGLContext(problem, hint=hint)
    leave_headless_context()  # a current EGL context hides the window's from ModernGL
    try:
        import moderngl_window
        from moderngl_window.context.pyglet import Window

        window = Window(title=title, size=size, resizable=True, vsync=vsync, gl_version=(3, 3), aspect_ratio=None, samples=samples, cursor=True,
                        visible=visible)  # fmt: skip
        moderngl_window.activate_context(window=window)
    except Exception as error:  # pyglet's NoSuchDisplayException, context errors, ...
        reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        if type(error).__name__ == "NoSuchDisplayException":  # pyglet says 'Cannot connect to "None"'
            reason = "no X server answers there"
        raise NoGLContext(f"cannot open a window on display {os.environ.get('DISPLAY', '')!r}: {reason}", hint=hint) from None
    window.exit_key = None  # Esc leaves edit mode first (ViewerControls)
    return window


#: pyglet keys that moderngl-window 3.1's pyglet ``Keys`` leaves out or maps elsewhere (its
#: LEFT_BRACKET and RIGHT_BRACKET are pyglet's BRACELEFT/BRACERIGHT, { and }): the name
#: :class:`ViewerControls` expects for each.
_PYGLET_KEYS = {"BRACKETLEFT": "LEFT_BRACKET", "BRACKETRIGHT": "RIGHT_BRACKET", "PLUS": "EQUAL", "NUM_ADD": "EQUAL", "NUM_SUBTRACT": "MINUS"}


def _connect(window, app: ViewerApp) -> None:
    """Route the window's events to ``app.controls``."""
    names = key_names(window.keys)
    if window.name == "pyglet":
        from pyglet.window import key as pyglet_key

        names.update({getattr(pyglet_key, raw): name for raw, name in _PYGLET_KEYS.items()})
    controls = app.controls
    press = window.keys.ACTION_PRESS

    def on_key(key, action, modifiers):
        if action == press and key in names:
            controls.key(names[key], ctrl=bool(modifiers.ctrl), shift=bool(modifiers.shift))

    window.key_event_func = on_key
    window.mouse_press_event_func = lambda x, y, button: controls.press(x, y, button, ctrl=bool(window.modifiers.ctrl))
    window.mouse_release_event_func = controls.release
    window.mouse_drag_event_func = controls.drag
    window.mouse_scroll_event_func = lambda dx, dy: controls.scroll(dy)


def run_viewer(model, typesets: Sequence, *, name: str = "", save_path: Path | None = None, size=(1024, 768),
               vsync: bool = False, wind=None, gust=None, frames: int | None = None, screenshot: Path | None = None,
               hint: str | None = None, renderer_options: dict | None = None, configure=None) -> dict:  # fmt: skip
    """Open the window and run until it is closed (or for ``frames`` frames); returns a
    summary. ``gust``: seconds -> (3,) wind added to the steady one (``gust_wind``).
    ``screenshot``: write the last frame's window content as PNG. Raises
    :class:`NoGLContext` (with ``hint``) when no window can be opened. ``renderer_options``:
    ``ModelRenderer`` keywords (``lod``, ``msaa`` — the window is opened with that many
    samples — ``banks_shadow``, ``shadows``)."""
    options = dict(renderer_options or {})
    window = open_window(title=f"furfit view {name}", size=tuple(size), vsync=vsync, hint=hint, samples=options.get("msaa", 0))
    app = None
    try:
        app = ViewerApp(window.ctx, model, typesets, save_path=save_path, wind=wind, gust=gust, renderer_options=options)
        if configure is not None:  # e.g. a fitted coat's colours and lighting (FittedScene.configure)
            configure(app.renderer)
        _connect(window, app)
        renderer_name = window.ctx.info["GL_RENDERER"]
        start = last = time.perf_counter()
        image = None
        while not window.is_closing:
            now = time.perf_counter()
            if app.frame(min(now - last, 0.1)):
                window.title = app.title(name)
            last = now
            size_now = window.buffer_size
            window.use()
            app.draw(window.fbo, size_now)
            done = app.controls.quit or (frames is not None and app.frames >= frames)
            if done and screenshot is not None:
                raw = window.fbo.read(viewport=(0, 0, *size_now), components=3)
                image = np.frombuffer(raw, np.uint8).reshape(size_now[1], size_now[0], 3)[::-1]
            if done:
                window.close()
                break
            window.swap_buffers()
        seconds = time.perf_counter() - start
        controls = app.controls
        if screenshot is not None and image is not None:
            from .._images import save_png

            save_png(screenshot, image)
        if controls.unsaved:
            print(f"furfit view: {controls.unsaved_message()}", file=sys.stderr)
        return {
            "renderer": renderer_name,
            "frames": app.frames,
            "seconds": seconds,
            "mean_fps": app.frames / seconds if seconds > 0 else None,
            "edits": controls.edits,
            "unsaved_edits": controls.unsaved_edits,
            "saved": controls.saved_to,
            "screenshot": None if screenshot is None or image is None else str(screenshot),
        }
    finally:
        if app is not None:
            app.release()
        window.destroy()

"""The real-time renderer of a furry model (thesis ch. 5, FurGLe, ported to ModernGL):
skin, whiskers, and per fur type one instanced draw of its sub-fins and shells.

:class:`ModelRenderer` holds the scene (model, type sets, camera, light, wind and
dynamics, toggles) and draws a frame into any framebuffer with :meth:`ModelRenderer.render`;
the interactive window and ``furfit render``/``furfit bench viewer`` are built on it.

Frame order (ch. 5.2.3, fig. 5.7): clear; the skin, opaque, back faces culled, depth
writes on; the whiskers (depth writes on, so fur in front of them blends over them); then
for fur types 1, 2, 3 in turn, blending SRC_ALPHA/ONE_MINUS_SRC_ALPHA, depth test LEQUAL
(the thesis turned the depth test off entirely, which lets far-side fur show through),
layer by layer: the sub-fins between shells l−1 and l (culling off, sorted far to near),
then shell l — the thesis's "per layer, fins then shells". The fur writes no depth, as the
thesis draws it (fig. 5.7): a fur fragment is partly transparent, so fur drawn after it and
behind it still shows through its 1 − alpha (with depth writes it would be cut away, the
skin behind showing instead); the skin's depth still hides the fur behind the body.

What is not drawn (``cull_hidden``, on by default; every rule drops only triangles that
would add no pixel): a shell triangle above the highest layer with hair in its fur-uv
footprint (:meth:`TypeSetTextures.face_layers`: the alpha test would discard all of it);
skin and shell triangles that GL would cull anyway — a skin triangle back-facing at the
skin, a shell triangle back-facing there and at the test heights (halfway up, the tips)
up to the highest shell drawn, under this frame's forces, with a small margin — so that
llvmpipe, which sets up culled triangles on one thread like drawn ones, never sees them.

Fins (ch. 3.2.1): each frame every mesh edge is tested with eq. 3.1,
(N1·V)(N2·V) < 0.3 with V from the eye to the midpoint of the edge's hair tips (the
listing of fig. 5.5; boundary edges use their one face twice), in one numpy pass, and the
selected edges are sorted far to near. Alpha fades by the listing's form of eq. 3.2,
1 − |3 T·V| with T the vertex hair direction: it is 1 where the hair is perpendicular to
the view (a silhouette) and reaches 0 at |T·V| = 1/3, well inside eq. 3.1's cut-off, so
fins fade out before they are dropped and never pop, which is why the thesis added the
fade; the text's 3(N·V) with N the fin polygon's normal does not vanish at the cut-off.
Fins are drawn with culling off, as the thesis drew them; the shells and the skin with
back faces culled.

Fur types (ch. 3.3, eq. 3.5): a type's pass draws every face and edge with a vertex of
that type; existence e is 1 at the type's vertices and 0 elsewhere, interpolated over the
face, and a texel at layer fraction u is drawn where u ≤ max(2 − 2(1 − e)/d, 0).

Lighting (ch. 5.3): by default as the appendix listing, per vertex: ``fur.vert`` computes
eqs. 2.1–2.4 with the Lambert and ambient terms, 3.3, 3.4 and 5.1 for T the bent hair
direction, and ``fur.frag`` does one fetch of the packed (variance, dominance, alpha) shell
map, the colour multiply and eq. 3.5's alpha test. ``per_pixel_lighting=True`` instead
lights each fragment with T from the type set's normal map (what the thesis left
unfinished; the flat patch of ``render_patch_gl`` always does). Both draw the same
geometry, alpha and blending.

Speed (Mesa llvmpipe, 2 cores; ``furfit bench viewer``, figures in ``docs/viewer.md``):
fill dominates. Of a shell draw's rasterised fragments < 10 % survive the alpha test, but
llvmpipe shades every fragment of a covered 8-pixel group, so the cost is per rasterised
fragment: one bilinear fetch about doubles a blended constant write, and per-pixel
lighting (a second fetch and the light) doubles it again. What helps and is exact: the
listing's per-vertex light; layers above a type set's last hair, and layer 0's zero-height
sub-fins, are clipped away in ``fur.vert`` (``TypeSetTextures.shell_layers``/``fin_layers``:
about 8 of 16 for FurMak maps) rather than rasterised empty; fins with zero alpha at both
ends are not selected; the fur colour map is read per vertex and the skin reads all types'
pores in one fetch; what only some draws need (a coat's colour layers, the level of
detail's raised coverage) is linked in by a define, as llvmpipe runs both sides of a
uniform branch. Triangles cost too (llvmpipe sets each up on one thread; culled ones
pass through the pipeline as well), hence ``cull_hidden`` above and the level of detail;
and so do their vertices and varyings: faces are drawn in surface order
(:func:`morton_order`, each shell layer its own index list), so that llvmpipe's small
vertex cache shades a shared corner about once, and a model's fur programs
(``LAYER_A_DRAW``) take the layer and a shell's height from uniforms, passing two
varyings where the flat patch's instanced layers need three.

Level of detail (``lod``, on by default; :func:`lod_level`, :func:`lod_plan`): per fur
type, every 2nd, 4th or 8th layer by the fur's projected length, each drawn layer's alpha
raised to stand for the ones dropped, blended over the last part of each level; from
level 1 on each fin is one quad drawn before the type's shells; and (``fade_edge_on``)
the shells above the skin fade out per vertex where the surface is seen edge-on at a
width of under :data:`EDGE_ON_FADE` pixels (slivers that cost a triangle's set-up for a
few pixels, where the fins are drawn), a face at 0 on all three corners drawing only its
shell on the skin; and (``coarse_fur``) where the model's median edge is seen at a few
pixels, the fins and the shells above the skin are drawn on a coarser triangulation
(:class:`CoarseMesh`: vertex clustering onto model vertices, fewer and larger faces),
cross-faded with the model's over a band of sizes so that nothing pops. ``msaa``: a
multisampled framebuffer, the fur drawn with alpha-to-coverage instead of blending. ``shadows``: the key
light's shadow map (:mod:`furfit.render._shadow`) on the skin, the fur and a floor.

Skinned models (``animation``; issue 19): a model with a :class:`~furfit.model.Rig` plays a
clip; ``skin.vert`` and ``fur.vert`` skin the bind-pose vertex arrays by linear blend
skinning (``glsl/skinning.glsl``, the joint matrices in a texture), and the same pose skinned
on the CPU for the model vertices (:meth:`ModelGeometry.posed`) gives the frame's fins
(eq. 3.1), culling, whisker roots and the dynamics' movement (eqs. 3.8–3.11).

Conventions shared with the flat patch (``render_patch_gl``): shell l at u = l/S (the
thesis's loop drew map l at (l + 1)/S; furfit keeps shell 0 on the skin so that the model
and the patch the fitter uses agree), the fin below shell l spans [(l − 1)/S, l/S].
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import InvalidInput
from ..model._bend import THESIS_BEND, BendCoefficients, bend_offset
from ._gl import (
    FIN_BOTTOM,
    FIN_TOP,
    FUR_DEPTH_BIAS,
    FUR_FORMAT,
    FUR_VERTEX,
    SHELL_VERTEX,
    SKIN_FORMAT,
    SKIN_VERTEX,
    TypeSetTextures,
    check_bend,
    force_texture,
    make_current,
    program,
    read_rgb,
    roots_texture,
    set_uniform,
    weight_uniforms,
    solid_texture,
    vertex_content,
)
from ._shading import LightingWeights

#: Eq. 3.1's threshold: an edge gets a fin when (N1·V)(N2·V) is below it.
SILHOUETTE_THRESHOLD = 0.3
#: A triangle is left to GL unless its cosine to the eye is below −CULL_MARGIN at the skin,
#: halfway up and at the tips (the bend between them is quadratic, the margin covers it).
CULL_MARGIN = 0.05
#: Level of detail (on by default): the layers drawn are kept at least this many pixels
#: apart on screen (see :func:`lod_plan`), every second, fourth or eighth one drawn, at most.
LOD_LAYER_PIXELS = 3.0
MAX_LOD_STEP = 8
#: The fraction of a level over which its layers blend into the next level's.
LOD_BLEND = 0.3
#: Pixels over which a vertex's shells above the skin fade in (``fade_edge_on``), by the
#: width its faces are seen at, |N·V| times its mean edge length on screen: nearly edge-on,
#: a small triangle is a sliver of a few pixels that costs a triangle's set-up all the same,
#: and eq. 3.1 draws fins there (at |N·V| below about 0.55).
EDGE_ON_FADE = (1.5, 3.0)
#: The coarse mesh (:class:`CoarseMesh`): clusters this many median edge lengths wide; its
#: fins and shells above the skin are drawn instead of the model's where the model's median
#: edge is seen at the first of these pixels or fewer, blended in linearly up to the second.
COARSE_CELL = 2.0
COARSE_EDGE_PIXELS = (10.0, 14.0)
#: A coarse fin's alpha a is drawn as 1 − (1 − a)^(2^this): it stands for the model's fins
#: it replaces (chosen by the fins' darkening against ``lod`` off, docs/viewer.md).
COARSE_FIN_SQUARINGS = 2
#: The share of a fur type's vertices over which its coarse shells must stand above the skin.
COARSE_ABOVE_SKIN = 0.99
#: Multisampling choices (0: none; else alpha-to-coverage replaces the fur's blending).
MSAA_SAMPLES = (0, 2, 4)
GL_SAMPLE_ALPHA_TO_COVERAGE = 0x809E
#: Per GL vertex of a skinned model: its four joints and weights (glsl/skinning.glsl).
SKIN_WEIGHTS = np.dtype([("joints", "i4", 4), ("weights", "f4", 4)])
SKIN_WEIGHTS_FORMAT = ("4i 4f", "in_joints", "in_weights")
#: Texture unit of the joint matrices (0-6 are the type set's, colour, forces, roots, shadow).
JOINT_UNIT = 7
#: Heights (layer fractions) at which shells are tested for facing the eye.
_CULL_HEIGHTS = (0.5, 1.0)
MAX_TYPES = 3
#: Default fur colours of types 1, 2, 3 (multiplied by the colour map, if any).
DEFAULT_FUR_COLOURS = ((0.85, 0.70, 0.55), (0.95, 0.93, 0.90), (0.90, 0.70, 0.70))
DEFAULT_SKIN_COLOUR = (0.80, 0.62, 0.58)
#: The skin's multiplier of the model's colour map (skin darker than the fur over it).
MAPPED_SKIN_COLOUR = (0.75, 0.68, 0.68)


def _unit(v: np.ndarray, axis: int = -1) -> np.ndarray:
    norm = np.linalg.norm(v, axis=axis, keepdims=True)
    return v / np.maximum(norm, 1e-12)


@dataclasses.dataclass
class OrbitCamera:
    """A camera orbiting ``target`` (world units, radians): ``yaw`` about world +y,
    ``pitch`` above the horizon, ``roll`` about the view axis (the thesis's spin),
    ``distance`` from the target. Matrices are row-major for ``M @ [x, y, z, 1]``."""

    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    distance: float = 3.0
    yaw: float = 0.5
    pitch: float = 0.35
    roll: float = 0.0
    fov_y: float = math.radians(40.0)
    near: float = 0.05
    far: float = 100.0
    orthographic: bool = False

    @classmethod
    def framing(cls, center, radius: float, *, yaw: float = 0.5, pitch: float = 0.35, distance: float = 3.2, **kwargs) -> "OrbitCamera":
        """A camera ``distance`` model radii from ``center``, clip planes around the model."""
        d = distance * radius
        return cls(target=tuple(float(c) for c in center), distance=d, yaw=yaw, pitch=pitch,
                   near=max(d - 2.0 * radius, 0.01 * d), far=d + 3.0 * radius, **kwargs)  # fmt: skip

    def rotation(self) -> np.ndarray:
        """3×3 world-to-view rotation: rows right, up, back (the eye looks along −back)."""
        cp, sp, cy, sy = math.cos(self.pitch), math.sin(self.pitch), math.cos(self.yaw), math.sin(self.yaw)
        back = np.array([cp * sy, sp, cp * cy])
        right = np.array([cy, 0.0, -sy])
        up = np.cross(back, right)
        cr, sr = math.cos(self.roll), math.sin(self.roll)
        return np.stack([cr * right + sr * up, -sr * right + cr * up, back])

    def eye_position(self) -> np.ndarray:
        return np.asarray(self.target, dtype=np.float64) + self.distance * self.rotation()[2]

    def eye_uniform(self) -> np.ndarray:
        """The shaders' ``eye``: (position, 1), or (direction to the eye, 0) when orthographic."""
        return np.append(self.rotation()[2], 0.0) if self.orthographic else np.append(self.eye_position(), 1.0)

    def view_matrix(self) -> np.ndarray:
        R = self.rotation()
        view = np.eye(4)
        view[:3, :3] = R
        view[:3, 3] = -R @ self.eye_position()
        return view

    def projection(self, aspect: float) -> np.ndarray:
        n, f = self.near, self.far
        if self.orthographic:
            half = self.distance * math.tan(self.fov_y / 2.0)
            return np.array([[1.0 / (half * aspect), 0, 0, 0], [0, 1.0 / half, 0, 0], [0, 0, -2.0 / (f - n), -(f + n) / (f - n)], [0, 0, 0, 1.0]])
        t = 1.0 / math.tan(self.fov_y / 2.0)
        return np.array([[t / aspect, 0, 0, 0], [0, t, 0, 0], [0, 0, (f + n) / (n - f), 2 * f * n / (n - f)], [0, 0, -1.0, 0]])

    def view_projection(self, aspect: float) -> np.ndarray:
        return (self.projection(aspect) @ self.view_matrix()).astype(np.float32)

    # The thesis's view controls (ch. 5.4.1), for the window.
    def rotate(self, d_yaw: float, d_pitch: float) -> None:
        self.yaw += d_yaw
        self.pitch = float(np.clip(self.pitch + d_pitch, -1.55, 1.55))

    def zoom(self, factor: float) -> None:
        self.near, self.far = self.near * factor, self.far * factor
        self.distance *= factor

    def spin(self, d_roll: float) -> None:
        self.roll += d_roll


@dataclasses.dataclass
class Whiskers:
    """Rogue hairs (ch. 3.2.2): ``vertex (K,)`` root model vertex, ``direction (K, 3)`` unit,
    ``length (K,)`` world units, ``colour (K, 3)`` RGB in [0, 1], ``width (K,)`` pixels or
    None: proportional to the thickness of the root's fur type (ch. 3.2.2), see
    :meth:`ModelRenderer.set_model`."""

    vertex: np.ndarray
    direction: np.ndarray
    length: np.ndarray
    colour: np.ndarray
    width: np.ndarray | None

    INSTANCE = np.dtype([("root", "f4", 3), ("direction", "f4", 3), ("length", "f4"), ("colour", "f4", 3), ("width", "f4"), ("vertex", "i4")])
    FORMAT = ("3f 3f 1f 3f 1f 1i/i", "in_root", "in_direction", "in_length", "in_colour", "in_width", "in_vertex")

    @classmethod
    def from_model(cls, model) -> "Whiskers | None":
        """The model's ``whiskers`` extension: a structured array (or mapping) with
        ``vertex`` and ``length`` (``FurModel``'s :data:`~furfit.model.WHISKER_DTYPE`, the
        thesis's ``fWhisker``) and optionally ``direction``, ``colour``, ``width``; the
        direction defaults to the root vertex's hair direction, the colour to dark grey
        and the width to None (from the fur type). None when the model has no whiskers."""
        data = getattr(model, "whiskers", None)
        if data is None:
            return None
        names = data.keys() if isinstance(data, dict) else (getattr(getattr(data, "dtype", None), "names", None) or ())
        get = (lambda k: data[k] if k in names else None)
        vertex = np.asarray(get("vertex"), dtype=np.int64).reshape(-1)
        if vertex.size == 0:
            return None
        count = vertex.size
        positions = np.asarray(model.positions)
        if vertex.min() < 0 or vertex.max() >= len(positions):
            raise InvalidInput(f"whisker vertices must index the model's {len(positions)} vertices")
        direction = get("direction")
        if direction is None:
            direction = np.asarray(getattr(model, "direction", None) if getattr(model, "direction", None) is not None else model.normals)[vertex]
        colour, width = get("colour"), get("width")
        return cls(
            vertex=vertex,
            direction=np.broadcast_to(np.asarray(direction, np.float32), (count, 3)),
            length=np.broadcast_to(np.asarray(get("length"), np.float32), (count,)),
            colour=np.broadcast_to(np.asarray((0.15, 0.13, 0.12) if colour is None else colour, np.float32), (count, 3)),
            width=None if width is None else np.broadcast_to(np.asarray(width, np.float32), (count,)),
        )

    def instances(self, positions: np.ndarray, default_width: np.ndarray) -> np.ndarray:
        """Per-instance data; ``default_width (K,)`` pixels where ``width`` is None."""
        if self.vertex.min() < 0 or self.vertex.max() >= len(positions):
            raise InvalidInput(f"whisker vertices must index the model's {len(positions)} vertices")
        data = np.zeros(len(self.vertex), self.INSTANCE)
        data["root"] = positions[self.vertex]
        data["direction"] = _unit(np.asarray(self.direction, np.float64))
        data["length"] = self.length
        data["colour"] = self.colour
        data["width"] = default_width if self.width is None else self.width
        data["vertex"] = self.vertex
        return data


def _model_array(model, name: str, dtype, shape_tail: tuple, *, rows: int | None = None) -> np.ndarray:
    value = getattr(model, name, None)
    if value is None:
        raise InvalidInput(f"model has no {name}")
    array = np.asarray(value)
    if array.ndim != 1 + len(shape_tail) or array.shape[1:] != shape_tail or (rows is not None and len(array) != rows):
        want = ("N" if rows is None else str(rows),) + tuple(str(s) for s in shape_tail)
        raise InvalidInput(f"model {name} must have shape ({', '.join(want)}), got {array.shape}")
    array = array.astype(dtype, copy=False)
    if array.dtype.kind == "f" and not np.isfinite(array).all():
        raise InvalidInput(f"model {name} has NaN or infinite values")
    return array


class ModelGeometry:
    """A furry model turned into GL vertex and index arrays (numpy, vectorised).

    ``model`` is a :class:`furfit.model.FurModel` or any object with its arrays:
    positions (V, 3), normals (V, 3), length (V,), fur_type (V,) in 0..3, direction (V, 3),
    tex_coords (T, 4) = (colour u, colour v, fur u, fur v), faces (F, 3), face_tex (F, 3),
    edges (E, 4) = (v0, v1, face0, face1 or −1).

    One GL vertex per distinct (vertex, tex coord) corner. The shells' tangent frame per GL
    vertex is the world direction of fur u and fur v on the surface (from the fur
    coordinates' gradient, orthogonalised against the normal). Fin texture x runs from
    x0 = |fur uv of v0| (ch. 5.2.2, so that fins do not all start at the same texel) to
    x0 + |uv1 − uv0|: the edge's length measured in fur-texture units, so that the fin map's
    hairs are as far apart as the shells' (the thesis added the world length at the skin).
    """

    def __init__(self, model):
        self.positions = _model_array(model, "positions", np.float32, (3,))
        count = len(self.positions)
        if count == 0:
            raise InvalidInput("model has no vertices")
        self.normals = _unit(_model_array(model, "normals", np.float64, (3,), rows=count)).astype(np.float32)
        self.direction = _unit(_model_array(model, "direction", np.float64, (3,), rows=count)).astype(np.float32)
        self.length = _model_array(model, "length", np.float32, (), rows=count)
        self.fur_type = _model_array(model, "fur_type", np.int64, (), rows=count)
        if self.fur_type.min() < 0 or self.fur_type.max() > MAX_TYPES:
            raise InvalidInput(f"model fur_type must be in 0..{MAX_TYPES} (0 = bald)")
        tex = _model_array(model, "tex_coords", np.float32, (4,))
        faces = _model_array(model, "faces", np.int64, (3,))
        face_tex = _model_array(model, "face_tex", np.int64, (3,), rows=len(faces))
        if len(faces) == 0:
            raise InvalidInput("model has no faces")
        if faces.min() < 0 or faces.max() >= count or face_tex.min() < 0 or face_tex.max() >= len(tex):
            raise InvalidInput("model faces reference missing vertices or texture coordinates")
        edges = getattr(model, "edges", None)
        edges = np.zeros((0, 4), np.int64) if edges is None else _model_array(model, "edges", np.int64, (4,))
        self.face_count = len(faces)

        keys, inverse = np.unique(faces.reshape(-1) * len(tex) + face_tex.reshape(-1), return_inverse=True)
        self.triangles = inverse.reshape(-1, 3).astype(np.uint32)  # into GL vertices
        gl_vertex, gl_tex = keys // len(tex), keys % len(tex)
        fur_uv, colour_uv = tex[gl_tex, 2:4], tex[gl_tex, 0:2]
        tangent_u, tangent_v = surface_tangents(self.positions[gl_vertex], fur_uv, self.normals[gl_vertex], self.triangles)

        shells = np.zeros(len(keys), FUR_VERTEX)
        shells["position"] = self.positions[gl_vertex]
        shells["direction"] = self.direction[gl_vertex]
        shells["tangent_u"], shells["tangent_v"] = tangent_u, tangent_v
        shells["fur_uv"], shells["colour_uv"] = fur_uv, colour_uv
        shells["length"] = self.length[gl_vertex]
        shells["type"] = self.fur_type[gl_vertex]
        shells["kind"] = SHELL_VERTEX
        shells["vertex"] = gl_vertex
        skin = np.zeros(len(keys), SKIN_VERTEX)
        skin["position"], skin["normal"] = shells["position"], self.normals[gl_vertex]
        skin["fur_uv"], skin["colour_uv"], skin["type"] = fur_uv, colour_uv, shells["type"]
        self.skin_vertices = skin
        self.corner_vertex = gl_vertex  # (G,) the model vertex of each GL vertex
        self.corner_positions = skin["position"]  # (G, 3): the bind pose's, a frame's pose in posed()

        corner_types = self.fur_type[faces]
        self.type_faces = [np.flatnonzero((corner_types == k).any(axis=1)) for k in range(1, MAX_TYPES + 1)]
        p = self.positions[faces].astype(np.float64)
        face_normals = _unit(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]))
        self._faces = faces
        self._flip = np.einsum("fi,fi->f", face_normals, self.normals[faces].sum(axis=1)) < 0
        self.triangles[self._flip] = self.triangles[self._flip][:, ::-1]  # wind every face counter-clockwise seen from outside

        fins, self.fin_indices, self.edges = self._fins(edges, faces, face_tex, tex, shells, inverse.reshape(-1, 3), len(keys))
        self.fur_vertices = np.concatenate([shells, fins])
        self.edge_ends = (np.ascontiguousarray(self.edges[:, 0]), np.ascontiguousarray(self.edges[:, 1]))
        self._pose_fields()
        edge_types = self.fur_type[self.edges[:, :2]]
        self.type_edges = [(edge_types == k).any(axis=1) for k in range(1, MAX_TYPES + 1)]
        self.center = 0.5 * (self.positions.min(axis=0) + self.positions.max(axis=0)).astype(np.float64)
        self.edge_length = mean_edge_length(self.positions, faces)
        # The order faces are drawn in: near each other on the surface, so that llvmpipe's
        # vertex cache (direct-mapped, per segment of ~1,000 indices) shades each corner ~once.
        self.face_order = morton_order(p.mean(axis=1))
        self.face_rank = np.argsort(self.face_order)
        self.radius = float(np.linalg.norm(self.positions - self.center, axis=1).max() + self.length.max()) or 1.0
        # A skinned model (issue 19): each GL vertex's joints and weights, for glsl/skinning.glsl.
        self.rig = getattr(model, "rig", None)
        self.skin_weights = None
        if self.rig is not None:
            model_vertex = self.fur_vertices["vertex"]
            self.skin_weights = np.zeros(len(model_vertex), SKIN_WEIGHTS)
            self.skin_weights["joints"], self.skin_weights["weights"] = self.rig.joints[model_vertex], self.rig.weights[model_vertex]

    def _pose_fields(self) -> None:
        """The per-pose data of eq. 3.1's fin test: face normals (wound as at bind), the
        edges' tip midpoints and their two faces' normals."""
        p = self.positions[self._faces].astype(np.float64)
        face_normals = _unit(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]))
        face_normals[self._flip] *= -1.0
        self.face_normals = face_normals
        tips = self.positions + self.direction * self.length[:, None]
        self.edge_tips = 0.5 * (tips[self.edges[:, 0]] + tips[self.edges[:, 1]]).astype(np.float64)
        f1 = np.where(self.edges[:, 3] >= 0, self.edges[:, 3], self.edges[:, 2])
        self.edge_normals = (face_normals[self.edges[:, 2]], face_normals[f1])

    def posed(self, positions: np.ndarray, normals: np.ndarray, direction: np.ndarray) -> "ModelGeometry":
        """A copy for one frame of an animation: the model vertices at ``positions`` with
        ``normals`` and hair ``direction`` (V, 3) (CPU-skinned, :func:`furfit.model.skin_vertices`),
        and what the fins' eq. 3.1 test and the culling read recomputed; the GL arrays stay the
        bind pose's, which the shaders skin."""
        posed = copy.copy(self)
        posed.positions, posed.normals, posed.direction = positions, normals, direction
        posed.corner_positions = positions[self.corner_vertex]
        posed._pose_fields()
        return posed

    def _fins(self, edges, faces, face_tex, tex, shells, corner_of_face, gl_count):
        """Four fin vertices per usable edge (bottom v0, bottom v1, top v0, top v1) and the
        edge's 6 indices: two triangles (drawn with culling off)."""
        valid = (edges[:, 2] >= 0) & (edges[:, 2] < len(faces)) & (edges[:, 3] < len(faces))
        valid &= (edges[:, 0] >= 0) & (edges[:, 1] >= 0) & (edges[:, 0] < len(self.positions)) & (edges[:, 1] < len(self.positions))
        edges = edges[valid]
        face = edges[:, 2]
        # The GL corner (in face0) of each edge vertex: its tangent frame and coordinates.
        match0 = faces[face] == edges[:, :1]
        match1 = faces[face] == edges[:, 1:2]
        ok = match0.any(axis=1) & match1.any(axis=1)
        edges, face, match0, match1 = edges[ok], face[ok], match0[ok], match1[ok]
        c0 = corner_of_face[face, match0.argmax(axis=1)]
        c1 = corner_of_face[face, match1.argmax(axis=1)]
        uv0, uv1 = shells["fur_uv"][c0], shells["fur_uv"][c1]
        x0 = np.linalg.norm(uv0, axis=1)
        x1 = x0 + np.linalg.norm(uv1 - uv0, axis=1)
        count = len(edges)
        fins = shells[np.stack([c0, c1, c0, c1], axis=1)]  # (count, 4): bottom v0, bottom v1, top v0, top v1
        fins["fur_uv"] = np.stack([np.stack([x0, x1, x0, x1], axis=1), np.zeros((count, 4))], axis=-1)
        fins["kind"] = np.array([FIN_BOTTOM, FIN_BOTTOM, FIN_TOP, FIN_TOP], np.float32)
        base = gl_count + 4 * np.arange(count, dtype=np.uint32)[:, None]
        b0, b1, t0, t1 = 0, 1, 2, 3
        pattern = np.array([b0, b1, t1, b0, t1, t0], dtype=np.uint32)
        return fins.reshape(-1), (base + pattern).astype(np.uint32), edges


def mean_edge_length(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V,) float32: per vertex of ``positions`` (V, 3), the mean length of the edges of
    ``faces`` (F, 3) that meet there, world units (0 at a vertex on no face)."""
    ends = np.stack([faces, np.roll(faces, -1, axis=1)], axis=-1).reshape(-1, 2)  # each face's three edges
    lengths = np.repeat(np.linalg.norm(positions[ends[:, 0]] - positions[ends[:, 1]], axis=1), 2)  # one per end
    total = np.bincount(ends.reshape(-1), lengths, len(positions))
    count = np.bincount(ends.reshape(-1), minlength=len(positions))
    return (total / np.maximum(count, 1)).astype(np.float32)


def morton_order(points: np.ndarray) -> np.ndarray:
    """(N,) the indices of ``points`` (N, 3) along a Z-order (Morton) curve over their
    bounding box, 10 bits an axis: points near each other in space come near each other."""
    low, extent = points.min(axis=0), np.ptp(points, axis=0)
    cells = np.clip((points - low) / np.where(extent > 0, extent, 1.0) * 1023.0, 0, 1023).astype(np.int64)
    code = np.zeros(len(points), np.int64)
    for bit in range(10):
        for axis in range(3):
            code |= ((cells[:, axis] >> bit) & 1) << (3 * bit + axis)
    return np.argsort(code, kind="stable")


def surface_tangents(positions: np.ndarray, uv: np.ndarray, normals: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per vertex, the unit world directions of increasing u and of increasing v (dP/du,
    dP/dv summed over the vertex's faces, weighted by their area in uv, then projected to
    the tangent plane of ``normals``); any perpendicular frame where uv is degenerate.

    positions (G, 3), uv (G, 2), normals (G, 3) unit, triangles (F, 3) -> two (G, 3) float32.
    """
    p = positions.astype(np.float64)[triangles]
    t = uv.astype(np.float64)[triangles]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    d1, d2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    sign = np.sign(d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1])[:, None]
    du = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) * sign  # dP/du times the face's uv area
    dv = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) * sign
    acc_u = np.zeros((len(positions), 3))
    acc_v = np.zeros((len(positions), 3))
    for corner in range(3):
        np.add.at(acc_u, triangles[:, corner], du)
        np.add.at(acc_v, triangles[:, corner], dv)
    n = normals.astype(np.float64)
    acc_u -= np.einsum("gi,gi->g", acc_u, n)[:, None] * n
    # Where uv gives no direction, any tangent: the axis least aligned with the normal.
    axis = np.eye(3)[np.argmin(np.abs(n), axis=1)]
    fallback = axis - np.einsum("gi,gi->g", axis, n)[:, None] * n
    small = np.linalg.norm(acc_u, axis=1) < 1e-12 * max(np.abs(acc_u).max(), 1e-30) + 1e-30
    acc_u[small] = fallback[small]
    tangent_u = _unit(acc_u)
    acc_v -= np.einsum("gi,gi->g", acc_v, n)[:, None] * n
    small = np.linalg.norm(acc_v, axis=1) < 1e-12 * max(np.abs(acc_v).max(), 1e-30) + 1e-30
    acc_v[small] = np.cross(n, tangent_u)[small]
    return tangent_u.astype(np.float32), _unit(acc_v).astype(np.float32)


def cluster_vertices(positions: np.ndarray, normals: np.ndarray, cell: float) -> np.ndarray:
    """(V,) for each of ``positions`` (V, 3) the vertex that stands for it: vertex clustering
    on a grid of ``cell`` world units, each cell split by the normal's (``normals`` (V, 3))
    dominant signed axis, so that two sheets of a thin part meeting in one cell (an ear's
    two sides) are not merged; a cluster's representative is its vertex nearest its mean."""
    p = np.asarray(positions, np.float64)
    cells = np.floor((p - p.min(axis=0)) / cell).astype(np.int64)
    span = cells.max(axis=0) + 1
    axis = np.argmax(np.abs(normals), axis=1)
    side = 2 * axis + (np.take_along_axis(np.asarray(normals), axis[:, None], axis=1)[:, 0] < 0)
    key = ((cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]) * 6 + side
    _, cluster = np.unique(key, return_inverse=True)
    count = np.bincount(cluster)
    mean = np.stack([np.bincount(cluster, p[:, i]) for i in range(3)], axis=1) / count[:, None]
    distance = np.einsum("vi,vi->v", p - mean[cluster], p - mean[cluster])
    order = np.lexsort((distance, cluster))
    first = order[np.r_[True, cluster[order][1:] != cluster[order][:-1]]]  # per cluster, nearest its mean
    return first[cluster]


def uv_gradients(positions: np.ndarray, coordinates: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(G, C, 3) per vertex, the world gradient (within the surface) of each of its
    ``coordinates`` (G, C) over ``triangles`` (F, 3) at ``positions`` (G, 3): per face the
    gradient in its plane, averaged over the vertex's faces weighted by area."""
    p = positions.astype(np.float64)[triangles]
    c = coordinates.astype(np.float64)[triangles]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    d1, d2 = c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]  # (F, C)
    a, b, d = (np.einsum("fi,fi->f", x, y) for x, y in ((e1, e1), (e1, e2), (e2, e2)))
    det = a * d - b * b
    ok = det > 1e-30 * np.maximum(a * d, 1e-300)
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    # gradient g = x e1 + y e2 with g·e1 = d1, g·e2 = d2 (the Gram system, solved in closed form)
    x = (d[:, None] * d1 - b[:, None] * d2) * inv[:, None]
    y = (a[:, None] * d2 - b[:, None] * d1) * inv[:, None]
    gradient = x[..., None] * e1[:, None] + y[..., None] * e2[:, None]  # (F, C, 3)
    area = np.sqrt(np.maximum(det, 0.0))[:, None, None]
    total = np.zeros((len(positions), *gradient.shape[1:]))
    weight = np.zeros(len(positions))
    for corner in range(3):
        np.add.at(total, triangles[:, corner], gradient * area)
        np.add.at(weight, triangles[:, corner], area[:, 0, 0])
    return total / np.maximum(weight, 1e-300)[:, None, None]


def coarse_sag(positions: np.ndarray, normals: np.ndarray, rep: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V,) how far each vertex of ``positions`` (V, 3) stands above the coarse surface
    ``faces`` (Fc, 3) (model vertices), world units along its normal (``normals`` (V, 3)),
    0 where below: the ray down its normal met with the planes of the coarse faces around
    its representative ``rep`` (V,), the highest hit inside a face (within a tenth of its
    size), or the highest of all where the ray passes inside none (a fold)."""
    corner, face = faces.ravel(), np.repeat(np.arange(len(faces)), 3)
    order = np.argsort(corner, kind="stable")
    corner, face = corner[order], face[order]
    start = np.searchsorted(corner, rep)
    count = np.searchsorted(corner, rep, side="right") - start
    vertex = np.repeat(np.arange(len(rep)), count)
    ring = face[np.repeat(start - np.cumsum(count) + count, count) + np.arange(count.sum())]
    q = positions[faces[ring]]  # (pairs, 3, 3)
    n = np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0])
    p, down = positions[vertex], np.asarray(normals, np.float64)[vertex]
    along = np.einsum("pi,pi->p", down, n)
    ok = np.abs(along) > 1e-12 * np.linalg.norm(n, axis=1)
    height = np.where(ok, np.einsum("pi,pi->p", p - q[:, 0], n) / np.where(ok, along, 1.0), 0.0)
    x = p - height[:, None] * down  # where the ray meets the face's plane
    area = np.einsum("pi,pi->p", n, n)
    weights = [np.einsum("pi,pi->p", np.cross(q[:, (c + 1) % 3] - x, q[:, (c + 2) % 3] - x), n) / np.maximum(area, 1e-300) for c in range(3)]
    inside = ok & (np.min(weights, axis=0) > -0.1)
    hit = np.full(len(rep), -np.inf)
    np.maximum.at(hit, vertex[inside], height[inside])
    anywhere = np.full(len(rep), -np.inf)
    np.maximum.at(anywhere, vertex[ok], height[ok])
    return np.maximum(np.where(np.isfinite(hit), hit, anywhere), 0.0)


@dataclasses.dataclass
class CoarseMesh:
    """A coarser triangulation of a model for its fins and its shells above the skin (level
    of detail): vertex clustering (:func:`cluster_vertices`, cells :data:`COARSE_CELL`
    median edges wide) whose vertices are model vertices, so every per-vertex array
    (direction, length, type, the frame's force and edge-on fade) is the model's.

    ``geometry``: the :class:`ModelGeometry` of the coarse model, with its own edges and
    fins; its GL vertices' ``vertex`` is the model vertex (where ``fur.vert`` reads the
    force). ``vertex (R,)``: the model vertex of each coarse model vertex. ``sag (V,)``:
    per model vertex how far it stands above the coarse surface (:func:`coarse_sag`), so
    that a coarse shell at height h over it stays above the skin where h ≥ sag
    (:meth:`first_layer`).

    The coarse model has one texture coordinate per (representative, chart): a chart is a
    connected piece of the model's GL mesh (its fur and colour coordinates continuous), so a
    coarse face keeps the coordinates of the fine faces it replaces — the representative's
    own where it lies in that chart, else extrapolated to it from the fine corners it stands
    for along the coordinates' gradient (:func:`uv_gradients`). A fine face whose three
    corners have three representatives becomes a coarse face (one per set of corners),
    wound as it was; coarse faces turned against their corners' normals are dropped."""

    geometry: ModelGeometry
    vertex: np.ndarray
    sag: np.ndarray
    model: object  # the coarse FurModel
    surface: tuple  # what the clustering read: the model's positions, normals, GL triangles and coordinates

    @staticmethod
    def _surface(geometry: ModelGeometry) -> tuple:
        shells = geometry.fur_vertices[: len(geometry.skin_vertices)]
        return geometry.positions, geometry.normals, geometry.triangles, shells["fur_uv"], shells["colour_uv"]

    @classmethod
    def of(cls, geometry: ModelGeometry, *, previous: "CoarseMesh | None" = None) -> "CoarseMesh | None":
        """The coarse mesh of ``geometry`` (None where clustering leaves no face). An edit of
        the fur alone (length, comb, type) keeps the surface: then the ``previous`` mesh's
        clustering is kept and only its per-vertex fur is read anew."""
        surface = cls._surface(geometry)
        if previous is not None and all(np.array_equal(a, b) for a, b in zip(surface, previous.surface)):
            vertex = previous.vertex
            model = previous.model.replace(length=geometry.length[vertex], fur_type=geometry.fur_type[vertex], direction=geometry.direction[vertex])
            return cls._on(model, vertex, previous.sag, surface)
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        from ..model._mesh import FurModel

        fine = geometry.triangles.astype(np.int64)  # (F, 3) GL vertices, wound from outside
        shells = geometry.fur_vertices[: len(geometry.skin_vertices)]
        gl_count = len(shells)
        positions, normals = geometry.positions.astype(np.float64), geometry.normals
        edge = geometry.edge_length
        cell = COARSE_CELL * float(np.median(edge[edge > 0])) if (edge > 0).any() else 1.0
        rep = cluster_vertices(positions, normals, cell)
        ring = np.roll(fine, 1, axis=1).ravel()
        links = coo_matrix((np.ones(2 * fine.size), (np.r_[fine.ravel(), ring], np.r_[ring, fine.ravel()])), shape=(gl_count, gl_count))
        charts, chart = connected_components(links, directed=False)
        corner_rep = rep[geometry.corner_vertex[fine]]  # (F, 3) model vertices
        kept = (corner_rep[:, 0] != corner_rep[:, 1]) & (corner_rep[:, 1] != corner_rep[:, 2]) & (corner_rep[:, 0] != corner_rep[:, 2])
        keys, inverse = np.unique(corner_rep[kept] * charts + chart[fine[kept]], return_inverse=True)
        triangles = inverse.reshape(-1, 3)
        _, first = np.unique(np.sort(triangles, axis=1), axis=0, return_index=True)  # one face per set of corners
        triangles = triangles[np.sort(first)]
        corner_vertex = keys // charts
        # coordinates (colour u, v, fur u, v): the representative's own in the chart, else extrapolated
        coordinates = np.concatenate([shells["colour_uv"], shells["fur_uv"]], axis=1).astype(np.float64)
        own_keys = geometry.corner_vertex.astype(np.int64) * charts + chart
        own_order = np.argsort(own_keys)
        at = np.minimum(np.searchsorted(own_keys[own_order], keys), gl_count - 1)
        own = own_keys[own_order][at] == keys
        source = fine[kept].ravel()  # the fine corner each coarse corner stands for
        gradient = uv_gradients(shells["position"], coordinates, geometry.triangles)[source]  # (n, 4, 3)
        step = positions[corner_vertex[inverse.ravel()]] - shells["position"][source].astype(np.float64)
        guess = coordinates[source] + np.einsum("nci,ni->nc", gradient, step)
        counts = np.maximum(np.bincount(inverse.ravel(), minlength=len(keys)), 1)
        extrapolated = np.stack([np.bincount(inverse.ravel(), guess[:, c], len(keys)) / counts for c in range(4)], axis=1)
        coordinates = np.where(own[:, None], coordinates[own_order[at]], extrapolated)
        p = positions[corner_vertex[triangles]]  # drop the folds of the clustering
        facing = np.einsum("fi,fi->f", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), normals[corner_vertex[triangles]].sum(axis=1))
        triangles = triangles[facing > 0.0]
        if not len(triangles):
            return None
        vertex, faces = np.unique(corner_vertex[triangles], return_inverse=True)
        model = FurModel(positions=geometry.positions[vertex], normals=normals[vertex], length=geometry.length[vertex], fur_type=geometry.fur_type[vertex],
                         tex_coords=coordinates, faces=faces.reshape(-1, 3), face_tex=triangles, direction=geometry.direction[vertex])  # fmt: skip
        return cls._on(model, vertex, coarse_sag(positions, normals, rep, corner_vertex[triangles]), surface)

    @classmethod
    def _on(cls, model, vertex: np.ndarray, sag: np.ndarray, surface: tuple) -> "CoarseMesh":
        """The coarse mesh whose coarse ``model`` stands on the model vertices ``vertex``."""
        coarse = ModelGeometry(model)
        coarse.fur_vertices["vertex"] = vertex[coarse.fur_vertices["vertex"]]
        return cls(coarse, vertex, sag, model, surface)

    @property
    def corner_vertex(self) -> np.ndarray:
        """(G,) the model vertex of each coarse GL vertex."""
        return self.vertex[self.geometry.corner_vertex]

    def posed(self, pose: ModelGeometry) -> ModelGeometry:
        """The coarse geometry at the model's ``pose`` (:meth:`ModelGeometry.posed`)."""
        return self.geometry.posed(pose.positions[self.vertex], pose.normals[self.vertex], pose.direction[self.vertex])

    def first_layer(self, geometry: ModelGeometry, fur_type: int, shell_count: int) -> int:
        """The lowest layer (≥ 1) of fur type ``fur_type`` whose coarse shell stands above
        the skin (height l/S of the fur length at least the vertex's ``sag``) at
        :data:`COARSE_ABOVE_SKIN` of the type's furry vertices; ``shell_count`` if none has fur."""
        mine = (geometry.fur_type == fur_type) & (geometry.length > 0)
        if not mine.any():
            return shell_count
        ratio = float(np.quantile(self.sag[mine] / geometry.length[mine], COARSE_ABOVE_SKIN))
        return max(1, math.ceil(ratio * shell_count - 1e-9))


def select_fins(geometry: ModelGeometry, camera: OrbitCamera) -> np.ndarray:
    """Indices of the edges that get a fin this frame, sorted far to near: eq. 3.1's
    silhouette test, less the fins whose eq. 3.2 alpha (listing form, 1 − |3 T·V|) is 0 at
    both ends, which would draw nothing."""
    tips = geometry.edge_tips
    n1, n2 = geometry.edge_normals
    v0, v1 = geometry.edge_ends
    if camera.orthographic:
        back = camera.rotation()[2]
        silhouette = (n1 @ back) * (n2 @ back) < SILHOUETTE_THRESHOLD
        distance2 = -(tips @ back)  # not a square here: any key ordered as the distance is
        visible = np.abs(geometry.direction @ back.astype(np.float32)) < 1.0 / 3.0
    else:
        eye = camera.eye_position()
        offset = tips - eye
        distance2 = np.einsum("ei,ei->e", offset, offset)
        # (N1·V)(N2·V) < t with V = −offset/|offset|, times |offset|²: no square roots.
        silhouette = np.einsum("ei,ei->e", n1, offset) * np.einsum("ei,ei->e", n2, offset) < SILHOUETTE_THRESHOLD * distance2
        ends = eye - geometry.positions
        cosine = np.einsum("vi,vi->v", geometry.direction, ends)
        visible = 9.0 * cosine * cosine < np.einsum("vi,vi->v", ends, ends)  # |T·V| < 1/3, squared
    chosen = np.flatnonzero(silhouette & (visible[v0] | visible[v1]))
    return chosen[np.argsort(-distance2[chosen], kind="stable")]


class FurDynamics:
    """The per-vertex force that bends the fur, stepped every frame for all vertices in one
    call of ``furfit.model.dynamics_step`` (eqs. 2.12, 3.7–3.13).

    As in the thesis (ch. 5.2.1) the step runs in view space: positions, normals and wind
    are rotated by the camera, so orbiting the camera moves the fur like moving the model,
    and gravity pulls towards the bottom of the screen; the force is rotated back to world
    space for the shaders. ``mass`` per vertex is the weight of its type set (eq. 3.7).
    """

    def __init__(self, geometry: ModelGeometry, weights: Sequence[float], *, constants=None):
        from ..model import DynamicsConstants, DynamicsState

        self.geometry = geometry
        table = np.zeros(MAX_TYPES + 1, np.float32)
        table[1 : 1 + len(weights)] = weights
        self.mass = table[geometry.fur_type]
        self.constants = DynamicsConstants() if constants is None else constants
        self._state_class = DynamicsState
        self.state = None

    def step(self, camera: OrbitCamera, dt: float, wind: np.ndarray, pose: ModelGeometry | None = None) -> np.ndarray:
        """Advance by ``dt`` seconds under the world-space ``wind``; the world force (V, 3).
        ``pose``: this frame's posed geometry of an animation (:meth:`ModelGeometry.posed`),
        whose vertex motion since the last frame is eq. 3.8's movement and, through it,
        eqs. 3.9–3.11's momentum."""
        from ..model import dynamics_step

        geometry = self.geometry if pose is None else pose
        R = camera.rotation()
        positions = (geometry.positions - camera.eye_position()) @ R.T
        if self.state is None:
            self.state = self._state_class.at_rest(positions)
        self.state = dynamics_step(self.state, positions, geometry.normals @ R.T, self.mass, dt, self.constants, wind=R @ wind)
        return np.asarray(self.state.force, dtype=np.float64) @ R


def lod_level(pixels_per_layer: float, *, bias: float = 0.0) -> float:
    """The level of detail λ ≥ 0 for shells ``pixels_per_layer`` apart on screen (the
    type's longest fur, projected, over S): log2(:data:`LOD_LAYER_PIXELS` / spacing) + ``bias``,
    so that every whole level doubles the spacing of the layers drawn (Lengyel et al. 2001)."""
    top = math.log2(MAX_LOD_STEP)
    if not pixels_per_layer > 0.0:
        return float(top)
    return float(np.clip(math.log2(LOD_LAYER_PIXELS / pixels_per_layer) + bias, 0.0, top))


def lod_plan(level: float, shell_layers: int, fin_layers: int) -> tuple[int, list[tuple[int, float]]]:
    """(fin span, [(layer, coverage), ...]) for level of detail ``level``: at level λ the
    step is s = 2^⌊λ⌋ and every s-th layer is drawn standing for s layers — its alpha a
    becomes 1 − (1 − a)^s (coverage s), so the fur's coverage is kept as layers drop; in the
    last :data:`LOD_BLEND` of a level the layers that the next level drops fade (coverage
    s(1 − t)) while the ones it keeps thicken (s(1 + t)), t rising linearly from 0 to 1, so
    that nothing pops (linear: the image changes at one rate across the blend, where a
    smoothstep's peak rate is 1.5 times that). ``fur.frag`` draws this without a ``pow``: with b = (1 − a)^s (by
    squaring), a kept layer lets b(1 − t(1 − b)) through (b to b², i.e. coverage s to 2s)
    and a dropped one has alpha (1 − t)(1 − b) (coverage s to 0), both linear in t; the pair
    lets through b² at both ends and at most 0.037 more in between. The fin span
    is s: at level 0 the sub-fins are drawn layer by layer; from level 1 on
    :meth:`ModelRenderer.render` draws each fin as one quad before the type's shells (the
    same fin map; only the blending order with the shells changes). Layers in drawing
    order, up to the last one a shell or sub-fin needs."""
    whole = int(math.floor(level + 1e-9))
    step = 2**whole
    t = float(np.clip((level - whole - (1.0 - LOD_BLEND)) / LOD_BLEND, 0.0, 1.0))
    last = max(shell_layers, fin_layers + step - 1)
    plan = []
    for layer in range(0, last, step):
        kept = layer % (2 * step) == 0
        plan.append((layer, step * (1.0 + t) if kept else step * (1.0 - t)))
    return step, plan


def faded_out(shell_fade: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """(F,) bool: the faces whose three ``corners`` (F, 3) (model vertices) all have a shell
    fade (``shell_fade`` (V,)) of exactly 0: their shells above the skin have alpha 0 all
    over them, so they are not drawn."""
    return (shell_fade[corners] == 0.0).all(axis=1)


def back_face_rows(shell_plan, shell_layers: int, shell_count: int) -> int:
    """How many rows of the back-face test (:meth:`ModelRenderer._drawn_faces`: the skin,
    then each of :data:`_CULL_HEIGHTS`) a type's shells need: a shell triangle faces the
    eye if it does at the skin or at a test height up to the first one at or above the top
    shell drawn, (top + 1)/S up the hair (sub-shells included). ``shell_plan``: the
    [(layer, coverage), ...] of :func:`lod_plan`; layers at or above ``shell_layers``
    (no hair) and at coverage 0 are not drawn."""
    top = max([layer for layer, coverage in shell_plan if coverage > 0.0 and layer < shell_layers], default=0)
    reach = (top + 1) / shell_count
    return 1 + next((i + 1 for i, height in enumerate(_CULL_HEIGHTS) if height >= reach), len(_CULL_HEIGHTS))


def front_faces(corners, direction, force, length, triangles, eye, bend: BendCoefficients, *, orthographic: bool,
                per_height: bool = False, heights: tuple[float, ...] = _CULL_HEIGHTS) -> np.ndarray:  # fmt: skip
    """(F,) bool: the triangles (F, 3) over GL vertices at ``corners`` (G, 3) that face the
    eye within :data:`CULL_MARGIN` at the skin or at one of ``heights`` (layer fractions,
    default :data:`_CULL_HEIGHTS`) up their hairs (``direction`` (G, 3), ``force`` (G, 3),
    ``length`` (G,)), displaced by eq. 3.16's ``bend_offset`` as ``fur.vert`` does; ``eye``
    (3,) the eye's position, or the unit direction to it when ``orthographic``.
    ``per_height``: (1 + len(heights), F), the test at the skin and at each height apart.
    One compiled call (float32)."""
    args = (corners, direction, force, length, triangles, eye)
    facing = np.asarray(_front_faces(*(np.asarray(x, np.int32 if i == 4 else np.float32) for i, x in enumerate(args)), bend, orthographic, tuple(heights)))
    return facing if per_height else facing.any(axis=0)


@functools.partial(jax.jit, static_argnums=(7, 8))
def _front_faces(corners, direction, force, length, triangles, eye, bend, orthographic, heights):
    u = jnp.asarray(heights, corners.dtype)[:, None]
    up = bend_offset(direction[None], force[None], u, length[None], bend)
    heights = jnp.concatenate([corners[None], corners[None] + up])  # (heights, G, 3)
    p0, p1, p2 = (heights[:, triangles[:, c]] for c in range(3))  # (heights, F, 3) each
    normal = jnp.cross(p1 - p0, p2 - p0)
    to_eye = jnp.broadcast_to(eye, normal.shape) if orthographic else eye - (p0 + p1 + p2) / 3.0
    facing = jnp.sum(normal * to_eye, axis=-1)
    # facing > −margin |normal| |to_eye|, squared: no square roots
    scale2 = jnp.sum(normal * normal, axis=-1) * jnp.sum(to_eye * to_eye, axis=-1)
    return (facing > 0.0) | (facing * facing < CULL_MARGIN**2 * scale2)


def joint_texture(ctx, matrices: np.ndarray, texture=None):
    """Skinning matrices (J, 4, 4), row-major, as the RGBA32F texture glsl/skinning.glsl
    reads: texel (c, j) is column c of joint j's matrix; reuses ``texture`` of the same size."""
    matrices = np.asarray(matrices, np.float32)
    data = np.ascontiguousarray(matrices.transpose(0, 2, 1))
    size = (4, len(matrices))
    if texture is None or texture.size != size:
        if texture is not None:
            texture.release()
        texture = ctx.texture(size, 4, dtype="f4")
        texture.filter = (0x2600, 0x2600)  # GL_NEAREST: fetched exactly
    texture.write(data.tobytes())
    return texture


def _dynamics_available() -> bool:
    try:
        from ..model import DynamicsState, dynamics_step  # noqa: F401
    except ImportError:
        return False
    return True


def _colour_map(ctx, image, default=(1.0, 1.0, 1.0)):
    """An RGB texture from ``image`` (H, W, 3) uint8 or float in [0, 1], row 0 at the top
    (colour v = 0 at the image's bottom, as ``FurModel`` has it)."""
    import moderngl

    if image is None:
        return solid_texture(ctx, default)
    data = np.asarray(image)
    if data.ndim != 3 or data.shape[2] not in (3, 4) or 0 in data.shape:
        raise InvalidInput(f"colour map must be an (H, W, 3) image, got shape {data.shape}")
    if data.dtype != np.uint8:
        data = np.round(np.clip(np.asarray(data, np.float64), 0.0, 1.0) * 255.0).astype(np.uint8)
    texture = ctx.texture((data.shape[1], data.shape[0]), 3, np.ascontiguousarray(data[::-1, :, :3]).tobytes())
    texture.filter = (moderngl.LINEAR, moderngl.LINEAR)  # smooth maps; trilinear costs the skin pass dearly
    return texture


class ModelRenderer:
    """A furry model and its scene, drawn with ModernGL (see the module docstring).

    ``model``: a ``FurModel`` (or look-alike, see :class:`ModelGeometry`); ``typesets``: one
    to three type sets for fur types 1, 2, 3 (``TypeSet`` or look-alikes with the same
    shell count; a type without a type set is drawn bald). The scene state is public and may be changed between frames:
    ``camera`` (:class:`OrbitCamera`), ``light`` (4,) (xyz, w = 1 position / 0 direction),
    ``light_colour``, ``wind`` (3,) world force, ``weights``, ``bend`` (vec4 uniform of
    eqs. 3.14/3.15), ``fur_colours`` (per type) and ``skin_colour``, multipliers of the
    colour map (``colour_map``, default the model's ``skin_image``: the fur's colour, read
    per vertex, and the skin's), ``exposure``, ``background``, the
    toggles ``show_skin``, ``show_shells``, ``show_fins``, ``show_whiskers`` (the thesis's B,
    S, F keys), ``dynamics`` (step the forces in :meth:`step`; with ``False`` the force is
    the wind alone), ``floor`` (the same draws with a constant-colour fragment shader:
    the fill-rate floor of ``furfit bench viewer``), ``cull_hidden`` (leave out triangles
    that add no pixel, see the module docstring), ``lod`` (level of detail, :func:`lod_plan`;
    on by default; ``lod_bias`` is added to the level; with it ``fade_edge_on``, on by
    default: shells above the skin fade out where the surface is seen edge-on,
    :meth:`_shell_fade`; and ``coarse_fur``, on by default: where the model's faces are small
    on screen its fins and shells above the skin are drawn on :attr:`coarse`, a
    :class:`CoarseMesh`, :meth:`_coarse_blend`), ``banks_shadow`` (eq. 2.5 instead of eq. 3.4 for fur over fur) and
    ``msaa`` (0, 2 or 4 samples in :meth:`framebuffer`; with samples the fur is drawn with
    alpha-to-coverage instead of blending) and ``animation`` (a clip of the model's rig,
    :meth:`set_animation`). After a frame, ``last_fin_count``,
    ``last_triangles`` (triangles submitted), ``last_lod`` (level per type) and ``last_coarse``
    (the coarse mesh's blend) say what it drew.

    Call :meth:`step` once per frame to advance the dynamics, then :meth:`render` with a
    framebuffer (the window's screen) or :meth:`render_image` for a numpy image.
    After editing the model's per-vertex data call :meth:`set_model`.
    """

    def __init__(
        self,
        ctx,
        model,
        typesets: Sequence,
        *,
        camera: OrbitCamera | None = None,
        light=None,
        wind=(0.0, 0.0, 0.0),
        weights: LightingWeights = LightingWeights(),
        bend: BendCoefficients = THESIS_BEND,
        fur_colours=None,
        skin_colour=None,
        colour_map=None,
        whiskers: Whiskers | None = None,
        dynamics: bool = True,
        per_pixel_lighting: bool = False,
        mipmaps: bool = False,
        background=(1.0, 1.0, 1.0),
        lod: bool = True,
        banks_shadow: bool = False,
        msaa: int = 0,
        shadows: bool = False,
        animation: str | None = None,
    ):
        typesets = list(typesets)
        if not 1 <= len(typesets) <= MAX_TYPES:
            raise InvalidInput(f"typesets must be one to three type sets, got {len(typesets)}")
        self.ctx = ctx
        make_current(ctx)
        self.textures = [TypeSetTextures(ctx, t, mipmaps=mipmaps) for t in typesets]
        counts = {t.shell_count for t in self.textures}
        if len(counts) != 1:
            raise InvalidInput(f"all type sets must have the same number of shells, got {sorted(counts)}")
        self.shell_count = counts.pop()
        manifests = [getattr(t, "manifest", None) or {} for t in typesets]
        self.type_weights = [float(m.get("weight", 0.0)) for m in manifests]
        self.type_thickness = [float((m.get("params") or {}).get("thickness", 0.5)) for m in manifests]
        if colour_map is None:
            colour_map = getattr(model, "skin_image", None)
        mapped = colour_map is not None
        self.fur_colours = [tuple(c) for c in (fur_colours or ([(1.0, 1.0, 1.0)] * MAX_TYPES if mapped else DEFAULT_FUR_COLOURS))]
        self.skin_colour = tuple(skin_colour or (MAPPED_SKIN_COLOUR if mapped else DEFAULT_SKIN_COLOUR))
        self.weights = weights
        self.bend = bend
        self.wind = np.asarray(wind, dtype=np.float64)
        self.gust = None  # seconds -> (3,) turbulent wind added to ``wind`` (furfit.model.gust_wind)
        self.clock = 0.0  # seconds stepped, the gust's time
        self.light_colour = (1.0, 1.0, 1.0)
        self.exposure = 1.0
        self.background = tuple(background)
        self.show_skin = self.show_shells = self.show_fins = self.show_whiskers = True
        self.dynamics = bool(dynamics) and _dynamics_available()
        self.floor = False
        self.per_pixel_lighting = bool(per_pixel_lighting)
        self.last_fin_count = self.last_triangles = 0
        self.cull_hidden = True
        self.fade_edge_on = True
        self.coarse_fur = True
        self.last_coarse = 0.0
        self.lod = bool(lod)
        self.lod_bias = 0.0
        self.banks_shadow = bool(banks_shadow)
        self.shadows = bool(shadows)
        self.ground_colour = (0.82, 0.80, 0.76)
        self._shadow_map = None
        if msaa not in MSAA_SAMPLES:
            raise InvalidInput(f"msaa must be one of {MSAA_SAMPLES} samples, got {msaa!r}")
        self.msaa = int(msaa)
        self._resolve_fbo = None
        self.last_lod = [0.0] * MAX_TYPES
        self.subshells = 1  # geometric shells per texture layer (beyond the thesis; see render_patch_gl)
        self._colour_map = _colour_map(ctx, colour_map)
        self._roots = roots_texture(ctx, [t.root_alpha for t in self.textures])
        self._forces = None
        self._own_fbo = None
        self._buffers: list = []
        self._vaos: dict = {}
        self._whiskers_given = whiskers
        self._dynamics = None
        self.coarse = None  # the coarse mesh (CoarseMesh, level of detail), made by set_model
        self.animation = None  # the playing clip (furfit.model.Animation) of the model's rig
        self.animation_time = 0.0  # seconds into it
        self.pose = None  # this frame's posed ModelGeometry while an animation plays
        self._joint_matrices = self._joint_texture = None
        self.set_model(model)
        self.set_animation(animation)
        self.camera = camera or OrbitCamera.framing(self.geometry.center, self.geometry.radius)
        self.light = np.asarray(light if light is not None else (*(self.geometry.center + 10.0 * self.geometry.radius), 1.0), dtype=np.float64)

    # --- model and GPU buffers ---------------------------------------------------
    def set_model(self, model) -> None:
        """(Re)build the GL buffers from ``model`` (after an edit of lengths, combing or types)."""
        geometry = ModelGeometry(model)
        make_current(self.ctx)
        for thing in self._buffers + list(self._vaos.values()):
            thing.release()
        self._buffers, self._vaos = [], {}
        self.geometry = geometry
        self.whiskers = self._whiskers_given if self._whiskers_given is not None else Whiskers.from_model(model)
        ctx = self.ctx
        self._fur_vbo = self._keep(ctx.buffer(geometry.fur_vertices.tobytes()))
        self._skin_vbo = self._keep(ctx.buffer(geometry.skin_vertices.tobytes()))
        self._skin_ibo = self._keep(ctx.buffer(geometry.triangles.tobytes()))
        # Per type: [room for every fin of the type | room for each layer's shell triangles],
        # written each frame. A type's faces are kept in surface order (``face_order``) and
        # each layer draws those of the frame's faces with more layers than it, in that order;
        # the shadow pass's faces are ordered by how many layers they draw (most first), so
        # that layer l draws a prefix of them.
        self._type_ibos, self._type_faces, self._shadow_ibos = [], [], []
        gl_uv = geometry.fur_vertices["fur_uv"][: len(geometry.skin_vertices)]
        for k in range(MAX_TYPES):
            faces = geometry.type_faces[k]
            faces = faces[np.argsort(geometry.face_rank[faces])]
            if k < len(self.textures) and len(faces):
                layers = self.textures[k].face_layers(gl_uv[geometry.triangles[faces]])
            else:
                layers = np.full(len(faces), self.shell_count)
            fin_room = int(geometry.type_edges[k].sum()) * 6
            buffer = self._keep(ctx.buffer(reserve=max((fin_room + 3 * len(faces) * self.shell_count) * 4, 4)))
            self._type_ibos.append((buffer, fin_room))
            self._type_faces.append((faces, layers))
            by_layers = np.argsort(-layers, kind="stable")
            self._shadow_ibos.append(self._keep(ctx.buffer(geometry.triangles[faces[by_layers]].tobytes() or b"\0" * 4)))
        self._skin_all_ibo = self._keep(ctx.buffer(geometry.triangles.tobytes()))
        # The coarse mesh (level of detail), per type as the model's: [room for every fin of the
        # type | room for each layer's shell triangles], its faces, their layers with hair and
        # the first layer its shells are drawn from.
        self.coarse = CoarseMesh.of(geometry, previous=self.coarse)
        self._coarse_ibos, self._coarse_faces, self._coarse_first = [], [], []
        if self.coarse is not None:
            coarse = self.coarse.geometry
            self._coarse_vbo = self._keep(ctx.buffer(coarse.fur_vertices.tobytes()))
            coarse_uv = coarse.fur_vertices["fur_uv"][: len(coarse.skin_vertices)]
            for k in range(MAX_TYPES):
                faces = coarse.type_faces[k]
                faces = faces[np.argsort(coarse.face_rank[faces])]
                layers = self.textures[k].face_layers(coarse_uv[coarse.triangles[faces]]) if k < len(self.textures) and len(faces) else np.full(len(faces), self.shell_count)
                fin_room = int(coarse.type_edges[k].sum()) * 6
                buffer = self._keep(ctx.buffer(reserve=max((fin_room + 3 * len(faces) * self.shell_count) * 4, 4)))
                self._coarse_ibos.append((buffer, fin_room))
                self._coarse_faces.append((faces, layers))
                self._coarse_first.append(self.coarse.first_layer(geometry, k + 1, self.shell_count))
        edge = geometry.edge_length
        self._median_edge = float(np.median(edge[edge > 0])) if (edge > 0).any() else 0.0
        low, high = geometry.positions.min(axis=0).astype(np.float64), geometry.positions.max(axis=0).astype(np.float64)
        reach = 2.5 * geometry.radius
        ground_y = low[1] - 1e-3 * geometry.radius
        corners = [(geometry.center[0] + sx * reach, ground_y, geometry.center[2] + sz * reach) for sx, sz in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        self._ground_vbo = self._keep(ctx.buffer(np.asarray(corners, np.float32).tobytes()))
        self._weights_vbo = None if geometry.skin_weights is None else self._keep(ctx.buffer(geometry.skin_weights.tobytes()))
        self._coarse_weights_vbo = None
        if geometry.rig is not None and self.coarse is not None:
            vertex = self.coarse.geometry.fur_vertices["vertex"]
            weights = np.zeros(len(vertex), SKIN_WEIGHTS)
            weights["joints"], weights["weights"] = geometry.rig.joints[vertex], geometry.rig.weights[vertex]
            self._coarse_weights_vbo = self._keep(ctx.buffer(weights.tobytes()))
        kinds = geometry.fur_type
        self._type_lengths = [float(geometry.length[kinds == k + 1].max(initial=0.0)) for k in range(MAX_TYPES)]
        self._whisker_vbo = None
        if self.whiskers is not None:
            # Rogue-hair thickness proportional to the fur type's (ch. 3.2.2): 1 + 3·thickness px.
            thickness = np.zeros(MAX_TYPES + 1)
            thickness[1 : 1 + len(self.type_thickness)] = self.type_thickness
            width = 1.0 + 3.0 * thickness[geometry.fur_type[self.whiskers.vertex]]
            self._whisker_width = width
            self._whisker_vbo = self._keep(ctx.buffer(self.whiskers.instances(geometry.positions, width).tobytes()))
        previous = self._dynamics
        self._dynamics = FurDynamics(geometry, self.type_weights) if _dynamics_available() else None
        if previous is not None and self._dynamics is not None and previous.state is not None and len(previous.mass) == len(self._dynamics.mass):
            self._dynamics.state = previous.state  # an edit keeps the fur's motion
        self.forces = np.broadcast_to(self.wind, geometry.positions.shape).copy()
        if self.animation is not None:
            if geometry.rig is None:
                self.set_animation(None)
            else:
                self.animation = geometry.rig.animation(self.animation.name)
                self._apply_pose()

    # --- animation (issue 19) ----------------------------------------------------
    def set_animation(self, name: str | None, time: float = 0.0) -> None:
        """Play the model rig's clip ``name`` from ``time`` seconds (looped): each
        :meth:`step` poses the model (the shaders skin skin, shells and fins with the joint
        matrices; the fins' eq. 3.1 test, the culling and the dynamics use the CPU-skinned
        vertices) and then advances the clip by ``dt``. ``None``: the bind pose, unskinned.
        A name the rig lacks raises InvalidInput listing the clips there."""
        if name is None:
            self.animation, self.pose, self._joint_matrices = None, None, None
            if self._whisker_vbo is not None:  # back to the bind pose's roots and directions
                self._whisker_vbo.write(self.whiskers.instances(self.geometry.positions, self._whisker_width).tobytes())
            return
        rig = self.geometry.rig
        if rig is None:
            raise InvalidInput(f"the model has no skeleton, so no animation {name!r}; prepare a skinned glTF: furfit prepare MODEL.glb -o MODEL.fo")
        self.animation = rig.animation(name)
        self.animation_time = float(time)
        self._apply_pose()

    def _apply_pose(self) -> None:
        """Pose the model at ``animation_time`` of the playing clip."""
        self.set_joint_matrices(self.geometry.rig.joint_matrices(self.animation, self.animation_time))

    def set_joint_matrices(self, matrices: np.ndarray) -> None:
        """Pose a skinned model with skinning matrices (J, 4, 4) K_j = G_j·IBM_j (what
        :meth:`Rig.joint_matrices` gives for a clip's time): the shaders' joint texture and
        the CPU-skinned geometry of the frame (:meth:`ModelGeometry.posed`)."""
        from ..model import skin_vertices

        geometry, rig = self.geometry, self.geometry.rig
        if rig is None:
            raise InvalidInput("the model has no skeleton to pose")
        self._joint_matrices = np.asarray(matrices, np.float64)
        positions, direction, normals = skin_vertices(self._joint_matrices, rig.joints, rig.weights, geometry.positions, geometry.direction, normals=geometry.normals)
        self.pose = geometry.posed(positions, normals, direction)

    @property
    def frame_geometry(self) -> ModelGeometry:
        """The geometry of this frame: the pose while an animation plays, else the model's."""
        return self.geometry if self.pose is None else self.pose

    def _drawn_faces(self, heights: tuple[float, ...] = _CULL_HEIGHTS, *, coarse: ModelGeometry | None = None) -> np.ndarray:
        """(1 + len(heights), F) bool: the faces (of the frame's ``coarse`` mesh, if given) GL
        might not cull this frame — front-facing (within :data:`CULL_MARGIN`) at the skin
        (row 0) and at each of ``heights`` up the hair (:func:`front_faces` per height)."""
        geometry = self.frame_geometry
        if coarse is not None:
            corners, model_vertex, triangles = coarse.corner_positions, self.coarse.corner_vertex, coarse.triangles
        else:
            corners, model_vertex, triangles = geometry.corner_positions, geometry.corner_vertex, geometry.triangles
        if not self.cull_hidden:
            return np.ones((1 + len(heights), len(triangles)), bool)
        eye = self.camera.rotation()[2] if self.camera.orthographic else self.camera.eye_position()
        return front_faces(corners, geometry.direction[model_vertex], self.forces[model_vertex], geometry.length[model_vertex],
                           triangles, eye, self.bend, orthographic=self.camera.orthographic, per_height=True, heights=heights)  # fmt: skip

    def _shell_fade(self, height: int) -> np.ndarray:
        """(V,) float32 in [0, 1]: per model vertex, the alpha multiplier of its shells above
        the skin, a smoothstep over :data:`EDGE_ON_FADE` of the width its faces are seen at,
        |N·V| (N its normal, V towards the eye) times its mean edge length in pixels
        (``height`` over the field of view, at its depth): 0 where the surface is seen
        edge-on (a face with 0 at all three corners draws no layer above the skin), 1 from
        there on, continuous, so that nothing pops."""
        geometry, camera = self.frame_geometry, self.camera
        back = camera.rotation()[2]
        tan_half = math.tan(camera.fov_y / 2.0)
        if camera.orthographic:
            facing = np.abs(geometry.normals @ back)
            pixels = height / (2.0 * camera.distance * tan_half)
        else:
            to_eye = camera.eye_position() - geometry.positions
            facing = np.abs(np.einsum("vi,vi->v", geometry.normals, to_eye)) / np.maximum(np.linalg.norm(to_eye, axis=1), 1e-30)
            pixels = height / (2.0 * np.maximum(to_eye @ back, 1e-9) * tan_half)  # per world unit at the vertex's depth
        low, high = EDGE_ON_FADE
        t = np.clip((facing * self.geometry.edge_length * pixels - low) / (high - low), 0.0, 1.0)
        return (t * t * (3.0 - 2.0 * t)).astype(np.float32)

    def _pixels_per_unit(self, height: int) -> float:
        """Pixels a world unit is seen at: at the model's centre for a perspective camera
        (``height`` pixels over the field of view)."""
        camera = self.camera
        half = camera.distance * math.tan(camera.fov_y / 2.0)
        if not camera.orthographic:
            half = max(float(np.linalg.norm(self.geometry.center - camera.eye_position())), 1e-9) * math.tan(camera.fov_y / 2.0)
        return height / (2.0 * half)

    def _type_length_pixels(self, k: int, height: int) -> float:
        """Fur type ``k``'s longest fur projected on screen, pixels."""
        return self._type_lengths[k] * self._pixels_per_unit(height)

    def _coarse_blend(self, height: int) -> float:
        """How far the fins and the layers above the skin have gone over to the coarse mesh,
        0 to 1: linear in the model's median edge on screen from :data:`COARSE_EDGE_PIXELS`'
        second value down to its first, so that nothing pops (0 with ``lod`` or ``coarse_fur``
        off). The model's fur fades out by it while the coarse mesh's fades in."""
        if not (self.lod and self.coarse_fur and self.coarse is not None):
            return 0.0
        low, high = COARSE_EDGE_PIXELS
        return float(np.clip((high - self._median_edge * self._pixels_per_unit(height)) / (high - low), 0.0, 1.0))

    def _keep(self, thing):
        self._buffers.append(thing)
        return thing

    def _vao(self, kind: str, k: int = 0, *, coverage: bool = False, coarse: bool = False):
        """The vertex array of ``kind`` (skin, fur per type, whiskers) for the current
        program set (full or floor; fur lit per vertex or per pixel; ``coverage``: fur whose
        layers stand for more or fewer than one, the level of detail's ``LOD_COVERAGE``);
        ``coarse``: type ``k``'s fur on the coarse mesh (the same program as on the model's)."""
        fragment = "floor.frag" if self.floor else None
        defines = ("SHADOW_MAP",) * (self.shadows and kind in ("skin", "fur", "ground"))
        if kind == "fur":
            defines += ("PER_PIXEL",) * self.per_pixel_lighting + ("BANKS_SHADOW",) * self.banks_shadow
            defines += self.textures[k].defines + ("LOD_COVERAGE",) * coverage
            # No depth writes: alpha 0 blends to no change, faster than discard on llvmpipe;
            # per-pixel lighting keeps the discard, which skips its normal-map fetch.
            defines += ("ALPHA_BLENDS_OUT",) * (not self.per_pixel_lighting)
        if kind.endswith("_depth"):  # the shadow pass: depth only (fur keeps its alpha test)
            fragment, defines = ("floor.frag" if kind == "skin_depth" else "fur.frag"), ()
        if kind in ("fur", "fur_depth") and self.subshells == 1:
            defines += ("LAYER_A_DRAW",)  # layer and shell height from uniforms, not varyings
        skinned = self._joint_matrices is not None and self._weights_vbo is not None and kind in ("skin", "skin_depth", "fur", "fur_depth")
        defines += ("SKINNING",) * skinned
        key = (kind, k, self.floor if not kind.endswith("_depth") else False, defines, coarse)
        if key not in self._vaos:
            ctx = self.ctx
            if kind == "skin":
                prog = program(ctx, "skin.vert", fragment or "skin.frag", defines)
                vao = ctx.vertex_array(prog, [vertex_content(prog, self._skin_vbo, *SKIN_FORMAT), *self._skin_content(prog, skinned)], self._skin_ibo)
            elif kind == "skin_depth":
                prog = program(ctx, "skin.vert", fragment, defines)
                vao = ctx.vertex_array(prog, [vertex_content(prog, self._skin_vbo, *SKIN_FORMAT), *self._skin_content(prog, skinned)], self._skin_all_ibo)
            elif kind in ("fur", "fur_depth"):
                prog = program(ctx, "fur.vert", fragment or "fur.frag", defines)
                if coarse:
                    vbo, weights, ibo = self._coarse_vbo, self._coarse_weights_vbo, self._coarse_ibos[k][0]
                else:
                    vbo, weights, ibo = self._fur_vbo, self._weights_vbo, self._type_ibos[k][0] if kind == "fur" else self._shadow_ibos[k]
                vao = ctx.vertex_array(prog, [vertex_content(prog, vbo, *FUR_FORMAT), *self._skin_content(prog, skinned, weights)], ibo, index_element_size=4)
            elif kind == "ground":
                prog = program(ctx, "ground.vert", fragment or "ground.frag", defines)
                vao = ctx.vertex_array(prog, [(self._ground_vbo, "3f", "in_position")])
            else:
                prog = program(ctx, "whisker.vert", fragment or "whisker.frag")
                vao = ctx.vertex_array(prog, [vertex_content(prog, self._whisker_vbo, *Whiskers.FORMAT)])
            self._vaos[key] = vao
        return self._vaos[key]

    def _skin_content(self, prog, skinned: bool, weights=None) -> list:
        """The joints-and-weights buffer (default the model's GL vertices') of a skinning
        program's vertex array (none unskinned)."""
        return [vertex_content(prog, self._weights_vbo if weights is None else weights, *SKIN_WEIGHTS_FORMAT)] if skinned else []

    # --- per frame ---------------------------------------------------------------
    def step(self, dt: float = 1.0 / 30.0) -> None:
        """Advance the fur's forces by one frame of ``dt`` seconds (the wind alone when
        dynamics are off or unavailable); while an animation plays, first pose the model
        at the clip's time (its motion drives eqs. 3.8–3.11), then advance the clip by ``dt``."""
        wind = self.wind if self.gust is None else self.wind + np.asarray(self.gust(self.clock), np.float64)  # eq. 3.12's Ev
        self.clock += dt
        if self.animation is not None:
            self._apply_pose()
            self.animation_time += dt
        if self.dynamics and self._dynamics is not None:
            self.forces = self._dynamics.step(self.camera, dt, wind, self.pose)
        else:
            self.forces = np.broadcast_to(wind, self.geometry.positions.shape).copy()

    def _draw_mesh_fins(self, k: int, meshes, layer: int) -> None:
        """Type ``k``'s fins of each of ``meshes`` (the model's, the coarse one's: (coarse?,
        index count, _, fade-out)) as the sub-fins below ``layer``. A coarse fin stands for
        several of the model's (eq. 3.1 picks edges in a band of angles, where a mesh with
        longer edges has fewer): its alpha a becomes 1 − (1 − a)^(2^:data:`COARSE_FIN_SQUARINGS`),
        as the level of detail thickens the layers it keeps."""
        for is_coarse, count, _, fade_out in meshes:
            if count:
                vao = self._vao("fur", k, coverage=is_coarse, coarse=is_coarse)
                if is_coarse:
                    set_uniform(vao.program, "coverage_squarings", COARSE_FIN_SQUARINGS)
                    set_uniform(vao.program, "coverage_blend", 0.0)
                set_uniform(vao.program, "mesh_fade_out", fade_out)
                self._draw_fins(vao, count, layer)

    def _draw_fins(self, vao, count: int, layer: int) -> None:
        """The frame's ``count`` fin indices as the sub-fins below ``layer``, culling off."""
        import moderngl

        set_uniform(vao.program, "first_layer", layer)
        set_uniform(vao.program, "drawing_fins", 1)
        self.ctx.disable(moderngl.CULL_FACE)
        vao.render(moderngl.TRIANGLES, vertices=count)
        self.ctx.enable(moderngl.CULL_FACE)
        set_uniform(vao.program, "drawing_fins", 0)
        self.last_triangles += count // 3

    def _shell_ranges(self, buffer, offset: int, triangles, corner_vertex, faces, face_layers, drawn, layers, shell_fade, textures) -> dict:
        """Write each of ``layers``' shell triangles into ``buffer`` from index ``offset`` and
        return {layer: (first index, count)}: of ``faces`` (into ``triangles`` (F, 3), GL
        vertices of model vertices ``corner_vertex``) those facing the eye in a row of
        ``drawn`` (rows, F) with more than the layer in ``face_layers``, in surface order;
        one faded out at all three corners (``shell_fade`` (V,), or None) draws layer 0 only."""
        keep = drawn[:, faces].any(axis=0)
        shells = triangles[faces[keep]]
        face_layers = face_layers[keep] if self.cull_hidden else np.full(len(shells), textures.layers)
        if shell_fade is not None:
            faded = faded_out(shell_fade, corner_vertex[shells])
            face_layers = np.where(faded, np.minimum(face_layers, 1), face_layers)
        ranges = {}
        for layer in layers:
            layer_shells = shells[face_layers > layer]
            if len(layer_shells):
                buffer.write(layer_shells.tobytes(), offset=offset * 4)
                ranges[layer] = (offset, layer_shells.size)
                offset += layer_shells.size
        return ranges

    def _fur_uniforms(self, prog, k: int, view_projection, eye) -> None:
        """The uniforms of fur type ``k``'s program (textures bound to their units)."""
        textures = self.textures[k]
        self._common_uniforms(prog, view_projection, eye)
        textures.bind(prog)
        self._colour_map.use(1)
        set_uniform(prog, "colour_map", 1)
        set_uniform(prog, "subshells", self.subshells)
        set_uniform(prog, "shells", self.shell_count)
        set_uniform(prog, "fur_type", float(k + 1))
        set_uniform(prog, "depth_bias", FUR_DEPTH_BIAS)
        set_uniform(prog, "fur_colour", self.fur_colours[k])
        set_uniform(prog, "density", textures.density)
        set_uniform(prog, "shell_layers", textures.shell_layers)
        set_uniform(prog, "fin_layers", textures.fin_layers)
        set_uniform(prog, "edge_fade", int(self.lod and self.fade_edge_on))
        set_uniform(prog, "mesh_fade_out", 0.0)

    def _shadow_pass(self, plans) -> None:
        """Draw the skin and the shells (every face, the frame's layers) into the shadow
        map from the key light, depth writes on; the frame's programs then read it."""
        import moderngl

        from ._shadow import ShadowMap, light_view_projection

        ctx = self.ctx
        if self._shadow_map is None:
            self._shadow_map = ShadowMap(ctx)
        shadow = self._shadow_map
        matrix = light_view_projection(self.light, self.geometry.center, self.geometry.radius)
        self._shadow_matrix = matrix
        shadow.fbo.use()
        ctx.viewport = (0, 0, shadow.size, shadow.size)
        shadow.fbo.clear(depth=1.0)
        ctx.disable(moderngl.BLEND | moderngl.CULL_FACE)
        light_eye = np.append(self.light[:3] - self.geometry.center if self.light[3] > 0.5 else self.light[:3], 0.0)
        light_eye[:3] /= max(np.linalg.norm(light_eye[:3]), 1e-12)
        if self.show_skin:
            vao = self._vao("skin_depth")
            self._common_uniforms(vao.program, matrix, light_eye)
            vao.render(moderngl.TRIANGLES)
        if self.show_shells:
            for k, textures in enumerate(self.textures):
                faces, face_layers = self._type_faces[k]
                if not len(faces):
                    continue
                vao = self._vao("fur_depth", k)
                prog = vao.program
                self._fur_uniforms(prog, k, matrix, light_eye)
                set_uniform(prog, "edge_fade", 0)  # the light sees every shell
                set_uniform(prog, "fin_span", plans[k][0])
                for layer, coverage in plans[k][1]:
                    count = 3 * int((face_layers > layer).sum())
                    if coverage > 0.0 and layer < textures.shell_layers and count:
                        set_uniform(prog, "first_layer", layer)  # depth only: coverage would change no discard
                        vao.render(moderngl.TRIANGLES, vertices=count, instances=self.subshells)

    def _common_uniforms(self, prog, view_projection, eye) -> None:
        set_uniform(prog, "view_projection", view_projection)
        set_uniform(prog, "eye", eye)
        set_uniform(prog, "light", self.light)
        set_uniform(prog, "light_colour", self.light_colour)
        set_uniform(prog, "exposure", self.exposure)
        set_uniform(prog, "forces", 2)
        set_uniform(prog, "joint_matrices", JOINT_UNIT)
        for name, value in self._frame_uniforms.items():
            set_uniform(prog, name, value)
        if self._shadow_map is not None and self.shadows:
            self._shadow_map.texture.use(5)
            set_uniform(prog, "shadow_map", 5)
            set_uniform(prog, "shadow_matrix", self._shadow_matrix)
            set_uniform(prog, "shadow_bias", self._shadow_map.bias())

    def render(self, target=None) -> None:
        """Draw one frame into framebuffer ``target`` (default: this renderer's own, see
        :meth:`render_image`), over its whole size."""
        import moderngl

        ctx = self.ctx
        make_current(ctx)
        check_bend(self.bend)
        # The scene's equinox modules, read once a frame for every program's uniforms.
        self._frame_uniforms = {"bend": np.asarray(self.bend.as_tuple()), **weight_uniforms(self.weights)}
        fbo = target if target is not None else self._own_fbo
        if fbo is None:
            raise InvalidInput("render() needs a target framebuffer (or use render_image)")
        width, height = fbo.size
        fbo.use()
        ctx.viewport = (0, 0, width, height)
        fbo.clear(*self.background, 1.0, depth=1.0)
        view_projection = self.camera.view_projection(width / max(height, 1))
        eye = self.camera.eye_uniform()
        shell_fade = self._shell_fade(height) if self.lod and self.fade_edge_on else None  # --lod off: every shell
        self._forces = force_texture(ctx, self.forces, self._forces, shell_fade)
        self._forces.use(2)
        if self._joint_matrices is not None:
            self._joint_texture = joint_texture(ctx, self._joint_matrices, self._joint_texture)
            self._joint_texture.use(JOINT_UNIT)
        ctx.enable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        ctx.disable(moderngl.BLEND)
        ctx.depth_func = "<="
        ctx.front_face = "ccw"

        self.last_triangles = 0
        plans, cull_rows = [], []
        for k, textures in enumerate(self.textures):
            level = lod_level(self._type_length_pixels(k, height) / self.shell_count, bias=self.lod_bias) if self.lod else 0.0
            self.last_lod[k] = level
            plans.append(lod_plan(level, textures.shell_layers, textures.fin_layers))
            cull_rows.append(back_face_rows(plans[-1][1], textures.shell_layers, self.shell_count))
        coarse_blend = self.last_coarse = self._coarse_blend(height)
        fine_rows = cull_rows  # the model's faces, only up to the coarse mesh's first layer once it has taken over
        if coarse_blend >= 1.0:
            fine_rows = [back_face_rows([(layer, c) for layer, c in plan if layer < self._coarse_first[k]], t.shell_layers, self.shell_count)
                         for k, ((_, plan), t) in enumerate(zip(plans, self.textures))]  # fmt: skip
        drawn = self._drawn_faces(_CULL_HEIGHTS[: max(fine_rows, default=1) - 1])  # only the heights some type needs
        coarse = None  # the frame's coarse mesh, while the level of detail draws with it
        if coarse_blend > 0.0:
            coarse = self.coarse.geometry if self.pose is None else self.coarse.posed(self.pose)
            coarse_drawn = self._drawn_faces(_CULL_HEIGHTS[: max(cull_rows, default=1) - 1], coarse=coarse)
        if self.shadows:
            self._shadow_pass(plans)
            fbo.use()
            ctx.viewport = (0, 0, width, height)
            ctx.enable(moderngl.CULL_FACE)
        if self.show_skin:
            vao = self._vao("skin")
            self._common_uniforms(vao.program, view_projection, eye)
            self._roots.use(4)
            set_uniform(vao.program, "roots", 4)
            self._colour_map.use(1)
            set_uniform(vao.program, "skin_map", 1)
            set_uniform(vao.program, "skin_colour", self.skin_colour)
            order = self.geometry.face_order
            skin = self.geometry.triangles[order[drawn[0][order]]]  # facing at the skin
            self._skin_ibo.write(skin.tobytes())
            vao.render(moderngl.TRIANGLES, vertices=skin.size)
            self.last_triangles += len(skin)

        if self.shadows:  # the floor that receives the shadow
            vao = self._vao("ground")
            self._common_uniforms(vao.program, view_projection, eye)
            set_uniform(vao.program, "ground_colour", self.ground_colour)
            ctx.disable(moderngl.CULL_FACE)
            vao.render(moderngl.TRIANGLE_FAN, vertices=4)
            ctx.enable(moderngl.CULL_FACE)

        if self.show_whiskers and self._whisker_vbo is not None:
            if self.pose is not None:  # a few roots: posed on the CPU, their directions turned with them
                from ..model import skin_vertices

                rig, roots = self.geometry.rig, self.whiskers.vertex
                instances = self.whiskers.instances(self.pose.positions, self._whisker_width)
                _, instances["direction"] = skin_vertices(self._joint_matrices, rig.joints[roots], rig.weights[roots], self.geometry.positions[roots], instances["direction"])
                self._whisker_vbo.write(instances.tobytes())
            vao = self._vao("whiskers")
            self._common_uniforms(vao.program, view_projection, eye)
            set_uniform(vao.program, "viewport", (float(width), float(height)))
            ctx.disable(moderngl.CULL_FACE)
            vao.render(moderngl.TRIANGLE_STRIP, vertices=16, instances=len(self.whiskers.vertex))
            ctx.enable(moderngl.CULL_FACE)

        none = np.zeros(0, np.int64)
        fins = select_fins(self.frame_geometry, self.camera) if self.show_fins and coarse_blend < 1.0 else none
        coarse_fins = select_fins(coarse, self.camera) if self.show_fins and coarse is not None else none
        self.last_fin_count = 0
        # (coarse?, the frame's geometry, the model vertex of its GL vertices, its fins, its faces facing the eye,
        #  their rows per type, per type its index buffer and fin room, its faces and their layers)
        mesh_sources = [(False, self.frame_geometry, self.geometry.corner_vertex, fins, drawn, fine_rows, self._type_ibos, self._type_faces)]
        if coarse is not None:
            mesh_sources.append((True, coarse, self.coarse.corner_vertex, coarse_fins, coarse_drawn, cull_rows, self._coarse_ibos, self._coarse_faces))
        if self.msaa:
            ctx.enable_direct(GL_SAMPLE_ALPHA_TO_COVERAGE)  # alpha picks the samples covered: no blending
        else:
            ctx.enable(moderngl.BLEND)
            ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
        fbo.depth_mask = False  # fur without depth writes (fig. 5.7): ModernGL's Context has no depth_mask, the framebuffer has
        for k, textures in enumerate(self.textures):
            span, shell_plan = plans[k]
            drawable = [layer for layer, coverage in shell_plan if coverage > 0.0 and layer < textures.shell_layers] if self.show_shells else []
            # The coarse mesh's fins, and its shells from first_coarse up, fade in as the model's fade out.
            first_coarse = self._coarse_first[k] if coarse is not None else self.shell_count
            meshes = []  # (coarse?, fin indices written, {layer: (first index, count)}, how far it fades out)
            for is_coarse, geometry, corner_vertex, mesh_fins, facing, rows, ibos, type_faces in mesh_sources:
                (buffer, fin_room), (faces, face_layers) = ibos[k], type_faces[k]
                type_fins = mesh_fins[geometry.type_edges[k][mesh_fins]]
                fin_indices = geometry.fin_indices[type_fins].reshape(-1)
                self.last_fin_count += len(type_fins)
                if len(fin_indices):
                    buffer.write(fin_indices.tobytes())
                if is_coarse:
                    layers = [layer for layer in drawable if layer >= first_coarse]
                else:
                    layers = [layer for layer in drawable if layer < first_coarse or coarse_blend < 1.0]
                ranges = self._shell_ranges(buffer, fin_room, geometry.triangles, corner_vertex, faces, face_layers, facing[: rows[k]], layers, shell_fade, textures)
                fade_out = (1.0 - coarse_blend if is_coarse else coarse_blend) if coarse is not None else 0.0
                meshes.append((is_coarse, len(fin_indices), ranges, fade_out))
            if not any(count or ranges for _, count, ranges, _ in meshes):
                continue
            vao = self._vao("fur", k)
            prog = vao.program
            self._fur_uniforms(prog, k, view_projection, eye)
            # From level 1 on each fin is one quad up to the fin map's last hair row, drawn
            # before the type's shells (the thesis's per-layer interleave kept at level 0).
            whole_fins = span > 1
            fin_span = max(textures.fin_layers - 1, 1) if whole_fins else span
            set_uniform(prog, "fin_span", fin_span)
            # The LOD_COVERAGE program: layers standing for other than one, the coarse mesh's fins.
            covered = self._vao("fur", k, coverage=True).program if coarse is not None or any(c != 1.0 for _, c in shell_plan) else None
            if covered is not None:
                self._fur_uniforms(covered, k, view_projection, eye)
                set_uniform(covered, "fin_span", fin_span)
            if whole_fins:
                self._draw_mesh_fins(k, meshes, fin_span)
            for layer, coverage in shell_plan:
                if not whole_fins and layer >= 1 and layer - span < textures.fin_layers - 1:
                    self._draw_mesh_fins(k, meshes, layer)
                for is_coarse, _, ranges, fade_out in meshes:
                    if layer not in ranges:
                        continue
                    shell_vao = self._vao("fur", k, coverage=coverage != 1.0, coarse=is_coarse)
                    if coverage != 1.0:
                        set_uniform(covered, "coverage_squarings", int(round(math.log2(span))))
                        set_uniform(covered, "coverage_blend", coverage / span - 1.0)
                    set_uniform(shell_vao.program, "mesh_fade_out", fade_out if layer >= first_coarse else 0.0)
                    set_uniform(shell_vao.program, "first_layer", layer)
                    first, count = ranges[layer]
                    shell_vao.render(moderngl.TRIANGLES, vertices=count, first=first, instances=self.subshells)
                    self.last_triangles += count // 3
        fbo.depth_mask = True
        ctx.disable(moderngl.BLEND)
        ctx.disable_direct(GL_SAMPLE_ALPHA_TO_COVERAGE)
        if fbo is self._own_fbo and self._resolve_fbo is not None:
            ctx.copy_framebuffer(self._resolve_fbo, fbo)

    def framebuffer(self, size: tuple[int, int]):
        """This renderer's own RGBA8 + depth framebuffer of ``size`` = (width, height), with
        ``msaa`` samples (then :meth:`render` resolves it into a single-sample one that
        :meth:`render_image` reads)."""
        make_current(self.ctx)
        if self._own_fbo is None or self._own_fbo.size != tuple(size) or self._own_fbo.samples != self.msaa:
            self._release_fbo()
            ctx = self.ctx
            size = tuple(size)
            self._own_fbo = ctx.framebuffer([ctx.renderbuffer(size, 4, samples=self.msaa)], ctx.depth_renderbuffer(size, samples=self.msaa))
            if self.msaa:
                self._resolve_fbo = ctx.framebuffer([ctx.renderbuffer(size, 4)])
        return self._own_fbo

    def render_image(self, size: tuple[int, int] = (640, 480)) -> np.ndarray:
        """Render into an RGBA8 framebuffer of ``size`` (width, height); returns
        (H, W, 3) float32 in [0, 1], row 0 at the top."""
        fbo = self.framebuffer(size)
        previous = self.ctx.fbo or self.ctx.detect_framebuffer(0)
        self.render(fbo)
        image = read_rgb(self._resolve_fbo or fbo, components=4, dtype="f1")
        previous.use()
        return image

    def _release_fbo(self) -> None:
        if self._own_fbo is not None:
            if self.ctx.fbo is self._own_fbo or self.ctx.fbo is self._resolve_fbo:
                # Never leave a released framebuffer bound: ModernGL would re-bind it
                # for the next caller (``ctx.fbo``), whose draws then fail.
                self.ctx.detect_framebuffer(0).use()
            for fbo in (self._own_fbo, self._resolve_fbo):
                if fbo is not None:
                    for attachment in (*fbo.color_attachments, fbo.depth_attachment):
                        if attachment is not None:
                            attachment.release()
                    fbo.release()
            self._own_fbo = self._resolve_fbo = None

    def release(self) -> None:
        """Free every GL object this renderer made (programs stay cached per context)."""
        make_current(self.ctx)
        self._release_fbo()
        for thing in self._buffers + list(self._vaos.values()):
            thing.release()
        self._buffers, self._vaos = [], {}
        for thing in (*self.textures, self._colour_map, self._roots, self._forces, self._shadow_map, self._joint_texture):
            if thing is not None:
                thing.release()

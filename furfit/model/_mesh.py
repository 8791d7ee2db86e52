"""Furry models: :class:`FurModel`, mesh preparation and per-vertex fur.

FurMak's second job (thesis ch. 3.3.4 and 4.3) turns a triangle mesh into a furry model:

* a second set of texture coordinates for the repeating fur maps, by cube S-mapping with
  intermediate-surface O-mapping: each vertex casts a ray along its normal to the
  bounding cube (eq. 4.2 ``t = −(P0·N + d)/(V·N)``) and takes the face hit first; the
  point on that face is eq. 4.3's hit ``P = P0 + t·V`` (the thesis's listing, mapping
  "normal") or the vertex projected straight onto the face (the intermediate-surface-
  normal O-mapping of ch. 2.4.1, mapping "projection": even texel density, no
  amplification of noisy scan normals), mapped by eq. 4.4 ``T = (T0 − minDim)/(maxDim −
  minDim)·sfact``; then the per-polygon correction of ch. 4.3.3: a triangle whose three
  vertices chose different faces is mapped as a whole to the cube face best aligned with
  its normal, which adds new texture coordinates;
* per-vertex fur length, fur type (0 bald, 1–3 the model's three type sets), combed hair
  direction and mass, set without an editor from uniform values, arrays, a painted image
  looked up through the colour coordinates, or rules (:class:`ByHeight`,
  :class:`ByDistance`, :class:`ByRegion`);
* every edge with its two faces, for the fins' silhouette test (eq. 3.1).

Furfit's choices where the thesis is loose (documented in docs/fo-format.md):

* The default O-mapping is "projection" (the ch. 3.3.4 design; the listing's "normal"
  scrambles the checkerboard on a scanned mesh, see docs/fo-format.md).
* The cube is centred on the model's bounding box with side = the largest extent, so
  ``sfact`` is "fur repeats per model size" whatever the model's position (the thesis's
  global minDim/maxDim over all coordinates depends on where the model sits).
* The face hit first is the one with the smallest ray distance ``t`` (the text; the
  listing compared the hit points' magnitudes).
* Each cube face maps to [0, sfact]² oriented so that (u, v, outward normal) is
  right-handed, i.e. the fur maps' tangent frame is never mirrored.
* With "normal", a vertex re-mapped by the correction to a face its normal points away
  from (or grazes) would hit that plane far away or never; its ray distance is computed with the
  cosine clamped to :data:`REMAP_MIN_COSINE`, which bounds the stretch.
* New texture coordinates are shared by every corrected triangle that re-maps the same
  vertex to the same face (the thesis added one per triangle), so corrected regions
  stay continuous.
* A mesh without texture coordinates gets colour coordinates from the cube projection
  laid out as a 3×2 atlas (+x, −x, +y on the top row of the image, −y, +z, −z
  below), each cell with a small margin.

Colour coordinates follow the OBJ/GL convention: v = 0 is the bottom row of an image.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time
from typing import Any, Sequence, Union

import numpy as np
from jaxtyping import Float, Int

from .._errors import CorruptFile, InvalidInput, check_limit, check_range

#: Fur type 0 is bald; 1, 2 and 3 are the model's first, second and third type set.
BALD = 0
FUR_TYPES = 3
#: One whisker (thesis ch. 3.2.2 "rogue hair", FurGLe's ``fWhisker``): the vertex it grows
#: from (0-based) and its length in world units; it points along the vertex's direction.
WHISKER_DTYPE = np.dtype([("vertex", "<i4"), ("length", "<f4")])
#: Cube faces in the order 0 +x, 1 −x, 2 +y, 3 −y, 4 +z, 5 −z.
CUBE_FACE_NAMES = ("+x", "-x", "+y", "-y", "+z", "-z")
#: Smallest cosine between a re-mapped vertex's normal and its new face (see module doc).
REMAP_MIN_COSINE = 0.25
#: Margin of each colour-atlas cell, as a fraction of the cell.
ATLAS_MARGIN = 0.02
#: Triangles with area below this fraction of (model size)² are degenerate.
DEGENERATE_AREA = 1e-14

# Per cube face: the axis and direction of fur u and of fur v (u × v = outward normal).
_U_AXIS = np.array([2, 2, 0, 0, 0, 0])
_U_FLIP = np.array([True, False, False, False, False, True])
_V_AXIS = np.array([1, 1, 2, 2, 1, 1])
_V_FLIP = np.array([False, False, True, False, False, False])


def _unit_rows(name: str, array, count: int, *, owner: str = "FurModel") -> np.ndarray:
    """(count, 3) float32 unit vectors; rows already unit to 1e-5 are kept bit for bit."""
    data = np.array(array, dtype=np.float64)
    if data.shape != (count, 3):
        raise InvalidInput(f"{owner}.{name} must have shape ({count}, 3), got {data.shape}")
    if not np.isfinite(data).all():
        raise InvalidInput(f"{owner}.{name} has NaN or infinite values (row {int(np.argwhere(~np.isfinite(data))[0, 0])})")
    # Scale each row by its largest component first: (1e200, 1e200, 1e200) is finite but
    # its norm overflows float64.
    scale = np.abs(data).max(axis=1) if len(data) else np.zeros(0)
    scaled = data / np.where(scale > 0.0, scale, 1.0)[:, None]
    scaled_norm = _row_norms(scaled)
    norm = scale * scaled_norm
    if (norm < 1e-12).any():
        raise InvalidInput(f"{owner}.{name} has a zero vector (row {int(np.argmax(norm < 1e-12))})")
    off = ~(np.abs(norm - 1.0) <= 1e-5)
    result = np.array(array, dtype=np.float32)
    result[off] = (scaled[off] / scaled_norm[off, None]).astype(np.float32)
    return result


def _float_array(name: str, array, shape: tuple, *, low: float | None = None) -> np.ndarray:
    data = np.array(array, dtype=np.float32)
    if data.shape != shape:
        raise InvalidInput(f"FurModel.{name} must have shape {shape}, got {data.shape}")
    if not np.isfinite(data).all():
        raise InvalidInput(f"FurModel.{name} has NaN or infinite values")
    if low is not None and data.size and data.min() < low:
        raise InvalidInput(f"FurModel.{name} must be >= {low:g}, got {float(data.min()):g}")
    return data


def _index_array(name: str, array, shape: tuple, bound: int, *, allow_missing: bool = False) -> np.ndarray:
    data = np.asarray(array)
    if data.shape != shape:
        raise InvalidInput(f"FurModel.{name} must have shape {shape}, got {data.shape}")
    if data.size and not np.issubdtype(data.dtype, np.integer):
        raise InvalidInput(f"FurModel.{name} must hold integers, got {data.dtype}")
    data = data.astype(np.int32)
    low = -1 if allow_missing else 0
    if data.size and (data.min() < low or data.max() >= bound):
        raise InvalidInput(f"FurModel.{name} indices must be in [{low}, {bound}), got {int(data.min())}..{int(data.max())}")
    return data


def _frozen(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


@dataclasses.dataclass(frozen=True, eq=False, kw_only=True)
class FurModel:
    """A furry mesh (thesis fig. 4.8, FurGLe's ``fObject``). Arrays are numpy and read-only.

    ``positions (V, 3) float32`` world units; ``normals (V, 3) float32`` unit;
    ``length (V,) float32`` fur length in world units; ``fur_type (V,) int8``, 0 bald and
    1, 2, 3 the model's first, second and third type set; ``direction (V, 3) float32``
    the combed hair direction, unit (default: the normal); ``mass (V,) float32`` for the
    dynamics (default 1); ``tex_coords (T, 4) float32`` (colour u, colour v, fur u, fur
    v): colour coordinates in [0, 1] with v = 0 at the image's bottom, fur coordinates in
    fur-map repeats; ``faces (F, 3) int32`` vertex indices, counter-clockwise seen from
    outside; ``face_tex (F, 3) int32`` tex-coord indices of the same corners;
    ``edges (E, 4) int32`` (v0, v1, face0, face1) with face1 = −1 on a boundary edge and
    v0 → v1 the edge's direction in face0 (computed from ``faces`` when omitted); the
    extension data ``whiskers (W,)`` of :data:`WHISKER_DTYPE`, ``skin_texture`` (the
    colour image's file name, relative to the .fo's folder), ``skin_image (H, W, 3)
    uint8`` (its pixels, row 0 at the top, or ``None``) and ``rig`` (a
    :class:`~furfit.model.Rig` bound to the V vertices: skeleton, joint weights and
    animations of a skinned glTF, or ``None``).
    """

    positions: Float[np.ndarray, "V 3"]
    normals: Float[np.ndarray, "V 3"]
    length: Float[np.ndarray, " V"]
    fur_type: Int[np.ndarray, " V"]
    tex_coords: Float[np.ndarray, "T 4"]
    faces: Int[np.ndarray, "F 3"]
    face_tex: Int[np.ndarray, "F 3"]
    direction: Float[np.ndarray, "V 3"] | None = None
    mass: Float[np.ndarray, " V"] | None = None
    edges: Int[np.ndarray, "E 4"] | None = None
    whiskers: np.ndarray | None = None
    skin_texture: str | None = None
    skin_image: np.ndarray | None = None
    rig: Any = None

    def __post_init__(self):
        with np.errstate(over="ignore"):  # beyond float32 becomes inf, refused just below
            positions = np.array(self.positions, dtype=np.float32)
        if positions.ndim != 2 or positions.shape[1] != 3 or len(positions) == 0:
            raise InvalidInput(f"FurModel.positions must have shape (V, 3) with V >= 1, got {positions.shape}")
        if not np.isfinite(positions).all():
            raise InvalidInput("FurModel.positions has NaN, infinite or beyond-float32 values")
        V = len(positions)
        faces = np.asarray(self.faces)
        if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
            raise InvalidInput(f"FurModel.faces must have shape (F, 3) with F >= 1, got {faces.shape}")
        F = len(faces)
        with np.errstate(over="ignore"):
            tex = np.array(self.tex_coords, dtype=np.float32)
        if tex.ndim != 2 or tex.shape[1] != 4 or len(tex) == 0:
            raise InvalidInput(f"FurModel.tex_coords must have shape (T, 4) with T >= 1, got {tex.shape}")
        tex = _float_array("tex_coords", tex, tex.shape)
        fur_type = np.asarray(self.fur_type)
        if fur_type.shape != (V,) or (fur_type.size and not np.issubdtype(fur_type.dtype, np.integer)):
            raise InvalidInput(f"FurModel.fur_type must be ({V},) integers, got {fur_type.shape} {fur_type.dtype}")
        if fur_type.min() < 0 or fur_type.max() > FUR_TYPES:
            raise InvalidInput(f"FurModel.fur_type must be in 0..{FUR_TYPES}, got {int(fur_type.min())}..{int(fur_type.max())}")
        normals = _unit_rows("normals", self.normals, V)
        fields: dict[str, Any] = {
            "positions": positions,
            "normals": normals,
            "length": _float_array("length", self.length, (V,), low=0.0),
            "fur_type": fur_type.astype(np.int8),
            "tex_coords": tex,
            "faces": _index_array("faces", faces, (F, 3), V),
            "face_tex": _index_array("face_tex", self.face_tex, (F, 3), len(tex)),
            "direction": normals.copy() if self.direction is None else _unit_rows("direction", self.direction, V),
            "mass": np.ones(V, np.float32) if self.mass is None else _float_array("mass", self.mass, (V,), low=0.0),
        }
        if self.edges is None:
            fields["edges"] = build_edges(fields["faces"], V).edges
        else:
            shape = np.shape(self.edges)
            edges = _index_array("edges", self.edges, (shape[0] if len(shape) == 2 else -1, 4), max(V, F), allow_missing=True)
            if edges.size and (edges[:, :3].min() < 0 or edges[:, :2].max() >= V or edges[:, 2:].max() >= F):
                raise InvalidInput("FurModel.edges must hold vertex indices < V and face indices < F (face1 may be -1)")
            fields["edges"] = edges
        fields["whiskers"] = _whiskers(self.whiskers, V)
        if self.skin_texture is not None:
            name = self.skin_texture
            if not isinstance(name, str) or not name.strip() or any(c in name for c in "\r\n\0") or name != name.strip():
                raise InvalidInput(f"FurModel.skin_texture must be a one-line file name, got {name!r}")
        if self.skin_image is not None:
            image = np.array(self.skin_image)
            if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8 or 0 in image.shape:
                raise InvalidInput(f"FurModel.skin_image must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
            fields["skin_image"] = image
        if self.rig is not None:
            from ._skin import Rig

            if not isinstance(self.rig, Rig) or len(self.rig.joints) != V:
                raise InvalidInput(f"FurModel.rig must be a Rig bound to the model's {V} vertices")
        for name, value in fields.items():
            object.__setattr__(self, name, _frozen(value) if isinstance(value, np.ndarray) else value)

    # --- counts and derived data -------------------------------------------------------
    @property
    def vertex_count(self) -> int:
        return len(self.positions)

    @property
    def face_count(self) -> int:
        return len(self.faces)

    @functools.cached_property
    def face_normals(self) -> Float[np.ndarray, "F 3"]:
        """(F, 3) float32 unit normals of the faces (zero for a zero-area face)."""
        return _frozen(_face_normals(self.positions.astype(np.float64), self.faces)[0].astype(np.float32))

    @functools.cached_property
    def fin_edges(self) -> Int[np.ndarray, "E2 4"]:
        """The edges that carry fins: every edge except those with both ends bald, as
        (v0, v1, face0, face1 or −1); the viewer draws the fin when eq. 3.1 holds."""
        keep = (self.fur_type[self.edges[:, 0]] != BALD) | (self.fur_type[self.edges[:, 1]] != BALD)
        return _frozen(self.edges[keep])

    @property
    def boundary_edges(self) -> int:
        """How many edges have a single face (holes, open borders)."""
        return int((self.edges[:, 3] < 0).sum())

    @property
    def bounds(self) -> Float[np.ndarray, "2 3"]:
        """[[min x, y, z], [max x, y, z]] of the positions."""
        return np.stack([self.positions.min(axis=0), self.positions.max(axis=0)])

    def type_share(self) -> dict[int, float]:
        """Fraction of the vertices of each fur type 0..3 (0 = bald)."""
        counts = np.bincount(self.fur_type.astype(np.int64), minlength=FUR_TYPES + 1)
        return {kind: float(counts[kind] / self.vertex_count) for kind in range(FUR_TYPES + 1)}

    def replace(self, **changes) -> "FurModel":
        """A copy with some fields replaced (validated again; ``edges`` kept unless the
        faces change)."""
        if "faces" in changes and "edges" not in changes:
            changes["edges"] = None
        return dataclasses.replace(self, **changes)

    def colour_corners(self) -> tuple[Int[np.ndarray, " C"], Float[np.ndarray, "C 2"]]:
        """(vertex, colour uv) of every distinct corner: a vertex on a colour seam has
        one entry per side of the seam."""
        return _colour_corners(self.faces, self.face_tex, self.tex_coords)


def _colour_corners(faces: np.ndarray, face_tex: np.ndarray, tex: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pairs = _unique_sorted(faces.astype(np.int64).ravel() * len(tex) + face_tex.ravel())
    return pairs // len(tex), tex[pairs % len(tex), :2].astype(np.float64)


def _whiskers(whiskers, V: int) -> np.ndarray:
    if whiskers is None:
        return np.zeros(0, WHISKER_DTYPE)
    data = np.asarray(whiskers)
    if data.dtype.names is None:
        pairs = np.asarray(data, dtype=np.float64).reshape(-1, 2) if data.size else np.zeros((0, 2))
        if not np.isfinite(pairs).all() or (pairs[:, 0] != np.round(pairs[:, 0])).any():
            raise InvalidInput("FurModel.whiskers must be (vertex index, length) pairs")
        data = np.zeros(len(pairs), WHISKER_DTYPE)
        data["vertex"], data["length"] = pairs[:, 0], pairs[:, 1]
    elif set(data.dtype.names) != {"vertex", "length"}:
        raise InvalidInput(f"FurModel.whiskers must have fields vertex and length, got {data.dtype.names}")
    result = np.zeros(data.shape[0] if data.ndim else 1, WHISKER_DTYPE)
    result["vertex"], result["length"] = data["vertex"], data["length"]
    if len(result) and (result["vertex"].min() < 0 or result["vertex"].max() >= V):
        raise InvalidInput(f"FurModel.whiskers vertex indices must be in [0, {V})")
    if len(result) and (~np.isfinite(result["length"]) | (result["length"] < 0)).any():
        raise InvalidInput("FurModel.whiskers lengths must be finite and >= 0")
    return result


# --- geometry ------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class EdgeTable:
    """Every edge of a triangle mesh with its (first) two faces."""

    edges: np.ndarray  # (E, 4) int32: v0, v1, face0, face1 or -1
    boundary: int  # edges with one face
    non_manifold: int  # edges with three or more faces (the first two are kept)
    inconsistent: int  # two-face edges whose faces run the same way (a winding flip)


def _stable_sort(key: np.ndarray, bound: int) -> tuple[np.ndarray, np.ndarray]:
    """(order, key[order]) of non-negative int64 ``key`` < ``bound``, ties in index order.

    When key and index fit in 63 bits together this is one ``np.sort`` of the packed
    values, several times faster than a stable ``argsort``."""
    index_bits = max(int(len(key) - 1).bit_length(), 1)
    if int(max(bound - 1, 1)).bit_length() + index_bits <= 63:
        packed = np.sort((key << index_bits) | np.arange(len(key), dtype=np.int64))
        return packed & ((1 << index_bits) - 1), packed >> index_bits
    order = np.argsort(key, kind="stable")
    return order, key[order]


def build_edges(faces: Int[np.ndarray, "F 3"], vertex_count: int) -> EdgeTable:
    """Each undirected edge once, with face0 the first face (in face order) that has it
    and face1 the second or −1; v0 → v1 runs as in face0. Vectorised (one sort)."""
    faces = np.asarray(faces, dtype=np.int64)
    V = max(int(vertex_count), 1)
    v0 = faces.reshape(-1)
    v1 = faces[:, [1, 2, 0]].reshape(-1)
    order, key = _stable_sort(np.minimum(v0, v1) * V + np.maximum(v0, v1), V * V)
    start = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    count = np.diff(np.r_[start, len(key)])
    first = order[start]
    paired = count >= 2
    second = np.where(paired, order[np.minimum(start + 1, len(order) - 1)], first)
    edges = np.empty((len(start), 4), np.int32)
    edges[:, 0], edges[:, 1], edges[:, 2] = v0[first], v1[first], first // 3
    edges[:, 3] = np.where(paired, second // 3, -1)
    inconsistent = int((paired & (v0[second] == v0[first])).sum())
    return EdgeTable(edges, int((count == 1).sum()), int((count > 2).sum()), inconsistent)


def _unique_sorted(values: np.ndarray) -> np.ndarray:
    """The distinct values, sorted (one ``np.sort``; ``np.unique`` without ``return_*``
    is pathologically slow for millions of values in numpy 2.4)."""
    ordered = np.sort(values)
    return ordered[np.r_[True, ordered[1:] != ordered[:-1]]]


def _cross_edges(positions: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(b − a) × (c − a) per face, gathered column by column (faster than np.cross)."""
    x, y, z = (np.ascontiguousarray(positions[:, k]) for k in range(3))
    ux, uy, uz = x[b] - x[a], y[b] - y[a], z[b] - z[a]
    vx, vy, vz = x[c] - x[a], y[c] - y[a], z[c] - z[a]
    return np.stack([uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx], axis=1)


def _row_norms(vectors: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("ij,ij->i", vectors, vectors))


def _face_normals(positions: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unit face normals, twice the face areas) in float64."""
    cross = _cross_edges(positions, faces[:, 0], faces[:, 1], faces[:, 2])
    double_area = _row_norms(cross)
    return cross / np.maximum(double_area, 1e-300)[:, None], double_area


def _vertex_normals(positions: np.ndarray, faces: np.ndarray, face_cross: np.ndarray) -> tuple[np.ndarray, int]:
    """Area-weighted vertex normals (the thesis computes normals in the loader) and how
    many were zero and set to the direction from the model's centre (or +z)."""
    V = len(positions)
    corners = faces.ravel()
    sums = np.stack([np.bincount(corners, np.repeat(face_cross[:, k], 3), V) for k in range(3)], axis=1)
    norm = _row_norms(sums)
    scale = _row_norms(face_cross).max(initial=0.0)
    zero = norm <= 1e-9 * max(scale, 1e-300)
    if zero.any():
        outward = positions[zero] - 0.5 * (positions.min(axis=0) + positions.max(axis=0))
        length = _row_norms(outward)
        outward = np.where(length[:, None] > 0, outward, [0.0, 0.0, 1.0])
        sums[zero], norm[zero] = outward, np.where(length > 0, length, 1.0)
    return sums / norm[:, None], int(zero.sum())


@dataclasses.dataclass(frozen=True)
class CubeFrame:
    """The intermediate cube of the S-mapping: corner ``origin`` and ``side`` (world)."""

    origin: np.ndarray  # (3,) the cube's minimum corner (eq. 4.4's minDim, per axis)
    side: float  # maxDim - minDim

    @classmethod
    def around(cls, positions: np.ndarray) -> "CubeFrame":
        low, high = positions.min(axis=0), positions.max(axis=0)
        side = float((high - low).max())
        return cls(0.5 * (low + high) - 0.5 * side, side)


def _face_coordinates(q: np.ndarray, face: np.ndarray) -> np.ndarray:
    """Eq. 4.4 before ``sfact``: cube-relative points ``q`` (N, 3) in [0, 1]³ on cube
    face ``face`` (N,) -> (N, 2) face coordinates in [0, 1]²."""
    rows = np.arange(len(q))
    u = q[rows, _U_AXIS[face]]
    v = q[rows, _V_AXIS[face]]
    return np.stack([np.where(_U_FLIP[face], 1.0 - u, u), np.where(_V_FLIP[face], 1.0 - v, v)], axis=1)


def cube_exit_faces(positions: np.ndarray, normals: np.ndarray, cube: CubeFrame) -> tuple[np.ndarray, np.ndarray]:
    """Per vertex the cube face its normal ray hits first (eq. 4.2, smallest t > 0) and
    the hit point (eq. 4.3). Returns (face (V,) int in 0..5, hit (V, 3))."""
    low, high = cube.origin, cube.origin + cube.side
    with np.errstate(divide="ignore", invalid="ignore"):
        # Eq. 4.2 for the plane of each axis that the ray runs towards.
        t = (np.where(normals > 0, high, low) - positions) / normals
    t[normals == 0] = np.inf
    axis = np.argmin(t, axis=1)
    rows = np.arange(len(positions))
    t_hit = np.maximum(t[rows, axis], 0.0)
    face = 2 * axis + (normals[rows, axis] < 0)
    return face, positions + t_hit[:, None] * normals


def remap_to_face(positions: np.ndarray, normals: np.ndarray, face: np.ndarray, cube: CubeFrame) -> np.ndarray:
    """Eqs. 4.2/4.3 against one given cube face per vertex, the ray's cosine clamped to
    :data:`REMAP_MIN_COSINE` (the ch. 4.3.3 re-mapping). Returns hit points (N, 3)."""
    axis = face // 2
    sign = np.where(face % 2 == 0, 1.0, -1.0)
    rows = np.arange(len(positions))
    plane = np.where(sign > 0, cube.origin[axis] + cube.side, cube.origin[axis])
    distance = np.maximum(sign * (plane - positions[rows, axis]), 0.0)
    cosine = np.maximum(sign * normals[rows, axis], REMAP_MIN_COSINE)
    return positions + (distance / cosine)[:, None] * normals


@dataclasses.dataclass(frozen=True)
class FurCoordinates:
    """Result of :func:`fur_coordinates`: per corner tex indices into ``tex``."""

    tex: np.ndarray  # (T, 4) colour u, colour v, fur u, fur v
    face_tex: np.ndarray  # (F, 3)
    face_cube: np.ndarray  # (F,) the cube face each triangle maps to
    corrected: int  # triangles re-mapped by the ch. 4.3.3 correction


#: O-mappings from the cube to the mesh (module docstring): "normal" is the thesis's
#: listing (eq. 4.3's hit point along the vertex normal), "projection" the
#: intermediate-surface-normal mapping (the vertex projected straight onto its face).
O_MAPPINGS = ("normal", "projection")


def fur_coordinates(
    positions: np.ndarray,
    normals: np.ndarray,
    faces: np.ndarray,
    face_normals: np.ndarray,
    *,
    sfact: float,
    mapping: str = "projection",
    corner_uv: np.ndarray | None = None,
) -> FurCoordinates:
    """Cube S-mapping with intermediate-surface O-mapping (eqs. 4.2–4.4) and the
    per-polygon correction (ch. 4.3.3), vectorised over vertices and faces.

    Each vertex picks the cube face its normal ray leaves through (eq. 4.2); a triangle
    whose corners disagree takes the face best aligned with its normal. ``mapping``
    (:data:`O_MAPPINGS`) gives the point on that face: eq. 4.3's ray hit ("normal") or
    the vertex's straight projection ("projection"). ``corner_uv (F, 3, 2)``: the mesh's
    own colour coordinates per corner; without them the colour coordinates are the
    projection laid out as a 3×2 atlas (:func:`atlas_coordinates`).
    """
    if mapping not in O_MAPPINGS:
        raise InvalidInput(f"mapping must be one of {O_MAPPINGS}, got {mapping!r}")
    cube = CubeFrame.around(positions)
    V, F = len(positions), len(faces)
    vertex_face, vertex_hit = cube_exit_faces(positions, normals, cube)
    corner_face = vertex_face[faces]  # (F, 3)
    uniform = (corner_face[:, 0] == corner_face[:, 1]) & (corner_face[:, 1] == corner_face[:, 2])
    # Ch. 4.3.3: the cube face with the largest dot(face normal, polygon normal).
    axis = np.argmax(np.abs(face_normals), axis=1)
    best = 2 * axis + (face_normals[np.arange(F), axis] < 0)
    face_cube = np.where(uniform, corner_face[:, 0], best)
    # One texture coordinate per distinct (vertex, cube face) pair used by a corner.
    key = faces.ravel().astype(np.int64) * 6 + np.repeat(face_cube, 3)
    if corner_uv is None:
        # Dense (vertex, face) table: no sort needed.
        present = np.zeros(6 * V, bool)
        present[key] = True
        unique_key = np.flatnonzero(present)
        inverse = (np.cumsum(present) - 1)[key]
    else:
        flat_uv = np.ascontiguousarray(corner_uv.reshape(-1, 2), dtype=np.float32)
        uv_bits = flat_uv.view(np.uint64).ravel()
        colour_values = _unique_sorted(uv_bits)
        colour_index = np.searchsorted(colour_values, uv_bits)
        key = colour_index.astype(np.int64) * (6 * V) + key
        order, sorted_key = _stable_sort(key, len(colour_values) * 6 * V)
        new = np.r_[True, sorted_key[1:] != sorted_key[:-1]]
        unique_key = sorted_key[new]
        inverse = np.empty(len(key), np.int64)
        inverse[order] = np.cumsum(new) - 1
    pair = unique_key % (6 * V)
    vertex, cube_face = pair // 6, pair % 6
    projected = _face_coordinates((positions[vertex] - cube.origin) / cube.side, cube_face)
    if mapping == "projection":
        fur_uv = projected
    else:
        own = cube_face == vertex_face[vertex]
        hit = vertex_hit[vertex]
        if not own.all():
            hit[~own] = remap_to_face(positions[vertex[~own]], normals[vertex[~own]], cube_face[~own], cube)
        fur_uv = _face_coordinates((hit - cube.origin) / cube.side, cube_face)
    tex = np.empty((len(unique_key), 4), np.float32)
    tex[:, 2:] = fur_uv * sfact  # eq. 4.4
    if corner_uv is None:
        tex[:, :2] = atlas_coordinates(projected, cube_face)
    else:
        tex[:, :2] = colour_values.view(np.float32).reshape(-1, 2)[unique_key // (6 * V)]
    return FurCoordinates(tex, inverse.reshape(F, 3).astype(np.int32), face_cube.astype(np.int8), int((~uniform).sum()))


def atlas_coordinates(face_uv: np.ndarray, cube_face: np.ndarray) -> np.ndarray:
    """Colour coordinates of cube-face coordinates ``face_uv`` (N, 2) in [0, 1]² in the 3×2
    atlas: faces +x, −x, +y in the top row of the image, −y, +z, −z in the bottom row."""
    column = cube_face % 3
    top = cube_face < 3
    inner = np.clip(face_uv, 0.0, 1.0) * (1.0 - 2.0 * ATLAS_MARGIN) + ATLAS_MARGIN
    return np.stack([(column + inner[:, 0]) / 3.0, (np.where(top, 1.0, 0.0) + inner[:, 1]) / 2.0], axis=1)


# --- per-vertex fur: rules ------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ByHeight:
    """``value`` where the coordinate along ``axis`` (0 x, 1 y, 2 z or "x"/"y"/"z") is in
    [``low``, ``high``] (world units)."""

    value: float
    low: float = -np.inf
    high: float = np.inf
    axis: int | str = 1


@dataclasses.dataclass(frozen=True)
class ByDistance:
    """``value`` within ``radius`` (world units) of ``point`` (3,)."""

    value: float
    point: tuple[float, float, float]
    radius: float


@dataclasses.dataclass(frozen=True)
class ByRegion:
    """``value`` inside the axis-aligned box [``lower``, ``upper``] (world units), or, with
    ``vertices`` (indices or a (V,) bool mask) instead, on those vertices."""

    value: float
    lower: tuple[float, float, float] | None = None
    upper: tuple[float, float, float] | None = None
    vertices: Any = None


@dataclasses.dataclass(frozen=True)
class Painted:
    """A painted image looked up at each vertex's colour coordinates: grey level g in
    [0, 1] (RGB averaged) gives ``low + g·(high − low)``. ``image``: a path, or an
    (H, W) / (H, W, 3) array (uint8, or floats in [0, 1]), row 0 at the top."""

    image: Any
    low: float = 0.0
    high: float = 1.0


#: A per-vertex attribute: a number, a (V,) array, a rule, or a list of these applied in
#: order (each later one overrides where it applies).
VertexSpec = Union[float, int, np.ndarray, ByHeight, ByDistance, ByRegion, Painted, Sequence]


def _grey_image(image) -> np.ndarray:
    if isinstance(image, (str, os.PathLike)):
        from .._images import load_image

        data = load_image(image)
    else:
        data = np.asarray(image)
        if data.dtype == np.uint8:
            data = data.astype(np.float32) / 255.0
        elif not np.issubdtype(data.dtype, np.floating):
            raise InvalidInput(f"painted image must be uint8 or floats in [0, 1], got {data.dtype}")
        if data.ndim not in (2, 3) or (data.ndim == 3 and data.shape[2] not in (1, 3, 4)) or 0 in data.shape:
            raise InvalidInput(f"painted image must be (H, W) or (H, W, 3), got {data.shape}")
        if not np.isfinite(data).all():
            raise InvalidInput("painted image has NaN or infinite values")
    if data.ndim == 3:
        data = data[..., :3].mean(axis=2) if data.shape[2] >= 3 else data[..., 0]
    return np.clip(data.astype(np.float64), 0.0, 1.0)


def sample_image(image: np.ndarray, uv: np.ndarray, *, nearest: bool = False) -> np.ndarray:
    """Sample ``image`` (H, W[, C]) at colour coordinates ``uv`` (N, 2) (v = 0 at the
    bottom row), wrapping; bilinear, or nearest texel with ``nearest``."""
    H, W = image.shape[:2]
    x = uv[:, 0] * W - 0.5
    y = (1.0 - uv[:, 1]) * H - 0.5
    if nearest:
        return image[np.round(y).astype(np.int64) % H, np.round(x).astype(np.int64) % W]
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = x - x0, y - y0
    if image.ndim == 3:
        fx, fy = fx[:, None], fy[:, None]
    x0, x1, y0, y1 = x0 % W, (x0 + 1) % W, y0 % H, (y0 + 1) % H
    top = image[y0, x0] * (1 - fx) + image[y0, x1] * fx
    bottom = image[y1, x0] * (1 - fx) + image[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


class _Surface:
    """What the rules look at: positions, and (computed on first use) the colour corners
    (vertex (C,), uv (C, 2)) that painted images are looked up at."""

    def __init__(self, positions: np.ndarray, colour_corners):
        self.positions = positions
        self._corners = colour_corners

    def colour_corners(self) -> tuple[np.ndarray, np.ndarray] | None:
        if callable(self._corners):
            self._corners = self._corners()
        return self._corners


def _axis_index(axis) -> int:
    if axis in (0, 1, 2):
        return int(axis)
    if isinstance(axis, str) and axis.lower() in ("x", "y", "z"):
        return "xyz".index(axis.lower())
    raise InvalidInput(f"rule axis must be 0, 1, 2 or 'x', 'y', 'z', got {axis!r}")


def _vector3(name: str, value) -> np.ndarray:
    data = np.asarray(value, dtype=np.float64)
    if data.shape != (3,) or not np.isfinite(data).all():
        raise InvalidInput(f"{name} must be three finite numbers, got {value!r}")
    return data


def _apply_rule(spec, surface: _Surface, values: np.ndarray, name: str, integer: bool) -> None:
    """Write ``spec``'s values into ``values`` (V,) where it applies."""
    V = len(surface.positions)
    if isinstance(spec, (list, tuple)):
        if len(spec) > 1 and all(isinstance(item, (int, float, np.number)) for item in spec):
            raise InvalidInput(f"{name}: a list is a sequence of rules; pass per-vertex values as a numpy array")
        for item in spec:
            _apply_rule(item, surface, values, name, integer)
        return
    if isinstance(spec, Painted):
        corners = surface.colour_corners()
        if corners is None:
            raise InvalidInput(f"{name}: a painted image needs colour coordinates")
        vertex, uv = corners
        grey = sample_image(_grey_image(spec.image), uv, nearest=integer)
        if integer:  # a whole type per vertex: its first corner's texel
            painted = np.full(V, np.nan)
            painted[vertex[::-1]] = grey[::-1]
        else:  # the mean over the vertex's corners (both sides of a colour seam)
            painted = np.bincount(vertex, grey, V) / np.maximum(np.bincount(vertex, minlength=V), 1)
        covered = np.bincount(vertex, minlength=V) > 0
        values[covered] = (spec.low + painted * (spec.high - spec.low))[covered]
        return
    if isinstance(spec, ByHeight):
        axis = _axis_index(spec.axis)
        coordinate = surface.positions[:, axis]
        mask = (coordinate >= spec.low) & (coordinate <= spec.high)
    elif isinstance(spec, ByDistance):
        radius = check_range(f"{name} ByDistance radius", spec.radius, 0.0, np.inf)
        offset = surface.positions - _vector3(f"{name} ByDistance point", spec.point)
        mask = np.einsum("ij,ij->i", offset, offset) <= radius * radius
    elif isinstance(spec, ByRegion):
        if spec.vertices is not None:
            selection = np.asarray(spec.vertices)
            if selection.dtype == np.bool_:
                if selection.shape != (V,):
                    raise InvalidInput(f"{name} ByRegion vertices mask must have shape ({V},), got {selection.shape}")
                mask = selection
            else:
                if selection.size and (not np.issubdtype(selection.dtype, np.integer) or selection.min() < 0 or selection.max() >= V):
                    raise InvalidInput(f"{name} ByRegion vertices must be indices in [0, {V})")
                mask = np.zeros(V, bool)
                mask[selection.astype(np.int64)] = True
        else:
            if spec.lower is None or spec.upper is None:
                raise InvalidInput(f"{name} ByRegion needs lower and upper corners, or vertices")
            lower, upper = _vector3(f"{name} ByRegion lower", spec.lower), _vector3(f"{name} ByRegion upper", spec.upper)
            mask = ((surface.positions >= lower) & (surface.positions <= upper)).all(axis=1)
    elif isinstance(spec, np.ndarray) or (hasattr(spec, "__array__") and np.ndim(spec) == 1):
        data = np.asarray(spec, dtype=np.float64)
        if data.shape != (V,):
            raise InvalidInput(f"{name} array must have shape ({V},), got {data.shape}")
        values[:] = data
        return
    else:
        if isinstance(spec, bool) or not isinstance(spec, (int, float, np.number)):
            raise InvalidInput(f"{name} must be a number, a ({V},) array, a rule or a list of them, got {type(spec).__name__}")
        values[:] = float(spec)
        return
    values[mask] = float(spec.value)


def vertex_values(spec: VertexSpec, positions: np.ndarray, *, colour_uv=None, name: str = "value", start: np.ndarray | None = None, integer: bool = False) -> np.ndarray:
    """Evaluate a per-vertex attribute ``spec`` (see :data:`VertexSpec`) on ``positions``
    (V, 3); rules that apply to some vertices only override ``start`` (default zeros).
    ``colour_uv``, for :class:`Painted` images: per-vertex (V, 2) coordinates, or
    (vertex (C,), uv (C, 2)) corners as :meth:`FurModel.colour_corners` gives; images are
    averaged over a vertex's corners, or (``integer``) read at its first corner."""
    positions = np.asarray(positions, dtype=np.float64)
    values = np.zeros(len(positions)) if start is None else np.array(start, dtype=np.float64)
    if isinstance(colour_uv, _Surface):
        surface = colour_uv
    elif colour_uv is None or isinstance(colour_uv, tuple):
        surface = _Surface(positions, colour_uv)
    else:
        uv = np.asarray(colour_uv, dtype=np.float64)
        if uv.shape != (len(positions), 2):
            raise InvalidInput(f"colour_uv must have shape ({len(positions)}, 2), got {uv.shape}")
        surface = _Surface(positions, (np.arange(len(positions)), uv))
    _apply_rule(spec, surface, values, name, integer)
    if not np.isfinite(values).all():
        raise InvalidInput(f"{name} has NaN or infinite values")
    return values


def comb_directions(normals: np.ndarray, tilt, toward) -> np.ndarray:
    """Combed hair directions: each normal tilted by ``tilt`` (V,) radians in [0, π/2]
    towards ``toward`` ((3,) or (V, 3), world) projected into the vertex's tangent plane
    (eq. 2.12's projection); where that projection vanishes the hair stays on the normal."""
    normals = np.asarray(normals, dtype=np.float64)
    toward = np.broadcast_to(np.asarray(toward, dtype=np.float64), normals.shape)
    tangent = toward - np.einsum("ij,ij->i", toward, normals)[:, None] * normals
    size = _row_norms(tangent)[:, None]
    tangent = np.where(size > 1e-9, tangent / np.maximum(size, 1e-300), 0.0)
    tilt = np.where(size[:, 0] > 1e-9, tilt, 0.0)[:, None]
    return np.cos(tilt) * normals + np.sin(tilt) * tangent


def with_fur(
    model: FurModel,
    *,
    length: VertexSpec | None = None,
    fur_type: VertexSpec | None = None,
    comb: VertexSpec | None = None,
    comb_toward=(0.0, -1.0, 0.0),
    direction: np.ndarray | None = None,
    mass: VertexSpec | None = None,
    whiskers=None,
) -> FurModel:
    """A copy of ``model`` with per-vertex fur set; ``None`` keeps the attribute.

    ``length`` world units ≥ 0; ``fur_type`` 0 (bald) … 3, rounded; ``comb`` the tilt in
    radians [0, π/2] of the hair from the normal towards ``comb_toward`` (world vector,
    default down, like gravity); ``direction`` (V, 3) explicit hair directions instead;
    ``mass`` ≥ 0; ``whiskers`` (vertex, length) pairs or a :data:`WHISKER_DTYPE` array.
    Each spec may be a number, a (V,) array, a rule or a list (see :data:`VertexSpec`).
    """
    changes = _fur_fields(
        _Surface(model.positions, model.colour_corners),
        model.normals,
        {"length": model.length, "fur_type": model.fur_type, "mass": model.mass},
        length=length, fur_type=fur_type, comb=comb, comb_toward=comb_toward,
        direction=direction, mass=mass, whiskers=whiskers,
    )  # fmt: skip
    return model.replace(**changes) if changes else model


def _fur_fields(surface: _Surface, normals: np.ndarray, current: dict, *, length, fur_type, comb, comb_toward, direction, mass, whiskers) -> dict:
    """The FurModel fields that the given specs set (see :func:`with_fur`)."""
    changes: dict[str, Any] = {}
    positions = surface.positions
    V = len(positions)
    if length is not None:
        values = vertex_values(length, positions, colour_uv=surface, name="length", start=current["length"])
        if values.min() < 0:
            raise InvalidInput(f"length must be >= 0 world units, got {values.min():g}")
        changes["length"] = values
    if fur_type is not None:
        values = np.round(vertex_values(fur_type, positions, colour_uv=surface, name="fur_type", start=current["fur_type"], integer=True))
        if values.min() < 0 or values.max() > FUR_TYPES:
            raise InvalidInput(f"fur_type must be in 0..{FUR_TYPES} (0 = bald), got {values.min():g}..{values.max():g}")
        changes["fur_type"] = values.astype(np.int8)
    if comb is not None and direction is not None:
        raise InvalidInput("give comb (a tilt) or direction (explicit vectors), not both")
    if comb is not None:
        tilt = vertex_values(comb, positions, colour_uv=surface, name="comb")
        if tilt.min() < 0 or tilt.max() > np.pi / 2 + 1e-9:
            raise InvalidInput(f"comb tilt must be in [0, pi/2] radians, got {tilt.min():g}..{tilt.max():g}")
        toward = np.asarray(comb_toward, dtype=np.float64)
        if toward.shape not in ((3,), (V, 3)) or not np.isfinite(toward).all():
            raise InvalidInput(f"comb_toward must be (3,) or ({V}, 3) finite numbers, got shape {toward.shape}")
        changes["direction"] = comb_directions(normals, tilt, toward)
    if direction is not None:
        changes["direction"] = direction
    if mass is not None:
        values = vertex_values(mass, positions, colour_uv=surface, name="mass", start=current["mass"])
        if values.min() < 0:
            raise InvalidInput(f"mass must be >= 0, got {values.min():g}")
        changes["mass"] = values
    if whiskers is not None:
        changes["whiskers"] = whiskers
    return changes


# --- preparation ----------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class PrepareReport:
    """What :func:`prepare_mesh` found and changed. ``repairs`` lists the changes made to
    defective input; boundary, non-manifold and inconsistently wound edges are handled
    (kept, fins get face1 = −1 or the first two faces) and counted, not repaired."""

    input_vertices: int
    input_faces: int
    vertices: int
    faces: int
    tex_coords: int
    fin_edges: int
    welded_vertices: int  # duplicate positions merged (normal for STL soups and UV seams)
    degenerate_faces: int
    duplicate_faces: int
    unreferenced_vertices: int
    zero_normals: int
    boundary_edges: int
    non_manifold_edges: int
    inconsistent_edges: int
    corrected_faces: int  # triangles re-mapped by the ch. 4.3.3 correction
    has_colour_uv: bool
    seconds: float

    @property
    def repairs(self) -> list[str]:
        done = []
        if self.degenerate_faces:
            done.append(f"removed {self.degenerate_faces} degenerate (zero-area or repeated-vertex) faces")
        if self.duplicate_faces:
            done.append(f"removed {self.duplicate_faces} duplicate faces")
        if self.unreferenced_vertices:
            done.append(f"removed {self.unreferenced_vertices} vertices no face uses")
        if self.zero_normals:
            done.append(f"set {self.zero_normals} zero vertex normals to point away from the model's centre")
        return done

    def to_dict(self) -> dict:
        result = dataclasses.asdict(self)
        result["repairs"] = self.repairs
        return result


@dataclasses.dataclass(frozen=True)
class MeshInput:
    """A loaded mesh before preparation: positions (N, 3), triangles (F, 3), optional
    per-corner colour coordinates (F, 3, 2) and colour image (H, W, 3) uint8."""

    positions: np.ndarray
    faces: np.ndarray
    corner_uv: np.ndarray | None = None
    image: np.ndarray | None = None
    name: str = "mesh"


def load_mesh(path: str | os.PathLike) -> MeshInput:
    """Read any mesh trimesh reads (OBJ, PLY, STL, OFF, glTF/GLB…), scenes flattened,
    polygons triangulated; keeps texture coordinates and the base colour image."""
    import trimesh

    from .._io import check_readable

    source = check_readable(path, what="mesh")
    try:
        loaded = trimesh.load(source, force="mesh", process=False)
    except Exception as error:  # trimesh raises many kinds on bad bytes
        if isinstance(error, (ImportError, UnicodeError)):
            # trimesh reaches for an optional encoding detector on undecodable text.
            reason = "its text is not valid UTF-8"
        else:
            reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise CorruptFile(f"{source}: not a mesh trimesh can read ({reason})") from None
    return from_trimesh(loaded, name=source.name)


def from_trimesh(mesh, *, name: str = "mesh") -> MeshInput:
    """A :class:`MeshInput` from a ``trimesh.Trimesh`` (or a scene, concatenated)."""
    import trimesh

    if isinstance(mesh, trimesh.Scene):
        mesh = mesh.dump(concatenate=True) if mesh.geometry else trimesh.Trimesh()
    if not isinstance(mesh, trimesh.Trimesh):
        raise InvalidInput(f"{name}: holds no triangle mesh (got {type(mesh).__name__})")
    positions = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    corner_uv = image = None
    visual = getattr(mesh, "visual", None)
    uv = getattr(visual, "uv", None) if getattr(visual, "kind", None) == "texture" else None
    if uv is not None and len(uv) == len(positions) and len(faces):
        corner_uv = np.asarray(uv, dtype=np.float64)[faces]
        material = getattr(visual, "material", None)
        picture = getattr(material, "image", None) or getattr(material, "baseColorTexture", None)
        if picture is not None:
            image = np.asarray(picture.convert("RGB"), dtype=np.uint8)
    return MeshInput(positions, faces, corner_uv, image, name)


def _as_mesh_input(mesh) -> MeshInput:
    if isinstance(mesh, MeshInput):
        return mesh
    if isinstance(mesh, (str, os.PathLike)):
        return load_mesh(mesh)
    if isinstance(mesh, tuple) and len(mesh) in (2, 3):
        return MeshInput(np.asarray(mesh[0]), np.asarray(mesh[1]), None if len(mesh) == 2 else np.asarray(mesh[2]))
    return from_trimesh(mesh)


def _validated_geometry(mesh: MeshInput) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    name = mesh.name
    positions = np.asarray(mesh.positions)
    faces = np.asarray(mesh.faces)
    if positions.ndim != 2 or positions.shape[1] != 3 or not np.issubdtype(positions.dtype, np.number):
        raise InvalidInput(f"{name}: vertex positions must be an (N, 3) array of numbers, got shape {positions.shape}")
    if faces.size == 0 or len(positions) == 0:
        raise InvalidInput(f"{name}: the mesh is empty ({len(positions)} vertices, {len(faces)} faces)")
    if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
        raise InvalidInput(f"{name}: faces must be an (F, 3) array of vertex indices (triangles), got shape {faces.shape} {faces.dtype}")
    check_limit("mesh_faces", len(faces), what=name)
    check_limit("mesh_vertices", len(positions), what=name)
    if faces.min() < 0 or faces.max() >= len(positions):
        raise InvalidInput(f"{name}: face indices must be in [0, {len(positions)}), got {int(faces.min())}..{int(faces.max())}")
    positions = positions.astype(np.float64)
    bad = ~np.isfinite(positions).all(axis=1)
    used_bad = np.flatnonzero(bad[faces].any(axis=1))
    if len(used_bad):
        vertex = int(faces[used_bad[0]][bad[faces[used_bad[0]]]][0])
        raise InvalidInput(f"{name}: vertex {vertex} has NaN or infinite coordinates ({int(bad.sum())} such vertices, used by {len(used_bad)} faces)")
    corner_uv = None
    if mesh.corner_uv is not None:
        corner_uv = np.asarray(mesh.corner_uv, dtype=np.float64)
        if corner_uv.shape != (len(faces), 3, 2):
            raise InvalidInput(f"{name}: texture coordinates must be ({len(faces)}, 3, 2) per corner, got {corner_uv.shape}")
        if not np.isfinite(corner_uv).all():
            raise InvalidInput(f"{name}: texture coordinates have NaN or infinite values")
    return positions, faces.astype(np.int64), corner_uv


def _mix64(h: np.ndarray) -> np.ndarray:
    """SplitMix64's finaliser: a 64-bit hash of each uint64."""
    h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return h ^ (h >> np.uint64(31))


def _weld(positions: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Merge vertices at exactly the same position (UV-seam and STL duplicates)."""
    rows = np.ascontiguousarray(positions + 0.0)  # + 0.0 makes -0.0 equal to 0.0
    bits = rows.view(np.uint64)
    digest = _mix64(bits[:, 0] ^ _mix64(bits[:, 1] ^ _mix64(bits[:, 2])))
    if not (np.diff(np.sort(digest)) == 0).any():  # no two rows alike: one plain sort
        return positions, faces, 0
    keys = rows.view(np.dtype((np.void, rows.dtype.itemsize * 3))).ravel()
    unique, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    if len(unique) == len(positions):
        return positions, faces, 0
    # Keep the first occurrence's order so that welding a clean mesh is the identity.
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return positions[first[order]], rank[inverse.ravel()][faces], len(positions) - len(unique)


def _duplicate_faces(faces: np.ndarray, vertex_count: int) -> np.ndarray:
    """(F,) True for each face with the same three vertices (any order) as an earlier one."""
    lo = np.minimum(np.minimum(faces[:, 0], faces[:, 1]), faces[:, 2])
    hi = np.maximum(np.maximum(faces[:, 0], faces[:, 1]), faces[:, 2])
    mid = faces[:, 0] + faces[:, 1] + faces[:, 2] - lo - hi
    same = np.zeros(len(faces), bool)
    V = max(vertex_count, 1)
    if V < 1 << 21:  # three indices packed in one int64
        key = (lo * V + mid) * V + hi
        if not (np.diff(np.sort(key)) == 0).any():  # the common case: one plain sort
            return same
        order, sorted_key = _stable_sort(key, V**3)
        same[order[1:]] = sorted_key[1:] == sorted_key[:-1]
    else:
        order = np.lexsort((hi, mid, lo))
        triple = np.stack([lo, mid, hi], axis=1)[order]
        same[order[1:]] = (triple[1:] == triple[:-1]).all(axis=1)
    return same


def prepare_mesh(
    mesh,
    *,
    sfact: float = 4.0,
    mapping: str = "projection",
    length: VertexSpec | None = None,
    fur_type: VertexSpec = 1,
    type_rule: Sequence = (),
    comb: VertexSpec = 0.0,
    comb_toward=(0.0, -1.0, 0.0),
    mass: VertexSpec = 1.0,
    whiskers=None,
    skin_texture: str | None = None,
    skin_image: np.ndarray | None = None,
) -> tuple[FurModel, PrepareReport]:
    """Turn a triangle mesh into a :class:`FurModel` (FurMak, thesis ch. 4.3).

    ``mesh``: a path (any format trimesh reads), a ``trimesh.Trimesh``/``Scene``, a
    :class:`MeshInput` or a tuple (positions (N, 3), faces (F, 3)[, corner uv (F, 3, 2)]).
    ``sfact``: fur-map repeats across the model's largest extent (eq. 4.4); ``mapping``
    the O-mapping (:data:`O_MAPPINGS`; "normal" is the thesis's listing). ``length``
    (world units; default 3 % of the largest extent), ``fur_type`` and its ``type_rule``
    list (applied after it), ``comb`` (tilt in radians towards ``comb_toward``) and
    ``mass``: per-vertex specs (:data:`VertexSpec`). ``skin_texture``/``skin_image``
    override the colour image the mesh brought.

    Degenerate and duplicate faces, unused vertices and zero normals are repaired and
    listed in the report; NaN/infinite coordinates, bad indices and empty meshes raise
    :class:`~furfit.InvalidInput`. Vectorised throughout (no per-face Python loop);
    ``report.seconds`` times everything after loading.
    """
    source = _as_mesh_input(mesh)
    sfact = check_range("sfact", sfact, 1e-6, 1e6)
    started = time.perf_counter()
    positions, faces, corner_uv = _validated_geometry(source)
    input_vertices, input_faces = len(positions), len(faces)
    positions, faces, welded = _weld(positions, faces)
    # Degenerate faces: a repeated vertex or (numerically) zero area.
    used = np.zeros(len(positions), bool)
    used[faces.ravel()] = True
    referenced = positions[used]  # unused vertices may be NaN; they are dropped below
    extent = float((referenced.max(axis=0) - referenced.min(axis=0)).max())
    if extent <= 0:
        raise InvalidInput(f"{source.name}: all vertices are at one point; the mesh has no size")
    a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
    cross = _cross_edges(positions, a, b, c)
    double_area = _row_norms(cross)
    keep = (a != b) & (b != c) & (a != c) & (double_area > 2 * DEGENERATE_AREA * extent * extent)
    degenerate = int((~keep).sum())
    same = _duplicate_faces(faces, len(positions))
    duplicate = int((same & keep).sum())
    keep &= ~same
    if not keep.any():
        raise InvalidInput(f"{source.name}: every face is degenerate (zero area or repeated vertices); nothing to put fur on")
    if not keep.all():
        faces, cross = faces[keep], cross[keep]
        corner_uv = None if corner_uv is None else corner_uv[keep]
    if degenerate or duplicate:
        used[:] = False
        used[faces.ravel()] = True
    unreferenced = int((~used).sum())
    if unreferenced:
        remap = np.cumsum(used) - 1
        positions, faces = positions[used], remap[faces]
    normals, zero_normals = _vertex_normals(positions, faces, cross)
    face_normals = cross / _row_norms(cross)[:, None]
    coords = fur_coordinates(positions, normals, faces, face_normals, sfact=sfact, mapping=mapping, corner_uv=corner_uv)
    edge_table = build_edges(faces, len(positions))
    V = len(positions)
    surface = _Surface(positions, lambda: _colour_corners(faces, coords.face_tex, coords.tex))
    fur = _fur_fields(
        surface, normals, {"length": np.zeros(V), "fur_type": np.ones(V), "mass": np.ones(V)},
        length=0.03 * extent if length is None else length, fur_type=[fur_type, *type_rule], comb=comb,
        comb_toward=comb_toward, direction=None, mass=mass, whiskers=whiskers,
    )  # fmt: skip
    model = FurModel(
        positions=positions,
        normals=normals,
        tex_coords=coords.tex,
        faces=faces,
        face_tex=coords.face_tex,
        edges=edge_table.edges,
        skin_texture=skin_texture,
        skin_image=source.image if skin_image is None else skin_image,
        **fur,
    )
    seconds = time.perf_counter() - started
    report = PrepareReport(
        input_vertices=input_vertices,
        input_faces=input_faces,
        vertices=V,
        faces=len(faces),
        tex_coords=len(coords.tex),
        fin_edges=len(model.fin_edges),
        welded_vertices=welded,
        degenerate_faces=degenerate,
        duplicate_faces=duplicate,
        unreferenced_vertices=unreferenced,
        zero_normals=zero_normals,
        boundary_edges=edge_table.boundary,
        non_manifold_edges=edge_table.non_manifold,
        inconsistent_edges=edge_table.inconsistent,
        corrected_faces=coords.corrected,
        has_colour_uv=corner_uv is not None,
        seconds=seconds,
    )
    return model, report

"""The demo creature: a procedural rabbit-like furry model, so that the demo needs no
download (the thesis's own demo was a 1,506-polygon bunny with three fur types and bald
eyes and nose, ch. 6.3).

Metaballs (ellipsoidal Gaussian blobs) for body, haunches, head, snout, ears, feet and
tail are summed on a grid and polygonised with ``skimage.measure.marching_cubes`` (about
1,500 triangles), then prepared by :func:`~furfit.model.prepare_mesh`. World units: the
creature is about 1.5 long (z, nose towards +z), y up, feet on y = 0.

Fur (documented contract, tested):

==========  ==========================================  ==============  ==========
fur_type    where                                       length          colour
==========  ==========================================  ==============  ==========
1           body, head, outer ears, feet                0.06            brown, light belly
2           tail                                        0.10            white
3           inner ears (the ear side facing +z)         0.025           pink
0 (bald)    eyes (:data:`EYES`) and nose (:data:`NOSE`)  0               dark / pink
==========  ==========================================  ==============  ==========

Hair is combed 0.6 rad towards the tail and down; six whiskers grow beside the nose.
The skin texture is baked from per-vertex colours into the 3×2 cube atlas that
:func:`prepare_mesh` makes for a mesh without texture coordinates.
"""

from __future__ import annotations

import functools

import numpy as np

from ._mesh import BALD, FurModel, comb_directions, prepare_mesh

#: Blobs: name -> (centre, radii, (tilt about x, splay about z) in radians); a positive
#: tilt leans the blob's top backwards (towards −z), a positive splay towards +x.
BLOBS = {
    "body": ((0.0, 0.42, -0.05), (0.34, 0.33, 0.46), (0.25, 0.0)),
    "haunch": ((0.0, 0.36, -0.30), (0.36, 0.32, 0.32), (0.0, 0.0)),
    "head": ((0.0, 0.80, 0.42), (0.22, 0.21, 0.24), (0.0, 0.0)),
    "snout": ((0.0, 0.74, 0.60), (0.12, 0.11, 0.10), (0.0, 0.0)),
    "ear_left": ((0.11, 1.12, 0.30), (0.08, 0.27, 0.055), (0.3, 0.25)),
    "ear_right": ((-0.11, 1.12, 0.30), (0.08, 0.27, 0.055), (0.3, -0.25)),
    "chest": ((0.0, 0.30, 0.22), (0.22, 0.24, 0.18), (0.0, 0.0)),
    "foot_left": ((0.12, 0.09, 0.28), (0.08, 0.09, 0.13), (0.0, 0.0)),
    "foot_right": ((-0.12, 0.09, 0.28), (0.08, 0.09, 0.13), (0.0, 0.0)),
    "hind_left": ((0.2, 0.07, -0.22), (0.09, 0.07, 0.2), (0.0, 0.0)),
    "hind_right": ((-0.2, 0.07, -0.22), (0.09, 0.07, 0.2), (0.0, 0.0)),
    "tail": ((0.0, 0.45, -0.66), (0.11, 0.11, 0.1), (0.0, 0.0)),
}
#: Eye centres (bald within :data:`EYE_RADIUS`) and the nose tip (bald within NOSE_RADIUS).
EYES = ((0.155, 0.86, 0.55), (-0.155, 0.86, 0.55))
EYE_RADIUS = 0.07
NOSE = (0.0, 0.76, 0.70)
NOSE_RADIUS = 0.06
#: Fur length per type (world units) and the comb.
LENGTHS = {1: 0.06, 2: 0.10, 3: 0.025}
COMB_TILT = 0.6
WHISKER_LENGTH = 0.35
#: Grid cell (x, y, z) of the marching cubes (world units): sets the triangle count
#: (1,512 triangles, the thesis's rabbit had 1,506).
CELL = (0.08, 0.08, 0.08)
#: Skin texture: 3×2 atlas cells of this many pixels.
ATLAS_CELL = 128
_SHARPNESS = 2.5  # Gaussian fall-off of each blob in units of its radii


def _rotation(tilt: float, splay: float) -> np.ndarray:
    """Blob frame -> world: lean the top back by ``tilt`` (about x), then out by ``splay``."""
    c, s = np.cos(tilt), np.sin(tilt)
    lean = np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])
    c, s = np.cos(splay), np.sin(splay)
    out = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    return out @ lean


def _blob_fields(points: np.ndarray) -> np.ndarray:
    """(len(BLOBS), N) field of each blob at points (N, 3)."""
    fields = []
    for centre, radii, angles in BLOBS.values():
        local = (points - np.asarray(centre)) @ _rotation(*angles) / np.asarray(radii)
        fields.append(np.exp(-_SHARPNESS * ((local * local).sum(axis=1) - 1.0)))
    return np.stack(fields)


def creature_mesh() -> tuple[np.ndarray, np.ndarray]:
    """The creature's surface: (positions (V, 3) float64, faces (F, 3) int64), the
    iso-surface field = 1 of the summed blobs, outward-facing triangles."""
    from skimage.measure import marching_cubes

    low, high = np.array([-0.45, -0.1, -0.85]), np.array([0.45, 1.5, 0.85])
    axes = [np.arange(low[k], high[k] + CELL[k], CELL[k]) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    field = _blob_fields(grid.reshape(-1, 3)).sum(axis=0).reshape(grid.shape[:3])
    field[:, 0, :] = 0.0  # the feet stand on a flat sole, not cut open at the grid's edge
    verts, faces, _, _ = marching_cubes(field, level=1.0, spacing=CELL)
    positions = verts + low
    # marching_cubes orients triangles towards decreasing field (outwards) by its
    # gradient convention; flip if the volume-weighted orientation says inward.
    a, b, c = positions[faces[:, 0]], positions[faces[:, 1]], positions[faces[:, 2]]
    if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() < 0:
        faces = faces[:, ::-1]
    return positions, faces.astype(np.int64)


def _regions(positions: np.ndarray) -> np.ndarray:
    """Each vertex's strongest blob, as an index into ``BLOBS``."""
    return np.argmax(_blob_fields(positions), axis=0)


def _near(positions: np.ndarray, point, radius: float) -> np.ndarray:
    offset = positions - np.asarray(point)
    return (offset * offset).sum(axis=1) <= radius * radius


def _bake(colour_uv: np.ndarray, colours: np.ndarray, height: int, width: int) -> np.ndarray:
    """Rasterise per-corner colours (F, 3, 3) at colour coordinates (F, 3, 2) into an
    (H, W, 3) uint8 image (row 0 at the top, v = 0 at the bottom), vectorised over every
    (triangle, texel-in-its-box) pair; texels no triangle covers take the nearest
    covered texel's colour so that bilinear sampling at seams stays clean."""
    from scipy.ndimage import distance_transform_edt

    xy = np.stack([colour_uv[..., 0] * width - 0.5, (1.0 - colour_uv[..., 1]) * height - 0.5], axis=-1)
    low = np.clip(np.floor(xy.min(axis=1)).astype(np.int64), 0, [width - 1, height - 1])
    high = np.clip(np.ceil(xy.max(axis=1)).astype(np.int64), 0, [width - 1, height - 1])
    size = high - low + 1
    count = size[:, 0] * size[:, 1]
    face = np.repeat(np.arange(len(xy)), count)
    local = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    px = low[face, 0] + local % size[face, 0]
    py = low[face, 1] + local // size[face, 0]
    a, b, c = xy[face, 0], xy[face, 1], xy[face, 2]
    p = np.stack([px, py], axis=1).astype(np.float64)

    def edge(u, v, w):
        return (v[:, 0] - u[:, 0]) * (w[:, 1] - u[:, 1]) - (v[:, 1] - u[:, 1]) * (w[:, 0] - u[:, 0])

    area = edge(a, b, c)
    safe = np.where(np.abs(area) > 1e-12, area, 1.0)
    weights = np.stack([edge(b, c, p), edge(c, a, p), edge(a, b, p)], axis=1) / safe[:, None]
    inside = (np.abs(area) > 1e-12) & (weights >= -1e-6).all(axis=1)
    image = np.zeros((height, width, 3))
    covered = np.zeros((height, width), bool)
    colour = (weights[inside, :, None] * colours[face[inside]]).sum(axis=1)
    image[py[inside], px[inside]] = colour
    covered[py[inside], px[inside]] = True
    _, (rows, cols) = distance_transform_edt(~covered, return_indices=True)
    image = image[rows, cols]
    return np.round(np.clip(image, 0.0, 1.0) * 255.0).astype(np.uint8)


@functools.lru_cache(maxsize=1)
def demo_creature() -> FurModel:
    """The demo creature (see the module docstring), deterministic; the model is
    read-only, so the cached one is shared."""
    positions, faces = creature_mesh()
    names = list(BLOBS)
    model, _ = prepare_mesh((positions, faces), sfact=6.0)
    region = _regions(model.positions.astype(np.float64))
    normals = model.normals.astype(np.float64)
    points = model.positions.astype(np.float64)
    ear = np.isin(region, [names.index("ear_left"), names.index("ear_right")])
    # The inner ear faces forward: +z rotated with the ear's tilt.
    forward = np.where(points[:, :1] > 0, _rotation(*BLOBS["ear_left"][2])[:, 2], _rotation(*BLOBS["ear_right"][2])[:, 2])
    inner_ear = ear & ((normals * forward).sum(axis=1) > 0.35)
    tail = region == names.index("tail")
    eyes = _near(points, EYES[0], EYE_RADIUS) | _near(points, EYES[1], EYE_RADIUS)
    nose = _near(points, NOSE, NOSE_RADIUS)
    fur_type = np.ones(len(points), np.int8)
    fur_type[tail], fur_type[inner_ear] = 2, 3
    fur_type[eyes | nose] = BALD
    length = np.zeros(len(points))
    for kind, value in LENGTHS.items():
        length[fur_type == kind] = value
    # Comb towards the tail and down (thesis ch. 6.3's bunny fur lies back).
    toward = np.array([0.0, -0.5, -1.0])
    # Whiskers: on each side of the snout, the three vertices nearest to its cheek point.
    cheeks = [np.array([side * 0.1, 0.74, 0.62]) for side in (1.0, -1.0)]
    whiskers = np.concatenate([np.argsort(((points - cheek) ** 2).sum(axis=1), kind="stable")[:3] for cheek in cheeks])

    # Per-vertex skin colours, baked into the cube atlas through the corners' colour uv.
    height = np.clip((points[:, 1] - 0.1) / 0.9, 0.0, 1.0)[:, None]
    colours = np.array([0.88, 0.80, 0.70]) * (1 - height) + np.array([0.50, 0.38, 0.28]) * height
    colours[tail] = (0.95, 0.94, 0.91)
    colours[inner_ear] = (0.93, 0.68, 0.66)
    colours[nose] = (0.85, 0.50, 0.55)
    colours[eyes] = (0.05, 0.04, 0.04)
    corner_colours = colours[model.faces]
    corner_uv = model.tex_coords[model.face_tex][..., :2].astype(np.float64)
    skin = _bake(corner_uv, corner_colours, 2 * ATLAS_CELL, 3 * ATLAS_CELL)
    return model.replace(
        fur_type=fur_type,
        length=length,
        direction=comb_directions(normals, np.full(len(points), COMB_TILT), toward),
        whiskers=np.stack([whiskers, np.full(len(whiskers), WHISKER_LENGTH)], axis=1),
        skin_texture="creature_skin.png",
        skin_image=skin,
    )


# --- the animated creature (issue 19): a skeleton, three clips, data/creature.glb -----------

#: Joints: name -> (parent, position at bind (world units)). Breathing scales the body,
#: the ears twitch about their bases, the hop moves and squashes the root at the feet.
JOINTS = {
    "root": (None, (0.0, 0.0, -0.05)),
    "body": ("root", (0.0, 0.42, -0.1)),
    "head": ("root", (0.0, 0.72, 0.35)),
    "ear_left": ("head", (0.10, 0.95, 0.32)),
    "ear_right": ("head", (-0.10, 0.95, 0.32)),
    "tail": ("root", (0.0, 0.45, -0.58)),
}
#: Which joint each blob of :data:`BLOBS` follows.
BLOB_JOINTS = {"body": "body", "haunch": "root", "head": "head", "snout": "head", "ear_left": "ear_left", "ear_right": "ear_right",
               "chest": "body", "foot_left": "root", "foot_right": "root", "hind_left": "root", "hind_right": "root", "tail": "tail"}  # fmt: skip
#: The shipped file, regenerated by ``python bench/make_creature_glb.py`` (:func:`write_creature_glb`).
CREATURE_GLB = "creature.glb"


def _quaternion(axis, angle) -> np.ndarray:
    """(K, 4) unit quaternions (x, y, z, w) turning by ``angle (K,)`` radians about ``axis``."""
    angle = np.asarray(angle, np.float64)
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    return np.concatenate([np.sin(angle / 2)[:, None] * axis, np.cos(angle / 2)[:, None]], axis=1)


def creature_rig(positions: np.ndarray):
    """The creature's :class:`~furfit.model.Rig` bound to ``positions`` (V, 3): each vertex
    weighted by the blob fields of :data:`BLOBS` summed per joint (:data:`BLOB_JOINTS`),
    the four largest kept; clips "breathe" (2 s), "ear_twitch" (1 s) and "hop" (1 s)."""
    from ._skin import Animation, Channel, Rig, normalise_weights

    names = list(JOINTS)
    world = np.array([JOINTS[name][1] for name in names])
    parents = np.array([-1 if JOINTS[name][0] is None else names.index(JOINTS[name][0]) for name in names])
    local = world - np.where(parents[:, None] >= 0, world[np.maximum(parents, 0)], 0.0)
    rest = np.concatenate([local, np.tile([0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0], (len(names), 1))], axis=1)
    inverse_bind = np.tile(np.eye(4), (len(names), 1, 1))
    inverse_bind[:, :3, 3] = -world
    fields = _blob_fields(np.asarray(positions, np.float64))
    per_joint = np.zeros((len(names), len(positions)))
    for blob, field in zip(BLOBS, fields):
        per_joint[names.index(BLOB_JOINTS[blob])] += field
    joints, weights, _ = normalise_weights(np.tile(np.arange(len(names)), (len(positions), 1)), per_joint.T)

    breath = np.linspace(0.0, 2.0, 9)
    swell = 0.04 * np.sin(np.pi * breath)
    breathe = [Channel(names.index("body"), "scale", breath, np.stack([1 + swell, 1 + swell, 1 + 0.5 * swell], axis=1))]
    flick_times = np.array([0.0, 0.08, 0.16, 0.24, 0.32, 1.0])
    flick = np.array([0.0, 0.45, -0.2, 0.3, 0.0, 0.0])
    twitch = [
        Channel(names.index("ear_left"), "rotation", flick_times, _quaternion((0.3, 0.0, -1.0), flick)),
        Channel(names.index("ear_right"), "rotation", np.r_[0.0, 0.4 + flick_times[:-1], 1.0], _quaternion((0.3, 0.0, 1.0), np.r_[0.0, flick[:-1], 0.0])),
    ]
    hop_times = np.array([0.0, 0.15, 0.3, 0.45, 0.6, 0.75, 0.9, 1.0])
    rise = np.array([0.0, -0.02, 0.12, 0.22, 0.2, 0.08, 0.0, 0.0])
    squash = np.array([1.0, 0.9, 1.06, 1.0, 1.0, 1.02, 0.94, 1.0])
    root = names.index("root")
    hop = [
        Channel(root, "translation", hop_times, local[root] + np.stack([0 * rise, rise, 0 * rise], axis=1)),
        Channel(root, "scale", hop_times, np.stack([1 / np.sqrt(squash), squash, 1 / np.sqrt(squash)], axis=1)),
        Channel(names.index("head"), "rotation", hop_times, _quaternion((1.0, 0.0, 0.0), [0.0, 0.1, -0.15, -0.1, 0.0, 0.1, 0.05, 0.0])),
        Channel(names.index("tail"), "rotation", hop_times, _quaternion((1.0, 0.0, 0.0), [0.0, -0.2, 0.3, 0.2, 0.0, -0.2, -0.1, 0.0])),
    ]
    return Rig(joints=joints, weights=weights, names=tuple(names), parents=parents, rest=rest, inverse_bind=inverse_bind,
               animations=(Animation("breathe", tuple(breathe)), Animation("ear_twitch", tuple(twitch)), Animation("hop", tuple(hop))))  # fmt: skip


def creature_glb() -> bytes:
    """The creature's mesh (bind pose), skeleton and clips as GLB bytes (``data/creature.glb``)."""
    from ._gltf import skinned_glb

    positions, faces = creature_mesh()
    return skinned_glb(positions, faces, creature_rig(positions))


def write_creature_glb(path) -> None:
    """Write :func:`creature_glb` to ``path`` atomically."""
    from .._io import write_bytes_atomic

    write_bytes_atomic(path, creature_glb())


@functools.lru_cache(maxsize=1)
def animated_creature() -> FurModel:
    """:func:`demo_creature` with the skeleton and clips of the shipped ``data/creature.glb``
    (read with :func:`~furfit.model.load_gltf`, bound to the creature's vertices)."""
    from importlib.resources import as_file, files

    from ._gltf import bind_rig, load_gltf

    model = demo_creature()
    with as_file(files("furfit.data").joinpath(CREATURE_GLB)) as path:
        read = load_gltf(path)
    rig, _ = bind_rig(read.rig, read.mesh.positions, model.positions)
    return model.replace(rig=rig)

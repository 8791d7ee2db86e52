"""Synthetic type sets and the numpy/JAX reference of the flat-patch render, shared by the
GL renderer tests (the real generator is another issue's; these tests must not need it)."""

from __future__ import annotations

import types

import jax.numpy as jnp
import numpy as np

from furfit.model import THESIS_BEND
from furfit.model._bend import local_bend
from furfit.render import _shading as sh


def synthetic_typeset(shells=8, size=64, fin_height=16, hairs=60, seed=0, density=0.8, normals="random"):
    """A TypeSet look-alike: round tapered hairs of random length, variance and dominance
    (uint8 maps in the documented layout), random-ish normal maps."""
    rng = np.random.default_rng(seed)
    maps = np.zeros((shells, size, size, 3), np.uint8)
    yy, xx = np.mgrid[0:size, 0:size]
    for _ in range(hairs):
        cx, cy, radius, length = rng.uniform(0, size), rng.uniform(0, size), rng.uniform(1.0, 3.0), rng.uniform(0.3, 1.0)
        texel = (int(rng.uniform(150, 255)), int(rng.uniform(50, 255)), 255)
        dist = np.hypot((xx - cx + size / 2) % size - size / 2, (yy - cy + size / 2) % size - size / 2)
        for layer in range(shells):
            if layer / shells <= length:
                maps[layer][dist <= radius * (1.0 - 0.5 * layer / shells)] = texel
    if normals == "random":
        lean = rng.uniform(-0.5, 0.5, (shells, size, size, 2))
        n = np.concatenate([lean, np.ones((shells, size, size, 1))], axis=-1)
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        normal_maps = np.round((n + 1.0) / 2.0 * 255.0).astype(np.uint8)
    else:
        normal_maps = np.zeros_like(maps)
        normal_maps[...] = (128, 128, 255)
    fin = np.zeros((fin_height, size, 3), np.uint8)
    fin[: fin_height // 2, ::5] = (200, 200, 255)
    fin_normals = np.zeros_like(fin)
    fin_normals[...] = (128, 128, 255)
    return types.SimpleNamespace(shells=maps, normals=normal_maps, fin=fin, fin_normals=fin_normals,
                                 manifest={"density": density, "weight": 0.5})  # fmt: skip


def bilinear(texture: np.ndarray, coords: np.ndarray) -> np.ndarray:
    """GL_LINEAR + GL_REPEAT sampling of ``texture (H, W, C)`` at texel coordinates
    ``coords (..., 2)`` (x, y), texel (x, y) centred at (x + ½, y + ½)."""
    height, width = texture.shape[:2]
    x, y = coords[..., 0] - 0.5, coords[..., 1] - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    x0, y0 = x0.astype(int), y0.astype(int)
    c = lambda yy, xx: texture[yy % height, xx % width]  # noqa: E731
    top = c(y0, x0) * (1 - fx) + c(y0, x0 + 1) * fx
    bottom = c(y0 + 1, x0) * (1 - fx) + c(y0 + 1, x0 + 1) * fx
    return top * (1 - fy) + bottom * fy


def reference_patch(typeset, view, *, weights=sh.LightingWeights(), bend=THESIS_BEND) -> np.ndarray:
    """The patch render of ``render_patch_gl``'s docstring, in numpy + the JAX shading module
    (float64 sampling, no GPU): what the soft renderer's hard limit must also give."""
    S = typeset.shells.shape[0]
    offsets = view.shell_offsets(S, bend)
    coords = np.asarray(view.shell_texel_coordinates(offsets), dtype=np.float64)
    L = np.asarray(view.light_direction, np.float64)
    L = jnp.asarray(L / np.linalg.norm(L))
    V = view.eye_direction()
    T = view.hair_direction()
    density = float(typeset.manifest["density"])
    shells = typeset.shells.astype(np.float64) / 255.0
    normals = typeset.normals.astype(np.float64) / 255.0
    root = bilinear(shells[0], coords[0])[..., 2]
    image = np.asarray(sh.skin_light(jnp.array([0.0, 0.0, 1.0]), L, jnp.asarray(root), weights)) * np.asarray(view.skin_colour)
    image = image * float(view.exposure)
    b, force = local_bend(view.wind, T)
    wind_end, hair_end = bend.end_point(force)
    u = (np.arange(S) / S)[:, None, None]  # all layers at once: (S, h, w)
    texel = np.stack([bilinear(shells[layer], coords[layer]) for layer in range(S)])
    n = sh.decode_normal(jnp.asarray(np.stack([bilinear(normals[layer], coords[layer]) for layer in range(S)])))
    bent = sh.bent_hair_direction(T, b, jnp.asarray(u), wind_end, hair_end)
    tangent = sh.hair_tangent(n, jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0]), bent)
    light = np.asarray(sh.fur_light(tangent, L, V, jnp.asarray(u), jnp.asarray(density), weights))
    colour = np.asarray(view.fur_colour) * light * texel[..., :1] * float(view.exposure)
    exists = u <= np.asarray(sh.existence_threshold(jnp.asarray(1.0), jnp.asarray(texel[..., 1])))
    alpha = np.where(exists, texel[..., 2], 0.0)[..., None]
    for layer in range(S):  # innermost to outermost, SRC_ALPHA / ONE_MINUS_SRC_ALPHA
        image = alpha[layer] * colour[layer] + (1.0 - alpha[layer]) * image
    return np.clip(image, 0.0, 1.0).astype(np.float32)


def synthetic_model(subdivisions=2, length=0.15, types=(1, 2, 3), whiskers=True):
    """A FurModel look-alike: an icosphere of radius 1, fur types banded by height
    (``types`` bottom to top, 0 = bald), hair along the normal, fur uv from a planar
    projection (4 repeats), colour uv from longitude/latitude, edges with their faces."""
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    positions = mesh.vertices.astype(np.float32)
    normals = positions / np.linalg.norm(positions, axis=1, keepdims=True)
    bands = np.clip(((positions[:, 1] + 1.0) / 2.0 * len(types)).astype(int), 0, len(types) - 1)
    fur_type = np.asarray(types, dtype=np.int8)[bands]
    colour_uv = np.stack([np.arctan2(positions[:, 0], positions[:, 2]) / (2 * np.pi) + 0.5, np.arccos(np.clip(positions[:, 1], -1, 1)) / np.pi], 1)
    fur_uv = np.stack([positions[:, 0] + 0.5 * positions[:, 1], positions[:, 2] + 0.3 * positions[:, 1]], 1) * 2.0
    faces = mesh.faces.astype(np.int64)
    face_edges = mesh.faces_unique_edges  # (F, 3) into edges_unique
    edges = np.full((len(mesh.edges_unique), 4), -1, np.int64)
    edges[:, :2] = mesh.edges_unique
    flat_edges, flat_faces = face_edges.reshape(-1), np.repeat(np.arange(len(faces)), 3)
    order = np.argsort(flat_edges, kind="stable")
    flat_edges, flat_faces = flat_edges[order], flat_faces[order]
    first = np.r_[True, flat_edges[1:] != flat_edges[:-1]]
    edges[flat_edges[first], 2] = flat_faces[first]
    edges[flat_edges[~first], 3] = flat_faces[~first]
    model = types_ns(
        positions=positions, normals=normals.astype(np.float32), length=np.full(len(positions), length, np.float32),
        fur_type=fur_type, direction=normals.astype(np.float32), mass=np.ones(len(positions), np.float32),
        tex_coords=np.concatenate([colour_uv, fur_uv], axis=1).astype(np.float32), faces=faces, face_tex=faces.copy(), edges=edges,
    )  # fmt: skip
    if whiskers:
        front = np.argsort(-positions[:, 2])[:4]
        model.whiskers = {"vertex": front, "direction": normals[front] + np.array([0.6, 0.1, 0.0]), "length": np.full(4, 0.8), "width": 2.0}
    return model


def types_ns(**fields):
    return types.SimpleNamespace(**fields)


def flat_strip(types=(1, 1, 0), length=0.02, repeats=1.0):
    """A flat strip in the xz-plane (normal +y), one quad per column of ``types``
    (the fur type of the vertices at x = 0, 1, 2, …): existence falls linearly from 1 to 0
    across a quad whose right vertices have another type."""
    columns = len(types)
    x = np.repeat(np.arange(columns, dtype=np.float32), 2)
    z = np.tile(np.array([0.0, 1.0], np.float32), columns)
    positions = np.stack([x, np.zeros_like(x), z], axis=1)
    up = np.tile(np.array([[0.0, 1.0, 0.0]], np.float32), (len(x), 1))
    faces = []
    for c in range(columns - 1):
        a, b, c2, d = 2 * c, 2 * c + 1, 2 * c + 2, 2 * c + 3
        faces += [[a, b, c2], [c2, b, d]]  # counter-clockwise seen from +y
    faces = np.array(faces, np.int64)
    tex = np.concatenate([np.stack([x / max(columns - 1, 1), z], 1), np.stack([x, z], 1) * repeats], axis=1).astype(np.float32)
    return types_ns(positions=positions, normals=up, length=np.full(len(x), length, np.float32),
                    fur_type=np.repeat(np.asarray(types, np.int8), 2), direction=up.copy(),
                    mass=np.ones(len(x), np.float32), tex_coords=tex, faces=faces, face_tex=faces.copy(), edges=None)  # fmt: skip

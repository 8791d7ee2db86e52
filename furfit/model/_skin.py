"""Skeletons, animations and linear blend skinning of a furry model (issue 19).

A :class:`Rig` is what a skinned glTF brings (and the ``.fo`` extension lines keep): per
vertex up to four joints and their weights, the joints' hierarchy, rest pose (local
translation, rotation, scale) and inverse bind matrices, and named :class:`Animation` s
that key the joints' local transforms over time. Posing is glTF's:

    G_j = root · L_p(j) ··· L_j           a joint's world matrix, L = T·R·S its local one
    K_j = G_j · IBM_j                      its skinning matrix
    p'  = Σ_k w_k K_{j_k} p                linear blend skinning, ≤ 4 joints a vertex

Normals and hair directions are turned by the blended matrix's linear part and
renormalised (exact for rotations and uniform scale, the usual approximation otherwise).
The GL shaders (``glsl/skinning.glsl``) blend the same matrices; this numpy version is the
reference they are tested against and what the dynamics and the fins' eq. 3.1 test use.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from jaxtyping import Float, Int
from scipy.spatial.transform import Rotation, Slerp

from .._errors import InvalidInput

#: Joints per vertex (glTF's JOINTS_0/WEIGHTS_0; the shaders blend four).
MAX_INFLUENCES = 4
#: The animated local-transform paths, in the ``.fo``'s numbering.
PATHS = ("translation", "rotation", "scale")
INTERPOLATIONS = ("LINEAR", "STEP")
#: Weights of a vertex must sum to 1 within this (else normalised, and said so).
WEIGHT_TOLERANCE = 1e-3


@dataclasses.dataclass(frozen=True, eq=False)
class Channel:
    """One animated local transform: ``joint``'s ``path`` (translation, rotation (unit
    quaternion x, y, z, w) or scale) keyed at ``times (K,)`` seconds, increasing, with
    ``values (K, 3 or 4)``; ``interpolation`` LINEAR (rotations slerped) or STEP."""

    joint: int
    path: str
    times: Float[np.ndarray, " K"]
    values: Float[np.ndarray, "K C"]
    interpolation: str = "LINEAR"

    def __post_init__(self):
        if self.path not in PATHS:
            raise InvalidInput(f"animation channel path must be one of {', '.join(PATHS)}, got {self.path!r}")
        if self.interpolation not in INTERPOLATIONS:
            raise InvalidInput(f"animation channel interpolation must be LINEAR or STEP, got {self.interpolation!r}")
        times = np.asarray(self.times, np.float32).reshape(-1)
        width = 4 if self.path == "rotation" else 3
        values = np.asarray(self.values, np.float32)
        if len(times) == 0 or values.shape != (len(times), width):
            raise InvalidInput(f"a {self.path} channel needs K >= 1 times and (K, {width}) values, got {times.shape} and {values.shape}")
        if not (np.isfinite(times).all() and np.isfinite(values).all()):
            raise InvalidInput(f"a {self.path} channel of joint {self.joint} has NaN or infinite keys")
        if (np.diff(times) <= 0).any():
            raise InvalidInput(f"the key times of joint {self.joint}'s {self.path} must increase")
        if self.path == "rotation":
            norm = np.linalg.norm(values, axis=1)
            if (norm < 1e-6).any():
                raise InvalidInput(f"joint {self.joint}'s rotation keys include a zero quaternion")
            values = _renormalised(values, norm)
        object.__setattr__(self, "times", _frozen(times))
        object.__setattr__(self, "values", _frozen(values))

    def sample(self, time: float) -> np.ndarray:
        """The value at ``time`` seconds (held before the first and after the last key)."""
        times, values = self.times, self.values.astype(np.float64)
        if time <= times[0] or len(times) == 1:
            return values[0]
        if time >= times[-1]:
            return values[-1]
        i = int(np.searchsorted(times, time, side="right")) - 1
        if self.interpolation == "STEP":
            return values[i]
        t = (time - float(times[i])) / float(times[i + 1] - times[i])
        if self.path == "rotation":
            return _slerp(values[i], values[i + 1], t)
        return (1.0 - t) * values[i] + t * values[i + 1]


@dataclasses.dataclass(frozen=True, eq=False)
class Animation:
    """A named clip: its :class:`Channel` s (joint indices into the rig)."""

    name: str
    channels: tuple[Channel, ...]

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.strip() or any(c in self.name for c in "\r\n\0"):
            raise InvalidInput(f"an animation name must be one line of text, got {self.name!r}")
        object.__setattr__(self, "channels", tuple(self.channels))

    @property
    def duration(self) -> float:
        """Seconds from 0 to the last key of any channel."""
        return max((float(c.times[-1]) for c in self.channels), default=0.0)


@dataclasses.dataclass(frozen=True, eq=False, kw_only=True)
class Rig:
    """A skeleton bound to a mesh's V vertices (see the module docstring).

    ``joints (V, 4) int32`` joint indices and ``weights (V, 4) float32`` (≥ 0, each row
    summing to 1; unused slots weight 0); ``names`` (J,) joint names; ``parents (J,)
    int32`` (−1 for a root); ``rest (J, 10) float32`` each joint's local translation (3),
    rotation (unit quaternion x, y, z, w) and scale (3); ``inverse_bind (J, 4, 4)
    float32`` row-major, mesh space -> joint space at bind; ``root (4, 4)`` the world
    matrix above the root joints (identity unless the file had non-joint ancestors);
    ``animations`` named :class:`Animation` s.
    """

    joints: Int[np.ndarray, "V 4"]
    weights: Float[np.ndarray, "V 4"]
    names: tuple[str, ...]
    parents: Int[np.ndarray, " J"]
    rest: Float[np.ndarray, "J 10"]
    inverse_bind: Float[np.ndarray, "J 4 4"]
    root: Float[np.ndarray, "4 4"] = dataclasses.field(default_factory=lambda: np.eye(4, dtype=np.float32))
    animations: tuple[Animation, ...] = ()

    def __post_init__(self):
        names = tuple(str(n) for n in self.names)
        J = len(names)
        if J == 0:
            raise InvalidInput("a rig needs at least one joint")
        if any(not n or any(c.isspace() for c in n) for n in names):
            raise InvalidInput("joint names must be non-empty with no white space")
        parents = np.asarray(self.parents).reshape(-1)
        if parents.shape != (J,) or (parents.size and not np.issubdtype(parents.dtype, np.integer)):
            raise InvalidInput(f"Rig.parents must be ({J},) integers, got {parents.shape} {parents.dtype}")
        if ((parents < -1) | (parents >= J) | (parents == np.arange(J))).any():
            raise InvalidInput("Rig.parents must name another joint (0-based) or -1 for a root")
        _order(parents)  # refuses cycles
        rest = _finite("rest", self.rest, (J, 10))
        rotation = rest[:, 3:7]
        norm = np.linalg.norm(rotation, axis=1)
        if (norm < 1e-6).any():
            raise InvalidInput("Rig.rest has a zero rotation quaternion")
        rest[:, 3:7] = _renormalised(rotation, norm)
        joints = np.asarray(self.joints)
        if joints.ndim != 2 or joints.shape[1] != MAX_INFLUENCES or (joints.size and not np.issubdtype(joints.dtype, np.integer)):
            raise InvalidInput(f"Rig.joints must be (V, {MAX_INFLUENCES}) integers, got {joints.shape} {joints.dtype}")
        if joints.size and (joints.min() < 0 or joints.max() >= J):
            raise InvalidInput(f"Rig.joints must index the {J} joints, got {int(joints.min())}..{int(joints.max())}")
        weights = _finite("weights", self.weights, joints.shape)
        if (weights < 0).any():
            raise InvalidInput("Rig.weights must be >= 0")
        off = np.abs(weights.sum(axis=1) - 1.0) > WEIGHT_TOLERANCE
        if off.any():
            raise InvalidInput(f"Rig.weights must sum to 1 per vertex ({int(off.sum())} vertices do not, first {int(np.argmax(off))}); see normalise_weights")
        animations = tuple(self.animations)
        seen = set()
        for animation in animations:
            if animation.name in seen:
                raise InvalidInput(f"two animations are named {animation.name!r}")
            seen.add(animation.name)
            bad = [c.joint for c in animation.channels if not 0 <= c.joint < J]
            if bad:
                raise InvalidInput(f"animation {animation.name!r} keys joint {bad[0]}, the rig has {J}")
        fields = {
            "joints": joints.astype(np.int32),
            "weights": weights,
            "parents": parents.astype(np.int32),
            "rest": rest,
            "inverse_bind": _finite("inverse_bind", self.inverse_bind, (J, 4, 4)),
            "root": _finite("root", self.root, (4, 4)),
        }
        for name, value in fields.items():
            object.__setattr__(self, name, _frozen(value))
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "animations", animations)

    @property
    def joint_count(self) -> int:
        return len(self.names)

    def animation(self, name: str) -> Animation:
        """The animation called ``name``; a missing one raises InvalidInput listing those there."""
        for animation in self.animations:
            if animation.name == name:
                return animation
        there = ", ".join(repr(a.name) for a in self.animations) or "none"
        raise InvalidInput(f"no animation {name!r}; the model has {there}")

    def subset(self, vertices: np.ndarray) -> "Rig":
        """The same skeleton bound to the vertices ``vertices`` (indices) of this one."""
        return dataclasses.replace(self, joints=self.joints[vertices], weights=self.weights[vertices])

    def local_matrices(self, animation: Animation | None = None, time: float = 0.0) -> Float[np.ndarray, "J 4 4"]:
        """(J, 4, 4) float64 local matrices T·R·S at ``time`` seconds of ``animation``
        (looped over its duration; the rest pose where no channel keys a path)."""
        trs = self.rest.astype(np.float64).copy()
        if animation is not None:
            duration = animation.duration
            local_time = float(time) % duration if duration > 0 else 0.0
            for channel in animation.channels:
                start = {"translation": 0, "rotation": 3, "scale": 7}[channel.path]
                trs[channel.joint, start : start + channel.values.shape[1]] = channel.sample(local_time)
        return trs_matrices(trs)

    def joint_matrices(self, animation: Animation | str | None = None, time: float = 0.0) -> Float[np.ndarray, "J 4 4"]:
        """(J, 4, 4) float32 skinning matrices K_j = G_j·IBM_j at ``time`` (module docstring)."""
        if isinstance(animation, str):
            animation = self.animation(animation)
        local = self.local_matrices(animation, time)
        world = np.empty_like(local)
        for joint in _order(self.parents):  # parents first; J is small
            parent = self.parents[joint]
            world[joint] = (self.root.astype(np.float64) if parent < 0 else world[parent]) @ local[joint]
        return (world @ self.inverse_bind.astype(np.float64)).astype(np.float32)


def skin_vertices(
    matrices: Float[np.ndarray, "J 4 4"],
    joints: Int[np.ndarray, "V 4"],
    weights: Float[np.ndarray, "V 4"],
    positions: Float[np.ndarray, "V 3"],
    *vectors: Float[np.ndarray, "V 3"],
    normals: Float[np.ndarray, "V 3"] | None = None,
) -> tuple[np.ndarray, ...]:
    """Linear blend skinning: (positions (V, 3), then each of ``vectors`` (directions along
    or off the surface: hair, tangents) turned by the blended linear part A, then, if given,
    ``normals`` turned by A⁻ᵀ (as A's cofactor matrix det(A)·A⁻ᵀ, sign corrected: the inverse
    transpose keeps them perpendicular to the surface under a non-uniform scale), each
    renormalised; float32. ``matrices`` from :meth:`Rig.joint_matrices`; vectorised over vertices (no Python loop)."""
    blend = np.einsum("vk,vkij->vij", np.asarray(weights, np.float64), np.asarray(matrices, np.float64)[np.asarray(joints)])
    linear = blend[:, :3, :3]
    moved = np.einsum("vij,vj->vi", linear, np.asarray(positions, np.float64)) + blend[:, :3, 3]
    turned = [np.einsum("vij,vj->vi", linear, np.asarray(vector, np.float64)) for vector in vectors]
    if normals is not None:
        # Cofactor matrix: columns a1 × a2, a2 × a0, a0 × a1 of A's columns a0, a1, a2.
        a0, a1, a2 = linear[:, :, 0], linear[:, :, 1], linear[:, :, 2]
        cofactor = np.stack([np.cross(a1, a2), np.cross(a2, a0), np.cross(a0, a1)], axis=-1)
        cofactor[np.einsum("vi,vi->v", a0, cofactor[:, :, 0]) < 0] *= -1.0  # det(A) < 0 (a mirror): A⁻ᵀ's direction
        turned.append(np.einsum("vij,vj->vi", cofactor, np.asarray(normals, np.float64)))
    unit = [(t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)).astype(np.float32) for t in turned]
    return (moved.astype(np.float32), *unit)


def normalise_weights(joints, weights) -> tuple[np.ndarray, np.ndarray, dict]:
    """(joints (V, 4), weights (V, 4), notes) from ``joints``/``weights`` (V, N) of any N:
    the four largest weights kept, rows rescaled to sum to 1. ``notes`` counts the vertices
    that had more than four joints (``"over_four"``) and whose weights did not sum to 1
    (``"renormalised"``). NaN, infinite or negative weights, and a vertex whose weights are
    all zero, raise InvalidInput (nothing sensible to normalise)."""
    joints = np.asarray(joints)
    weights = np.asarray(weights, np.float64)
    if weights.ndim != 2 or weights.shape != joints.shape:
        raise InvalidInput(f"joints and weights must be (V, N) alike, got {joints.shape} and {weights.shape}")
    bad = ~np.isfinite(weights).all(axis=1)
    if bad.any():
        raise InvalidInput(f"joint weights are NaN or infinite at {int(bad.sum())} vertices (first: vertex {int(np.argmax(bad))})")
    if (weights < 0).any():
        negative = (weights < 0).any(axis=1)
        raise InvalidInput(f"joint weights are negative at {int(negative.sum())} vertices (first: vertex {int(np.argmax(negative))})")
    over = int(((weights > 0).sum(axis=1) > MAX_INFLUENCES).sum())
    if weights.shape[1] > MAX_INFLUENCES:
        order = np.argsort(-weights, axis=1, kind="stable")[:, :MAX_INFLUENCES]
        joints, weights = np.take_along_axis(joints, order, 1), np.take_along_axis(weights, order, 1)
    elif weights.shape[1] < MAX_INFLUENCES:
        pad = MAX_INFLUENCES - weights.shape[1]
        joints = np.pad(joints, ((0, 0), (0, pad)))
        weights = np.pad(weights, ((0, 0), (0, pad)))
    total = weights.sum(axis=1)
    if (total <= 0).any():
        raise InvalidInput(f"{int((total <= 0).sum())} vertices have all joint weights zero (first: vertex {int(np.argmax(total <= 0))}); nothing moves them")
    renormalised = int((np.abs(total - 1.0) > WEIGHT_TOLERANCE).sum())
    joints = np.where(weights > 0, joints, 0)
    return joints.astype(np.int32), (weights / total[:, None]).astype(np.float32), {"over_four": over, "renormalised": renormalised}


def trs_matrices(trs: Float[np.ndarray, "J 10"]) -> Float[np.ndarray, "J 4 4"]:
    """(J, 4, 4) float64 T·R·S from rows (translation 3, quaternion x y z w, scale 3)."""
    trs = np.asarray(trs, np.float64)
    if (np.linalg.norm(trs[:, 3:7], axis=1) == 0.0).any():
        raise InvalidInput("a rotation quaternion is zero")
    out = np.zeros((len(trs), 4, 4))
    out[:, :3, :3] = Rotation.from_quat(trs[:, 3:7]).as_matrix() * trs[:, None, 7:10]
    out[:, :3, 3] = trs[:, :3]
    out[:, 3, 3] = 1.0
    return out


def decompose(matrix: Float[np.ndarray, "4 4"]) -> np.ndarray:
    """(10,) translation, unit quaternion (x, y, z, w), scale of an affine matrix without
    shear (a mirror goes into a negative x scale)."""
    m = np.asarray(matrix, np.float64)
    scale = np.linalg.norm(m[:3, :3], axis=0)
    if np.linalg.det(m[:3, :3]) < 0:
        scale[0] = -scale[0]
    r = m[:3, :3] / np.where(np.abs(scale) > 1e-12, scale, 1.0)
    return np.concatenate([m[:3, 3], Rotation.from_matrix(r).as_quat(), scale])


def _slerp(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    """The rotation a fraction ``t`` of the shorter way from quaternion ``a`` to ``b``."""
    return Slerp([0.0, 1.0], Rotation.from_quat([a, b]))(t).as_quat()


def _order(parents: np.ndarray) -> np.ndarray:
    """Joint indices with every parent before its children; a cycle raises InvalidInput."""
    depth = np.zeros(len(parents), np.int64)
    current = np.asarray(parents, np.int64).copy()
    for _ in range(len(parents) + 1):
        alive = current >= 0
        if not alive.any():
            return np.argsort(depth, kind="stable")
        depth[alive] += 1
        current[alive] = parents[current[alive]]
    raise InvalidInput("the joints' parents form a cycle")


def _renormalised(rows: np.ndarray, norm: np.ndarray) -> np.ndarray:
    """Rows divided by their norm, except those already unit to 1e-6 (kept bit for bit, so
    that a saved and reloaded rig is the same)."""
    off = np.abs(norm - 1.0) > 1e-6
    rows = rows.copy()
    rows[off] = rows[off] / norm[off, None]
    return rows


def _finite(name: str, array, shape: tuple) -> np.ndarray:
    data = np.array(array, dtype=np.float32)
    if data.shape != tuple(shape):
        raise InvalidInput(f"Rig.{name} must have shape {tuple(shape)}, got {data.shape}")
    if not np.isfinite(data).all():
        raise InvalidInput(f"Rig.{name} has NaN or infinite values")
    return data


def _frozen(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array

"""The discrete FurMak type-set generator (thesis ch. 3.3.3 and 4.2).

Pipeline (equation numbers from docs/equations.md):

1. **Draw** — ``sample_hairs(key, params, attempts=retries + 1)`` (table 4.1), jitted
   once per settings: candidate ``[j, i]`` is attempt ``j`` of hair ``i``. Only the
   first ``floor(eq. 4.1)`` hairs are requested.
2. **Place** — :func:`place_hairs`, collision rejection on every shell across the
   toroidal wrap (fig. 4.5). Paths come from ``shellify`` (fig. 4.4), evaluated only for
   the candidates actually tried.
3. **Rasterise** — discs on every shell (variance, dominance, alpha), the fin map from
   the hairs rooted in the central strip swept over ``fin_height`` planes (fig. 4.6),
   normal maps from each hair's shift between shells, and with ``fill`` the "complete"
   texturing: each empty texel takes the variance, dominance and normal of its nearest
   hair texel (exact toroidal Euclidean distance transform, linear time).

With ``settings.coat`` (beyond the thesis, :class:`~furfit.model.Coat`) the guard hairs'
lengths come from the coat, an undercoat population is rasterised beneath them (a guard
hair owns every texel it covers; undercoat hairs own the rest they cover; no collision
rejection among them), every level gets a colour layer (each texel the colour of its
owning hair at that height, filled like the variance) and shell 0's alpha is raised by
``skin_cover`` (where no hair covers shell 0 it holds the root colour at the mean
brightness, :func:`~furfit.model._params.bottom_colour`, and points straight up). Without a coat nothing here changes: the same bytes as before coats.

Quantisation (thesis default, ``thin_hairs=False``): as fig. 4.4 stores ``int`` shell
positions and radii, a hair's centre on a shell is the lattice point
``floor(root) + trunc(offset)`` and its radius ``floor(R(h)·t·max_radius)`` (eq. 3.6);
its disc is the texels whose centres lie within that radius of the lattice point (a
2r × 2r disc; radius 1 = 2 × 2 texels, as fig. 4.6's span ``[-r, r)``). So a hair
vanishes where its radius is below one texel: at the root 0.815·6·t < 1, i.e. **no fur
at all below thickness 0.2045** (the thesis reports "below 0.3"; its own arithmetic
gives 0.2045, and its table 4.2 calls the t = 0.2 row suitable, so the thesis is not
self-consistent here). ``thin_hairs=True`` keeps float centres and radii and draws
antialiased discs (coverage ≈ clip(r + ½ − d, 0, 1)·min(1, 4r²), d the distance of the
texel centre), so thin fur keeps sub-texel coverage.

Collision (fig. 4.5): two hairs collide on a shell where both have a disc and their
toroidal centre distance is ≤ the sum of their radii; so no two placed hairs share a
texel on any shell (in the default mode).
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import json
import math
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Int, PRNGKeyArray
from scipy import ndimage
from scipy.spatial import cKDTree

from .._errors import check_limit
from ._params import (
    FurParams,
    GeneratorSettings,
    dominance,
    hair_brightness,
    hair_colour,
    sample_hairs,
    sample_undercoat,
    shell_heights,
    shellify,
    bottom_colour,
    undercoat_colour,
    undercoat_count,
)
from ._typeset import CHANNELS, COAT_CHANNELS, FORMAT, THESIS_VERSION, VERSION, TypeSet, layer_names

PLACEMENT_SEMANTICS = "batched-greedy-1"

#: Attempts each undecided hair may try per placement batch (the last repeats).
_ATTEMPTS_PER_BATCH = (1, 1, 2, 4, 8, 16, 32)
_CHUNK = 2048  # candidates per call of the jitted path function (one compile per settings)
_EMPTY_NORMAL = np.array([128, 128, 255], np.uint8)  # straight up, (0, 0, 1)


def requested_hairs(params: FurParams, max_hairs: int = 1500) -> int:
    """Eq. 4.1 as the generator uses it: floor(d · mh · (1 − 0.7 t)), computed in float64
    with a 1e-9 tolerance so that exact products such as 0.8·1500·0.86 = 1032 are not
    lost to rounding."""
    d, t = float(params.density), float(params.thickness)
    return int(math.floor(d * max_hairs * (1.0 - 0.7 * t) + 1e-9))


@dataclasses.dataclass(frozen=True, eq=False)
class Placement:
    """Which candidate of ``sample_hairs(key, params, settings=settings,
    attempts=settings.retries + 1)`` each hair uses.

    ``attempt[i]`` is the accepted attempt index ``j`` of hair ``i`` (so the hair is
    candidate ``[j, i]``), or −1 for hairs beyond eq. 4.1's count and hairs dropped after
    all attempts collided. ``requested`` = floor(eq. 4.1), ``placed + dropped ==
    requested``.
    """

    attempt: Int[np.ndarray, "max_hairs"]
    requested: int
    placed: int
    dropped: int

    @property
    def hairs(self) -> Int[np.ndarray, "placed"]:
        """Indices of the placed hairs, ascending."""
        return np.flatnonzero(self.attempt >= 0)


# ----------------------------------------------------------------------------------------
# JAX side: the draw and the paths, jitted once per settings


def _jax_settings(settings: GeneratorSettings) -> GeneratorSettings:
    """The settings with the fields JAX never sees reset, so that e.g. ``fill`` or
    ``thin_hairs`` do not cause a recompile. The JAX draw's variance is table 4.1's
    uniform itself (range [0, 1]); :func:`hair_variance` scales it to the settings' range
    in numpy, so a fit that varies the range does not recompile either."""
    return dataclasses.replace(settings.thesis, fill=True, thin_hairs=False, variance_range=(0.0, 1.0))


def hair_variance(uniform: np.ndarray, variance_range: tuple[float, float]) -> np.ndarray:
    """Table 4.1's per-hair variance U[low, high] from its uniform draw in [0, 1), as
    ``sample_hairs`` computes it (float32: the same bytes)."""
    low, high = variance_range
    return np.float32(low) + np.float32(high - low) * np.asarray(uniform, np.float32)


class _Kernels:
    """The jitted draw and path functions for one (JAX-relevant) settings."""

    def __init__(self, settings: GeneratorSettings):
        self.settings = settings
        self.attempts = settings.retries + 1

        @jax.jit
        def draw(key, density, thickness, curliness, coat):
            return sample_hairs(key, FurParams(density, thickness, curliness), settings=settings, attempts=self.attempts, coat=coat)

        @jax.jit
        def draw_coat(key, density, thickness, curliness, coat):
            """Guard-hair brightness (max_hairs,), undercoat hairs with a leading axis of
            one (so that ``paths`` indexes them like attempt 0) and their brightness."""
            under = sample_undercoat(key, FurParams(density, thickness, curliness), coat, settings=settings)
            return (
                hair_brightness(key, coat, settings.max_hairs),
                jax.tree.map(lambda field: field[None], under),
                hair_brightness(key, coat, coat.undercoat_hairs, undercoat=True),
            )

        @jax.jit
        def paths(hairs, flat, heights):
            picked = jax.tree.map(lambda field: field.reshape((-1,) + field.shape[2:])[flat], hairs)
            centre, radius = shellify(picked, heights)
            return {name: getattr(picked, name) for name in ("root", "length", "variance")}, centre, radius

        self.draw = draw
        self.draw_coat = draw_coat
        self._paths = paths
        self.shell_heights = shell_heights(settings.shells)
        self.fin_heights = jnp.arange(settings.fin_height, dtype=jnp.float32) / settings.fin_height

    def paths(self, hairs, flat: np.ndarray, heights) -> tuple[dict, np.ndarray, np.ndarray]:
        """Table 4.1 values, centres (n, L, 2) and radii (n, L) (fig. 4.4, float, not
        wrapped) of the candidates with flat index ``attempt · max_hairs + hair``."""
        pieces = []
        for start in range(0, max(len(flat), 1), _CHUNK):  # one (empty) chunk at least: the shapes
            chunk = flat[start : start + _CHUNK]
            padded = np.zeros(_CHUNK, np.int32)  # a fixed shape: one compile
            padded[: len(chunk)] = chunk
            values, centre, radius = jax.device_get(self._paths(hairs, padded, heights))
            values = {name: value[: len(chunk)] for name, value in values.items()}
            pieces.append((values, centre[: len(chunk)], radius[: len(chunk)]))
        values = {name: np.concatenate([piece[0][name] for piece in pieces]) for name in pieces[0][0]}
        return values, np.concatenate([piece[1] for piece in pieces]), np.concatenate([piece[2] for piece in pieces])


@functools.lru_cache(maxsize=8)
def _kernels(settings: GeneratorSettings) -> _Kernels:
    return _Kernels(settings)


def _draw(key: PRNGKeyArray, params: FurParams, settings: GeneratorSettings):
    kernels = _kernels(_jax_settings(settings))
    as_scalar = functools.partial(jnp.asarray, dtype=jnp.float32)
    # The guard hairs read no undercoat value: without its (static) count, one compiled draw serves every coat.
    coat = settings.coat if settings.coat is None else dataclasses.replace(settings.coat, undercoat_hairs=0, undercoat_density=0.0, guard_hairs=0, clump_guides=0)
    hairs = kernels.draw(key, as_scalar(params.density), as_scalar(params.thickness), as_scalar(params.curliness), coat)
    return kernels, hairs


class DrawMemo:
    """The last few draws and placements of :func:`generate_typeset`, by what they depend
    on — owned by a caller that draws many type sets of one fur (the coat stage's
    candidates) and passed as ``memo``: type sets that differ only in what is drawn on the
    hairs (a coat's colours, brightness, band, undercoat, skin cover) share them, and
    placing fine hairs is seconds. Holds at most ``size`` (draws are tens of MB)."""

    def __init__(self, size: int = 4):
        self.size = size
        self._entries: collections.OrderedDict = collections.OrderedDict()

    def __len__(self) -> int:
        return len(self._entries)

    def drawn(self, key, params: FurParams, settings: GeneratorSettings) -> dict:
        """``{"kernels", "hairs"[, "placement"]}`` of :func:`_draw` (and :func:`_placement`,
        once made) for this key, params and the settings' guard-hair draw: the guard
        hairs read only the coat's lengths (and its cap and locks, in the settings)."""
        coat = settings.coat
        lengths = None if coat is None else (float(coat.length_mean), float(coat.length_spread))
        name = (np.asarray(jax.random.key_data(key)).tobytes(), tuple(float(getattr(params, n)) for n in FurParams.NAMES), _jax_settings(settings), settings.thin_hairs, lengths)
        if name in self._entries:
            self._entries.move_to_end(name)
            return self._entries[name]
        kernels, hairs = _draw(key, params, settings)
        self._entries[name] = {"kernels": kernels, "hairs": hairs}
        while len(self._entries) > self.size:
            self._entries.popitem(last=False)
        return self._entries[name]


def _quantise(root, centre, radius, settings: GeneratorSettings):
    """Texel-space position (wrapped into [0, size)) and radius of each hair on each
    level: lattice points and integer radii as fig. 4.4 stores them, or the float values
    with ``thin_hairs``."""
    root, centre, radius = (np.asarray(a, np.float64) for a in (root, centre, radius))
    if settings.thin_hairs:
        position = centre
    else:
        position = np.floor(root)[:, None, :] + np.trunc(centre - root[:, None, :])
        radius = np.floor(radius)
    position = np.mod(position, settings.size)
    position[position >= settings.size] -= settings.size  # float mod of a tiny negative
    return position, radius


# ----------------------------------------------------------------------------------------
# Collision rejection


def _touching(position_a, radius_a, position_b, radius_b, size: int) -> np.ndarray:
    """Fig. 4.5: toroidal centre distance ≤ sum of radii (exact for lattice points)."""
    delta = position_a - position_b
    delta -= size * np.round(delta / size)
    return np.sum(delta * delta, axis=-1) <= (radius_a + radius_b) ** 2


class _Points:
    """Discs, one per (candidate, shell) where the candidate has one: the candidate's
    row in its batch, the shell, the wrapped position and the radius (texels)."""

    def __init__(self, row, shell, position, radius):
        self.row, self.shell, self.position, self.radius = row, shell, position, radius

    def __len__(self):
        return len(self.shell)

    def subset(self, mask) -> _Points:
        return _Points(self.row[mask], self.shell[mask], self.position[mask], self.radius[mask])

    @staticmethod
    def concatenate(parts: list[_Points]) -> _Points:
        return _Points(*(np.concatenate([getattr(part, name) for part in parts]) for name in ("row", "shell", "position", "radius")))

    def embedded(self, settings: GeneratorSettings) -> tuple[np.ndarray, list[float]]:
        """3-D points for a periodic KD-tree: shells are stacked along z far enough
        apart (more than any query radius) that only discs on the same shell meet."""
        spacing = 4.0 * settings.max_radius + 4.0
        points = np.column_stack([self.position, self.shell * spacing])
        return points, [settings.size, settings.size, settings.shells * spacing]


def _pairs_within(a: _Points, b: _Points | None, settings: GeneratorSettings) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i into a, j into b) of touching discs; with ``b=None`` the pairs
    i < j within ``a``."""
    if len(a) == 0 or (b is not None and len(b) == 0):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    points_a, box = a.embedded(settings)
    tree_a = cKDTree(points_a, boxsize=box)
    if b is None:
        pairs = tree_a.query_pairs(2.0 * a.radius.max() + 1e-6, output_type="ndarray")
        i, j = pairs[:, 0], pairs[:, 1]
        other = a
    else:
        tree_b = cKDTree(b.embedded(settings)[0], boxsize=box)
        found = tree_a.sparse_distance_matrix(tree_b, a.radius.max() + b.radius.max() + 1e-6, output_type="ndarray")
        i, j = found["i"], found["j"]
        other = b
    keep = (a.shell[i] == other.shell[j]) & _touching(a.position[i], a.radius[i], other.position[j], other.radius[j], settings.size)
    return i[keep], j[keep]


@functools.lru_cache(maxsize=64)
def _lattice_disc(reach: int) -> tuple[np.ndarray, np.ndarray]:
    """Integer offsets (dx, dy) with dx² + dy² ≤ reach²."""
    offsets = np.arange(-reach, reach + 1)
    dx, dy = np.meshgrid(offsets, offsets)
    inside = dx * dx + dy * dy <= reach * reach
    return dx[inside], dy[inside]


class _LatticeOccupancy:
    """Collision test for lattice-point hairs (the default mode) in O(1) per disc.

    ``blocked[k − 1, l, y, x]`` is true where a disc of integer radius k centred at
    lattice point (x, y) on shell l would touch an accepted disc: each accepted disc of
    radius r marks the lattice points within r + k of its centre, for every k.
    """

    def __init__(self, settings: GeneratorSettings, largest_radius: int):
        self.size = settings.size
        self.blocked = np.zeros((max(largest_radius, 1), settings.shells, settings.size, settings.size), bool)

    def hits(self, points: _Points) -> np.ndarray:
        x, y = points.position.astype(np.int64).T
        return self.blocked[points.radius.astype(np.int64) - 1, points.shell, y, x]

    def add(self, points: _Points) -> None:
        x, y = points.position.astype(np.int64).T
        radius = points.radius.astype(np.int64)
        for r in np.unique(radius):
            sel = radius == r
            for k in range(1, self.blocked.shape[0] + 1):
                dx, dy = _lattice_disc(int(r) + k)
                self.blocked[k - 1, points.shell[sel, None], (y[sel, None] + dy) % self.size, (x[sel, None] + dx) % self.size] = True


class _TreeOccupancy:
    """Collision test for float (thin-hair) discs: a periodic KD-tree of accepted discs."""

    def __init__(self, settings: GeneratorSettings):
        self.settings = settings
        self.accepted: list[_Points] = []

    def hits(self, points: _Points) -> np.ndarray:
        hit = np.zeros(len(points), bool)
        if self.accepted:
            hit[_pairs_within(_Points.concatenate(self.accepted), points, self.settings)[1]] = True
        return hit

    def add(self, points: _Points) -> None:
        self.accepted.append(points)


def _greedy(count: int, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Sequential greedy acceptance in index order over the conflict edges (lo < hi),
    computed in parallel rounds: a node is rejected once a lower neighbour is accepted
    and accepted once all its lower neighbours are rejected."""
    state = np.zeros(count, np.int8)  # 0 undecided, 1 accepted, 2 rejected
    while True:
        undecided = state == 0
        if not undecided.any():
            return state == 1
        accepted_below = np.bincount(hi[state[lo] == 1], minlength=count) > 0
        undecided_below = np.bincount(hi[state[lo] == 0], minlength=count) > 0
        state[undecided & accepted_below] = 2
        state[undecided & ~accepted_below & ~undecided_below] = 1


def _discs(position: np.ndarray, radius: np.ndarray) -> _Points:
    """The discs of a batch of candidates: (candidate row, shell) where radius > 0."""
    row, shell = np.nonzero(radius > 0)
    return _Points(row, shell, position[row, shell], radius[row, shell])


_LATTICE_BYTES = 64 << 20  # above this, the lattice occupancy gives way to the KD-tree


def _occupancy(settings: GeneratorSettings, largest_radius: int):
    """The collision test for these settings. Both are exact for lattice points (their
    distances are exact in float64), so the choice never changes the result."""
    if not settings.thin_hairs and max(largest_radius, 1) * settings.shells * settings.size**2 <= _LATTICE_BYTES:
        return _LatticeOccupancy(settings, largest_radius)
    return _TreeOccupancy(settings)


def _place(kernels: _Kernels, hairs, count: int, settings: GeneratorSettings) -> np.ndarray:
    """The accepted attempt of each hair (−1 if not placed); see :func:`place_hairs`."""
    N, K = settings.max_hairs, kernels.attempts
    attempt = np.full(N, -1, np.int32)
    if count == 0:
        return attempt
    occupancy = None
    undecided = np.arange(count)
    next_try = np.zeros(count, np.int64)
    for batch in range(K):
        span = np.minimum(_ATTEMPTS_PER_BATCH[min(batch, len(_ATTEMPTS_PER_BATCH) - 1)], K - next_try[undecided])
        group = np.repeat(np.arange(len(undecided)), span)  # tried candidate -> undecided slot
        hair = undecided[group]
        tried = next_try[hair] + np.arange(len(group)) - np.repeat(np.cumsum(span) - span, span)
        values, centre, radius = kernels.paths(hairs, (tried * N + hair).astype(np.int32), kernels.shell_heights)
        position, qradius = _quantise(values["root"], centre, radius, settings)
        discs = _discs(position, qradius)
        if occupancy is None:
            # Every candidate has the same root radius t·max_radius·R(0), the largest.
            occupancy = _occupancy(settings, int(qradius[:, 0].max()))
        collides = np.zeros(len(group), bool)
        collides[discs.row[occupancy.hits(discs)]] = True
        # Each hair's proposal: its first tried candidate clear of the accepted hairs.
        free = np.flatnonzero(~collides)
        slots, first = np.unique(group[free], return_index=True)
        proposal = free[first]  # tried-candidate index, ascending with the hair index
        node = np.full(len(group), -1)
        node[proposal] = np.arange(len(proposal))
        mine = node[discs.row] >= 0
        proposed = discs.subset(mine)
        i, j = _pairs_within(proposed, None, settings)
        a, b = node[discs.row[mine][i]], node[discs.row[mine][j]]
        wins = _greedy(len(proposal), np.minimum(a, b), np.maximum(a, b))
        attempt[hair[proposal[wins]]] = tried[proposal[wins]]
        occupancy.add(proposed.subset(wins[node[discs.row[mine]]]))
        # Spent: all tried candidates of hairs without a proposal; a losing proposal
        # and everything before it.
        next_try[undecided] += span
        lost = proposal[~wins]
        next_try[hair[lost]] = tried[lost] + 1
        decided = np.zeros(len(undecided), bool)
        decided[slots[wins]] = True
        undecided = undecided[~decided & (next_try[undecided] < K)]
        if undecided.size == 0:
            break
    return attempt


def place_hairs(key: PRNGKeyArray | int, params: FurParams, *, settings: GeneratorSettings = GeneratorSettings()) -> Placement:
    """Collision rejection (thesis ch. 4.2.2, fig. 4.5) without drawing any maps.

    Hairs ``i < floor(eq. 4.1)`` are requested. Placement runs in batches: in batch b
    every undecided hair tries its next untried attempts (1, 1, 2, 4, 8, 16, then 32 per
    batch) against the hairs accepted in earlier batches; its first attempt that
    touches none of them is its proposal (the colliding ones are spent). Proposals are
    then accepted greedily in hair-index order — a proposal that touches an accepted
    proposal of a lower-indexed hair is spent. A hair with all ``retries + 1`` attempts
    spent is dropped. So every placed hair is clear of every other on every shell, every
    spent attempt touches some placed hair, and the result is deterministic. (The
    thesis placed hairs one at a time, each retrying until it fit; the outcome has the
    same rules but not the same order.)

    Cost: the draw (jitted, compiled once per settings) plus paths for the candidates
    actually tried — a few tens of milliseconds at the thesis's defaults. The soft
    generator can use it under stop-gradient: hair ``i`` is candidate
    ``[placement.attempt[i], i]`` of ``sample_hairs(key, params, settings=settings,
    attempts=settings.retries + 1)``.
    """
    key = _as_key(key)
    kernels, hairs = _draw(key, params, settings)
    return _placement(kernels, hairs, params, settings)


def _placement(kernels, hairs, params, settings) -> Placement:
    count = requested_hairs(params, settings.max_hairs)
    attempt = _place(kernels, hairs, count, settings)
    placed = int(np.count_nonzero(attempt >= 0))
    return Placement(attempt=attempt, requested=count, placed=placed, dropped=count - placed)


def _as_key(key):
    if isinstance(key, (int, np.integer)):
        return jax.random.key(int(key))
    return key


# ----------------------------------------------------------------------------------------
# Rasterising


def _window_groups(half: np.ndarray):
    """Group entries by integer window half-width (a few groups, not one per hair)."""
    for width in np.unique(half):
        yield np.flatnonzero(half == width), int(width)


def _disc_cover(position, radius, thin: bool):
    """Texels covered by discs: (entry, x, y, coverage) for each covered texel (x, y
    not yet wrapped)."""
    out = []
    if thin:
        base, half = np.floor(position), np.ceil(radius).astype(np.int64) + 1
    else:
        base, half = position, radius.astype(np.int64)
    for sel, width in _window_groups(half):
        offsets = np.arange(-width, width + 1)
        ox, oy = (grid.ravel() for grid in np.meshgrid(offsets, offsets))
        x = base[sel, 0, None] + ox
        y = base[sel, 1, None] + oy
        d = np.hypot(x + 0.5 - position[sel, 0, None], y + 0.5 - position[sel, 1, None])
        r = radius[sel, None]
        cover = np.clip(r + 0.5 - d, 0.0, 1.0) * np.minimum(1.0, 4.0 * r * r) if thin else (d <= r).astype(np.float64)
        entry = np.broadcast_to(sel[:, None], x.shape)
        keep = cover > 0
        out.append((entry[keep], x[keep], y[keep], cover[keep]))
    return _concat(out, 4)


def _span_cover(centre, radius):
    """Texels of a row covered by the interval [c − r, c + r] (fig. 4.6's fin span
    [−r, r) for lattice values): (entry, x, coverage = overlap length)."""
    out = []
    base, half = np.floor(centre), np.ceil(radius).astype(np.int64) + 1
    for sel, width in _window_groups(half):
        x = base[sel, None] + np.arange(-width, width + 1)
        c, r = centre[sel, None], radius[sel, None]
        cover = np.clip(np.minimum(x + 1.0, c + r) - np.maximum(x, c - r), 0.0, 1.0)
        entry = np.broadcast_to(sel[:, None], x.shape)
        keep = cover > 0
        out.append((entry[keep], x[keep], cover[keep]))
    return _concat(out, 3)


def _concat(parts, n):
    if not parts:
        return tuple(np.zeros(0) for _ in range(n))
    return tuple(np.concatenate([part[k] for part in parts]) for k in range(n))


def _composite(flat_texel, owner, cover, texels: int) -> tuple[np.ndarray, np.ndarray]:
    """Per texel: the owning entry (largest coverage, then highest hair index — the
    thesis's later hair overwriting the earlier; −1 if none) and alpha = min(1, Σ coverage)."""
    packed = np.zeros(texels, np.int64)
    if len(flat_texel):
        np.maximum.at(packed, flat_texel, np.round(cover * 65535).astype(np.int64) << 20 | (owner.astype(np.int64) + 1))
    alpha = np.minimum(np.bincount(flat_texel.astype(np.int64), weights=cover, minlength=texels), 1.0)
    return ((packed & ((1 << 20) - 1)) - 1).astype(np.int32), alpha


def _directions(centre: np.ndarray, spacing: float) -> np.ndarray:
    """Unit hair direction on each level from the shift of its centre between this level
    and the one below (the first level uses the shift to the one above), z the level
    spacing in texels. Shape (n, L, 3)."""
    shift = np.diff(centre, axis=1)
    shift = np.concatenate([shift[:, :1], shift], axis=1)
    direction = np.concatenate([shift, np.full(shift.shape[:-1] + (1,), spacing)], axis=-1)
    return direction / np.linalg.norm(direction, axis=-1, keepdims=True)


def encode_direction(direction: np.ndarray) -> np.ndarray:
    """Unit vectors to normal-map bytes: round((n + 1)/2 · 255)."""
    return np.clip(np.round((direction + 1.0) * 127.5), 0, 255).astype(np.uint8)


def decode_direction(encoded: np.ndarray) -> np.ndarray:
    """Normal-map bytes back to (approximately unit) vectors: byte/127.5 − 1."""
    return encoded.astype(np.float64) / 127.5 - 1.0


def _pad_bound(hair: np.ndarray, block: int = 8) -> int:
    """An upper bound (texels) on every texel's toroidal distance to its nearest hair
    texel, from a coarse map of which ``block``² blocks hold hair: a texel in block P
    whose nearest hair block Q is D blocks away is within block·(D + √2) of a hair."""
    H, W = hair.shape
    block = min(block, H, W)
    coarse = hair.reshape(H // block, block, W // block, block).any(axis=(1, 3))
    h, w = coarse.shape
    distance = ndimage.distance_transform_edt(np.tile(~coarse, (3, 3)))[h : 2 * h, w : 2 * w]  # 3 × 3 tiles: the torus
    return int(math.ceil(block * (distance.max() + math.sqrt(2)))) + 1


def _nearest_texel(owner: np.ndarray) -> np.ndarray:
    """For every texel of a toroidal map, the flat index of its nearest texel with
    ``owner >= 0``: the exact Euclidean distance transform (linear time) of a copy
    padded by wrapping. Padding by p is exact when every nearest distance is ≤ p (a
    nearer image would lie inside the padded window); :func:`_pad_bound` gives such a p."""
    H, W = owner.shape
    pad = _pad_bound(owner >= 0)
    iy, ix = ndimage.distance_transform_edt(np.pad(owner < 0, pad, mode="wrap"), return_distances=False, return_indices=True)
    return ((iy[pad : pad + H, pad : pad + W] - pad) % H) * W + (ix[pad : pad + H, pad : pad + W] - pad) % W


def _fill(owner: np.ndarray) -> np.ndarray:
    """The "complete" texturing: each empty texel takes the owner of its nearest hair
    texel on the same shell (shells without any hair stay empty)."""
    filled = owner.copy()
    for level in range(owner.shape[0]):
        if (owner[level] >= 0).any() and (owner[level] < 0).any():
            filled[level] = np.take(owner[level], _nearest_texel(owner[level]))
    return filled


def _channels(owner: np.ndarray, alpha: np.ndarray, variance: np.ndarray, dominance_bytes: np.ndarray) -> np.ndarray:
    """(variance, dominance, alpha) bytes from a per-texel owner map (−1 = none)."""
    table = np.zeros((len(variance) + 1, 3), np.uint8)  # row 0 serves owner −1
    table[1:, 0], table[1:, 1] = variance, dominance_bytes
    maps = np.take(table, owner + 1, axis=0)  # np.take: several times faster than a[idx]
    maps[..., 2] = np.round(alpha.reshape(owner.shape) * 255.0).astype(np.uint8)
    return maps


def _normal_map(owner: np.ndarray, encoded: np.ndarray, empty: np.ndarray = _EMPTY_NORMAL) -> np.ndarray:
    """Normal (or colour) bytes from a per-texel owner map whose first axis is the level
    (shell or fin row); ``encoded`` is (hair, level, 3), ``empty`` the bytes of owner −1."""
    levels = encoded.shape[1]
    # Rows 0 … levels−1 serve owner −1, so the index needs no branch.
    table = np.concatenate([np.broadcast_to(empty, (levels, 3)), encoded.reshape(-1, 3)])
    level = np.arange(owner.shape[0], dtype=owner.dtype).reshape((-1,) + (1,) * (owner.ndim - 1))
    return np.take(table, (owner + 1) * levels + level, axis=0)


def _byte(value) -> np.ndarray:
    """[0, 1] → byte as the thesis does it, (int)(value · 255)."""
    return np.floor(np.asarray(value, np.float64) * 255.0).astype(np.uint8)


# ∫₀¹ R(h)² dh for eq. 3.6's taper: with u = 5.4 − 4h, ¼[u − 2 ln u − 1/u] from 1.4 to 5.4.
_TAPER_SQUARED_MEAN = 0.25 * ((5.4 - 1.4) - 2.0 * math.log(5.4 / 1.4) - (1.0 / 5.4 - 1.0 / 1.4))


def fur_weight(lengths: np.ndarray, params: FurParams, settings: GeneratorSettings) -> float:
    """The type set's weight float (for the dynamics, eq. 3.7): the hair volume fraction
    of the fur layer, Σ over placed hairs of π (t·max_radius)² · length · ∫₀¹R(h)²dh
    divided by the map area (lengths as fractions of the stack, so the layer has height
    1). It is the mass per unit skin area of hair of unit density, in [0, 1] (clipped)."""
    radius = float(params.thickness) * settings.max_radius
    volume = math.pi * radius * radius * _TAPER_SQUARED_MEAN * float(np.sum(lengths, dtype=np.float64))
    return min(1.0, volume / settings.size**2)


#: Entries per call of the jitted colour functions: every call has this one shape, so each
#: compiles once per process (called on each type set's own hair count, their ops compiled
#: anew for every count: issue 17's cache misses, and most of the coat stage's first seconds).
_COLOUR_CHUNK = 1 << 14


def _elementwise(function, coat, *arrays) -> np.ndarray:
    """(n, 3): ``function(coat, *columns)`` of the flat float32 ``arrays`` (each (n,)),
    evaluated in chunks of :data:`_COLOUR_CHUNK` (padded with ones)."""
    n = len(arrays[0])
    pieces = []
    for start in range(0, max(n, 1), _COLOUR_CHUNK):
        chunk = [np.ones(_COLOUR_CHUNK, np.float32) for _ in arrays]
        for padded, array in zip(chunk, arrays):
            part = array[start : start + _COLOUR_CHUNK]
            padded[: len(part)] = part
        pieces.append(np.asarray(_JITTED[function](coat, *chunk))[: max(0, min(_COLOUR_CHUNK, n - start))])
    return np.concatenate(pieces)


_JITTED = {function: jax.jit(function) for function in (hair_colour, undercoat_colour)}


def _coat_colours(coat, heights, lengths, brightness) -> np.ndarray:
    """(hair, level, 3) colour bytes of guard hairs at ``heights`` (fractions of the stack)."""
    lengths, brightness = (np.asarray(a, np.float32) for a in (lengths, brightness))
    relative = np.asarray(heights, np.float32)[None, :] / np.maximum(lengths[:, None], np.float32(1e-6))
    flat = _elementwise(hair_colour, coat, relative.ravel(), np.repeat(brightness, relative.shape[1]))
    return _byte(flat.reshape(relative.shape + (3,)))


class _Undercoat:
    """The coat's undercoat on the shells: the present hairs' wrapped positions, integer
    (or thin) radii, centres, per-hair variance/dominance bytes and per-level colours."""

    def __init__(self, kernels: _Kernels, key, params: FurParams, settings: GeneratorSettings):
        coat = settings.coat
        count = int(math.floor(float(undercoat_count(coat)) + 1e-9))
        as_scalar = functools.partial(jnp.asarray, dtype=jnp.float32)
        _, self.hairs, brightness = kernels.draw_coat(key, *(as_scalar(getattr(params, name)) for name in FurParams.NAMES), coat)
        self.index = np.arange(count, dtype=np.int32)
        values, self.centre, radius = kernels.paths(self.hairs, self.index, kernels.shell_heights)
        self.root = values["root"]
        self.position, self.radius = _quantise(values["root"], self.centre, radius, settings)
        self.variance = _byte(hair_variance(values["variance"], settings.variance_range))
        self.dominance = np.full(count, 255, np.uint8)  # eq. 3.5: an undercoat texel always exists
        self.colour = _byte(_elementwise(undercoat_colour, coat, np.asarray(brightness, np.float32)[:count]))  # (count, 3): one colour a hair
        self.colours = np.broadcast_to(self.colour[:, None, :], (count, settings.shells, 3))


def _owners(position, qradius, settings: GeneratorSettings):
    """Per shell texel: the owning entry and alpha of one population's discs (fig. 4.4)."""
    S, size = settings.shells, settings.size
    hair, level = np.nonzero(qradius > 0)
    entry, x, y, cover = _disc_cover(position[hair, level], qradius[hair, level], settings.thin_hairs)
    entry = entry.astype(np.int64)
    texel = (level[entry] * size + y.astype(np.int64) % size) * size + x.astype(np.int64) % size
    owner, alpha = _composite(texel, hair[entry], cover, S * size * size)
    return owner.reshape(S, size, size), alpha


def _rasterise(kernels: _Kernels, hairs, placement: Placement, settings: GeneratorSettings, timings: dict, key=None, params=None):
    S, size, N = settings.shells, settings.size, settings.max_hairs
    coat = settings.coat
    placed = placement.hairs  # ascending, so local order = generation order
    flat = (placement.attempt[placed].astype(np.int64) * N + placed).astype(np.int32)
    clock = time.perf_counter()
    values, centre, radius = kernels.paths(hairs, flat, kernels.shell_heights)
    position, qradius = _quantise(values["root"], centre, radius, settings)
    variance = _byte(hair_variance(values["variance"], settings.variance_range))
    dominance_bytes = _byte(np.asarray(dominance(placement.requested, N, settings.dominance_range))[placed])
    timings["paths"] = time.perf_counter() - clock

    clock = time.perf_counter()
    owner, alpha = _owners(position, qradius, settings)
    encoded = encode_direction(_directions(centre, settings.stack_height / S))
    colours = brightness = under = None
    if coat is not None:
        brightness = np.asarray(kernels.draw_coat(key, *(jnp.asarray(getattr(params, name), jnp.float32) for name in FurParams.NAMES), coat)[0])[placed]
        colours = _coat_colours(coat, kernels.shell_heights, values["length"], brightness)
        if coat.undercoat_hairs:
            under = _Undercoat(kernels, key, params, settings)
            under_owner, under_alpha = _owners(under.position, under.radius, settings)
            # A guard hair owns every texel it covers; the undercoat the rest of its own.
            owner = np.where(owner >= 0, owner, np.where(under_owner >= 0, under_owner + len(placed), -1)).astype(np.int32)
            alpha = np.minimum(alpha + under_alpha, 1.0)
            encoded = np.concatenate([encoded, encode_direction(_directions(under.centre, settings.stack_height / S))])
            variance = np.concatenate([variance, under.variance])
            dominance_bytes = np.concatenate([dominance_bytes, under.dominance])
            colours = np.concatenate([colours, under.colours])
        bare = alpha[: size * size].reshape(size, size) == 0  # shell 0 texels no hair covers
        alpha[: size * size] = 1.0 - (1.0 - alpha[: size * size]) * (1.0 - coat.skin_cover)  # the bottom layer covers the skin
    timings["shells"] = time.perf_counter() - clock

    clock = time.perf_counter()
    source = _fill(owner) if settings.fill else owner
    shells = _channels(source, alpha, variance, dominance_bytes)
    normals = _normal_map(source, encoded)
    maps = {"shells": shells, "normals": normals}
    if coat is not None:
        maps["colours"] = _normal_map(source, colours, _byte(np.asarray(coat.root_colour)))
        # The bottom layer between the hairs: the root colour at the mean brightness, straight up.
        maps["colours"][0][bare] = _byte(np.asarray(bottom_colour(coat)))
        normals[0][bare] = _EMPTY_NORMAL
    timings["fill"] = time.perf_counter() - clock

    clock = time.perf_counter()
    maps.update(_fin_maps(kernels, hairs, flat, values["root"], variance, dominance_bytes, settings, brightness, under))
    timings["fin"] = time.perf_counter() - clock
    return maps, values["length"]


def _fin_maps(kernels, hairs, flat, root, variance, dominance_bytes, settings: GeneratorSettings, brightness=None, under: _Undercoat | None = None) -> dict:
    """Fig. 4.6: the hairs rooted in the central ``fin_strip`` of x, swept over
    ``fin_height`` planes; fin column = the hair's y path, radius as on the shells
    (r·R(h), eq. 3.6 — fig. 4.6 tapers the already tapered root radius again, which we
    take for a slip). Later hairs overwrite earlier ones, as in the figure. With a coat,
    also ``fin_colours``: the guard hairs' colours at each fin row's height (``brightness``
    per placed hair); with the undercoat ``under``, its hairs rooted in the strip
    beneath them, as on the shells (a guard hair owns every fin texel it covers)."""
    FH = settings.fin_height
    strip, owner, alpha, values, centre = _fin_owners(kernels, hairs, flat, root, settings)
    variance, dominance_bytes = variance[strip], dominance_bytes[strip]
    encoded = encode_direction(_directions(centre, settings.stack_height / FH))
    if settings.coat is not None:
        colours = _coat_colours(settings.coat, kernels.fin_heights, values["length"], brightness[strip])
    if under is not None and len(under.index):
        under_strip, under_owner, under_alpha, _, under_centre = _fin_owners(kernels, under.hairs, under.index, under.root, settings)
        owner = np.where(owner >= 0, owner, np.where(under_owner >= 0, under_owner + len(strip), -1)).astype(owner.dtype)
        alpha = np.minimum(alpha + under_alpha, 1.0)
        variance = np.concatenate([variance, under.variance[under_strip]])
        dominance_bytes = np.concatenate([dominance_bytes, under.dominance[under_strip]])
        encoded = np.concatenate([encoded, encode_direction(_directions(under_centre, settings.stack_height / FH))])
        colours = np.concatenate([colours, np.broadcast_to(under.colour[under_strip][:, None, :], (len(under_strip), FH, 3))])
    maps = {"fin": _channels(owner, alpha, variance, dominance_bytes), "fin_normals": _normal_map(owner, encoded)}
    if settings.coat is not None:
        maps["fin_colours"] = _normal_map(owner, colours, _byte(np.asarray(settings.coat.root_colour)))
    return maps


def _fin_owners(kernels, hairs, flat, root, settings: GeneratorSettings):
    """(strip, owner (fin_height, size), alpha, path values, centres) of the hairs of
    ``hairs`` at ``flat`` whose ``root`` lies in the central ``fin_strip`` of x."""
    size, FH = settings.size, settings.fin_height
    half = 0.5 * settings.fin_strip * size
    strip = np.flatnonzero(np.abs(root[:, 0] - 0.5 * size) < half) if len(root) else np.zeros(0, np.int64)
    values, centre, radius = kernels.paths(hairs, flat[strip], kernels.fin_heights)
    position, qradius = _quantise(values["root"], centre, radius, settings)
    hair, row = np.nonzero(qradius > 0)
    entry, x, cover = _span_cover(position[hair, row, 1], qradius[hair, row])
    entry = entry.astype(np.int64)
    texel = row[entry] * size + x.astype(np.int64) % size
    owner, alpha = _composite(texel, hair[entry], cover, FH * size)
    return strip, owner.reshape(FH, size), alpha, values, centre


# ----------------------------------------------------------------------------------------
# The public entry point


def generate_typeset(
    key: PRNGKeyArray | int,
    params: FurParams,
    *,
    settings: GeneratorSettings = GeneratorSettings(),
    progress: bool = False,
    timings: dict | None = None,
    memo: DrawMemo | None = None,
) -> TypeSet:
    """Generate a fur type set with FurMak (thesis ch. 4.2): shell, fin and normal maps
    plus the manifest. ``key`` is a ``jax.random`` key or an integer seed S (meaning
    ``jax.random.key(S)``, recorded in the manifest). Deterministic: the same key,
    params and settings give identical arrays and an identical file.

    Manifest floats: ``density`` is the density parameter d itself (what eq. 3.4's
    shadowing takes); ``weight`` is :func:`fur_weight` (hair volume fraction);
    ``coverage`` the fraction of shell-0 texels with alpha > 0.

    ``timings``, when given, receives each stage's wall seconds by name (``furfit bench
    generate`` reports them). ``memo``, a :class:`DrawMemo` the caller owns, reuses the
    hair draw and collision placement of an earlier type set of the same key, params and
    guard hairs (the same bytes as drawing afresh); ``None`` draws afresh.
    """
    return _generate(key, params, settings=settings, progress=progress, timings={} if timings is None else timings, memo=DrawMemo(size=1) if memo is None else memo)


def _generate(key, params: FurParams, *, settings: GeneratorSettings, progress: bool, timings: dict, memo: DrawMemo) -> TypeSet:
    from tqdm.auto import tqdm

    from .. import __version__

    # Before any work: the maps and the generator's temporaries scale with this.
    check_limit("typeset_texels", settings.shells * settings.size**2, what=f"a type set of {settings.shells} shells of {settings.size}x{settings.size}")
    seed = int(key) if isinstance(key, (int, np.integer)) else None
    key = _as_key(key)
    params = FurParams(*(float(getattr(params, name)) for name in FurParams.NAMES))
    # disable=None: a bar only on a terminal, never in logs.
    with tqdm(total=3, desc="type set", disable=None if progress else True, file=sys.stderr, leave=False) as bar:
        clock = time.perf_counter()
        drawn = memo.drawn(key, params, settings)
        kernels, hairs = drawn["kernels"], drawn["hairs"]
        jax.block_until_ready(hairs)
        timings["draw"] = time.perf_counter() - clock
        bar.update()
        clock = time.perf_counter()
        if "placement" not in drawn:
            drawn["placement"] = _placement(kernels, hairs, params, settings)
        placement = drawn["placement"]
        timings["place"] = time.perf_counter() - clock
        bar.update()
        maps, lengths = _rasterise(kernels, hairs, placement, settings, timings, key, params)
        bar.update()
    shells = maps["shells"]
    manifest = {
        "format": FORMAT,
        # A thesis type set keeps the version (and so the bytes) it had before coats.
        "version": THESIS_VERSION if settings.coat is None else VERSION,
        "furfit_version": __version__,
        "params": params.as_dict(),
        "seed": seed,
        "key_data": np.asarray(jax.random.key_data(key)).ravel().tolist(),
        "settings": settings.as_dict(),
        "hairs_requested": placement.requested,
        "hairs_placed": placement.placed,
        "hairs_dropped": placement.dropped,
        "density": params.as_dict()["density"],
        "weight": fur_weight(lengths, params, settings),
        "coverage": float(np.count_nonzero(shells[0, ..., 2]) / shells[0, ..., 2].size),
        "placement": PLACEMENT_SEMANTICS,
        "layers": layer_names(settings.shells, colours=settings.coat is not None),
        "channels": CHANNELS if settings.coat is None else CHANNELS | COAT_CHANNELS,
    }
    # Through JSON once, so that a loaded manifest compares equal (tuples become lists).
    manifest = json.loads(json.dumps(manifest))
    return TypeSet(**maps, manifest=manifest)

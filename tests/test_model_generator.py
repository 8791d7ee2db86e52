"""The discrete FurMak generator: eq. 4.1, eq. 3.6, table 4.1, collision rejection
(fig. 4.5) across the wrap, the disc/fin rasterisers against loop references, the fill,
the normal maps and determinism. Small settings keep the JAX compiles few and fast."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from furfit.model import FurParams, GeneratorSettings, dominance, hair_count, shell_heights, shellify, taper
from furfit.model._generator import (
    _draw,
    _quantise,
    decode_direction,
    fur_weight,
    _kernels,
    generate_typeset,
    hair_variance,
    place_hairs,
    requested_hairs,
)
from furfit.model._typeset import typeset_bytes

# One shape of settings for the whole module (one compile); variants differ only in
# fields the JAX side never sees (fill, thin_hairs), which share the compiled kernels.
SMALL = GeneratorSettings(shells=6, size=64, fin_height=16, max_hairs=300)  # as the CLI tests' flags
CROWDED = GeneratorSettings(shells=6, size=32, fin_height=16, max_hairs=300, retries=20)
DENSE = FurParams(1.0, 1.0, 1.0)
FURRY = FurParams(0.9, 0.6, 0.7)


_shellify = jax.jit(shellify)


def candidates(seed: int, params: FurParams, settings: GeneratorSettings):
    """Every candidate's table 4.1 values, root, centres and radii (fig. 4.4), from
    ``sample_hairs(key, params, attempts=retries + 1)`` (jitted once per settings)."""
    _, hairs = _draw(jax.random.key(seed), params, settings)
    centre, radius = _shellify(hairs, shell_heights(settings.shells))
    flat = lambda a: np.asarray(a).reshape((-1,) + a.shape[2:])  # noqa: E731 - [j, i] -> j·N + i
    return hairs, flat(hairs.root), flat(centre), flat(radius)


@pytest.fixture(scope="module")
def furry():
    """A SMALL type set with and without the fill, plus its placement and candidates."""
    placement = place_hairs(7, FURRY, settings=SMALL)
    filled = generate_typeset(7, FURRY, settings=SMALL)
    fast = generate_typeset(7, FURRY, settings=GeneratorSettings(**{**SMALL.__dict__, "fill": False}))
    return placement, filled, fast, candidates(7, FURRY, SMALL)


# ---- eq. 4.1 and eq. 3.6 by hand --------------------------------------------------------


@pytest.mark.parametrize(
    "d, t, expected",
    [
        (0.8, 0.2, 1032),  # 0.8 · 1500 · 0.86, exactly an integer
        (1.0, 1.0, 450),  # 1500 · 0.3
        (0.3, 0.8, 198),  # 0.3 · 1500 · 0.44
        (0.75, 0.45, 770),  # rabbit: 770.625
        (1.0, 0.0, 1500),
        (0.0, 0.5, 0),
    ],
)
def test_eq_4_1_hair_count(d, t, expected):
    params = FurParams(d, t, 0.5)
    assert requested_hairs(params, 1500) == expected
    assert float(hair_count(params, 1500)) == pytest.approx(d * 1500 * (1 - 0.7 * t), rel=1e-6)
    assert place_hairs(0, params).requested == expected


def test_eq_3_6_taper_by_hand_jit_vmap_and_gradient():
    h = jnp.array([0.0, 0.5, 1.0, 1.5])
    expected = np.array([1 - 1 / 5.4, 1 - 1 / 3.4, 1 - 1 / 1.4, 0.0])  # 0.815, 0.706, 0.286, 0
    np.testing.assert_allclose(taper(h), expected, rtol=1e-6)
    np.testing.assert_allclose(jax.jit(taper)(h), expected, rtol=1e-6)
    np.testing.assert_allclose(jax.vmap(taper)(h), expected, rtol=1e-6)
    # dR/dh = −4 / (5.4 − 4h)², against a central difference in float32
    for x in (0.1, 0.6):
        numeric = (float(taper(x + 1e-3)) - float(taper(x - 1e-3))) / 2e-3
        assert float(jax.grad(taper)(x)) == pytest.approx(-4.0 / (5.4 - 4 * x) ** 2, rel=1e-5)
        assert numeric == pytest.approx(-4.0 / (5.4 - 4 * x) ** 2, rel=1e-2)


# ---- table 4.1 ---------------------------------------------------------------------------


@pytest.mark.parametrize("params", [FurParams(0.5, 0.3, 0.2), DENSE, FurParams(1.0, 0.1, 0.0)])
def test_table_4_1_ranges_hold_for_every_candidate(params):
    s = GeneratorSettings()  # the thesis's ranges
    _, hairs = _draw(jax.random.key(3), params, s)  # sample_hairs(…, attempts=101), jitted
    cr = float(params.curliness) * float(params.thickness) * 6.0
    assert hairs.length.shape == (101, 1500)
    assert np.all((hairs.root >= 0) & (hairs.root < 256))
    assert np.all((hairs.length >= 0) & (hairs.length <= 0.5))
    variance = hair_variance(hairs.variance, s.variance_range)  # the JAX draw holds its uniform
    assert np.all((variance >= 0) & (variance <= 0.8)) and variance.max() > 0.79
    np.testing.assert_allclose(hairs.radius, float(params.thickness) * 6.0, rtol=1e-6)
    assert np.all((hairs.phase1 >= 4.0) & (hairs.phase1 <= 7.141))
    assert np.all((hairs.phase2 >= 2.0) & (hairs.phase2 <= 5.141))
    assert np.all(np.abs(hairs.magnitude1) <= cr + 1e-5)  # ±U[0,1]·c·r
    m2 = np.asarray(hairs.magnitude2)  # ±(c·r − U[0,1]): c·r − m2 or c·r + m2 lies in [0, 1]
    assert np.all(((cr - m2 >= -1e-5) & (cr - m2 <= 1 + 1e-5)) | ((cr + m2 >= -1e-5) & (cr + m2 <= 1 + 1e-5)))
    ramp = np.asarray(dominance(1000, 1000))
    assert ramp[0] == pytest.approx(0.2) and ramp[-1] == pytest.approx(1.0) and np.all(np.diff(ramp) > 0)


def test_typeset_channels_stay_in_table_4_1_ranges(furry):
    _, filled, fast, _ = furry
    for typeset in (filled, fast):
        variance, dom, alpha = np.moveaxis(typeset.shells.astype(int), -1, 0)
        hair = alpha > 0
        assert hair.any()
        assert variance[hair].max() <= math.floor(0.8 * 255)
        assert dom[hair].min() >= math.floor(0.2 * 255) and dom[hair].max() <= 255
    assert set(np.unique(filled.shells[..., 2])) <= {0, 255}


def test_the_variance_range_changes_only_the_variance_bytes_and_compiles_nothing(furry):
    """Table 4.1's variance U[low, high] of the same hairs under another range: every
    other byte identical, the variance that of the same uniform draw, and no new JAX
    kernels (a fit varies the range)."""
    _, filled, _, _ = furry
    misses = _kernels.cache_info().misses
    shifted = generate_typeset(7, FURRY, settings=GeneratorSettings(**{**SMALL.__dict__, "variance_range": (0.5, 0.75)}))
    assert _kernels.cache_info().misses == misses
    np.testing.assert_array_equal(shifted.shells[..., 1:], filled.shells[..., 1:])
    np.testing.assert_array_equal(shifted.normals, filled.normals)
    np.testing.assert_array_equal(shifted.fin[..., 1:], filled.fin[..., 1:])
    for new, old in ((shifted.shells, filled.shells), (shifted.fin, filled.fin)):
        hair = old[..., 2] > 0
        uniform = old[..., 0][hair] / (0.8 * 255.0)  # the bytes floor v·255: u to within 1/204
        expected = 255.0 * (0.5 + 0.25 * uniform)
        assert np.all(np.abs(new[..., 0][hair] - expected) <= 1.5)
        assert new[..., 0][hair].min() >= math.floor(0.5 * 255) and new[..., 0][hair].max() <= math.floor(0.75 * 255)


def test_clumping_gathers_hairs_around_guides_and_scales_with_curliness():
    clumped = GeneratorSettings(**{**SMALL.__dict__, "clumping": 1.0})  # as the CLI flags test
    key = jax.random.key(5)
    _, gathered = _draw(key, FURRY, clumped)  # sample_hairs(…, attempts=101), jitted
    _, plain = _draw(key, FURRY, SMALL)  # the same key without clumping
    # Full clumping: every hair takes one of the 12 guides' phases.
    assert len(np.unique(np.asarray(gathered.phase1[..., 0]).round(5))) <= clumped.clump_guides
    assert len(np.unique(np.asarray(plain.phase1[..., 0]).round(5))) > 1000

    def nearest_neighbour(roots):  # mean toroidal distance from each root to its nearest other root
        points = np.asarray(roots[0])
        delta = points[:, None] - points[None]
        delta -= 64 * np.round(delta / 64)
        distance = np.hypot(delta[..., 0], delta[..., 1])
        np.fill_diagonal(distance, np.inf)
        return distance.min(axis=1).mean()

    # Roots pulled halfway to their guide: neighbours about twice as close.
    assert nearest_neighbour(gathered.root) < 0.7 * nearest_neighbour(plain.root)
    # Smooth in curliness: own and guide magnitudes both scale with c, so the blend does
    # too — a central difference gives d/dc Σ m1 = Σ m1 / c. (A jax.grad check would cost
    # another slow compile of the draw; the soft renderer's tests differentiate it.)
    f = lambda c: float(jnp.sum(_draw(key, FurParams(0.9, 0.6, c), clumped)[1].magnitude1))  # noqa: E731
    assert (f(0.7 + 1e-2) - f(0.7 - 1e-2)) / 2e-2 == pytest.approx(f(0.7) / 0.7, rel=1e-3)


# ---- collision rejection ------------------------------------------------------------------


def overlapping_pairs(position, radius, size):
    """Brute force over every pair of placed hairs on every shell (toroidal)."""
    found, across_wrap = 0, 0
    for level in range(position.shape[1]):
        has = radius[:, level] > 0
        p, r = position[has, level], radius[has, level]
        raw = p[:, None] - p[None]
        delta = raw - size * np.round(raw / size)
        distance2 = np.sum(delta**2, -1)
        np.fill_diagonal(distance2, np.inf)
        found += np.count_nonzero(distance2 <= (r[:, None] + r[None]) ** 2)
        close = distance2 <= (r[:, None] + r[None] + 3) ** 2  # near neighbours …
        across_wrap += np.count_nonzero(close & (np.abs(raw).max(-1) > size / 2))  # … seen only through the wrap
    return found, across_wrap


@pytest.mark.parametrize("thin", [False, True])
def test_no_two_placed_hairs_overlap_on_any_shell_across_the_wrap(thin):
    settings = GeneratorSettings(**{**CROWDED.__dict__, "thin_hairs": thin})
    params = FurParams(1.0, 0.6 if thin else 1.0, 1.0)
    placement = place_hairs(11, params, settings=settings)
    _, root, centre, radius = candidates(11, params, settings)
    position, qradius = _quantise(root, centre, radius, settings)
    chosen = placement.attempt[placement.hairs] * settings.max_hairs + placement.hairs
    overlaps, across_wrap = overlapping_pairs(position[chosen], qradius[chosen], settings.size)
    assert overlaps == 0
    assert across_wrap > 0  # the wrap was actually exercised
    assert placement.dropped > 0  # crowded: some hairs could not be placed
    assert placement.placed + placement.dropped == placement.requested == requested_hairs(params, settings.max_hairs)
    assert np.all(placement.attempt[placement.requested :] == -1)
    # Every spent attempt (all of a dropped hair's, those before a placed hair's choice)
    # touches some placed hair, so no hair was dropped or retried for nothing.
    placed_position, placed_radius = position[chosen], qradius[chosen]
    for hair in range(placement.requested):
        last = placement.attempt[hair] if placement.attempt[hair] >= 0 else settings.retries + 1
        others = placement.hairs != hair
        for attempt in range(last):
            p, r = position[attempt * settings.max_hairs + hair], qradius[attempt * settings.max_hairs + hair]
            delta = placed_position[others] - p
            delta -= settings.size * np.round(delta / settings.size)
            touching = (np.sum(delta**2, -1) <= (placed_radius[others] + r) ** 2) & (r > 0) & (placed_radius[others] > 0)
            assert touching.any(), (hair, attempt)


def test_lattice_and_tree_occupancy_agree(monkeypatch):
    from furfit.model import _generator

    lattice = place_hairs(4, DENSE, settings=CROWDED)
    monkeypatch.setattr(_generator, "_LATTICE_BYTES", 0)  # force the KD-tree path
    tree = place_hairs(4, DENSE, settings=CROWDED)
    np.testing.assert_array_equal(lattice.attempt, tree.attempt)


def test_placement_is_jit_free_numpy_and_deterministic():
    first = place_hairs(jax.random.key(2), FURRY, settings=SMALL)
    again = place_hairs(2, FURRY, settings=SMALL)  # an int seed means jax.random.key(seed)
    assert first.attempt.dtype == np.int32 and first.attempt.shape == (SMALL.max_hairs,)
    np.testing.assert_array_equal(first.attempt, again.attempt)
    other = place_hairs(3, FURRY, settings=SMALL)
    assert not np.array_equal(first.attempt, other.attempt)


# ---- rasterisers against loop references ---------------------------------------------------


def reference_direction(centre_path, level, spacing):
    below = level - 1 if level > 0 else 0
    shift = centre_path[below + 1] - centre_path[below]
    vector = np.array([shift[0], shift[1], spacing], np.float64)
    return vector / np.linalg.norm(vector)


def test_shell_discs_and_normals_match_a_loop_reference(furry):
    placement, _, fast, (_, root, centre, radius) = furry
    s, size = SMALL, SMALL.size
    chosen = placement.attempt[placement.hairs] * s.max_hairs + placement.hairs
    position, qradius = _quantise(root[chosen], centre[chosen], radius[chosen], s)
    ramp = np.asarray(dominance(placement.requested, s.max_hairs))
    hairs = furry[3][0]
    variance = hair_variance(np.asarray(hairs.variance).ravel()[chosen], s.variance_range)
    expected = np.zeros_like(fast.shells)
    expected_normal = np.full(fast.normals.shape, (128, 128, 255), np.uint8)
    directions = []
    for k, hair in enumerate(placement.hairs):
        for level in range(s.shells):
            r = int(qradius[k, level])
            if r == 0:
                continue
            cx, cy = position[k, level].astype(int)
            n = reference_direction(centre[chosen][k], level, s.stack_height / s.shells)
            directions.append(n)
            for dy in range(-r, r):
                for dx in range(-r, r):
                    if (dx + 0.5) ** 2 + (dy + 0.5) ** 2 <= r * r:  # texel centre inside the disc
                        texel = (level, (cy + dy) % size, (cx + dx) % size)
                        assert expected[texel][2] == 0, "overlap in the reference"
                        expected[texel] = (math.floor(variance[k] * 255), math.floor(ramp[hair] * 255), 255)
                        expected_normal[texel] = np.round((n + 1) * 127.5)
    np.testing.assert_array_equal(fast.shells, expected)
    assert np.abs(fast.normals.astype(int) - expected_normal).max() <= 1  # float32 vs float64 rounding
    # Decoded normals are unit vectors pointing along the hair (and away from the skin).
    hair = fast.shells[..., 2] > 0
    decoded = decode_direction(fast.normals[hair])
    np.testing.assert_allclose(np.linalg.norm(decoded, axis=-1), 1.0, atol=0.01)
    assert decoded[:, 2].min() > 0
    assert len(directions) == np.count_nonzero(qradius)


def test_normals_point_along_the_hair_path():
    # Each hair texel's normal is the hair's shift from the shell below, z the spacing.
    s = GeneratorSettings(**{**SMALL.__dict__, "fill": False})
    typeset = generate_typeset(1, DENSE, settings=s)
    placement = place_hairs(1, DENSE, settings=s)
    _, root, centre, radius = candidates(1, DENSE, s)
    chosen = placement.attempt[placement.hairs] * s.max_hairs + placement.hairs
    position, qradius = _quantise(root[chosen], centre[chosen], radius[chosen], s)
    checked = 0
    for k in range(len(chosen)):
        for level in range(1, s.shells):
            if qradius[k, level] < 1:
                continue
            cx, cy = position[k, level].astype(int)
            n = decode_direction(typeset.normals[level, cy % 64, cx % 64])
            shift = centre[chosen][k, level] - centre[chosen][k, level - 1]
            along = np.append(shift, s.stack_height / s.shells)
            # Within the bytes' quantisation (≤ 1/255 per component) of the hair's direction.
            assert np.dot(n / np.linalg.norm(n), along / np.linalg.norm(along)) > 0.9999
            checked += 1
    assert checked > 20


def test_fin_matches_the_fig_4_6_loop(furry):
    placement, filled, _, (hairs, *_rest) = furry
    s, size = SMALL, SMALL.size
    chosen = placement.attempt[placement.hairs] * s.max_hairs + placement.hairs
    root = np.asarray(hairs.root).reshape(-1, 2)[chosen]
    strip = np.abs(root[:, 0] - size / 2) < 0.03 * size
    assert strip.any()
    fin_heights = jnp.arange(s.fin_height) / s.fin_height
    picked = jax.tree.map(lambda a: np.asarray(a).reshape((-1,) + a.shape[2:])[chosen[strip]], hairs)
    centre, radius = (np.asarray(a) for a in shellify(picked, fin_heights))
    ramp = np.asarray(dominance(placement.requested, s.max_hairs))[placement.hairs[strip]]
    variance = hair_variance(picked.variance, s.variance_range)
    expected = np.zeros_like(filled.fin)
    for k in range(len(centre)):  # later hairs overwrite earlier ones, as in fig. 4.6
        for row in range(s.fin_height):
            r = math.floor(radius[k, row])
            cy = math.floor(picked.root[k, 1]) + math.trunc(float(centre[k, row, 1] - picked.root[k, 1]))
            for dx in range(-r, r):
                expected[row, (cy + dx) % size] = (math.floor(variance[k] * 255), math.floor(ramp[k] * 255), 255)
    np.testing.assert_array_equal(filled.fin, expected)
    hair = filled.fin[..., 2] > 0
    np.testing.assert_allclose(np.linalg.norm(decode_direction(filled.fin_normals[hair]), axis=-1), 1.0, atol=0.01)
    assert np.all(filled.fin_normals[~hair] == (128, 128, 255))


# ---- the "complete" fill --------------------------------------------------------------------


def test_fill_keeps_alpha_and_gives_each_empty_texel_its_nearest_hair(furry):
    _, filled, fast, _ = furry
    np.testing.assert_array_equal(filled.shells[..., 2], fast.shells[..., 2])
    hair = fast.shells[..., 2] > 0
    np.testing.assert_array_equal(filled.shells[hair], fast.shells[hair])
    np.testing.assert_array_equal(filled.normals[hair], fast.normals[hair])
    size = SMALL.size
    for level in range(SMALL.shells):
        if not hair[level].any():
            assert not filled.shells[level].any()
            continue
        hy, hx = np.nonzero(hair[level])
        ey, ex = np.nonzero(~hair[level])
        dy = np.abs(ey[:, None] - hy[None])
        dx = np.abs(ex[:, None] - hx[None])
        distance2 = np.minimum(dy, size - dy) ** 2 + np.minimum(dx, size - dx) ** 2  # toroidal
        nearest = distance2 == distance2.min(axis=1, keepdims=True)  # ties allowed
        def packed(shells, normals, yy, xx):  # (variance, dominance, normal) as one integer
            return shells[level, yy, xx, :2].astype(np.int64) @ [1 << 24, 1 << 16] * (1 << 24) + normals[level, yy, xx].astype(np.int64) @ [65536, 256, 1]

        match = packed(fast.shells, fast.normals, hy, hx)[None] == packed(filled.shells, filled.normals, ey, ex)[:, None]
        assert np.all((nearest & match).any(axis=1)), f"shell {level}"


def test_fill_is_exact_across_a_sparse_wrap():
    # Few hairs: nearest distances of tens of texels, many of them across the wrap.
    settings = GeneratorSettings(**{**SMALL.__dict__, "max_hairs": 300})
    typeset = generate_typeset(9, FurParams(0.02, 0.8, 0.0), settings=settings)
    alpha = typeset.shells[0, ..., 2] > 0
    assert 0 < alpha.sum() < 200
    hy, hx = np.nonzero(alpha)
    size = settings.size
    ty, tx = (grid.ravel() for grid in np.mgrid[:size, :size])  # every texel, brute force
    dy, dx = np.abs(ty[:, None] - hy[None]), np.abs(tx[:, None] - hx[None])
    distance2 = np.minimum(dy, size - dy) ** 2 + np.minimum(dx, size - dx) ** 2
    nearest = distance2 == distance2.min(axis=1, keepdims=True)
    assert np.sqrt(distance2.min(axis=1)).max() > 10  # really sparse
    assert np.any(nearest & ((dy > size / 2) | (dx > size / 2)))  # nearest across the wrap
    got = typeset.shells[0, ty, tx, :2].astype(int) @ [256, 1]
    hair_values = typeset.shells[0, hy, hx, :2].astype(int) @ [256, 1]
    assert np.all((nearest & (hair_values[None] == got[:, None])).any(axis=1))


# ---- thickness, thin hairs, weight, determinism -------------------------------------------


def test_integer_radii_give_no_fur_below_thickness_0_2045_and_thin_hairs_keep_it():
    no_fur = generate_typeset(0, FurParams(0.8, 0.2, 0.2), settings=SMALL)
    assert not no_fur.shells[..., 2].any() and not no_fur.fin[..., 2].any()
    assert no_fur.manifest["hairs_placed"] == requested_hairs(FurParams(0.8, 0.2, 0.2), SMALL.max_hairs)
    some_fur = generate_typeset(0, FurParams(0.8, 0.21, 0.2), settings=SMALL)  # 0.815·6·0.21 = 1.03
    assert some_fur.shells[0, ..., 2].any()
    thin = generate_typeset(0, FurParams(0.8, 0.2, 0.2), settings=GeneratorSettings(**{**SMALL.__dict__, "thin_hairs": True}))
    alpha = thin.shells[..., 2]
    assert alpha.any() and np.any((alpha > 0) & (alpha < 255))  # sub-texel coverage survives
    # Coverage ≈ hair cross-sections: within the formula's documented overestimate.
    r = 0.2 * 6 * (1 - 1 / 5.4)
    expected = thin.manifest["hairs_placed"] * math.pi * r * r / SMALL.size**2
    assert expected * 0.8 < alpha[0].sum() / 255 / SMALL.size**2 < expected * 1.6


def test_weight_is_the_hair_volume_fraction(furry):
    placement, filled, _, (hairs, *_rest) = furry
    chosen = placement.attempt[placement.hairs] * SMALL.max_hairs + placement.hairs
    lengths = np.asarray(hairs.length).ravel()[chosen]
    h = np.linspace(0, 1, 200001)
    mean_r2 = np.trapezoid(np.asarray(taper(h), np.float64) ** 2, h)  # ∫₀¹ R(h)² dh numerically
    expected = math.pi * (0.6 * 6) ** 2 * mean_r2 * lengths.sum() / 64**2
    assert filled.weight == pytest.approx(expected, rel=1e-5)
    assert fur_weight(lengths, FURRY, SMALL) == filled.weight
    assert filled.density == pytest.approx(0.9)
    # The drawn volume (mean alpha over the shells, stack height 1) is of the same size.
    drawn = filled.shells[..., 2].mean() / 255
    assert 0.4 * expected < drawn < 1.6 * expected


def test_same_seed_same_bytes_other_seed_other_bytes(furry):
    _, filled, _, _ = furry
    again = generate_typeset(jax.random.key(7), FURRY, settings=SMALL)
    assert typeset_bytes(again) != typeset_bytes(filled)  # the manifest records seed 7 vs None …
    assert again.manifest["seed"] is None and filled.manifest["seed"] == 7
    for name in ("shells", "normals", "fin", "fin_normals"):  # … the maps are the same
        np.testing.assert_array_equal(getattr(again, name), getattr(filled, name))
    assert typeset_bytes(generate_typeset(7, FURRY, settings=SMALL)) == typeset_bytes(filled)
    assert typeset_bytes(generate_typeset(8, FURRY, settings=SMALL)) != typeset_bytes(filled)


def test_density_zero_gives_an_empty_type_set():
    empty = generate_typeset(0, FurParams(0.0, 0.5, 0.5), settings=SMALL)
    assert empty.manifest["hairs_requested"] == 0 and empty.weight == 0.0
    assert not empty.shells.any() and not empty.fin.any()
    assert np.all(empty.normals == (128, 128, 255))


def test_thesis_defaults_complete_type_set():
    """The one test at the thesis's defaults (16 shells, 256², mh 1500, 100 retries)."""
    typeset = generate_typeset(0, DENSE)
    assert typeset.shells.shape == (16, 256, 256, 3) and typeset.fin.shape == (64, 256, 3)
    assert typeset.manifest["hairs_requested"] == 450
    assert typeset.manifest["hairs_placed"] + typeset.manifest["hairs_dropped"] == 450
    assert not typeset.shells[8:, ..., 2].any()  # lengths ≤ 0.5: nothing above half the stack
    assert typeset.shells[0, ..., 2].any() and typeset.fin[..., 2].any()


def test_maps_beyond_the_typeset_texels_limit_are_refused_before_any_work(monkeypatch):
    from furfit import ResourceLimit

    monkeypatch.setenv("FURFIT_MAX_TYPESET_TEXELS", str(6 * 64 * 64 - 1))
    with pytest.raises(ResourceLimit, match="6 shells of 64x64"):
        generate_typeset(0, FURRY, settings=SMALL)


# ---- the coat (beyond the thesis) -------------------------------------------------------

import dataclasses as _dataclasses  # noqa: E402
import hashlib  # noqa: E402
import json  # noqa: E402

from furfit import InvalidInput  # noqa: E402
from furfit.model import PRESETS, Coat  # noqa: E402
from furfit.model._params import hair_colour  # noqa: E402
from furfit.model._typeset import _settings_from_json, load_typeset, save_typeset  # noqa: E402

#: SHA-256 (first 24 hex digits) of the four maps and the manifest (less furfit_version)
#: of SMALL type sets at seed 3, recorded with the generator of commit c88dc09, before
#: coats existed: a thesis type set must keep these bytes.
THESIS_DIGESTS = {
    "rabbit": "b7a3cf218dd0ee1e3e84b74d",
    "border-collie": "97c60970b516841bffdd9675",
    "chinchilla": "0d8eee73538a9381ce262252",
    "synthetic": "6dc78a62dcd969ab91ec52da",
    "forearm": "15458a16929f44422f839b29",
    "rabbit-thin": "4b11204ec08c82acb9472030",
    "rabbit-clumped": "5897e0465744ab7c992c521e",
    "forearm-unfilled": "4dd372a9b57fd35f48213c77",
}
COAT = Coat(
    length_mean=0.6, length_spread=0.35, undercoat_density=1.0, undercoat_hairs=400, undercoat_thickness=0.45, undercoat_length=0.5,
    root_colour=(0.5, 0.35, 0.25), tip_colour=(0.9, 0.8, 0.6), band_colour=(0.3, 0.2, 0.1), band_width=0.3, brightness_spread=0.3,
)  # fmt: skip
COATED = _dataclasses.replace(SMALL, coat=COAT)


def _digest(typeset) -> str:
    digest = hashlib.sha256()
    for name in ("shells", "normals", "fin", "fin_normals"):
        digest.update(np.ascontiguousarray(getattr(typeset, name)).tobytes())
    manifest = {key: value for key, value in typeset.manifest.items() if key != "furfit_version"}
    digest.update(json.dumps(manifest, sort_keys=True).encode())
    return digest.hexdigest()[:24]


@pytest.mark.parametrize("name", list(THESIS_DIGESTS))
def test_thesis_type_sets_keep_their_bytes_from_before_coats(name):
    preset_name, _, variant = name.partition("-") if name != "border-collie" else (name, "", "")
    settings = {"": SMALL, "thin": _dataclasses.replace(SMALL, thin_hairs=True), "clumped": _dataclasses.replace(SMALL, clumping=0.5),
                "unfilled": _dataclasses.replace(SMALL, fill=False)}[variant]  # fmt: skip
    typeset = generate_typeset(3, PRESETS[preset_name], settings=settings)
    assert _digest(typeset) == THESIS_DIGESTS[name]
    assert typeset.manifest["version"] == 1 and typeset.colours is None and "coat" not in typeset.manifest["settings"]


@pytest.fixture(scope="module")
def coated():
    return generate_typeset(3, FURRY, settings=COATED)


def test_a_coat_type_set_is_version_2_with_colour_layers_and_round_trips(coated, tmp_path):
    assert coated.manifest["version"] == 2 and coated.manifest["settings"]["coat"]["undercoat_hairs"] == 400
    assert coated.colours.shape == coated.shells.shape and coated.fin_colours.shape == coated.fin.shape
    save_typeset(coated, tmp_path / "coat.fts")
    loaded = load_typeset(tmp_path / "coat.fts")
    for name in ("shells", "normals", "fin", "fin_normals", "colours", "fin_colours"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(coated, name))
    assert loaded.settings == COATED and loaded.settings.coat == COAT


def test_coat_lengths_fill_the_whole_stack_where_the_thesis_fills_half(coated):
    thesis = generate_typeset(3, FURRY, settings=SMALL)
    hair_per_shell = lambda t: (t.shells[1:, ..., 2] > 0).mean(axis=(1, 2))  # noqa: E731 - shell 0 is covered by skin_cover
    assert hair_per_shell(thesis)[-2:].max() == 0.0  # U[0, 0.5]: the shells above half the stack empty
    assert hair_per_shell(coated)[-1] > 0.0  # lengths up to 0.95 reach the top shell


def test_undercoat_fills_the_low_shells_beneath_the_guard_hairs(coated):
    no_under = generate_typeset(3, FURRY, settings=_dataclasses.replace(SMALL, coat=_dataclasses.replace(COAT, undercoat_density=0.0)))
    low = slice(1, 3)  # above shell 0 (skin cover), below the undercoat's tips
    assert (coated.shells[low, ..., 2] > 0).mean() > (no_under.shells[low, ..., 2] > 0).mean() + 0.05
    # A guard hair owns every texel it covers: where the guard hairs alone have hair, the
    # colours are the same with or without the undercoat.
    guard = no_under.shells[low, ..., 2] > 0
    np.testing.assert_array_equal(coated.colours[low][guard], no_under.colours[low][guard])
    assert np.all(coated.shells[0, ..., 2] == 255)  # skin_cover 1: no bare skin


def test_undercoat_fills_the_low_fin_rows_beneath_the_guard_hairs(coated):
    """The fin map (fig. 4.6) holds the undercoat too, as the shells do: more low rows have
    hair than with the guard hairs alone, and where a guard hair is, its colour is kept."""
    no_under = generate_typeset(3, FURRY, settings=_dataclasses.replace(SMALL, coat=_dataclasses.replace(COAT, undercoat_density=0.0)))
    low = slice(0, coated.fin.shape[0] // 4)
    assert (coated.fin[low, :, 2] > 0).mean() > (no_under.fin[low, :, 2] > 0).mean() + 0.02
    guard = no_under.fin[low, :, 2] > 0
    np.testing.assert_array_equal(coated.fin_colours[low][guard], no_under.fin_colours[low][guard])


def test_colour_layers_follow_root_to_tip_with_the_band_and_the_brightness():
    coat = Coat(length_mean=0.5, length_spread=0.0, root_colour=(0.2, 0.2, 0.2), tip_colour=(1.0, 1.0, 1.0), band_colour=(1.0, 0.0, 0.0),
                band_position=0.5, band_width=0.0, brightness_spread=0.0, skin_cover=1.0)  # fmt: skip
    typeset = generate_typeset(3, FurParams(0.5, 0.9, 0.0), settings=_dataclasses.replace(SMALL, coat=coat))
    # Straight hairs of length 0.5 over 6 shells: shell l at relative height (l/6)/0.5.
    for level in range(3):
        expected = np.floor((0.2 + 0.8 * (level / 6) / 0.5) * 255.0)
        hair = typeset.shells[level, ..., 2] > 0
        np.testing.assert_allclose(typeset.colours[level][hair].astype(float), expected, atol=1.0)
    assert np.all(typeset.shells[0, ..., 2] == 255)  # skin_cover 1: the bottom layer is opaque
    # The band, by hand: at its centre the band colour, half a width away none of it.
    rgb = np.asarray(hair_colour(_dataclasses.replace(coat, band_width=0.2), jnp.array([0.5, 0.6, 0.7]), jnp.ones(3)))
    np.testing.assert_allclose(rgb[0], [1.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(rgb[2], [0.76, 0.76, 0.76], atol=1e-6)
    dimmer = np.asarray(hair_colour(coat, jnp.array(0.0), jnp.array(0.6)))
    np.testing.assert_allclose(dimmer, [0.12, 0.12, 0.12], atol=1e-6)


def test_hair_colour_under_jit_vmap_and_against_finite_differences():
    coat = _dataclasses.replace(COAT, band_position=0.5)
    r = jnp.linspace(0.05, 0.95, 7)
    np.testing.assert_allclose(jax.jit(hair_colour)(coat, r, jnp.ones(7)), hair_colour(coat, r, jnp.ones(7)), atol=1e-7)
    np.testing.assert_allclose(jax.vmap(lambda x: hair_colour(coat, x, 1.0))(r), hair_colour(coat, r, jnp.ones(7)), atol=1e-7)

    def total(position, width, root):
        c = Coat(band_position=position, band_width=width, root_colour=root, tip_colour=COAT.tip_colour, band_colour=COAT.band_colour)
        return jnp.sum(hair_colour(c, r, jnp.ones(7)) * jnp.arange(1.0, 4.0))

    with jax.enable_x64(True):  # band edges (the profile's kinks) away from the sampled heights
        args = (jnp.float64(0.52), jnp.float64(0.37), jnp.asarray(COAT.root_colour, jnp.float64))
        grads = jax.grad(total, argnums=(0, 1, 2))(*args)
        eps = 1e-6
        for index, grad in enumerate(grads):
            for k in range(np.size(grad)):
                step = [np.zeros_like(np.asarray(a)) for a in args]
                step[index].flat[k] = eps
                plus = total(*(a + s for a, s in zip(args, step)))
                minus = total(*(a - s for a, s in zip(args, step)))
                np.testing.assert_allclose(np.ravel(grad)[k], (plus - minus) / (2 * eps), rtol=1e-5, atol=1e-8)
                assert abs(float(np.ravel(grad)[k])) > 1e-3  # every value moves the colour


@pytest.mark.parametrize(
    ("fields", "named"),
    [
        ({"length_mean": 1.5}, "length_mean"),
        ({"length_mean": 0.0, "length_spread": 0.0}, "length_mean"),
        ({"length_mean": 0.7, "length_spread": 0.5}, "length_spread"),
        ({"undercoat_length": 0.8}, "undercoat_length"),
        ({"undercoat_density": 0.5}, "undercoat_hairs"),
        ({"undercoat_hairs": -1}, "undercoat_hairs"),
        ({"guard_hairs": 100_001}, "guard_hairs"),
        ({"guard_hairs": 1.5}, "guard_hairs"),
        ({"root_colour": (0.5, 1.2, 0.1)}, "root_colour g"),
        ({"tip_colour": (0.5, 0.5)}, "tip_colour"),
        ({"band_width": float("nan")}, "band_width"),
        ({"skin_cover": -0.1}, "skin_cover"),
        ({"brightness_spread": 2.0}, "brightness_spread"),
    ],
)
def test_coat_values_are_range_checked_with_one_line_errors(fields, named):
    with pytest.raises(InvalidInput, match=named) as error:
        Coat(**fields)
    assert "\n" not in str(error.value)


def test_a_coat_s_guard_hairs_lift_eq_4_1_s_cap_and_round_trip(coated, tmp_path):
    """Coat.guard_hairs replaces mh of eq. 4.1 (the settings' max_hairs): d · mh · (1 − 0.7 t)
    hairs are requested; a coat without it keeps its manifest (no key) and its bytes."""
    assert "guard_hairs" not in coated.manifest["settings"]["coat"]
    lifted = _dataclasses.replace(SMALL, coat=_dataclasses.replace(COAT, guard_hairs=3 * SMALL.max_hairs))
    assert lifted.max_hairs == 3 * SMALL.max_hairs and lifted.coat.guard_hairs == lifted.max_hairs
    typeset = generate_typeset(3, FURRY, settings=lifted)
    assert typeset.manifest["hairs_requested"] == requested_hairs(FURRY, 3 * SMALL.max_hairs) > 2 * coated.manifest["hairs_requested"]
    assert typeset.manifest["hairs_placed"] > coated.manifest["hairs_placed"]
    save_typeset(typeset, tmp_path / "lifted.fts")
    assert load_typeset(tmp_path / "lifted.fts").settings == lifted


def test_a_coat_s_locks_are_the_settings_clumping_round_trip_and_differentiate(coated, tmp_path):
    """Coat.clumping (the thesis's proposed clumping, ch. 6.2.2, beyond the thesis) becomes
    the settings' clumping and clump_guides: the same hairs as those settings draw; a coat
    without it writes no key (its bytes kept); traced, it is the soft twin's blend weight k."""
    from furfit.model._params import sample_hairs

    assert "clumping" not in coated.manifest["settings"]["coat"] and "clumping" not in COAT.as_dict()
    locks = _dataclasses.replace(COAT, clumping=0.8, clump_guides=20)
    settings = _dataclasses.replace(SMALL, coat=locks)
    assert (settings.clumping, settings.clump_guides) == (0.8, 20)
    key = jax.random.key(5)
    as_settings = sample_hairs(key, FURRY, settings=_dataclasses.replace(SMALL, clumping=0.8, clump_guides=20, coat=COAT))
    np.testing.assert_array_equal(sample_hairs(key, FURRY, settings=settings).root, as_settings.root)
    assert not np.array_equal(sample_hairs(key, FURRY, settings=COATED).root, as_settings.root)
    # Phases blend (1 − k)·own + k·guide, linear in k: d/dk Σ phase1 by jax.grad against a
    # central difference (a wide step: exact for a line, and above float32's rounding), the
    # coat traced beside the settings without it, as the soft twin draws.
    total = lambda k: jnp.sum(sample_hairs(key, FURRY, settings=settings.thesis, coat=_dataclasses.replace(locks, clumping=k)).phase1)  # noqa: E731
    central = (float(total(0.9)) - float(total(0.7))) / 0.2
    assert float(jax.grad(total)(0.8)) == pytest.approx(central, rel=1e-3)
    typeset = generate_typeset(3, FURRY, settings=settings)
    assert typeset.manifest["settings"]["coat"]["clumping"] == 0.8 and typeset.manifest["settings"]["clumping"] == 0.8
    save_typeset(typeset, tmp_path / "locks.fts")
    assert load_typeset(tmp_path / "locks.fts").settings == settings
    with pytest.raises(InvalidInput, match="clumping"):
        _dataclasses.replace(COAT, clumping=1.5)
    with pytest.raises(InvalidInput, match="clump_guides"):
        _dataclasses.replace(COAT, clumping=0.5, clump_guides=-1)


def test_a_draw_memo_shares_one_draw_between_coats_that_differ_in_colour(coated):
    """generate_typeset(memo=DrawMemo(...)), the memo its caller owns: type sets of one key,
    params and guard hairs that differ only in what is drawn on the hairs share one draw
    and collision placement (fig. 4.5), with the bytes of a fresh draw; the memo is bounded."""
    from furfit.model._generator import DrawMemo

    memo = DrawMemo(size=2)
    recoloured = _dataclasses.replace(COATED, coat=_dataclasses.replace(COAT, root_colour=(0.1, 0.2, 0.3)))
    assert _digest(generate_typeset(3, FURRY, settings=COATED, memo=memo)) == _digest(coated)
    shared = generate_typeset(3, FURRY, settings=recoloured, memo=memo)
    assert len(memo) == 1 and _digest(shared) == _digest(generate_typeset(3, FURRY, settings=recoloured))
    np.testing.assert_array_equal(shared.shells, coated.shells)  # the same hairs ...
    assert not np.array_equal(shared.colours, coated.colours)  # ... in other colours
    for seed in (4, 5):
        generate_typeset(seed, FURRY, settings=COATED, memo=memo)
    assert len(memo) == 2


def test_a_coat_in_settings_is_hashable_and_survives_json():
    settings = _dataclasses.replace(SMALL, coat=Coat(root_colour=np.array([0.1, 0.2, 0.3])))
    assert hash(settings) == hash(_dataclasses.replace(SMALL, coat=Coat(root_colour=(0.1, 0.2, 0.3))))
    assert _settings_from_json(json.loads(json.dumps(settings.as_dict()))) == settings
    with pytest.raises(InvalidInput, match="unknown coat fields"):
        GeneratorSettings(coat={"fur": 1})


def _generate_cli(argv):
    from furfit._cli import _generate
    from furfit._cli._common import FurfitArgumentParser, run_command

    parser = FurfitArgumentParser(prog="furfit")
    _generate.add_parser(parser.add_subparsers(dest="command", parser_class=FurfitArgumentParser))
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_info:
        return exit_info.code
    return run_command(args)


def test_generate_coat_flags_make_a_version_2_file_and_bad_ones_exit_2(tmp_path, capsys):
    small = ["--preset", "forearm", "--shells", "6", "--size", "64", "--fin-height", "16", "--max-hairs", "300"]
    out = tmp_path / "coat.fts"
    assert _generate_cli(["generate", *small, "--length-mean", "0.6", "--length-spread", "0.3", "--undercoat-density", "0.2", "--root-colour", "0.5,0.4,0.3", "-o", str(out)]) == 0
    typeset = load_typeset(out)
    assert typeset.manifest["version"] == 2 and typeset.settings.coat.undercoat_hairs == 600 and typeset.settings.coat.root_colour == (0.5, 0.4, 0.3)
    for flags, named in ((["--root-colour", "0.5,1.4,0.3"], "root_colour g"), (["--tip-colour", "red"], "--tip-colour"), (["--length-mean", "0.9", "--length-spread", "0.3"], "length_spread")):
        bad = tmp_path / "bad.fts"
        assert _generate_cli(["generate", *small, *flags, "-o", str(bad)]) == 2
        error = capsys.readouterr().err.strip()
        assert named in error and len(error.splitlines()) == 1 and not bad.exists()

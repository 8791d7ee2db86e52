"""Texture statistics of fur images, in JAX: the fitter's loss compares these, never pixels.

Hair placement is random, so two renders of the same fur with different seeds share no
pixel but share their *statistics*. Every statistic here is a mean over the whole image of
something local (a texture descriptor in the spirit of Portilla & Simoncelli 2000), so it
does not depend on where single hairs fall. They come in groups, each with a job:

``colour`` (6)
    Chromaticity: mean R, G, B over mean luminance, and each channel's spread over mean
    luminance. Carries the fur and skin colours; blind to exposure.
``luminance`` (10)
    Quantiles (5 … 95 %) of luminance over its mean, then its relative spread, skewness and
    kurtosis. The histogram's shape: how much dark skin shows between hairs, how bright the
    highlights are.
``coverage`` (3)
    Soft share of pixels above 25, 50 and 75 % of the way from the 5 % to the 95 %
    luminance quantile: how much of the image is hair (density and thickness, once the
    histogram is set by the others).
``spectrum`` (radial × angular bins, default 6 × 4)
    Log power of the windowed, normalised luminance in log-spaced rings of spatial frequency
    (cycles per pixel) split into orientation wedges: hair width and spacing (the rings) and
    the combing direction (the wedges). The quick experiment of issue 6 found these carry
    most of the information.
``filters`` (2 × scales × orientations, default 24)
    Log energy of complex log-Gabor responses (octave-spaced scales, orientation wedges)
    and their sparsity mean|r| / rms|r|: strokes (straight hair) give sparse, strongly
    oriented responses, curls spread them over orientations.
``correlation`` (default 26)
    Portilla–Simoncelli-style magnitude correlations: between orientations at one scale
    (curliness mixes orientations) and between neighbouring scales at one orientation
    (hair edges are coherent across scales).
``autocorrelation`` (16)
    The normalised autocorrelation of luminance at lags 1, 2, 4, 8 pixels along the rows,
    the columns and both diagonals: hair width and how far a hair runs straight.
``coherence`` (5 × 3 scales)
    From the structure tensor J = G_σ ∗ (∇y ∇yᵀ) at σ = 1, 2, 4 pixels: the mean and
    quartiles of the local coherence ((Jxx − Jyy)² + 4Jxy²)/(Jxx + Jyy)² (1 for one
    straight stroke direction, 0 for none) and the global concentration of the doubled
    orientation |Σ(Jxx − Jyy, 2Jxy)| / Σ(Jxx + Jyy). Curly hair turns its strokes, so
    these fall with curliness; they carry more of its signal than any other group
    (docs/fitting.md). Built from products and sums only: no angle is ever taken.

Photometric normalisation: luminance is divided by a least-squares plane (removing a
photo's smooth shading and any global exposure), and the spectral groups use the z-scored
luminance, so multiplying the image by a constant changes no statistic at all — exposure
cannot pose as density. Orientation enters only through fixed frequency-domain masks
computed once in numpy, never through ``arctan2`` of image gradients (whose gradient is NaN
where the image is flat).

Every function is pure, works under ``jit``/``vmap`` and is differentiable; frequency masks
depend only on the (static) image shape.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._errors import InvalidInput

#: Rec. 709 luma weights.
LUMA = (0.2126, 0.7152, 0.0722)
#: The statistic groups in the order :func:`flatten_statistics` concatenates them.
GROUPS = ("colour", "luminance", "coverage", "spectrum", "filters", "correlation", "autocorrelation", "coherence")
#: Gaussian scales (pixels) of the structure tensor of the ``coherence`` group.
COHERENCE_SCALES = (1.0, 2.0, 4.0)
QUANTILES = (0.05, 0.10, 0.25, 0.50, 0.75, 0.90, 0.95)
COVERAGE_LEVELS = (0.25, 0.50, 0.75)
AUTOCORRELATION_LAGS = (1, 2, 4, 8)
#: (row, column) steps of the autocorrelation directions: along rows, columns, diagonals.
AUTOCORRELATION_DIRECTIONS = ((0, 1), (1, 0), (1, 1), (1, -1))
_EPS = 1e-8
MIN_SIZE = 16


def luminance(image: Float[Array, "h w 3"]) -> Float[Array, "h w"]:
    """Rec. 709 luminance of a linear-or-display RGB image (whatever the image holds)."""
    return image @ jnp.asarray(LUMA, dtype=image.dtype)


def _safe_sqrt(x):
    return jnp.sqrt(jnp.maximum(x, _EPS))


def _moments(x):
    """Mean, standard deviation, skewness and kurtosis of all entries of ``x``."""
    mean = jnp.mean(x)
    centred = x - mean
    var = jnp.mean(centred**2)
    std = _safe_sqrt(var)
    skew = jnp.mean(centred**3) / std**3
    kurt = jnp.mean(centred**4) / jnp.maximum(var, _EPS) ** 2
    return mean, std, skew, kurt


def _shading_plane(y: Float[Array, "h w"]) -> Float[Array, "h w"]:
    """Least-squares plane a + b·row + c·column through ``y`` (smooth shading and exposure)."""
    h, w = y.shape
    rows = (jnp.arange(h, dtype=y.dtype) - (h - 1) / 2) / max(h, 2)
    cols = (jnp.arange(w, dtype=y.dtype) - (w - 1) / 2) / max(w, 2)
    rr, cc = jnp.meshgrid(rows, cols, indexing="ij")
    # The basis (1, r, c) is orthogonal on a centred grid, so each coefficient is a projection.
    a = jnp.mean(y)
    b = jnp.sum(y * rr) / jnp.sum(rr * rr)
    c = jnp.sum(y * cc) / jnp.sum(cc * cc)
    plane = a + b * rr + c * cc
    # Keep the plane positive: a steep plane on a dark image must not divide by ~0.
    return jnp.maximum(plane, 0.25 * jnp.maximum(a, _EPS))


@functools.lru_cache(maxsize=32)
def _frequency_layout(h: int, w: int, radial_bins: int, angular_bins: int, scales: int, orientations: int):
    """Masks on the (h, w) FFT grid, in numpy (constants under jit): ring × wedge bin
    masks (normalised to mean 1 over their members), log-Gabor filters, and the Hann window."""
    fy = np.fft.fftfreq(h)[:, None] * np.ones((1, w))
    fx = np.fft.fftfreq(w)[None, :] * np.ones((h, 1))
    radius = np.hypot(fx, fy)
    # Orientation of a frequency (the direction of intensity change), folded to [0, π).
    angle = np.arctan2(fy, fx)
    folded = np.mod(angle, np.pi)
    f_low = 2.0 / min(h, w)
    edges = np.geomspace(f_low, 0.5 * math.sqrt(2.0), radial_bins + 1)
    wedge_width = np.pi / angular_bins
    wedge = np.floor(np.mod(folded + wedge_width / 2, np.pi) / wedge_width).astype(int)
    bins = np.zeros((radial_bins * angular_bins, h, w), np.float32)
    for r in range(radial_bins):
        ring = (radius >= edges[r]) & (radius < edges[r + 1])
        for a in range(angular_bins):
            member = ring & (wedge == a)
            if not member.any():
                # Tiny images can leave a low ring wedge empty; borrow the whole ring.
                member = ring
            bins[r * angular_bins + a] = member / max(member.sum(), 1)
    centres = 0.25 / 2.0 ** np.arange(scales)
    sigma_log = np.log(2.0) * 0.55  # about one octave full width at half maximum
    angular_sigma = np.pi / orientations * 0.6
    safe_radius = np.where(radius > 0, radius, 1.0)
    filters = np.zeros((scales * orientations, h, w), np.float32)
    for s, f0 in enumerate(centres):
        radial = np.exp(-(np.log(safe_radius / f0) ** 2) / (2 * sigma_log**2)) * (radius > 0)
        for o in range(orientations):
            theta = o * np.pi / orientations
            # One-sided in angle (over the full circle), so the response is analytic and
            # its modulus is a local energy envelope, insensitive to the stroke's phase.
            delta = np.angle(np.exp(1j * (angle - theta)))
            filters[s * orientations + o] = radial * np.exp(-(delta**2) / (2 * angular_sigma**2))
    window = np.outer(np.hanning(h), np.hanning(w)).astype(np.float32) if min(h, w) > 2 else np.ones((h, w), np.float32)
    return bins, filters, window


def _check_image(image) -> None:
    if image.ndim != 3 or image.shape[-1] != 3:
        raise InvalidInput(f"image must have shape (height, width, 3), got {tuple(image.shape)}")
    if min(image.shape[:2]) < MIN_SIZE:
        raise InvalidInput(f"image must be at least {MIN_SIZE}×{MIN_SIZE} pixels for texture statistics, got {image.shape[1]}×{image.shape[0]}")


def _gaussian_blur(x: Float[Array, "h w"], sigma: float) -> Float[Array, "h w"]:
    h, w = x.shape
    fy, fx = np.fft.fftfreq(h)[:, None], np.fft.fftfreq(w)[None, :]
    kernel = np.exp(-2.0 * np.pi**2 * sigma**2 * (fx**2 + fy**2)).astype(np.float32)
    return jnp.real(jnp.fft.ifft2(jnp.fft.fft2(x) * kernel))


def _coherence(y: Float[Array, "h w"], window: Float[Array, "h w"]) -> Float[Array, "15"]:
    """The ``coherence`` group (module docstring). Central differences wrap at the border,
    so every mean is weighted by the Hann window, which is zero there."""
    gx = 0.5 * (jnp.roll(y, -1, axis=1) - jnp.roll(y, 1, axis=1))
    gy = 0.5 * (jnp.roll(y, -1, axis=0) - jnp.roll(y, 1, axis=0))
    weight = window / jnp.sum(window)
    n = y.size
    ranks = np.array([n // 4, n // 2, (3 * n) // 4])
    parts = []
    for sigma in COHERENCE_SCALES:
        jxx, jyy, jxy = _gaussian_blur(gx * gx, sigma), _gaussian_blur(gy * gy, sigma), _gaussian_blur(gx * gy, sigma)
        trace = jxx + jyy
        a, b = jxx - jyy, 2.0 * jxy
        local = (a * a + b * b) / (trace * trace + 1e-6 * jnp.mean(trace) ** 2 + _EPS)
        quartiles = jnp.sort((local * (window > 0.05)).reshape(-1))[ranks]
        concentration = _safe_sqrt(jnp.sum(weight * a) ** 2 + jnp.sum(weight * b) ** 2) / jnp.maximum(jnp.sum(weight * trace), _EPS)
        parts.append(jnp.concatenate([jnp.sum(weight * local)[None], quartiles, concentration[None]]))
    return jnp.concatenate(parts)


def texture_statistics(
    image: Float[Array, "h w 3"],
    *,
    radial_bins: int = 6,
    angular_bins: int = 4,
    scales: int = 3,
    orientations: int = 4,
) -> dict[str, Float[Array, "_"]]:
    """The texture statistics of ``image`` (RGB, any positive scale), one 1-D array per
    group of :data:`GROUPS` (see the module docstring for what each is for).

    Invariant to multiplying the image by a positive constant. Counts are static.
    """
    _check_image(image)
    image = jnp.asarray(image)
    image = image.astype(jnp.promote_types(image.dtype, jnp.float32))  # float32, or float64 if given
    h, w, _ = image.shape
    bins, filters, window = (jnp.asarray(a) for a in _frequency_layout(h, w, radial_bins, angular_bins, scales, orientations))

    y = luminance(image)
    plane = _shading_plane(y)
    mean_y = jnp.maximum(jnp.mean(y), _EPS)
    relative = y / plane  # mean ≈ 1: shading and exposure removed

    channel_mean = jnp.mean(image, axis=(0, 1)) / mean_y
    channel_std = _safe_sqrt(jnp.var(image, axis=(0, 1))) / mean_y
    colour = jnp.concatenate([channel_mean, channel_std])

    flat = jnp.sort(relative.reshape(-1))
    positions = jnp.asarray(QUANTILES) * (flat.shape[0] - 1)
    lower = jnp.floor(positions).astype(jnp.int32)
    upper = jnp.minimum(lower + 1, flat.shape[0] - 1)
    frac = positions - lower
    quantiles = flat[lower] * (1 - frac) + flat[upper] * frac
    _, std, skew, kurt = _moments(relative)
    # Kurtosis is ≥ 1 for any image but a flat one, where the floor keeps the log finite.
    luminance_stats = jnp.concatenate([quantiles, jnp.stack([std, skew, jnp.log(jnp.maximum(kurt, 1.0))])])

    q05, q95 = quantiles[0], quantiles[-1]
    span = jnp.maximum(q95 - q05, 1e-3)
    levels = q05 + jnp.asarray(COVERAGE_LEVELS) * span
    softness = 0.05 * span
    coverage = jnp.mean(jax.nn.sigmoid((relative.reshape(1, -1) - levels[:, None]) / softness), axis=1)

    z = (relative - jnp.mean(relative)) / _safe_sqrt(jnp.var(relative))
    spectrum_field = jnp.fft.fft2(z * window)
    power = jnp.real(spectrum_field * jnp.conj(spectrum_field)) / (h * w)
    spectrum = jnp.log(jnp.einsum("khw,hw->k", bins, power) + 1e-6)

    autocorr = jnp.real(jnp.fft.ifft2(power))
    autocorr = autocorr / jnp.maximum(autocorr[0, 0], _EPS)
    lag_rows = np.array([dr * k for k in AUTOCORRELATION_LAGS for dr, _ in AUTOCORRELATION_DIRECTIONS]) % h
    lag_cols = np.array([dc * k for k in AUTOCORRELATION_LAGS for _, dc in AUTOCORRELATION_DIRECTIONS]) % w
    autocorrelation = autocorr[lag_rows, lag_cols]

    responses = jnp.fft.ifft2(spectrum_field[None] * filters)  # (scales·orientations, h, w)
    energy2 = jnp.real(responses * jnp.conj(responses))
    magnitude = _safe_sqrt(energy2)
    mean_energy = jnp.mean(energy2, axis=(1, 2))
    sparsity = jnp.mean(magnitude, axis=(1, 2)) / _safe_sqrt(mean_energy)
    filter_stats = jnp.concatenate([jnp.log(mean_energy + 1e-6), sparsity])

    m = magnitude.reshape(scales, orientations, -1)
    m = m - jnp.mean(m, axis=-1, keepdims=True)
    m = m / _safe_sqrt(jnp.mean(m**2, axis=-1, keepdims=True))
    iu, ju = np.triu_indices(orientations, k=1)
    across_orientation = (jnp.einsum("soi,spi->sop", m, m) / m.shape[-1])[:, iu, ju].reshape(-1)
    across_scale = jnp.mean(m[:-1] * m[1:], axis=-1).reshape(-1)
    correlation = jnp.concatenate([across_orientation, across_scale])

    coherence = _coherence(relative, window)

    return {
        "colour": colour,
        "luminance": luminance_stats,
        "coverage": coverage,
        "spectrum": spectrum,
        "filters": filter_stats,
        "correlation": correlation,
        "autocorrelation": autocorrelation,
        "coherence": coherence,
    }


def shading_statistics(image: Float[Array, "h w 3"], *, blocks: int = 4) -> Float[Array, "n"]:
    """Mean RGB of each of ``blocks`` × ``blocks`` equal blocks of ``image``, flattened
    (row-major, then channel): the image's absolute brightness and its smooth shading,
    which the texture statistics deliberately ignore. Fitting lighting weights needs
    them; on a furry sphere they trace the shading over the normals. A partial last block
    row/column is dropped."""
    _check_image(image)
    h, w, _ = image.shape
    bh, bw = h // blocks, w // blocks
    cropped = jnp.asarray(image)[: bh * blocks, : bw * blocks]
    return jnp.mean(cropped.reshape(blocks, bh, blocks, bw, 3), axis=(1, 3)).reshape(-1)


def shading_names(*, blocks: int = 4) -> tuple[tuple[str, str], ...]:
    """(group, name) of each entry of :func:`shading_statistics`."""
    return tuple(("shading", f"block{i}_{j}_{c}") for i in range(blocks) for j in range(blocks) for c in "rgb")


def flatten_statistics(stats: dict[str, Float[Array, "_"]]) -> Float[Array, "n"]:
    """Concatenate the groups of :func:`texture_statistics` in :data:`GROUPS` order
    (leading batch axes are kept)."""
    return jnp.concatenate([stats[group] for group in GROUPS], axis=-1)


def image_statistics(image: Float[Array, "h w 3"], *, shading: bool = False) -> Float[Array, "n"]:
    """The fitter's statistic vector of one image: :func:`texture_statistics` flattened
    (:func:`flatten_statistics`), then with ``shading`` the block-mean colours of
    :func:`shading_statistics` (names: :func:`statistic_names`, then :func:`shading_names`)."""
    parts = [flatten_statistics(texture_statistics(image))]
    if shading:
        parts.append(shading_statistics(image))
    return jnp.concatenate(parts)


#: :func:`image_statistics` jitted (one compilation per image size and ``shading``).
image_statistics_jit = jax.jit(image_statistics, static_argnames="shading")


def statistic_names(
    *, radial_bins: int = 6, angular_bins: int = 4, scales: int = 3, orientations: int = 4
) -> tuple[tuple[str, str], ...]:
    """(group, name) of each entry of :func:`flatten_statistics`, in order."""
    names: list[tuple[str, str]] = []
    names += [("colour", f"mean_{c}") for c in "rgb"] + [("colour", f"std_{c}") for c in "rgb"]
    names += [("luminance", f"q{round(q * 100):02d}") for q in QUANTILES] + [("luminance", n) for n in ("std", "skew", "log_kurtosis")]
    names += [("coverage", f"above_{round(level * 100)}") for level in COVERAGE_LEVELS]
    angle_step = 180 // angular_bins
    names += [("spectrum", f"ring{r}_wedge{a * angle_step}") for r in range(radial_bins) for a in range(angular_bins)]
    orient_step = 180 // orientations
    names += [("filters", f"log_energy_s{s}_o{o * orient_step}") for s in range(scales) for o in range(orientations)]
    names += [("filters", f"sparsity_s{s}_o{o * orient_step}") for s in range(scales) for o in range(orientations)]
    pairs = list(zip(*np.triu_indices(orientations, k=1)))
    names += [("correlation", f"s{s}_o{i * orient_step}_o{j * orient_step}") for s in range(scales) for i, j in pairs]
    names += [("correlation", f"s{s}_s{s + 1}_o{o * orient_step}") for s in range(scales - 1) for o in range(orientations)]
    direction_names = ("row", "col", "diag", "anti")
    names += [("autocorrelation", f"lag{k}_{d}") for k in AUTOCORRELATION_LAGS for d in direction_names]
    names += [("coherence", f"s{sigma:g}_{n}") for sigma in COHERENCE_SCALES for n in ("mean", "q25", "q50", "q75", "concentration")]
    return tuple(names)


def group_index(names: tuple[tuple[str, str], ...] | None = None) -> np.ndarray:
    """Index into :data:`GROUPS` of each flattened statistic (numpy int array)."""
    names = statistic_names() if names is None else names
    known = GROUPS + ("shading",)
    return np.array([known.index(group) for group, _ in names])


def statistic_scales(
    samples: Float[Array, "points seeds n"],
    *,
    spread_samples: Float[Array, "m n"] | None = None,
    spread: Float[Array, " n"] | None = None,
    groups: np.ndarray | None = None,
    noise_floor: float = 0.5,
    spread_floor: float = 0.02,
) -> Float[Array, "n"]:
    """Per-statistic scales for the residuals, from statistics of generator samples:
    ``samples[p, s]`` = statistics of the render of parameter point ``p`` with seed ``s``.

    Each scale is sqrt(noise² + (noise_floor · noise_g)² + (spread_floor · spread_g)²):
    ``noise`` the statistic's seed-to-seed standard deviation (pooled over points; needs
    seeds ≥ 2), ``noise_g`` the median noise of its group and ``spread_g`` the median,
    over its group, of the statistics' spread across all points (or across
    ``spread_samples``, statistics at other parameter points, when given; or ``spread``
    itself, the statistics' standard deviation over such points). So each
    residual is in units of seed-to-seed noise — the weights of a per-seed (diagonal)
    covariance — and the two floors keep statistics with (near) zero noise, such as the
    dark quantiles of an image that is mostly background, from dominating the loss.
    """
    samples = jnp.asarray(samples)
    if samples.ndim != 3 or samples.shape[1] < 2:
        raise InvalidInput(f"samples must have shape (points, seeds >= 2, statistics), got {tuple(samples.shape)}")
    groups = group_index() if groups is None else np.asarray(groups)
    if groups.shape != (samples.shape[-1],):
        raise InvalidInput(f"groups must give one group per statistic ({samples.shape[-1]}), got shape {groups.shape}")
    noise = jnp.sqrt(jnp.mean(jnp.var(samples, axis=1, ddof=1), axis=0))
    if spread is None:
        pool = samples.reshape(-1, samples.shape[-1]) if spread_samples is None else jnp.asarray(spread_samples)
        spread = jnp.std(pool, axis=0)
    group_noise, group_spread = _group_medians(noise, jnp.asarray(spread), groups=tuple(int(g) for g in groups))
    return jnp.sqrt(noise**2 + (noise_floor * group_noise) ** 2 + (spread_floor * group_spread) ** 2 + 1e-12)


@functools.partial(jax.jit, static_argnames=("groups",))
def _group_medians(noise: Float[Array, " n"], spread: Float[Array, " n"], *, groups: tuple[int, ...]) -> tuple[Float[Array, " n"], Float[Array, " n"]]:
    """Each statistic's group median of ``noise`` and of ``spread`` (``groups``: each
    statistic's group). One compilation: eager, a median and a mask per group size were
    each a compilation, or a compile-cache load, in every new process."""
    groups = np.asarray(groups)
    group_noise = jnp.zeros_like(noise)
    group_spread = jnp.zeros_like(spread)
    for g in np.unique(groups):
        member = groups == g
        group_noise = jnp.where(member, jnp.median(noise[member]), group_noise)
        group_spread = jnp.where(member, jnp.median(spread[member]), group_spread)
    return group_noise, group_spread

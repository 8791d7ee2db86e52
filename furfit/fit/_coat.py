"""The coat stage of a photo fit (issue 18 item 2): after the fur's structure is fitted,
the :class:`~furfit.model.Coat` that makes its render look like the photo — root, tip and
band colours, brightness spread, lengths over the stack, skin cover.

Why a stage of its own, and why this shape: the colours enter a GL render linearly. With
white light, a render whose coat has root colour (1, 0, 0), tip (0, 1, 0) and band
(0, 0, 1) over a black skin holds, in its red, green and blue channels, the images the
root, the tip and the band colour each make at unit strength (the colour layers carry
hair colour × brightness, the shading multiplies them, the compositing weights do not
depend on colour); a second render with black hair over a white skin gives the skin's
image. So one discrete type set and two GL renders per structural candidate give every
colour's render in closed form, per channel

    render_c = root_c · B_root + tip_c · B_tip + band_c · B_band + skin_c · B_skin,

and the colours are solved per channel by bounded least squares on the photo's
*distribution* of that channel: its quantiles and its mean (the photo is not registered to
any render, so pixels cannot be compared one by one), each colour held to the hues the
photo has (:func:`solve_colours`). The structural values (the lengths
over the stack, sub-shells, an undercoat of fine strands and finer guard hairs,
brightness spread, band, skin cover, locks), which are not linear, are chosen from a handful of
candidates by the fitter's own statistics (:mod:`furfit.fit._stats`, on the GL render,
whitened as the fit's loss is) — never by the judge of :mod:`furfit.fit._judge`. The
candidates and the colour objective were chosen on the tuning crops of
``bench/coat_tuning.py`` and the bundled crops only.

Why fine strands here and not in the structural fit: eq. 4.1 caps a type set at
``max_hairs`` (1500) hairs however dense, so a shell's share of covered texels,
≈ N·π(6t)²/size², is at most ≈ 0.12 for thickness 0.3 and ≈ 0.5 for 0.9, at any scale:
a photo with no skin showing pushes the structural fit to thick hairs. The coat's
undercoat (a second population, no collision test) and the opaque bottom layer cover the
skin, so beneath them finer, denser guard hairs become possible; and the fine-guard
candidate lifts the cap itself (``Coat.guard_hairs`` = 4 × ``max_hairs``, half the
thickness: as many texels covered by four times the hairs).

``fit_coat(rounds=ROUNDS + STRUCTURE)`` then screens the structure again wearing the coat
so chosen: the structural fit chose density and thickness under the thesis's colour model,
so where the photo's coat is not the thesis's they are wrong; drawn density × thickness
over their ranges, then around the best, each kept only where the stage's loss drops. It
is off by default: it lowered the stage's loss but not the synthetic bench's density error
nor the judge's ratio on the bundled crops (docs/fitting.md).

The stage leaves curliness, comb, scale and lighting as the fit set them; it sets the
fit's fur colour to the coat's gain (the renderers multiply the colour layers by it), the
exposure to 1 (the colours carry the brightness), the fur length (the stack height)
where a candidate rescales it, and density and thickness where the structure re-screen
moved them or a candidate draws finer guard hairs (``thickness_factor``,
``density_factor``, ``hair_cap_factor``); the
sub-shells it chose are in ``coat_fit["chosen"]`` (``gl_render`` and the fit folder's
``subshells`` draw them). The fit's ``sd`` is of the structural fit's values
(``coat_fit["structural"]``); ``coat_fit["sd_describes"]`` says whether the drawn ones
(``coat_fit["drawn"]``) are those.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..model._generator import DrawMemo
from ..model._params import Coat
from ._stats import LUMA as _LUMA

#: Quantile levels of each channel's distribution the colours are solved to match.
LEVELS = np.linspace(0.02, 0.98, 49)
#: Weight of each channel's mean against one quantile: the mean colour must hold.
MEAN_WEIGHT = 8.0
#: The slow shading taken out of a photo before its colours are matched (see
#: :func:`without_shading`): a blur of this share of the crop's longer side.
SHADING_SHARE = 0.3
#: Pixels of a render the colour solve reads at most.
MAX_PIXELS = 2048
#: The largest colour (the renderers' fur-colour gain carries what exceeds 1).
MAX_COLOUR = 8.0
#: The structural candidates, tried in rounds: each round varies one group of values
#: from the best so far (``fur_length_factor`` scales the fit's stack height; a coat's
#: lengths are fractions of the stack; the other drawing values are :data:`DRAWING`'s).
#: The first is the thesis's lengths, U[0, ½], drawn as the thesis does (one geometric
#: shell a layer). Then: the lengths; sub-shells (continuous strokes for lying hair,
#: ``render_patch_gl(subshells=m)``; no new type set); fine strands (:data:`UNDERCOAT`
#: beneath the guard hairs, and with them finer and denser guard hairs); fine guard hairs
#: (:data:`FINE_GUARD`: eq. 4.1's cap lifted); the brightness
#: spread (``BRIGHTNESS`` marks the round that scores :data:`SPREADS` without a type set
#: each: a render is linear in the spread, see :func:`fit_coat`); the agouti band; last,
#: :data:`LOCKS` on the coat so chosen (as a candidate beside the fine guard hairs they
#: won by noise on a grass crop and misled the brightness round: docs/fitting.md).
START = {"length_mean": 0.25, "length_spread": 0.25, "fur_length_factor": 1.0, "brightness_spread": 0.4, "skin_cover": 1.0, "band_width": 0.0, "band_position": 0.7}
BRIGHTNESS = "brightness"
#: The fine strands' undercoat: up to 4000 hairs (all drawn), 0.15 × max_radius, up to
#: 0.4 of the stack.
UNDERCOAT = {"undercoat_hairs": 4000, "undercoat_density": 1.0, "undercoat_thickness": 0.15, "undercoat_length": 0.4}
#: Fine dense guard hairs: eq. 4.1's cap mh lifted 4× (``Coat.guard_hairs``), half as thick,
#: so as many texels covered by four times the hairs.
FINE_GUARD = {"hair_cap_factor": 4.0, "thickness_factor": 0.5}
#: Locks: the guard hairs gathered around 150 guide hairs, k 0.9 (``Coat.clumping``, ch. 6.2.2):
#: the photos' streaky clumps of strands, which independent hairs lack.
LOCKS = {"clumping": 0.9, "clump_guides": 150}
ROUNDS = (
    ({"length_mean": 0.5, "length_spread": 0.3, "fur_length_factor": 0.5}, {"length_mean": 0.6, "length_spread": 0.35, "fur_length_factor": 1.0}),
    ({"subshells": 2}, {"subshells": 4}),
    (UNDERCOAT, {**UNDERCOAT, "thickness_factor": 0.6, "density_factor": 2.5}),
    (FINE_GUARD,),
    BRIGHTNESS,
    ({"band_width": 0.35},),
    (LOCKS,),
)
#: The brightness spreads the brightness round scores.
SPREADS = (0.1, 0.25, 0.4, 0.55, 0.7, 0.85, 1.0)
#: The structure re-screened wearing the coat so chosen: the structural fit chose density
#: and thickness under the thesis's colour model (fur colour × grey variance, skin showing),
#: so on a coat unlike it they are wrong. A grid of drawn density × thickness over their
#: whole ranges (not around the fit's values: they trade one for the other, so jointly),
#: then the structures half a grid step around the best (:data:`REFINE`); each type set
#: drawn afresh by the discrete generator wearing the coat, its colours solved again, kept
#: only where the stage's loss drops. Chosen on synthetic coat targets
#: (``bench/coat_structure.py``; curliness re-screened too moved it away from the truth).
#: Not among the default rounds (see the module docstring).
DENSITIES = (0.1, 0.3, 0.5, 0.7, 0.9)
THICKNESSES = (0.15, 0.35, 0.6, 0.85)
STRUCTURE_GRID = tuple({"density": d, "density_factor": 1.0, "thickness": t, "thickness_factor": 1.0} for d in DENSITIES for t in THICKNESSES)
#: Marks the round of the eight structures around the best so far: density ±
#: ``REFINE_STEPS[0]``, thickness ± ``REFINE_STEPS[1]`` or both (clipped to [0, 1]).
REFINE = "refine"
REFINE_STEPS = (0.1, 0.125)
STRUCTURE = (STRUCTURE_GRID, REFINE)


@dataclasses.dataclass(frozen=True)
class CoatCandidate:
    """One structural candidate's outcome: its values, the solved colours, its loss."""

    values: dict
    colours: dict  # root_colour, tip_colour, band_colour, skin_colour: RGB, unbounded above
    loss: float
    render: np.ndarray  # (H, W, 3) the composed render at the crop's size
    bases: np.ndarray = dataclasses.field(repr=False)  # (4, H, W, 3) its channel bases


#: A candidate's values that are not the coat's: how it draws the fit's structure.
DRAWING = {"fur_length_factor": 1.0, "subshells": 1, "thickness_factor": 1.0, "density_factor": 1.0, "hair_cap_factor": 1.0}


def candidate_params(result, values: dict):
    """The fur parameters a candidate draws: its ``density`` and ``thickness`` where it has
    them (the structure rounds), else the fit's, scaled by its ``density_factor`` and
    ``thickness_factor`` (clipped to [0, 1])."""
    from ..model import FurParams

    params = result.params
    drawn = {name: values.get(name, getattr(params, name)) * values.get(f"{name}_factor", 1.0) for name in FurParams.NAMES}
    return FurParams(**{name: float(np.clip(v, 0.0, 1.0)) for name, v in drawn.items()})


def channel_bases(result, typeset, *, fur_length: float, skin_shows: bool = True, subshells: int = 1, ctx=None) -> np.ndarray:
    """(4, H, W, 3): the (root, tip, band, skin) unit images of ``typeset`` (a coat type set
    drawn with root (1, 0, 0), tip (0, 1, 0), band (0, 0, 1)) in ``result``'s fitted scene
    at the photo crop's scale (:func:`~furfit.fit.gl_render`), stack height ``fur_length``
    texels, ``subshells`` geometric shells per layer: each a grey image repeated on the
    three channels. ``skin_shows`` False (a coat of skin cover 1: shell 0 is opaque) skips
    the skin's render, which is then black."""
    from ._renders import gl_render

    fitted = result.view()

    def draw(fur, skin):
        scene = dataclasses.replace(fitted, fur_length=np.asarray(fur_length, np.float32), exposure=np.asarray(1.0, np.float32), fur_colour=np.asarray(fur, np.float32), skin_colour=np.asarray(skin, np.float32))
        return gl_render(typeset, result, ctx=ctx, subshells=subshells, view=scene)

    hair = draw((1.0, 1.0, 1.0), (0.0, 0.0, 0.0))
    skin = draw((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))[..., 0] if skin_shows else np.zeros_like(hair[..., 0])
    grey = [hair[..., 0], hair[..., 1], hair[..., 2], skin]
    return np.stack([np.repeat(g[..., None], 3, axis=-1) for g in grey])


def solve_colours(bases, photo) -> np.ndarray:
    """(4, 3): the root, tip, band and skin colours (rows; RGB columns, in [0,
    :data:`MAX_COLOUR`]) whose render ``Σ_k colour_k · bases_k`` best matches the photo
    channel by channel: its quantiles at :data:`LEVELS` and its mean
    (:data:`MEAN_WEIGHT`), by bounded least squares. ``bases`` (4, H, W, 3) (only channel 0
    is read: they are grey), ``photo`` (h, w, 3), any size.

    A distribution of a sum has several near-fits, so the photo's luminance is solved
    first from several starts (all colours equal, then each basis alone), and each
    channel from the best of them (luminance w_k per colour), scaled to that channel's
    mean. Each colour is kept on the photo's hues: channel c of colour k lies in
    [lo_c, hi_c] · w_k, [lo_c, hi_c] the range of the photo's chromaticities (channel
    over luminance, :func:`chromaticity_range`). Matched each on its own, the channels
    let a colour take a hue no pixel has (lilac tips over a brown coat) where another
    colour makes up the channel's mean."""
    basis = np.asarray(bases, np.float64)[..., 0].reshape(len(bases), -1)  # (4, N)
    used = np.flatnonzero(basis.max(axis=1) > 1e-6)
    basis = basis[used][:, :: -(-basis.shape[1] // MAX_PIXELS)]  # distributions: a regular subsample keeps them
    photo = np.asarray(photo, np.float64).reshape(-1, 3)
    luminance = photo @ np.asarray(_LUMA, np.float64)
    mean_basis = max(basis.sum(axis=0).mean(), 1e-6)
    starts = [np.full(len(used), 1.0)] + [np.eye(len(used))[k] * len(used) for k in range(len(used))]
    solved = [_solve_channel(basis, luminance, start * luminance.mean() / mean_basis) for start in starts]
    weights = min(solved, key=lambda fit: fit[1])[0]
    shape = weights / max(luminance.mean(), 1e-6)
    low, high = chromaticity_range(photo)
    colours = np.zeros((4, 3))
    for c in range(3):
        floor = np.minimum(low[c] * weights, MAX_COLOUR - 1e-6)
        bounds = (floor, np.clip(high[c] * weights, floor + 1e-9, MAX_COLOUR))
        colours[used, c] = _solve_channel(basis, photo[:, c], shape * photo[:, c].mean(), bounds=bounds)[0]
    return colours


#: The photo's chromaticities (channel over luminance) a colour may take: these
#: quantiles of its pixels', among pixels of luminance ≥ :data:`CHROMA_DARKEST`.
CHROMA_QUANTILES = (0.02, 0.98)
CHROMA_DARKEST = 0.05


def chromaticity_range(pixels) -> tuple[np.ndarray, np.ndarray]:
    """(low (3,), high (3,)): the range of ``pixels``' (N, 3) chromaticities, each channel
    over the luminance (:data:`CHROMA_QUANTILES` of the pixels no darker than
    :data:`CHROMA_DARKEST`; all pixels when none is) — the hues the photo has."""
    pixels = np.asarray(pixels, np.float64).reshape(-1, 3)
    luminance = pixels @ np.asarray(_LUMA, np.float64)
    lit = luminance >= CHROMA_DARKEST
    if not lit.any():
        return np.zeros(3), np.full(3, MAX_COLOUR)
    chroma = pixels[lit] / luminance[lit, None]
    low, high = np.quantile(chroma, CHROMA_QUANTILES, axis=0)
    return low, high


def _solve_channel(basis, pixels, x0, *, bounds=(0.0, MAX_COLOUR)) -> tuple[np.ndarray, float]:
    """(x, cost): the weights of ``basis`` (K, N) within ``bounds`` whose combination's
    quantiles and mean match those of ``pixels``, from ``x0``."""
    from scipy.optimize import least_squares

    ranks = np.clip(np.round(LEVELS * (basis.shape[1] - 1)).astype(int), 0, basis.shape[1] - 1)
    target = np.concatenate([np.quantile(pixels, LEVELS), [MEAN_WEIGHT * pixels.mean()]])

    def residual(x):
        render = x @ basis
        return np.concatenate([np.sort(render)[ranks], [MEAN_WEIGHT * render.mean()]]) - target

    def jacobian(x):
        at = np.argsort(x @ basis)[ranks]  # the pixels at those quantiles
        return np.concatenate([basis[:, at].T, MEAN_WEIGHT * basis.mean(axis=1)[None]])

    fit = least_squares(residual, np.clip(x0, *bounds), jac=jacobian, bounds=bounds, method="trf", max_nfev=40)
    return fit.x, float(fit.cost)


def without_shading(photo, *, share: float = SHADING_SHARE) -> np.ndarray:
    """``photo`` (H, W, 3) less its slow variation (a Gaussian blur of standard deviation
    ``share`` × its longer side), plus its mean: the hair-scale variation a flat,
    evenly lit patch can show. A photo's histogram also holds the body's shading across
    the crop; matched as it is, that contrast would go into the hairs."""
    from scipy.ndimage import gaussian_filter

    sigma = share * max(photo.shape[:2])
    slow = gaussian_filter(np.asarray(photo, np.float64), sigma=(sigma, sigma, 0), mode="reflect")
    return np.clip(photo - slow + photo.reshape(-1, 3).mean(axis=0), 0.0, 1.0).astype(np.float32)


def _loss(result, render: np.ndarray) -> float:
    """The fit's loss (whitened, scaled statistic residuals, mean square) of the photo
    against a GL ``render`` at the crop's size, downsampled to the fit image's."""
    from ._input import downsample

    image = downsample(render, result.fit_shape)[None, None]
    residual = (result.statistics(image)[0] - result.target) / result.scales
    return float(np.mean((result.whiten @ residual) ** 2))


#: The unit colours of the channel bases' type sets (root red, tip green, band blue).
UNIT = {"root_colour": (1.0, 0.0, 0.0), "tip_colour": (0.0, 1.0, 0.0), "band_colour": (0.0, 0.0, 1.0)}


#: A candidate's values that change only how its type set is drawn, not the type set.
RENDER_ONLY = ("fur_length_factor", "subshells")


def _bases(result, values: dict, *, seed, ctx, typesets: dict, seconds: dict, memo=None) -> np.ndarray:
    """The channel bases of a candidate's ``values`` (one GL render of its discrete type
    set, taken from ``typesets`` when a candidate with the same type set made it, its
    draw and placement from ``memo``, a :class:`~furfit.model._generator.DrawMemo`, when
    one with the same guard hairs made them); adds its seconds to ``seconds``."""
    from ..model import generate_typeset

    clock = time.perf_counter()
    name = tuple(sorted((k, v) for k, v in values.items() if k not in RENDER_ONLY))
    if name not in typesets:
        settings = dataclasses.replace(result.settings, coat=_coat(values, UNIT, result.problem.settings.max_hairs))
        typesets[name] = generate_typeset(seed, candidate_params(result, values), settings=settings, memo=memo)
        seconds["typesets"] = seconds.get("typesets", 0.0) + time.perf_counter() - clock
    clock = time.perf_counter()
    fur_length = result.values["fur_length"] * values["fur_length_factor"]
    bases = channel_bases(result, typesets[name], fur_length=fur_length, skin_shows=values["skin_cover"] < 1.0, subshells=int(values["subshells"]), ctx=ctx)
    seconds["renders"] = seconds.get("renders", 0.0) + time.perf_counter() - clock
    return bases



def _score(result, photo, values: dict, bases: np.ndarray, seconds: dict) -> CoatCandidate:
    """A candidate with its colours solved on ``bases`` and its loss on the fit's
    statistics; adds its seconds to ``seconds``."""
    clock = time.perf_counter()
    colours = solve_colours(bases, photo)
    render = np.clip(np.einsum("khwc,kc->hwc", bases, colours), 0.0, 1.0)
    seconds["colours"] = seconds.get("colours", 0.0) + time.perf_counter() - clock
    clock = time.perf_counter()
    loss = _loss(result, render)
    seconds["statistics"] = seconds.get("statistics", 0.0) + time.perf_counter() - clock
    names = ("root_colour", "tip_colour", "band_colour", "skin_colour")
    return CoatCandidate(dict(values), {name: colours[k] for k, name in enumerate(names)}, loss, render, bases)


def _coat(values: dict, colours: dict, max_hairs: int) -> Coat:
    """The :class:`Coat` of a candidate's structural ``values`` and the three hair
    ``colours``; its ``hair_cap_factor`` × ``max_hairs`` (the fit's eq. 4.1 cap) its
    ``guard_hairs`` where the factor is not 1."""
    scalars = {name: values[name] for name in Coat.SCALARS if name in values}
    factor = values.get("hair_cap_factor", 1.0)
    guard = 0 if factor == 1.0 else int(round(factor * max_hairs))
    locks = {"clumping": float(values["clumping"]), "clump_guides": int(values["clump_guides"])} if values.get("clumping", 0.0) > 0.0 else {}
    return Coat(**scalars, **colours, undercoat_hairs=int(values.get("undercoat_hairs", 0)), guard_hairs=guard, **locks)


def fit_coat(result, photo, *, seed=None, ctx=None, rounds=ROUNDS):
    """``result`` (a :class:`~furfit.fit.FitResult` of a one-view patch fit of ``photo``,
    the (H, W, 3) crop it fitted) with its coat fitted (see the module docstring): a new
    result whose :attr:`~furfit.fit.FitResult.coat`, ``values`` (``coat``,
    ``fur_colour`` the gain, ``skin_colour``, ``exposure`` 1, ``fur_length``) and
    ``coat_fit`` (every candidate's values and loss, the chosen one, the stage's seconds)
    say what was chosen. ``seed``: the candidates' type sets' key or integer seed
    (default: the fit's own key), the one ``write_fit`` should draw the fitted type set
    with (``furfit fit --seed S`` passes ``jax.random.key(S)`` to both). ``rounds``: the
    rounds screened after the first candidate, in turn (default :data:`ROUNDS`;
    ``ROUNDS + STRUCTURE`` also re-screens the structure wearing the coat so chosen).

    The brightness round draws one type set, at spread 1, beside the best so far (spread
    s₀): a hair's colour layer is ``colour · (1 − s·U)``, linear in s, and so is the bottom
    layer's ``root · (1 − s/2)``, so every spread's bases are
    ``B(s₀) + (s − s₀)/(1 − s₀) · (B(1) − B(s₀))`` (up to the layers' byte rounding)."""
    t0 = time.perf_counter()
    seconds = {}  # by part: type sets, GL renders, colour solves, statistics
    seed = result.key if seed is None else seed
    photo = without_shading(np.asarray(photo, np.float32))

    typesets = {}
    memo = DrawMemo()  # the candidates' draws and placements: most share their guard hairs

    def tried_with(values, bases=None):
        values = {**DRAWING, **values}
        candidate = _score(result, photo, values, _bases(result, values, seed=seed, ctx=ctx, typesets=typesets, seconds=seconds, memo=memo) if bases is None else bases, seconds)
        tried.append(candidate)
        return candidate

    tried = []
    best = tried_with(START)
    for options in rounds:
        centre = best
        if options == BRIGHTNESS:
            low = centre.values["brightness_spread"]
            anchor = 1.0 if low != 1.0 else SPREADS[0]  # a second spread the bases are drawn at
            top = _bases(result, {**centre.values, "brightness_spread": anchor}, seed=seed, ctx=ctx, typesets=typesets, seconds=seconds, memo=memo)
            changes = [({"brightness_spread": s}, centre.bases + (s - low) / (anchor - low) * (top - centre.bases)) for s in SPREADS if s != low]
        elif options == REFINE:
            drawn = candidate_params(result, centre.values)
            steps = [(a * REFINE_STEPS[0], b * REFINE_STEPS[1]) for a in (-1, 0, 1) for b in (-1, 0, 1) if (a, b) != (0, 0)]
            changes = [({"density": float(np.clip(drawn.density + a, 0.0, 1.0)), "density_factor": 1.0, "thickness": float(np.clip(drawn.thickness + b, 0.0, 1.0)), "thickness_factor": 1.0}, None) for a, b in steps]
        else:
            changes = [(change, None) for change in options]
        for change, bases in changes:
            candidate = tried_with({**centre.values, **change}, bases)
            best = candidate if candidate.loss < best.loss else best
    colours = best.colours
    gain = max(1.0, float(max(np.max(colours[name]) for name in ("root_colour", "tip_colour", "band_colour"))))
    values = best.values
    coat = _coat(values, {name: tuple(float(c) for c in np.clip(colours[name] / gain, 0.0, 1.0)) for name in Coat.COLOURS}, result.problem.settings.max_hairs)
    # Under an opaque bottom layer the photo says nothing of the skin: keep it as the fit drew it.
    skin = colours["skin_colour"] if values["skin_cover"] < 1.0 else np.asarray(result.values["skin_colour"]) * float(result.values["exposure"])
    fitted = dict(result.values)
    params = candidate_params(result, values)
    fitted.update(
        fur_colour=[gain] * 3, skin_colour=[float(c) for c in np.clip(skin, 0.0, 1.0)], exposure=1.0,
        fur_length=float(result.values["fur_length"] * values["fur_length_factor"]), coat=coat.as_dict(),
        **params.as_dict(),
    )  # fmt: skip
    structural = {name: float(result.values[name]) for name in ("density", "thickness", "curliness", "fur_length")}
    drawn = {name: float(fitted[name]) for name in structural}
    record = {
        "loss": best.loss,
        "chosen": dict(values),
        # The fit's sd (and weakest direction) are of the structural fit's values; where the
        # stage draws others (finer guard hairs, a rescaled stack), they have no sd.
        "structural": structural,
        "drawn": drawn,
        "sd_describes": "drawn" if drawn == structural else "structural",
        "candidates": [{"values": c.values, "loss": c.loss} for c in tried],
        "seconds": time.perf_counter() - t0,
        "seconds_by_part": seconds,
    }
    return dataclasses.replace(result, values=fitted, coat=coat, coat_fit=record)

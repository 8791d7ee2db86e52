"""The amortised start: a regressor, trained once on discrete + GL samples and shipped in
``data/``, from a photo's statistics to the structural values the screen would search
(density, thickness, curliness, comb tilt and direction, fur length, scale, hair
brightness), so that a fit starts near its answer instead of screening the whole box.

The features are the fitter's statistic vector (:func:`~furfit.fit._stats.image_statistics`)
of one image at :data:`FEATURE_SIZE` pixels on its longer side, whatever the fit size; the
targets are the solver's unconstrained variables (``Bound.to_free``), the comb direction as
the cosine and sine of its azimuth. ``bench/amortised_training.py`` draws the samples
(:func:`sample_design` → :func:`sample_scene` → :func:`~furfit.fit._reference.reference_images`)
and writes ``data/`` :data:`REGRESSOR_NAME`; :func:`load_regressor` checks that the file's feature
definition (statistic names, size, version) is this code's."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np
from jaxtyping import Float

from .._errors import CorruptFile
from ..render._patch import PatchView
from . import _stats
from ._input import downsample, fit_shape
from ._space import BOUNDS, NAMES

#: Longer side, in pixels, of the image the regressor's features are computed on.
FEATURE_SIZE = 64
#: Bumped whenever the sample design or the feature/target definitions change.
VERSION = 1
#: The values the regressor predicts, in the solver's unconstrained variables; the comb
#: azimuth is predicted as ``cos``/``sin`` (:data:`TARGETS` lists the regression's columns).
STRUCTURE = ("density", "thickness", "curliness", "comb_tilt", "fur_length", "pixels_per_texel", "variance_low")
TARGETS = STRUCTURE + ("cos_comb_azimuth", "sin_comb_azimuth")
#: The training design's ranges (``pixels_per_texel`` in pixels of the FEATURE_SIZE image;
#: log-uniform for the log-bounded values).
DESIGN = {
    "density": (0.05, 0.98),
    "thickness": (0.1, 0.98),
    "curliness": (0.02, 0.98),
    "comb_tilt": (0.4, 1.4),
    "comb_azimuth": (-math.pi, math.pi),
    "fur_length": (10.0, 80.0),
    "pixels_per_texel": (0.2, 2.0),
    "variance_low": (0.0, 0.7),
}
#: The shipped regressor, in ``furfit.data`` (the top-level ``data/``).
REGRESSOR_NAME = "amortised-start.npz"


class RegressorMismatch(CorruptFile):
    """The shipped regressor's feature definition is not this code's (rebuild it with
    ``python bench/amortised_training.py``)."""


def feature_definition() -> str:
    """What the features are, as one string: version, size and the statistic names."""
    names = ";".join(f"{g}/{n}" for g, n in _stats.statistic_names())
    return f"v{VERSION} size={FEATURE_SIZE} targets={','.join(TARGETS)} stats={names}"


def feature_digest() -> str:
    return hashlib.sha256(feature_definition().encode()).hexdigest()[:16]


def sample_design(seed: int) -> dict:
    """One training sample's values (by name, as :data:`DESIGN`), its colours and
    supersampling, drawn from ``numpy.random.default_rng(seed)``."""
    rng = np.random.default_rng(seed)
    values = {}
    for name, (low, high) in DESIGN.items():
        if BOUNDS[name].kind == "log":
            values[name] = float(np.exp(rng.uniform(math.log(low), math.log(high))))
        else:
            values[name] = float(rng.uniform(low, high))
    luma = np.asarray(_stats.LUMA)
    fur = np.array([1.0, rng.uniform(0.55, 1.0), rng.uniform(0.3, 1.0)])
    fur *= rng.uniform(0.3, 0.9) / (fur @ luma)
    skin = fur * rng.uniform(0.08, 0.6) * np.array([1.0, rng.uniform(0.7, 1.1), rng.uniform(0.6, 1.1)])
    values["fur_colour"] = np.clip(fur, 0.0, 1.0).tolist()
    values["skin_colour"] = np.clip(skin, 0.0, 1.0).tolist()
    values["exposure"] = float(rng.uniform(0.8, 2.2))
    values["supersample"] = int(rng.integers(1, 3))
    return values


def sample_scene(design: dict) -> PatchView:
    """The FEATURE_SIZE² ``PatchView`` of a :func:`sample_design` (the default view's
    elevation, light and camera azimuth)."""
    return PatchView(
        height=FEATURE_SIZE, width=FEATURE_SIZE, pixels_per_texel=design["pixels_per_texel"], fur_length=design["fur_length"],
        comb_tilt=design["comb_tilt"], comb_azimuth=design["comb_azimuth"], fur_colour=jnp.asarray(design["fur_colour"], jnp.float32),
        skin_colour=jnp.asarray(design["skin_colour"], jnp.float32), exposure=design["exposure"],
    )


def design_targets(design: dict) -> np.ndarray:
    """(len(TARGETS),) the regression's target row of a design."""
    row = [float(BOUNDS[name].to_free(design[name])) for name in STRUCTURE]
    return np.asarray(row + [math.cos(design["comb_azimuth"]), math.sin(design["comb_azimuth"])], np.float64)


def features(image: Float[np.ndarray, "h w 3"]) -> np.ndarray:
    """The regressor's features of one image: its statistic vector at FEATURE_SIZE pixels
    on its longer side (aspect kept; smaller images as they are)."""
    small = downsample(np.asarray(image, np.float32), fit_shape(image.shape[:2], FEATURE_SIZE))
    return np.asarray(_stats.image_statistics_jit(jnp.asarray(small)), np.float64)


@dataclasses.dataclass(frozen=True)
class AmortisedStart:
    """The loaded regressor: ``predict(features)`` gives the unconstrained variables of
    :data:`STRUCTURE` and the comb azimuth (radians); ``sd`` each target's held-out RMS
    error (in the same units; the azimuth's as an angle); ``spread`` the statistics'
    spread over the training samples (the screen's spread for the residual scales)."""

    mean: np.ndarray
    scale: np.ndarray
    weights: np.ndarray  # (n, targets)
    intercept: np.ndarray  # (targets,)
    sd: dict
    spread: np.ndarray
    info: dict

    def predict(self, feature: Float[np.ndarray, " n"]) -> dict:
        row = ((np.asarray(feature, np.float64) - self.mean) / self.scale) @ self.weights + self.intercept
        out = dict(zip(STRUCTURE, row[: len(STRUCTURE)]))
        out["comb_azimuth"] = math.atan2(row[-1], row[-2])
        return out

    def values(self, feature) -> dict:
        """:meth:`predict` as values (bounded, ``pixels_per_texel`` in FEATURE_SIZE-image pixels)."""
        x = self.predict(feature)
        return {name: (x[name] if name == "comb_azimuth" else float(BOUNDS[name].to_value(x[name]))) for name in x}


def fit_regressor(features_: np.ndarray, targets: np.ndarray, *, penalty: float) -> dict:
    """Ridge regression of every target column on standardised features (one penalty for
    all): the arrays :class:`AmortisedStart` is made of."""
    X, Y = np.asarray(features_, np.float64), np.asarray(targets, np.float64)
    mean, spread = X.mean(axis=0), X.std(axis=0)
    scale = np.where(spread > 1e-12, spread, np.inf)
    Z = (X - mean) / scale
    intercept = Y.mean(axis=0)
    weights = np.linalg.solve(Z.T @ Z + penalty * np.eye(Z.shape[1]), Z.T @ (Y - intercept))
    return {"mean": mean, "scale": scale, "weights": weights, "intercept": intercept}


def held_out_sd(start: AmortisedStart, features_: np.ndarray, designs: list[dict]) -> dict:
    """Per target the RMS error of ``start`` on held-out samples, in unconstrained variables
    (``sd``; the azimuth's in radians, wrapped), and as values (``value_mae``, ``value_sd``:
    mean absolute and RMS)."""
    predictions = [start.predict(f) for f in features_]
    sd, mae, value_sd = {}, {}, {}
    for name in STRUCTURE + ("comb_azimuth",):
        truth = np.array([d[name] for d in designs])
        guess = np.array([p[name] for p in predictions])
        if name == "comb_azimuth":
            error = np.angle(np.exp(1j * (guess - truth)))
            sd[name], mae[name] = float(np.sqrt(np.mean(error**2))), float(np.mean(np.abs(error)))
            value_sd[name] = sd[name]
            continue
        sd[name] = float(np.sqrt(np.mean((guess - BOUNDS[name].to_free(truth)) ** 2)))
        error = np.asarray(BOUNDS[name].to_value(guess)) - truth
        mae[name], value_sd[name] = float(np.mean(np.abs(error))), float(np.sqrt(np.mean(error**2)))
    return {"sd": sd, "value_mae": mae, "value_sd": value_sd}


def save_regressor(path, arrays: dict, *, sd: dict, spread: np.ndarray, info: dict) -> None:
    import io
    import json

    from .._io import write_bytes_atomic

    buffer = io.BytesIO()
    np.savez_compressed(
        buffer, **{k: np.asarray(v, np.float32) for k, v in arrays.items()}, spread=np.asarray(spread, np.float32),
        definition=np.asarray(feature_definition()), digest=np.asarray(feature_digest()), sd=np.asarray(json.dumps(sd)), info=np.asarray(json.dumps(info)),
    )
    write_bytes_atomic(Path(path), buffer.getvalue())


@functools.lru_cache(maxsize=4)
def load_regressor(path: str | None = None) -> AmortisedStart:
    """The shipped regressor (default :data:`REGRESSOR_NAME` in ``furfit.data``); :class:`RegressorMismatch`
    when it is missing or its feature definition is not this code's."""
    import json

    if path is None:
        from importlib.resources import files

        path = files("furfit.data").joinpath(REGRESSOR_NAME)
    path = Path(str(path))
    if not path.is_file():
        raise RegressorMismatch(f"the amortised start's regressor {path} is missing: run python bench/amortised_training.py")
    with np.load(path) as data:
        digest = str(data["digest"])
        if digest != feature_digest():
            raise RegressorMismatch(
                f"the amortised start's regressor {path.name} was trained on other features ({str(data['definition'])[:40]}…, digest {digest}, "
                f"this code's {feature_digest()}): rebuild it with python bench/amortised_training.py, or fit with start='screen'"
            )
        arrays = {k: np.asarray(data[k], np.float64) for k in ("mean", "scale", "weights", "intercept", "spread")}
        sd, info = json.loads(str(data["sd"])), json.loads(str(data["info"]))
    arrays["scale"] = np.where(np.isfinite(arrays["scale"]), arrays["scale"], np.inf)
    if arrays["weights"].shape != (len(_stats.statistic_names()), len(TARGETS)):
        raise RegressorMismatch(f"the amortised start's regressor {path.name} has weights of shape {arrays['weights'].shape}, expected {(len(_stats.statistic_names()), len(TARGETS))}")
    return AmortisedStart(sd=sd, info=info, **arrays)


def amortised_points(start: AmortisedStart, feature: np.ndarray, free: tuple[str, ...], full: np.ndarray, *, zoom: float, view, stroke: float | None, count: int, seed: int) -> tuple[np.ndarray, np.ndarray, dict]:
    """The amortised screen of one photo around the regressor's prediction: (xs (exact +
    count, f) solver variables, sides, predicted values). With the comb azimuth free the
    first two points are the prediction with the azimuth each way along the photo's
    strokes (``stroke``: :func:`comb_azimuth_candidates` at the predicted tilt and
    length, the way nearer the predicted azimuth first; without strokes the predicted
    azimuth and its opposite), else the prediction alone; the other ``count`` are drawn
    around it with the regressor's held-out error (``sd``), alternating ways. Values that are not
    free keep ``full``'s; the predicted scale (FEATURE_SIZE-image pixels) is multiplied by
    ``zoom`` (fit-image pixels over feature-image pixels)."""
    from ._strokes import comb_azimuth_candidates

    x = start.predict(feature)
    predicted = start.values(feature)
    x["pixels_per_texel"] = float(BOUNDS["pixels_per_texel"].to_free(predicted["pixels_per_texel"] * zoom))
    predicted["pixels_per_texel"] *= zoom

    def value(name):
        return predicted[name] if name in predicted and name in free else float(full[NAMES.index(name)])

    if stroke is not None:
        ways = comb_azimuth_candidates(view, np.array([value("comb_tilt")]), np.array([value("fur_length")]), stroke)[0]
        ways = ways if abs(np.angle(np.exp(1j * (ways[0] - x["comb_azimuth"])))) <= abs(np.angle(np.exp(1j * (ways[1] - x["comb_azimuth"])))) else ways[::-1]
    else:
        ways = np.array([x["comb_azimuth"], x["comb_azimuth"] + math.pi])
    rng = np.random.default_rng(seed)
    ways_free = "comb_azimuth" in free
    exact = 2 if ways_free else 1  # the prediction itself, each way (one point when the comb is known)
    rows, sides = [], []
    for i in range(exact + count):
        side = i % 2 if ways_free else 0
        row = []
        for name in free:
            if name == "comb_azimuth":
                azimuth = ways[side] + (0.0 if i < exact else rng.normal(0.0, 0.5 * start.sd.get("comb_azimuth", 0.3)))
                row.append(float(BOUNDS[name].to_free(azimuth)))
            elif name in STRUCTURE:
                row.append(x[name] + (0.0 if i < exact else rng.normal(0.0, start.sd.get(name, 0.3))))
            else:
                row.append(float(BOUNDS[name].to_free(full[NAMES.index(name)])))
        rows.append(row)
        sides.append(side)
    predicted["comb_azimuth"] = float(ways[0])
    return np.asarray(rows, np.float32), np.asarray(sides, np.int64), predicted

"""The fitted-fur bundle: what ``furfit fit PHOTO -o DIR`` wrote, carried whole onto a furry
model, so that what was fitted is what the model renderer and the viewer show.

A bundle is a fit folder holding ``fitted.json`` (the fit's summary: ``values`` with the
fur colour, skin colour, exposure, fur length in texels, comb tilt, lighting weights and
light direction) and ``fitted.fts`` (the type set drawn at the fit, coat and all).
:func:`load_fitted` reads and validates one; :func:`apply_fitted` puts it on a model:

* the type set for every fur type of the model;
* the fur and skin colours as the renderer's multipliers, over a white colour map (the
  model's own colour map would tint the fitted colour);
* the fur length: the fit's stack height in texels times the model's world size of a
  texel (its median fur-texture scale, :func:`world_per_texel`), applied by scaling every
  vertex's length by one factor so that the type-1 vertices' mean is that length (the
  model's own length variation, e.g. shorter fur on the face, is kept);
* the comb: every vertex's hair leans the fitted tilt from its normal, keeping the
  model's own combing direction in the skin plane (the photo's azimuth is relative to
  the photo, not to the body);
* the lighting weights, the exposure and the light direction (a directional light in
  world coordinates: the patch's frame, z the skin's normal), lit per pixel as the fit's
  patch was.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
from pathlib import Path

import numpy as np

from .._errors import CorruptFile, InvalidInput
from ._shading import LightingWeights

FITTED_JSON, FITTED_FTS = "fitted.json", "fitted.fts"
_MAX_JSON_BYTES = 16 << 20
#: The lighting weights a fit may carry, each with the range a bundle must respect.
_WEIGHT_RANGES = {"ambient": (0.0, 4.0), "diffuse": (0.0, 4.0), "lambert": (0.0, 4.0), "specular": (0.0, 4.0), "exponent": (1.0, 2000.0), "occlusion": (0.0, 1.0)}


@dataclasses.dataclass(frozen=True, eq=False)
class FittedFur:
    """A validated bundle. Colours RGB (linear, as the renderers use them); ``fur_length``
    in texels of ``typeset`` (the shell stack's height); angles in radians;
    ``light_direction`` unit, in the patch's frame (z along the skin normal)."""

    typeset: object
    fur_colour: tuple[float, float, float]
    skin_colour: tuple[float, float, float]
    exposure: float
    fur_length: float
    comb_tilt: float
    comb_azimuth: float
    weights: LightingWeights
    light_direction: tuple[float, float, float]
    subshells: int
    summary: dict


def load_fitted(folder: str | os.PathLike) -> FittedFur:
    """Read and validate the fit folder ``folder``. Raises :class:`~furfit.InvalidInput`
    if it does not exist or is not a folder, :class:`~furfit.CorruptFile` naming the
    problem if it lacks ``fitted.json`` or ``fitted.fts`` (a partial or multi-photo
    folder), or either is unreadable, or a value is missing or out of range."""
    folder = Path(folder)
    if not folder.exists():
        raise InvalidInput(f"fit folder {folder} does not exist")
    if not folder.is_dir():
        raise InvalidInput(f"fit folder {folder} is not a folder (give the folder furfit fit -o wrote)")
    missing = [name for name in (FITTED_JSON, FITTED_FTS) if not (folder / name).is_file()]
    if missing:
        fits = sorted(child.name for child in folder.iterdir() if (child / FITTED_JSON).is_file())
        hint = f"; it holds several fits, give one of its folders: {', '.join(fits[:5])}" if fits else ""
        raise CorruptFile(f"fit folder {folder} is incomplete: no {' and no '.join(missing)}{hint}")
    summary = _read_json(folder / FITTED_JSON)
    from ..model._typeset import load_typeset

    return fitted_from_summary(summary, load_typeset(folder / FITTED_FTS), where=str(folder / FITTED_JSON))


def fitted_from_summary(summary: dict, typeset, *, where: str = "fit summary") -> FittedFur:
    """The bundle of a fit's JSON summary (``FitResult.as_dict()``, what ``fitted.json``
    holds) and its type set, validated as :func:`load_fitted` does (errors name
    ``where``)."""
    values = summary.get("values")
    if not isinstance(values, dict):
        raise CorruptFile(f"{where}: no 'values' mapping (not written by furfit fit)")

    def number(name: str, low: float, high: float, default: float | None = None) -> float:
        value = values.get(name, default)
        if value is None:
            raise CorruptFile(f"{where}: values lacks {name!r}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and low <= value <= high):
            raise CorruptFile(f"{where}: values {name!r} = {value!r} is not a number in [{low:g}, {high:g}]")
        return float(value)

    def triple(name: str, low: float, high: float) -> tuple[float, float, float]:
        value = values.get(name)
        if not (isinstance(value, list) and len(value) == 3 and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and low <= v <= high for v in value)):
            raise CorruptFile(f"{where}: values {name!r} must be three numbers in [{low:g}, {high:g}], got {value!r}")
        return tuple(float(v) for v in value)

    defaults = LightingWeights()
    weights = LightingWeights(**{name: number(name, *bounds, float(getattr(defaults, name))) for name, bounds in _WEIGHT_RANGES.items()})
    light = np.asarray(triple("light_direction", -1e3, 1e3), np.float64)
    if np.linalg.norm(light) < 1e-9:
        raise CorruptFile(f"{where}: values 'light_direction' is zero")
    subshells = summary.get("subshells", 1)
    if not isinstance(subshells, int) or isinstance(subshells, bool) or not 1 <= subshells <= 16:
        raise CorruptFile(f"{where}: 'subshells' must be an integer in [1, 16], got {subshells!r}")
    return FittedFur(
        typeset=typeset,
        fur_colour=triple("fur_colour", 0.0, 8.0),
        skin_colour=triple("skin_colour", 0.0, 8.0),
        exposure=number("exposure", 1e-3, 100.0),
        fur_length=number("fur_length", 1e-3, 1e4),
        comb_tilt=number("comb_tilt", 0.0, math.pi / 2),
        comb_azimuth=number("comb_azimuth", -4 * math.pi, 4 * math.pi, 0.0),
        weights=weights,
        light_direction=tuple(float(v) for v in light / np.linalg.norm(light)),
        subshells=subshells,
        summary=summary,
    )


def _read_json(path: Path) -> dict:
    from .._io import read_bytes

    raw = read_bytes(path, what="fit summary")
    if len(raw) > _MAX_JSON_BYTES:
        raise CorruptFile(f"{path}: {len(raw)} bytes is larger than any fit summary")
    try:
        data = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as error:
        raise CorruptFile(f"{path}: not valid JSON ({str(error).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise CorruptFile(f"{path}: not a JSON object")
    return data


def world_per_texel(model, texels: int) -> float:
    """World units per fur texel on ``model``: the median over its faces of
    sqrt(world area / fur-texture area) (world units per fur-texture repeat) over the
    type set's ``texels`` per repeat."""
    corners = np.asarray(model.positions, np.float64)[np.asarray(model.faces)]
    fur_uv = np.asarray(model.tex_coords, np.float64)[np.asarray(model.face_tex)][..., 2:4]
    world = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=-1)
    a, b = fur_uv[:, 1] - fur_uv[:, 0], fur_uv[:, 2] - fur_uv[:, 0]
    texture = 0.5 * np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    usable = (texture > 1e-12) & (world > 0)
    if not usable.any():
        raise InvalidInput("the model has no face with both a world and a fur-texture area: cannot convert the fitted fur length")
    return float(np.median(np.sqrt(world[usable] / texture[usable]))) / texels


def _combed(normals: np.ndarray, direction: np.ndarray, tilt: float) -> np.ndarray:
    """Unit hair directions leaning ``tilt`` from each normal towards the model's own
    combing direction in the skin plane (any perpendicular where it has none)."""
    n = normals / np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-12)
    along = direction - np.sum(direction * n, axis=-1, keepdims=True) * n
    size = np.linalg.norm(along, axis=-1, keepdims=True)
    axis = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    fallback = np.cross(n, axis)
    fallback /= np.linalg.norm(fallback, axis=-1, keepdims=True)
    tangent = np.where(size > 1e-6, along / np.maximum(size, 1e-12), fallback)
    return (math.cos(tilt) * n + math.sin(tilt) * tangent).astype(np.float32)


@dataclasses.dataclass(frozen=True, eq=False)
class FittedScene:
    """A model wearing a fitted coat: the model (lengths and comb applied) and the
    :class:`~furfit.render.ModelRenderer` options that show the fit."""

    model: object
    typesets: list
    fur_colours: list
    skin_colour: tuple[float, float, float]
    weights: LightingWeights
    exposure: float
    light: tuple[float, float, float, float]
    subshells: int

    def renderer_options(self) -> dict:
        """Keyword arguments of ``ModelRenderer(ctx, scene.model, **options)``; set
        ``exposure`` on the renderer afterwards (:meth:`renderer` does)."""
        return {
            "typesets": self.typesets,
            "fur_colours": self.fur_colours,
            "skin_colour": self.skin_colour,
            "colour_map": np.full((1, 1, 3), 255, np.uint8),
            "weights": self.weights,
            "light": self.light,
            "per_pixel_lighting": True,
        }

    def renderer(self, ctx, **options):
        """A :class:`~furfit.render.ModelRenderer` of this scene (``options`` passed on)."""
        from ._gl_model import ModelRenderer

        renderer = ModelRenderer(ctx, self.model, **{**self.renderer_options(), **options})
        renderer.exposure = self.exposure
        renderer.subshells = self.subshells
        return renderer

    def configure(self, renderer) -> None:
        """Set this scene's colours, lighting and exposure on a renderer made elsewhere
        (the viewer's) from ``self.model`` and ``self.typesets``."""
        from ._gl import make_current, solid_texture

        renderer.fur_colours = list(self.fur_colours)
        renderer.skin_colour = self.skin_colour
        renderer.weights = self.weights
        renderer.exposure = self.exposure
        renderer.light = np.asarray(self.light, np.float64)
        renderer.per_pixel_lighting = True
        renderer.subshells = self.subshells
        make_current(renderer.ctx)
        renderer._colour_map.release()  # the fitted colours are absolute: a white colour map
        renderer._colour_map = solid_texture(renderer.ctx)


def apply_fitted(model, fitted: FittedFur, *, typesets=None) -> FittedScene:
    """``model`` (a :class:`~furfit.model.FurModel`) wearing ``fitted`` (see the module
    docstring): a new model with the fitted length and comb, and the renderer options.
    ``typesets``: the type sets of fur types 1, 2, 3 (default the fitted one for each of
    the model's types), e.g. the demo's tail and ears beside the fitted body."""
    fur_type = np.asarray(model.fur_type)
    furred = fur_type > 0
    if not furred.any():
        raise InvalidInput("the model has no furred vertex (every fur_type is 0): nothing to wear the fitted coat")
    size = int(np.asarray(fitted.typeset.shells).shape[2])
    target = fitted.fur_length * world_per_texel(model, size)
    lengths = np.asarray(model.length, np.float64)
    reference = furred & (fur_type == 1) if (furred & (fur_type == 1)).any() else furred
    mean = float(lengths[reference].mean())
    scaled = lengths * (target / mean) if mean > 0 else np.where(furred, target, 0.0)
    direction = getattr(model, "direction", None)
    direction = model.normals if direction is None else direction
    changes = {"length": scaled.astype(np.float32), "direction": _combed(np.asarray(model.normals, np.float64), np.asarray(direction, np.float64), fitted.comb_tilt)}
    if dataclasses.is_dataclass(model):
        worn = dataclasses.replace(model, **changes)
    else:  # a look-alike (ModelGeometry's duck type)
        worn = copy.copy(model)
        for name, value in changes.items():
            setattr(worn, name, value)
    types = max(1, int(fur_type.max()))
    return FittedScene(
        model=worn,
        typesets=list(typesets) if typesets is not None else [fitted.typeset] * types,
        fur_colours=[fitted.fur_colour] * 3,
        skin_colour=fitted.skin_colour,
        weights=fitted.weights,
        exposure=fitted.exposure,
        light=(*fitted.light_direction, 0.0),
        subshells=fitted.subshells,
    )

"""Stroke analysis: which way a photo's strokes run (the structure tensor) and the comb
azimuths whose hairs project along them."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..render._patch import PatchView
from . import _stats

_LUMA = np.asarray(_stats.LUMA)


#: Below this coherence of an image's structure tensor (1: one stroke direction
#: everywhere, 0: none) its strokes do not say which way the fur is combed (the
#: coherences measured on the bench's targets and the bundled crops: docs/fitting.md).
STROKE_COHERENCE = 0.15


def stroke_orientation(image: np.ndarray, *, sigma: float = 1.5) -> tuple[float, float]:
    """(angle, coherence) of the strokes of an (H, W, 3) image: the angle in [0, π) from
    screen right towards screen up of the direction the luminance varies least along
    (perpendicular to the dominant gradient of the image-wide structure tensor at
    ``sigma`` pixels, ``skimage.feature.structure_tensor``), and that tensor's coherence
    ((Jxx − Jyy)² + 4Jxy²)^½ / (Jxx + Jyy)."""
    from skimage.feature import structure_tensor

    rows_rows, rows_cols, cols_cols = (float(np.mean(a)) for a in structure_tensor(np.asarray(image, np.float64) @ _LUMA, sigma=sigma, order="rc"))
    spread = rows_rows + cols_cols
    coherence = math.hypot(cols_cols - rows_rows, 2.0 * rows_cols) / spread if spread > 0 else 0.0
    gradient = 0.5 * math.atan2(2.0 * rows_cols, cols_cols - rows_rows)  # from +column towards +row (down)
    return float((math.pi / 2 - gradient) % math.pi), float(coherence)


#: Comb azimuths (rad) at which :func:`comb_azimuth_candidates` compares stroke angles.
AZIMUTH_GRID = np.linspace(-np.pi, np.pi, 360, endpoint=False)


@jax.jit
def _screen_hair_angles(view: PatchView, comb_tilt: Float[Array, "n"], fur_length: Float[Array, "n"]) -> Float[Array, "n grid"]:
    """Screen angle (from right towards up) of a hair's top shell from its root, for each
    tilt and length and each azimuth of :data:`AZIMUTH_GRID` (one compilation per view size)."""

    def angle(tilt, length, azimuth):
        scene_ = dataclasses.replace(view, comb_tilt=tilt, fur_length=length, comb_azimuth=azimuth)
        right, up, _ = scene_.camera_basis()
        top = scene_.shell_offsets(16)[-1]
        return jnp.arctan2(top @ up, top @ right)

    over_azimuths = jax.vmap(angle, in_axes=(None, None, 0))
    return jax.vmap(over_azimuths, in_axes=(0, 0, None))(comb_tilt, fur_length, jnp.asarray(AZIMUTH_GRID, jnp.float32))


def comb_azimuth_candidates(view: PatchView, comb_tilt: np.ndarray, fur_length: np.ndarray, stroke: float) -> np.ndarray:
    """(N, 2) comb azimuths (rad) whose hairs, at each of the N tilts and lengths, project
    onto the screen of ``view`` along the angle ``stroke`` (of
    :func:`stroke_orientation`): where a hair's top shell lies from its root
    (``shell_offsets``, the bend of eqs. 3.14–3.16 included) seen through the camera. A
    line's angle is blind to which end is the root, so there are two: column 0 the
    azimuth whose tips point along +``stroke`` on screen, column 1 the one whose tips
    point against it (the best-matched azimuth of each way)."""
    theta = np.asarray(_screen_hair_angles(view, jnp.asarray(comb_tilt, jnp.float32), jnp.asarray(fur_length, jnp.float32)), np.float64)
    along = np.cos(theta - stroke)  # > 0: tips along +stroke
    mismatch = 1.0 - along**2  # sin² of the angle between the lines
    candidates = np.empty((len(theta), 2))
    for column, way in enumerate((along > 0, along <= 0)):
        candidates[:, column] = AZIMUTH_GRID[np.argmin(np.where(way, mismatch, np.inf), axis=1)]
    return candidates

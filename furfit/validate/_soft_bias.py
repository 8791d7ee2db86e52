"""The soft renderer's bias, measured: the fitter's image statistics on soft renders
against the same statistics on discrete-generator + GL renders (``generate_typeset`` then
``render_patch_gl``), seed by seed, on a grid of fur parameters.

For each grid point and statistic, z = (soft mean − GL mean) / (GL seed-to-seed standard
deviation), over ``seeds`` keys a side. Points where the generator draws no hair at all
(thickness below 0.2045: bare skin for every seed, no spread) have no z; the report lists
them with the soft render's mean pixel difference instead. By default both sides use the same keys
(``jax.random.key(seed)``, seeds 0 … n−1): the soft twin then draws the same hairs as the
generator, so the difference of the means carries far less noise than either mean and z
measures the bias itself (a biased twin is no less biased for sharing keys). With
``independent=True`` the soft side uses keys ``10_000 + seed`` instead, the harder test
in which each mean's own noise also enters z (for an unbiased twin |z| is then about
√(2/n)·|N(0, 1)|: 0.4 on average at 8 seeds).
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..fit import image_statistics, reference_draw, statistic_names
from ..model import THESIS_BEND, BendCoefficients, FurParams, GeneratorSettings, place_hairs
from ..render import LightingWeights, PatchView, soft_render_patch
from ..render._soft import DEFAULT_SIGMA

#: The default grid: (d, t, c) at the corners of [0.3, 0.8]³.
SMALL_GRID = tuple(itertools.product((0.3, 0.8), (0.3, 0.8), (0.3, 0.8)))
#: 27 points over [0.2, 0.9]³, the fitting benchmark's box.
FULL_GRID = tuple(itertools.product((0.2, 0.55, 0.9), repeat=3))
_STD_FLOOR = 1e-6  # relative: statistics that do not vary between seeds at all


@dataclasses.dataclass(frozen=True)
class BiasRow:
    """One grid point: the soft and GL statistics' means, the GL spread and z per
    statistic; ``pixel_difference`` the mean |soft − GL| over pixels and seeds (same keys
    only); ``bare``: the discrete generator drew no hair at all for any seed (thickness
    below 0.2045 with the thesis's integer radii), so every GL render is the same bare
    skin, the seed-to-seed spread is 0 and z is undefined."""

    params: tuple[float, float, float]
    soft_mean: np.ndarray
    gl_mean: np.ndarray
    gl_std: np.ndarray
    z: np.ndarray
    pixel_difference: float | None = None
    bare: bool = False

    def summary(self, names: Sequence[str]) -> dict:
        worst = int(np.argmax(np.abs(self.z)))
        return {
            "density": self.params[0],
            "thickness": self.params[1],
            "curliness": self.params[2],
            "mean_abs_z": None if self.bare else float(np.mean(np.abs(self.z))),
            "max_abs_z": None if self.bare else float(np.abs(self.z[worst])),
            "worst_statistic": None if self.bare else names[worst],
            "pixel_difference": self.pixel_difference,
            "bare_skin": self.bare,
        }


def default_statistics() -> tuple[Callable, tuple[str, ...]]:
    """The fitter's statistics (:func:`~furfit.fit.image_statistics`) as (image → vector, names)."""
    names = tuple(f"{group}.{name}" for group, name in statistic_names())
    return image_statistics, names


def measure_bias(
    points: Sequence[tuple[float, float, float]] = SMALL_GRID,
    *,
    seeds: int = 8,
    settings: GeneratorSettings = GeneratorSettings(),
    view: PatchView = PatchView(),
    weights: LightingWeights = LightingWeights(),
    bend: BendCoefficients = THESIS_BEND,
    mode: str = "soft",
    sigma: float = DEFAULT_SIGMA,
    collisions: bool = True,
    independent: bool = False,
    null: bool = False,
    statistics: tuple[Callable, Sequence[str]] | None = None,
    progress: Callable | None = None,
) -> tuple[list[BiasRow], tuple[str, ...]]:
    """The bias table over ``points`` (see the module docstring). ``collisions``: give the
    soft renderer the discrete generator's placement (``place_hairs``) for its key, as the
    fitter does, or leave collisions out. ``null``: put generator + GL renders of the
    independent keys in the soft renderer's place — a perfect twin, so the table shows
    what seed noise alone does to z. ``progress`` wraps the iterable of grid points.
    Returns (rows, statistic names)."""
    independent = independent or null
    stat_fn, names = statistics or default_statistics()
    stat_jit = jax.jit(stat_fn)

    @jax.jit
    def soft_image(key, params, placement):
        return soft_render_patch(key, params, view, settings=settings, weights=weights, bend=bend, mode=mode, sigma=sigma, placement=placement)

    rows = []
    for point in progress(points) if progress else points:
        params = FurParams(*point)
        gl, soft, differences, hair_texels = [], [], [], 0
        for seed in range(seeds):
            key = jax.random.key(seed)
            typeset, gl_images = reference_draw(key, params, (view,), settings=settings, weights=weights, bend=bend)
            hair_texels += int(np.count_nonzero(typeset.shells[..., 2]))  # texels, not hairs: a placed hair may have no disc
            gl_image = jnp.asarray(gl_images[0])
            gl.append(np.asarray(stat_jit(gl_image)))
            soft_key = jax.random.key(10_000 + seed) if independent else key
            if null:
                image = jnp.asarray(reference_draw(soft_key, params, (view,), settings=settings, weights=weights, bend=bend)[1][0])
            else:
                placement = jnp.asarray(place_hairs(soft_key, params, settings=settings).attempt) if collisions else None
                image = soft_image(soft_key, params, placement)
            soft.append(np.asarray(stat_jit(image)))
            if not independent:
                differences.append(float(jnp.mean(jnp.abs(image - gl_image))))
        gl, soft = np.stack(gl).astype(np.float64), np.stack(soft).astype(np.float64)
        gl_mean, soft_mean = gl.mean(axis=0), soft.mean(axis=0)
        gl_std = np.maximum(gl.std(axis=0, ddof=1), _STD_FLOOR * (1.0 + np.abs(gl_mean)))
        difference = float(np.mean(differences)) if differences else None
        rows.append(BiasRow(tuple(float(x) for x in point), soft_mean, gl_mean, gl_std, (soft_mean - gl_mean) / gl_std, difference, hair_texels == 0))
    return rows, tuple(names)


def bias_report(rows: Sequence[BiasRow], names: Sequence[str]) -> dict:
    """``bias_max_z``, ``bias_mean_z`` over all statistics and the points with fur (bare
    skin points have no seed-to-seed spread; they are listed in ``bare_skin_points``
    with their pixel difference), the per-point table and the statistics with the
    largest mean |z| over the grid."""
    furry = [row for row in rows if not row.bare]
    bare = [{"params": list(row.params), "pixel_difference": row.pixel_difference} for row in rows if row.bare]
    if not furry:
        return {"bias_max_z": None, "bias_mean_z": None, "table": [row.summary(names) for row in rows], "worst_statistics": [], "bare_skin_points": bare}
    z = np.abs(np.stack([row.z for row in furry]))
    by_statistic = z.mean(axis=0)
    order = np.argsort(by_statistic)[::-1][:8]
    return {
        "bias_max_z": float(z.max()),
        "bias_mean_z": float(z.mean()),
        "table": [row.summary(names) for row in rows],
        "worst_statistics": [{"statistic": names[i], "mean_abs_z": float(by_statistic[i]), "max_abs_z": float(z[:, i].max())} for i in order],
        "bare_skin_points": bare,
    }

"""Renders of a fit: the soft and GL renders at the photo crop's scale, and the loss along
each fitted fur parameter."""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax.numpy as jnp
import numpy as np

from ..render._patch import PatchView
from ._fit import FitResult
from ._problem import box_downsample, compiled_steps, render_maps, with_variance_low
from ._space import BOUNDS, FUR


def _render_at(result: FitResult, view: PatchView, render: Callable) -> np.ndarray:
    """``render(view)`` at ``result.problem.supersample`` samples per pixel side, box-filtered to ``view``'s size."""
    s = result.problem.supersample
    big = dataclasses.replace(view, height=view.height * s, width=view.width * s, pixels_per_texel=float(view.pixels_per_texel) * s)
    return np.asarray(box_downsample(jnp.asarray(render(big)), s), np.float32)


def soft_render(result: FitResult, height: int | None = None, width: int | None = None) -> np.ndarray:
    """The soft render of the fit at the photo crop's scale (default size: the crop's),
    with the fit's first hair pool and its collision outcome."""
    from ..render._soft import soft_shell_maps

    problem = result.problem
    key = problem.pool_keys(result.key)[0]
    settings = dataclasses.replace(problem.settings, coat=result.coat)  # the coat stage's coat, if any
    placement = collision_outcome(result, settings)
    maps = with_variance_low(soft_shell_maps(key, result.params, settings=settings, placement=placement), result.values["variance_low"], problem.settings)
    weights = result.weights
    return _render_at(result, result.view(height, width), lambda view: render_maps(maps, view, weights, problem.bend))


def collision_outcome(result: FitResult, settings) -> jnp.ndarray | None:
    """The fit's collision outcome (fig. 4.5: the attempt of each hair its first pool
    placed) where ``settings`` draw the hairs it was made for — the same draw settings as
    the fit's (``GeneratorSettings.thesis``: eq. 4.1's cap, the clumping, …; a coat's
    ``guard_hairs`` or ``clumping`` change them) — else ``None`` (every hair's first attempt)."""
    problem = result.problem
    return jnp.asarray(result.placement[0]) if problem.collisions and settings.thesis == problem.settings.thesis else None


def gl_render(typeset, result: FitResult, *, height: int | None = None, width: int | None = None, ctx=None, subshells: int | None = None, view: PatchView | None = None) -> np.ndarray:
    """The GL render (``render_patch_gl``) of ``typeset`` — the discrete type set at the
    fit — in the fitted scene at the photo crop's scale (default size: the crop's), with
    ``subshells`` geometric shells per layer (default: the coat stage's choice, else 1).
    ``view``: that scene with other colours, exposure or length (the coat stage's channel
    bases), instead of ``result.view(height, width)``."""
    from ..render._gl import render_patch_gl

    weights = result.weights
    subshells = fitted_subshells(result) if subshells is None else subshells
    view = result.view(height, width) if view is None else view
    return _render_at(result, view, lambda big: render_patch_gl(typeset, big, weights=weights, bend=result.problem.bend, ctx=ctx, subshells=subshells))


def fitted_subshells(result: FitResult) -> int:
    """The geometric shells per texture layer the fit is drawn with: the coat stage's
    choice (``coat_fit["chosen"]["subshells"]``), else 1 (the thesis's drawing)."""
    return int(((result.coat_fit or {}).get("chosen") or {}).get("subshells", 1))


def loss_slices(result: FitResult, *, points: int = 9, half_width: float = 0.25) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """For each fitted fur parameter, (values, losses): the loss (mean squared residual)
    along that parameter through the fit, everything else held (hair pools and collision
    correction included) — a picture of how well the statistics pin it. Every point in one
    compiled call (``residual_curve``)."""
    args = result.residual_args()
    grid, points_x = {}, []
    for n, name in enumerate(result.problem.free):
        if name not in FUR:
            continue
        centre = result.values[name]
        grid[name] = np.linspace(max(0.01, centre - half_width), min(0.99, centre + half_width), points)
        for value in grid[name]:
            x = np.array(result.x, np.float32)
            x[n] = BOUNDS[name].to_free(value)
            points_x.append(x)
    if not points_x:
        return {}
    # Every point's residuals in one compiled call (lax.map: the same residuals, one after another).
    residuals = np.asarray(compiled_steps(result.problem).residual_curve(jnp.asarray(np.stack(points_x)), args))
    losses = np.array([np.mean(r**2) for r in residuals], np.float64)
    return {name: (values, losses[k * points : (k + 1) * points]) for k, (name, values) in enumerate(grid.items())}

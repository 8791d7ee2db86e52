"""The reference pipeline every check and correction compares with: a discrete type set
(``generate_typeset``) drawn by the GL renderer (``render_patch_gl``) and reduced to the
fitter's statistics. The fitter's ``"gl"`` correction, the validation benches, the soft
renderer's bias and the curliness studies all draw through :func:`reference_images`."""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..model._bend import THESIS_BEND, BendCoefficients
from ..model._params import FurParams, GeneratorSettings
from ..render._shading import LightingWeights
from . import _stats
from ._problem import Problem, box_downsample, supersampled
from ._space import fur_at


def reference_draw(
    key, params: FurParams, views: Sequence, *, settings: GeneratorSettings, weights: LightingWeights = LightingWeights(),
    bend: BendCoefficients = THESIS_BEND, supersample: int = 1, ctx=None,
):
    """(type set, images): the discrete type set of ``key`` (a key or an integer seed) at
    ``params`` and ``settings``, and its (views, H, W, 3) float32 images drawn by
    ``render_patch_gl`` in every ``PatchView`` of ``views`` at ``supersample``² samples a
    pixel, box-filtered to the view's size. ``ctx``: the GL context (default: the
    process's one shared context)."""
    from ..model import generate_typeset
    from ..render import render_patch_gl

    typeset = generate_typeset(key, params, settings=settings)
    weights = jax.tree_util.tree_map(np.asarray, weights)
    images = []
    for view in views:
        big = jax.tree_util.tree_map(np.asarray, supersampled(view, supersample))
        images.append(np.asarray(box_downsample(jnp.asarray(render_patch_gl(typeset, big, weights=weights, bend=bend, ctx=ctx)), supersample)))
    return typeset, np.asarray(images, np.float32)


def reference_images(key, params: FurParams, views: Sequence, *, settings: GeneratorSettings, **draw) -> np.ndarray:
    """The images of :func:`reference_draw` (``draw``: its other keywords)."""
    return reference_draw(key, params, views, settings=settings, **draw)[1]


def reference_statistics(key, params: FurParams, views: Sequence, *, settings: GeneratorSettings, shading: bool = False, **draw) -> np.ndarray:
    """The statistic vectors (:func:`~furfit.fit._stats.image_statistics`) of
    :func:`reference_images` (``draw``: its keywords), the views' concatenated."""
    images = reference_images(key, params, views, settings=settings, **draw)
    return np.concatenate([np.asarray(_stats.image_statistics_jit(jnp.asarray(image), shading=shading)) for image in images])


def gl_renders(problem: Problem, jobs: Sequence[tuple], base: np.ndarray, *, ctx=None) -> np.ndarray:
    """(jobs, views, H, W, 3): for each (key, full) of ``jobs`` the :func:`reference_images`
    of that key at the fur parameters and variance range of ``full``
    (:meth:`Problem.settings_at`) in every view of the problem at ``full``/``base``, at the
    problem's supersampling."""
    images = []
    for key, full in jobs:
        _, views, weights = problem.scenes(jnp.asarray(full), jnp.asarray(base))
        images.append(reference_images(key, fur_at(full), views, settings=problem.settings_at(full), weights=weights, bend=problem.bend, supersample=problem.supersample, ctx=ctx))
    return np.asarray(images, np.float32)


def gl_pool_renders(problem: Problem, key, full: np.ndarray, base: np.ndarray, *, pools: int | None = None, ctx=None) -> np.ndarray:
    """(pools, views, H, W, 3): :func:`gl_renders` of the fitter's own hair pools
    (``problem.pool_keys(key)``, the soft model's hairs; or ``pools`` keys split from
    ``key``) at ``full`` — the ``"gl"`` correction's images."""
    keys = problem.pool_keys(key) if pools is None else jax.random.split(key, pools)
    return gl_renders(problem, [(pool_key, full) for pool_key in keys], base, ctx=ctx)

"""The one multi-start least-squares solver of every fit (photo, furry-sphere lighting, bend
curves): optimistix's Levenberg–Marquardt from several starts at once under ``vmap``, each
start's outcome reported as an ``optx.RESULTS`` member, and one rule for which start wins."""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

#: The optimistix outcomes a solve can report, by name (those this optimistix has).
RESULT_NAMES: tuple[str, ...] = tuple(name for name in (
    "successful", "max_steps_reached", "nonlinear_max_steps_reached", "nonlinear_divergence", "nonfinite",
    "singular", "breakdown", "stagnation", "conlim", "nonfinite_input",
) if hasattr(optx.RESULTS, name))  # fmt: skip


def result_index(result) -> jax.Array:
    """Index into :data:`RESULT_NAMES` of an optimistix result (traceable; ``len(RESULT_NAMES)``
    for an outcome not listed), found by comparing with each member."""
    matches = jnp.stack([result == getattr(optx.RESULTS, name) for name in RESULT_NAMES])
    return jnp.where(matches.any(axis=0), jnp.argmax(matches, axis=0), len(RESULT_NAMES))


def result_item(index: int):
    """The ``optx.RESULTS`` member of :func:`result_index`'s ``index`` (``None`` if unlisted)."""
    return getattr(optx.RESULTS, RESULT_NAMES[int(index)]) if 0 <= int(index) < len(RESULT_NAMES) else None


def result_name(index: int) -> str:
    """The name of :func:`result_index`'s ``index`` (``successful``, ``nonlinear_max_steps_reached``, …)."""
    return RESULT_NAMES[int(index)] if 0 <= int(index) < len(RESULT_NAMES) else f"unknown({int(index)})"


def least_squares_starts(residuals: Callable, x0s, args, *, max_steps: int, rtol: float, atol: float, args_axes=None):
    """Levenberg–Marquardt on ``residuals(x, args)`` (a pytree of arrays) from every start of
    ``x0s`` (a pytree whose leaves have a leading starts axis), all at once under ``vmap``,
    ``throw=False``; ``args_axes`` the ``vmap`` axes of ``args`` (``None``: shared by every
    start). Traceable: jit the caller. Returns per start (value, residuals at it, steps,
    :func:`result_index` of its outcome)."""
    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol)

    def one(x0, args):
        solution = optx.least_squares(residuals, solver, x0, args=args, max_steps=max_steps, throw=False)
        return solution.value, residuals(solution.value, args), solution.stats["num_steps"], result_index(solution.result)

    return jax.vmap(one, in_axes=(0, args_axes))(x0s, args)


def rank_starts(losses) -> np.ndarray:
    """Indices of the starts, best first: finite losses before non-finite ones (a failed start
    never replaces a finite one), then by loss; ties keep their order."""
    losses = np.asarray(losses, np.float64)
    return np.argsort(np.where(np.isfinite(losses), losses, np.inf), kind="stable")

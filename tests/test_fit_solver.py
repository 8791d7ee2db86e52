"""The one multi-start solver (furfit.fit._solver): Levenberg–Marquardt from several starts
under vmap, outcomes as optx.RESULTS members by name, and the ranking every fit uses."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from furfit.fit import RESULT_NAMES, least_squares_starts, rank_starts, result_name
from furfit.fit._solver import result_item


def test_starts_converge_and_report_their_outcome_by_name():
    """r(x) = x − c from three starts: each reaches c; a generous budget is "successful",
    one step is "nonlinear_max_steps_reached" — and the names map back to RESULTS members."""
    c = jnp.array([0.3, -1.2])
    x0s = jnp.array([[0.0, 0.0], [2.0, 1.0], [-3.0, 4.0]])

    def run(steps):
        return jax.jit(lambda x0s: least_squares_starts(lambda x, _: (x - c) ** 3 + (x - c), x0s, None, max_steps=steps, rtol=1e-6, atol=1e-6))(x0s)

    values, residuals, steps, codes = run(100)
    np.testing.assert_allclose(np.asarray(values), np.broadcast_to(np.asarray(c), (3, 2)), atol=1e-3)
    assert [result_name(code) for code in codes] == ["successful"] * 3
    assert result_item(codes[0]) == optx.RESULTS.successful
    _, _, steps, codes = run(1)
    assert "nonlinear_max_steps_reached" in {result_name(code) for code in codes}
    assert result_name(len(RESULT_NAMES)) == f"unknown({len(RESULT_NAMES)})" and result_item(len(RESULT_NAMES)) is None


def test_rank_puts_finite_losses_first_then_by_loss():
    assert list(rank_starts([np.nan, 2.0, np.inf, 1.0, 2.0])) == [3, 1, 4, 0, 2]

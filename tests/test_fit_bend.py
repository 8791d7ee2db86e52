"""Refitting eqs. 3.14/3.15 with optimistix: the acceptance bounds for N = 16, the error
report against a float64 loop, recovering a known quadratic, the result object on
failure, gradients, and the thesis's tip at f = 1 (N = 10, i = 1..N)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from furfit._errors import InvalidInput
from furfit.fit import bend_curves, bend_error_report, fit_bend_coefficients, match_thesis
from furfit.fit._bend_fit import _residuals
from furfit.model import THESIS_BEND, BendCoefficients, ControlPointBend, PolynomialBend, summation_curve
from test_model_bend_families import loop_errors

SHELLS = 16


@pytest.fixture(scope="module", params=[0, 1], ids=["i=0..N-1", "i=1..N"])
def fits(request):
    base = request.param
    refit = fit_bend_coefficients(shells=SHELLS, index_base=base)
    poly = fit_bend_coefficients(shells=SHELLS, index_base=base, family="poly", objective="curve")
    return base, refit, poly


def test_acceptance_refit_halves_and_poly_twentieths_the_thesis_error(fits):
    base, refit, poly = fits
    assert refit.succeeded and poly.succeeded, (refit.result_name, poly.result_name)
    thesis = bend_error_report(THESIS_BEND, shells=SHELLS, index_base=base).max_endpoint_error
    assert bend_error_report(refit.bend, shells=SHELLS, index_base=base).max_endpoint_error <= 0.5 * thesis
    assert bend_error_report(poly.bend, shells=SHELLS, index_base=base).max_endpoint_error <= thesis / 20


def test_error_report_matches_float64_loop(fits):
    base, refit, _ = fits
    for bend in (THESIS_BEND, refit.bend):
        a, b, c, d = (float(x) for x in bend.as_tuple())

        def tip(f):
            return (a * f - b * f * f, 1.0 - c * f - d * f * f)

        def curve(f, u):
            wind, hair = tip(f)
            return (wind * u * u, hair * u * u + u * (1.0 - u))

        report = bend_error_report(bend, shells=SHELLS, index_base=base)
        ends, curves, lengths = loop_errors(tip, curve, SHELLS, base, report.forces)
        np.testing.assert_allclose(report.endpoint, ends, atol=2e-6)
        np.testing.assert_allclose(report.curve, curves, atol=2e-6)
        np.testing.assert_allclose(report.length, lengths, atol=2e-6)
        assert report.rms_endpoint_error == pytest.approx(float(np.sqrt(np.mean(ends**2))), abs=2e-6)


def test_fit_recovers_a_known_quadratic():
    known = BendCoefficients(a=0.7, b=0.15, c=0.05, d=0.3)
    forces = np.linspace(0.0, 1.0, 101)
    samples = bend_curves(known, forces, SHELLS)
    for objective in ("endpoint", "curve"):
        fit = fit_bend_coefficients(shells=SHELLS, forces=forces, objective=objective, target=samples)
        assert fit.succeeded
        np.testing.assert_allclose(fit.bend.as_tuple(), known.as_tuple(), atol=2e-5)
        assert fit.loss < 1e-9


def test_refit_agrees_with_float64_linear_least_squares(fits):
    base, refit, _ = fits
    forces = np.linspace(0.0, 1.0, 101)
    tips = np.array([summation_curve(float(f), SHELLS, index_base=base) for f in forces])[:, :, -1].astype(np.float64)
    # Wx = a f − b f² and 1 − Hx = c f + d f² are each linear in two unknowns.
    a, b = np.linalg.lstsq(np.stack([forces, -forces**2], 1), tips[:, 0], rcond=None)[0]
    c, d = np.linalg.lstsq(np.stack([forces, forces**2], 1), 1.0 - tips[:, 1], rcond=None)[0]
    np.testing.assert_allclose(refit.bend.as_tuple(), (a, b, c, d), atol=5e-6)


def test_failed_fit_is_reported_not_nan():
    fit = fit_bend_coefficients(shells=SHELLS, index_base=0, max_steps=1)
    assert not fit.succeeded
    assert fit.result_name == "nonlinear_max_steps_reached"
    assert np.all(np.isfinite(fit.bend.as_tuple()))


def test_control_point_fit_improves_the_curve():
    fit = fit_bend_coefficients(shells=SHELLS, objective="curve", control_point=True)
    assert fit.succeeded and isinstance(fit.bend, ControlPointBend)
    halfway = fit_bend_coefficients(shells=SHELLS, objective="curve")
    assert (
        bend_error_report(fit.bend, shells=SHELLS).max_curve_error
        < 0.5 * bend_error_report(halfway.bend, shells=SHELLS).max_curve_error
    )


@pytest.mark.parametrize(
    "bend",
    [THESIS_BEND, ControlPointBend(THESIS_BEND, jnp.zeros(2), jnp.zeros(2)), PolynomialBend(jnp.zeros((3, 4)), jnp.zeros((3, 4)))],
    ids=["quadratic", "control", "poly"],
)
def test_objective_gradients_are_finite(bend):
    forces = jnp.linspace(0.0, 1.0, 11)
    wind, hair = summation_curve(forces, SHELLS, index_base=1)
    u = jnp.arange(SHELLS + 1) / SHELLS
    bend = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), bend)

    def loss(b):
        dw, dh = _residuals(b, (forces, u, wind, hair))
        return jnp.sum(dw**2) + jnp.sum(dh**2)

    grads = jax.grad(loss)(bend)
    leaves = jax.tree.leaves(grads)
    assert all(np.all(np.isfinite(leaf)) for leaf in leaves)
    assert any(np.any(np.asarray(leaf) != 0) for leaf in leaves)


def test_thesis_tip_at_full_force_is_ten_shells_from_one():
    """a − b and 1 − c − d are the N = 10, i = 1..N summation's tip at f = 1 to 6 digits."""
    (match,) = match_thesis(shells=(10,), index_bases=(1,), force_ranges=((0.0, 1.0),), objectives=("endpoint",))
    assert match.tip_at_one < 1e-6
    assert match.distance > 0.01  # ... but no least-squares refit reproduces the interior


def test_bad_fit_arguments_are_rejected():
    with pytest.raises(InvalidInput, match="endpoint"):
        fit_bend_coefficients(family="poly", objective="endpoint")
    with pytest.raises(InvalidInput, match="shells"):
        fit_bend_coefficients(shells=0)
    with pytest.raises(InvalidInput, match="forces"):
        fit_bend_coefficients(forces=[0.0, 3.0])
    with pytest.raises(InvalidInput, match="family"):
        fit_bend_coefficients(family="cubic")
    with pytest.raises(InvalidInput, match="target"):
        fit_bend_coefficients(shells=4, forces=[0.0, 1.0], target=(np.zeros((2, 3)), np.zeros((2, 3))))

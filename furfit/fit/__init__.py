"""Fitting with optimistix: fur parameters, colour and lighting weights to photos, and
the bend-curve coefficients to the summation curves."""

# --- bend-curve refit (issue 4) ---
from ._bend_fit import BendErrors, BendFit, ThesisMatch, bend_curves, bend_error_report, fit_bend_coefficients, match_thesis
# --- photo fitting (issue 6) ---

"""Fitting with optimistix: fur parameters, colour and lighting weights to photos, and
the bend-curve coefficients to the summation curves."""

# --- bend-curve refit (issue 4) ---
from ._bend_fit import BendErrors, BendFit, ThesisMatch, bend_curves, bend_error_report, fit_bend_coefficients, match_thesis
# --- photo fitting (issue 6) ---
from ._identify import identifiability, validate, validate_lighting
from ._photo import BUNDLED_PHOTOS, FIT_SETTINGS, FitOptions, FitResult, bundled_photo, fit_default_photo, fit_photo, fit_photos, free_parameters
from ._sphere import SphereLightingFit, fit_sphere_lighting, format_sphere_lighting, gl_sphere_target, sphere_views, validate_sphere_lighting
from ._stats import flatten_statistics, shading_statistics, statistic_names, statistic_scales, texture_statistics

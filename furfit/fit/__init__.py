"""Fitting with optimistix: fur parameters, colour and lighting weights to photos, and
the bend-curve coefficients to the summation curves (validation: :mod:`furfit.validate`)."""

# --- bend-curve refit (issue 4) ---
from ._bend_fit import BendErrors, BendFit, ThesisMatch, bend_curves, bend_error_report, default_forces, fit_bend_coefficients, match_thesis
# --- photo fitting (issue 6) ---
from ._coat import fit_coat, solve_colours
from ._curliness import curl_design
from ._exported import CompileCount, PersistentStep
from ._fit import FitOptions, FitResult, fit_default_photo, fit_photo, fit_photos
from ._input import BUNDLED_PHOTOS, bundled_photo, crop_image
from ._noise import whitening
from ._reference import reference_draw, reference_images, reference_statistics
from ._regression import ridge_loo
from ._renders import gl_render, loss_slices, soft_render
from ._solver import RESULT_NAMES, least_squares_starts, rank_starts, result_name
from ._space import FIT_SETTINGS, FUR, NAMES, free_parameters
from ._sphere import SphereLightingFit, fit_sphere_lighting
from ._write import COMPARE_LABELS, folder_names, write_fit
from ._stats import flatten_statistics, image_statistics, shading_statistics, statistic_names, statistic_scales, texture_statistics
# --- a photo library on Dask (issue 20) and the held-out real-photo judge (issue 18) ---
from ._batch import BatchSummary, PhotoJob, fit_batch, photo_hash, read_table, write_table
from ._judge import PHOTOS, HeldOutCrop, colour_delta_e, floor, texture_distance

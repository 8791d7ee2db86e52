"""Validation without inverse crime: the fitter on discrete-generator + GL targets
(``furfit bench fit``), what its statistics identify, the lighting fits on patches and
furry spheres, and the soft renderer's bias against GL (``furfit bench soft --bias``)."""

from ._bench import BENCH_VIEW, COAT_TARGETS, DEFAULT_SCENE, NUISANCE_CHECKED, NUISANCE_KNOWABLE, TOP_VIEW, format_lighting, format_table, validate, validate_lighting
from ._identify import curliness_regression_error, format_identifiability, identifiability, identifiability_table
from ._soft_bias import FULL_GRID, SMALL_GRID, BiasRow, bias_report, measure_bias
from ._sphere import format_sphere_lighting, gl_sphere_target, sphere_model, sphere_views, validate_sphere_lighting

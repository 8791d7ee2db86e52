"""The fur model: type-set generator (FurMak), furry meshes and dynamics.

Public names are re-exported here from the private modules.
"""

from ._bend import THESIS_BEND, BendCoefficients, bend_offset, local_bend
from ._params import (
    PRESETS,
    FurParams,
    GeneratorSettings,
    Hairs,
    dominance,
    hair_count,
    preset,
    sample_hairs,
    shell_heights,
    shellify,
    shellify_tangent,
    taper,
)

# --- generator (issue 2) ---
# --- furry models (issue 3) ---
# --- dynamics and summation curves (issue 4) ---

"""The fur model: type-set generator (FurMak), furry meshes and dynamics.

Public names are re-exported here from the private modules.
"""

from ._bend import THESIS_BEND, BendCoefficients, bend_offset, local_bend
from ._params import (
    PRESETS,
    Coat,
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
from ._generator import Placement, fur_weight, generate_typeset, place_hairs, requested_hairs
from ._typeset import TypeSet, load_typeset, save_typeset, typeset_bytes
# --- furry models (issue 3) ---
from ._creature import animated_creature, demo_creature
from ._fo import load_fo, read_fo, save_fo
from ._mesh import (
    BALD,
    WHISKER_DTYPE,
    ByDistance,
    ByHeight,
    ByRegion,
    CubeFrame,
    FurModel,
    MeshInput,
    Painted,
    PrepareReport,
    build_edges,
    load_mesh,
    prepare_mesh,
    vertex_values,
    with_fur,
)
# --- dynamics and summation curves (issue 4) ---
from ._bend import BendFamily, ControlPointBend, ExactBend, PolynomialBend
from ._dynamics import DynamicsConstants, DynamicsState, dynamics_step, gust_components, gust_wind, summation_curve, von_karman_spectrum
# --- skinned, animated models (issue 19) ---
from ._gltf import GltfMesh, bind_rig, load_gltf, prepare_gltf, skinned_glb
from ._skin import Animation, Channel, Rig, normalise_weights, skin_vertices

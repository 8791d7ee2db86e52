"""Rendering: the shading equations, the flat-patch scene, the JAX soft-shell renderer
and the ModernGL renderer/viewer."""

from ._context import create_context
from ._patch import PatchView
from ._shading import (
    FIG_5_9_WEIGHTS,
    LightingWeights,
    bent_hair_direction,
    decode_normal,
    existence_threshold,
    fur_light,
    fur_over_fur_shadow,
    hair_tangent,
    half_vector,
    kajiya_diffuse,
    kajiya_specular,
    lambert,
    light_factor,
    object_over_fur_shadow,
    project_to_normal_plane,
    root_occlusion,
    skin_light,
)

# --- soft renderer (issue 5) ---
from ._soft import SoftMaps, render_patch_soft, sample_wrapped, soft_render_patch, soft_shell_maps
from ._soft_sphere import SphereView, render_sphere_soft
# --- GL renderer and viewer (issue 7) ---
from ._gl import TypeSetTextures, default_context, render_patch_gl
from ._gl_model import ModelGeometry, ModelRenderer, OrbitCamera, Whiskers, select_fins
from ._viewer import ViewerApp, ViewerControls, pick_ray, pick_vertex, ray_sphere_discriminant, run_viewer
# --- the fitted-fur bundle (issue 18) ---
from ._fitted import FittedFur, FittedScene, apply_fitted, fitted_from_summary, load_fitted, world_per_texel

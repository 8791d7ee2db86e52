"""The furry-sphere lighting fit validated without inverse crime: targets are discrete type
sets on a prepared sphere mesh drawn by the GL model renderer (:func:`gl_sphere_target`),
never by the soft renderer :func:`~furfit.fit.fit_sphere_lighting` optimises (the
conventions both sides share are in ``furfit/fit/_sphere.py``'s docstring)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .._errors import InvalidInput
from ..fit import FIT_SETTINGS, fit_sphere_lighting
from ..fit._sphere import MASK_RADIUS, WEIGHT_NAMES, check_sphere_view
from ._bench import LIGHT_SEED, LIGHTING_FUR, WARMUP_SEED, random_weights

#: Icosphere subdivisions of the GL target's mesh (2562 vertices, 5120 faces).
SUBDIVISIONS = 4


def _comb_directions(normals: np.ndarray, tilt: float, azimuth: float) -> np.ndarray:
    """The soft sphere's combed hair direction at unit ``normals`` (V, 3) (see
    ``render_sphere_soft``); at the poles (east undefined) the hair stays on the normal."""
    east = np.stack([normals[:, 2], np.zeros(len(normals)), -normals[:, 0]], axis=1)  # y × n
    size = np.linalg.norm(east, axis=1, keepdims=True)
    east = np.where(size > 1e-9, east / np.maximum(size, 1e-300), 0.0)
    north = np.cross(normals, east)
    tangent = math.cos(azimuth) * east + math.sin(azimuth) * north
    tilt_ = np.where(size[:, 0] > 1e-9, tilt, 0.0)[:, None]
    return np.cos(tilt_) * normals + np.sin(tilt_) * tangent


def sphere_model(view, size: int):
    """The unit furry sphere matching ``view`` for fur maps of ``size`` texels (see the
    module docstring): a ``FurModel`` from ``prepare_mesh`` with the view's comb."""
    import trimesh

    from ..model import prepare_mesh, with_fur
    from ..model import CubeFrame

    mesh = trimesh.creation.icosphere(subdivisions=SUBDIVISIONS, radius=1.0)
    texels_per_unit = float(view.radius) / float(view.pixels_per_texel)
    side = CubeFrame.around(np.asarray(mesh.vertices)).side
    model, _ = prepare_mesh(mesh, sfact=texels_per_unit * side / size, length=float(view.fur_length) / texels_per_unit)
    direction = _comb_directions(np.asarray(model.normals, np.float64), float(view.comb_tilt), float(view.comb_azimuth))
    return with_fur(model, direction=direction)


def gl_sphere_target(typeset, view, *, weights=None, fins: bool = True, ctx=None) -> np.ndarray:
    """The furry sphere of ``view`` (a :class:`~furfit.render.SphereView`) with the type
    set ``typeset`` drawn by GL (``ModelRenderer``, per-pixel lighting, fins on): the
    target the sphere fit is validated on. ``weights``: the
    :class:`~furfit.render.LightingWeights` (default the listing's); ``fins``: draw the
    silhouette fins (eq. 3.1; off only to measure what they change). Returns (H, W, 3)
    float32 in [0, 1], row 0 at the top."""
    from ..render import LightingWeights, ModelRenderer, OrbitCamera, default_context

    check_sphere_view(view)
    weights = LightingWeights() if weights is None else weights
    ctx = default_context() if ctx is None else ctx
    size = int(np.asarray(typeset.shells).shape[1])
    model = sphere_model(view, size)
    light = np.asarray(view.light_direction, np.float64)
    distance = 4.0  # world units: the eye beyond the fur; only near/far depend on it
    half = view.height / (2.0 * float(view.radius))
    camera = OrbitCamera(distance=distance, yaw=0.0, pitch=0.0, orthographic=True, fov_y=2.0 * math.atan(half / distance), near=0.5, far=8.0)
    renderer = ModelRenderer(
        ctx, model, [typeset], camera=camera, light=(*(light / np.linalg.norm(light)), 0.0), weights=weights,
        fur_colours=[tuple(float(c) for c in np.asarray(view.fur_colour))], skin_colour=tuple(float(c) for c in np.asarray(view.skin_colour)),
        dynamics=False, per_pixel_lighting=True, background=tuple(float(c) for c in np.asarray(view.background)),
        lod=False,  # every layer: the fitter's GL targets stay exact (issue 19's LOD is the viewer's)
    )  # fmt: skip
    try:
        renderer.exposure = float(view.exposure)
        renderer.show_fins = bool(fins)
        renderer.step()
        return renderer.render_image((view.width, view.height))
    finally:
        renderer.release()


def _lit(view, light) -> object:
    light = np.asarray(light, np.float64)
    return dataclasses.replace(view, light_direction=np.asarray(light / np.linalg.norm(light), np.float32))


def sphere_views():
    """The validation's views: a 128 × 128 sphere of radius 48 pixels at 0.25 pixels per
    texel (192 texels: the disc holds about two tiles of the type set), fur 16 texels long,
    combed down 1 rad, dark skin under lighter fur, exposure 2.5 (the brightest pixels
    just below 1); under three lights (camera space): the listing's (1, 1, 1), from the
    side (0.9, 0, 0.44) and from lower right (1, −1, 1) — one light does not tell the
    diffuse, Lambert and specular weights apart (Cramér–Rao sd ≈ 0.1 each, see
    :func:`validate_sphere_lighting`'s ``single_light``), three bring them to ≈ 0.03."""
    import jax.numpy as jnp

    from ..render import SphereView

    view = SphereView(pixels_per_texel=0.25, fur_length=16.0, exposure=2.5, skin_colour=jnp.array([0.12, 0.08, 0.06]))
    return tuple(_lit(view, light) for light in ((0.577, 0.577, 0.577), (0.9, 0.0, 0.44), (0.577, -0.577, 0.577)))


def validate_sphere_lighting(*, cases: int = 6, seed: int = 0, pools: int = 2, progress=None) -> dict:
    """Fit the lighting weights to GL furry-sphere targets without inverse crime:
    ``cases`` random true weight sets (as ``validate_lighting`` draws them), each on a
    discrete type set of ``LIGHTING_FUR`` with an unseen seed drawn by
    :func:`gl_sphere_target` in the three :func:`sphere_views`, fitted jointly by
    :func:`fit_sphere_lighting` with the fitter's own key ``jax.random.key(seed)``.

    Returns a JSON-able dict: per weight ``mae`` and ``max_error``, ``all_within_0.05``
    (share of cases with all four weights within 0.05), the exponent's median relative
    error, ``seconds_per_fit`` (after one compiling fit, ``compile_seconds``), the median
    Cramér–Rao sd per weight under the three lights and under the first light alone
    (``single_light``, with its Jacobian condition number), and ``rows``."""
    import time

    import jax

    from ..model import generate_typeset
    from ..render import LightingWeights

    if not isinstance(cases, int) or not 1 <= cases <= 1000:
        raise InvalidInput(f"cases must be an integer in [1, 1000], got {cases!r}")
    report = progress or (lambda stage, done, total: None)
    ctx = None  # the process's shared GL context
    views = sphere_views()
    fur = LIGHTING_FUR
    truths = random_weights(cases)
    key = jax.random.key(seed)

    def target(weights, typeset_seed):
        typeset = generate_typeset(typeset_seed, fur, settings=FIT_SETTINGS)
        return np.stack([gl_sphere_target(typeset, view, weights=weights, ctx=ctx) for view in views])

    report("compile", 0, 1)
    warm = fit_sphere_lighting(target(LightingWeights(), WARMUP_SEED + 1), fur, views, key=key, pools=pools)
    single = fit_sphere_lighting(target(LightingWeights(), WARMUP_SEED + 1)[:1], fur, views[:1], key=key, pools=pools)
    rows, seconds = [], 0.0
    for i, truth in enumerate(truths):
        report("fits", i, cases)
        images = target(truth, LIGHT_SEED + 1000 + i)
        t0 = time.perf_counter()
        fit = fit_sphere_lighting(images, fur, views, key=key, pools=pools)
        seconds += time.perf_counter() - t0
        rows.append(
            {
                "truth": {n: float(getattr(truth, n)) for n in WEIGHT_NAMES},
                "fitted": {n: fit.values[n] for n in WEIGHT_NAMES},
                "loss": fit.loss,
                "result": fit.result,
                "steps": fit.steps,
                "sd": fit.sd,
            }
        )
    names = WEIGHT_NAMES[:4]
    errors = np.array([[abs(row["fitted"][n] - row["truth"][n]) for n in names] for row in rows])
    return {
        "cases": cases,
        "fur": fur.as_dict(),
        "view": {"height": views[0].height, "width": views[0].width, "radius": float(views[0].radius), "pixels_per_texel": float(views[0].pixels_per_texel), "fur_length": float(views[0].fur_length), "mask_radius": MASK_RADIUS},
        "lights": [np.asarray(v.light_direction).round(3).tolist() for v in views],
        "pools": pools,
        "mae": {n: float(errors[:, i].mean()) for i, n in enumerate(names)},
        "max_error": {n: float(errors[:, i].max()) for i, n in enumerate(names)},
        "all_within_0.05": float((errors.max(axis=1) <= 0.05).mean()),
        "exponent_relative_error": float(np.median([abs(r["fitted"]["exponent"] / r["truth"]["exponent"] - 1.0) for r in rows])),
        "cramer_rao_sd": {n: float(np.median([r["sd"][n] for r in rows])) for n in WEIGHT_NAMES},
        "single_light": {"condition": single.condition, "cramer_rao_sd": single.sd},
        "seconds_per_fit": seconds / cases,
        "compile_seconds": max(0.0, warm.seconds - seconds / cases),
        "results": sorted({row["result"] for row in rows}),
        "rows": rows,
    }


def format_sphere_lighting(table: dict) -> str:
    """The sphere lighting bench as a human-readable table."""
    lines = ["furry-sphere targets (GL model renderer), lights " + ", ".join(str(light) for light in table["lights"])]
    lines.append(f"{'':8}" + "".join(f"{n:>18}" for n in WEIGHT_NAMES) + "  result")
    for row in table["rows"]:
        lines.append(f"{'case':8}" + "".join(f"{row['truth'][n]:>8.3f} → {row['fitted'][n]:<7.3f}" for n in WEIGHT_NAMES) + f"  {row['result']}")
    lines.append("MAE     " + "".join(f"{table['mae'][n]:>18.3f}" for n in WEIGHT_NAMES[:4]))
    lines.append("max     " + "".join(f"{table['max_error'][n]:>18.3f}" for n in WEIGHT_NAMES[:4]))
    lines.append("CR sd   " + "".join(f"{table['cramer_rao_sd'][n]:>18.3f}" for n in WEIGHT_NAMES))
    lines.append("one light: CR sd " + ", ".join(f"{n} {v:.3f}" for n, v in table["single_light"]["cramer_rao_sd"].items()) + f"; condition {table['single_light']['condition']:.3g}")
    lines.append(f"cases with every weight within 0.05: {table['all_within_0.05']:.2f}; exponent median relative error {table['exponent_relative_error']:.2f}; {table['seconds_per_fit']:.1f} s per fit (compile {table['compile_seconds']:.1f} s)")
    return "\n".join(lines)

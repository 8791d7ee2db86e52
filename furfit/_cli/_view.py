"""``furfit view`` (the interactive window) and ``furfit bench viewer`` (frames per second
of the GL fur renderer beside its fill-rate floor)."""

from __future__ import annotations

import math
import os
import tempfile
import time
from pathlib import Path

from .._errors import InvalidInput, NoGLContext
from ._common import add_command, number
from ._render import add_renderer_options, check_animation, parse_size, parse_vector3, renderer_options

#: Where the Stanford bunny lives beside the project (never copied into it).
BUNNY = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "stanford-bunny" / "bunny.obj"
SIZES = ((1024, 768), (1280, 960))
#: Camera distances (multiples of the framing distance) of the level-of-detail rows.
LOD_DISTANCES = (1.0, 2.0, 4.0)
#: Issue 19's targets on llvmpipe at 1280x960: the creature keeps >= 50 % of its fill-rate
#: floor; the bunny >= 20 fps and >= 60 % of its floor.
CREATURE_SHARE, BUNNY_FPS, BUNNY_SHARE = 0.5, 20.0, 0.6


_CONTROLS = (
    "controls (full table: docs/viewer.md): left drag rotate, right drag zoom, Ctrl+left drag spin, "
    "middle drag rotate in any mode; B/S/F/V toggle skin/shells/fins/whiskers; D dynamics; P per-pixel lighting; O level of detail; H shadows; A next animation; arrows and "
    "PgUp/PgDn wind, G strength, Space calm; R reset camera; E edit mode (click selects a vertex, drag combs, "
    "I/J/K/L comb, C uncomb, right drag or +/- length, 0-3 fur type, [ ] brush); W whisker mode (click adds or "
    "removes, right drag or +/- length); Ctrl+S save; Esc leaves a mode, Esc or Q quits."
)


def add_gust_options(parser) -> None:
    """``--gust STRENGTH`` and ``--gust-seed S`` (``furfit view``, ``furfit render``)."""
    parser.add_argument("--gust", type=number(0.0, 100.0), metavar="STRENGTH", help="turbulent gusts on top of --wind: their RMS force "
                        "(same units as --wind; von Karman spectrum, docs/equations.md; default none)")  # fmt: skip
    parser.add_argument("--gust-seed", type=number(0, 2**31 - 1, int), default=0, metavar="S", help="the gusts' randomness: jax.random.key(S) (default 0)")


def gust_function(strength: float | None, seed: int = 0):
    """Seconds -> (3,) gust wind for ``ModelRenderer.gust``, or None for no gusts."""
    if not strength:
        return None
    import functools

    import jax

    from ..model import gust_wind

    return functools.partial(gust_wind, jax.random.key(seed), strength=strength)


def add_parser(subparsers) -> None:
    parser = add_command(
        subparsers, "view", run, help="view and edit a furry model in an interactive window",
        description="Open MODEL.fo with one to three type sets in a window (thesis ch. 5.4: view, edit and "
        "whisker modes), fur dynamics stepped every frame, frames per second in the title. Needs a display; "
        "without one use `furfit render MODEL.fo --types ... --frames N --gif OUT.gif -o OUT.png`.",
        epilog=_CONTROLS,
    )  # fmt: skip
    parser.add_argument("model", type=Path, help="a .fo furry model")
    parser.add_argument("--types", nargs="+", type=Path, metavar="FTS", help="one to three .fts type sets for the model's fur types 1..3")
    parser.add_argument("--fit", type=Path, metavar="DIR", help="wear the coat `furfit fit -o DIR` fitted (type set, colours, length, comb, lighting, exposure) instead of --types")
    parser.add_argument("--save", type=Path, metavar="OUT.fo", help="where Ctrl+S writes the edited model (default: MODEL.fo itself)")
    parser.add_argument("--size", type=parse_size, default=(1024, 768), metavar="WxH", help="window size in pixels (default 1024x768)")
    parser.add_argument("--wind", type=parse_vector3, metavar="X,Y,Z", help="initial world wind force (default none; arrow keys change it)")
    add_gust_options(parser)
    parser.add_argument("--vsync", action="store_true", help="cap the frame rate at the display's (default: as fast as it draws)")
    parser.add_argument("--frames", type=number(1, 10_000_000, int), metavar="N", help="close the window after N frames (scripted checks)")
    parser.add_argument("--screenshot", type=Path, metavar="OUT.png", help="write the last frame's window content as PNG")
    add_renderer_options(parser)


def run(args) -> dict:
    from .._display import display_problem

    types = args.types or []
    if getattr(args, "fit", None) is not None:
        if types:
            raise InvalidInput("give either --fit DIR or --types, not both")
        from ..render._fitted import load_fitted

        fitted = load_fitted(args.fit)  # before the window: a bad folder fails at once (exit 2)
    elif not 1 <= len(types) <= 3:
        raise InvalidInput("--types needs one to three .fts type sets (fur types 1, 2, 3)")
    for option, path, suffix in (("--save", args.save, ".fo"), ("--screenshot", args.screenshot, ".png")):
        if path is not None and path.suffix.lower() != suffix:
            raise InvalidInput(f"{option} must name a {suffix} file, got {path}")
    for path in (args.model, *types):
        if not path.is_file():
            raise InvalidInput(f"{path}: no such file")
    # Written here (or to the temp folder), never beside the model: its folder may be read-only.
    stem = Path(args.model.stem) if os.access(".", os.W_OK) else Path(tempfile.gettempdir()) / args.model.stem
    coat = f"--fit {args.fit}" if getattr(args, "fit", None) is not None else f"--types {' '.join(map(str, types))}"
    hint = f"render headless instead: furfit render {args.model} {coat} --frames 60 --gif {stem}.gif -o {stem}.png"
    problem = display_problem()  # before JAX and the model load: fail in a moment
    if problem is not None:
        raise NoGLContext(problem, hint=hint)
    from ..render._viewer import run_viewer
    from ._render import load_model, load_typeset

    model = load_model(args.model)
    check_animation(model, args.animation)
    configure = None
    if getattr(args, "fit", None) is not None:
        from ..render._fitted import apply_fitted

        scene = apply_fitted(model, fitted)
        model, typesets, configure = scene.model, scene.typesets, scene.configure
    else:
        typesets = [load_typeset(path) for path in types]
    result = run_viewer(model, typesets, name=args.model.name, save_path=args.save or args.model, size=args.size, vsync=args.vsync,
                        wind=args.wind, gust=gust_function(args.gust, args.gust_seed), frames=args.frames, screenshot=args.screenshot, hint=hint,
                        renderer_options=renderer_options(args), configure=configure)  # fmt: skip
    return {"model": str(args.model), "types": [str(path) for path in types], **result}


def add_bench(bench_subparsers) -> None:
    parser = add_command(
        bench_subparsers, "viewer", run_bench, help="frames per second of the GL fur renderer and its fill-rate floor",
        description="Frames per second of the demo creature and the Stanford bunny at 1024x768 and 1280x960 with "
        "16 shells, fins, three fur types and dynamics, beside the fill-rate floor: the same draws (geometry, "
        "blending, overdraw) with a constant-colour fragment shader.",
    )  # fmt: skip
    parser.add_argument("--types", nargs=3, type=Path, metavar="FTS", help="three .fts type sets (default: generated, seeds 1-3, 256x256, 16 shells)")
    parser.add_argument("--bunny", type=Path, default=BUNNY, metavar="OBJ", help="the Stanford bunny (skipped when absent)")
    parser.add_argument("--frames", type=number(2, 1000, int), default=8, help="frames per timed round (default 8)")
    parser.add_argument("--rounds", type=number(1, 20, int), default=3, help="timed rounds per mode; the best is kept (default 3)")
    parser.add_argument("--per-pixel", action="store_true", help="time per-pixel lighting from the normal maps (default: lit per vertex, the viewer's default)")
    parser.add_argument("--quick", action="store_true", help="only the default rows at 1280x960 (no level-of-detail distances, no MSAA)")


def _bench_typesets(paths):
    from ._render import load_typeset

    if paths:
        return [load_typeset(path) for path in paths]
    from ..model import FurParams, generate_typeset, preset

    params = (preset("rabbit"), FurParams(density=1.0, thickness=0.35, curliness=0.6), FurParams(density=0.5, thickness=0.3, curliness=0.1))
    return [generate_typeset(seed, p) for seed, p in enumerate(params, start=1)]


#: The animated row (issue 19): the creature of data/creature.glb playing this clip.
BENCH_ANIMATION = "hop"


def _bench_models(bunny: Path):
    """(name, model, animation or None) of each model the bench times."""
    from ..model import ByHeight, animated_creature, demo_creature, load_mesh, prepare_mesh

    yield "demo creature", demo_creature(), None
    yield "demo creature", animated_creature(), BENCH_ANIMATION
    if bunny is not None and bunny.exists():
        mesh = load_mesh(bunny)
        y = mesh.positions[:, 1]
        low, high = (float(v) for v in (y.min() + (y.max() - y.min()) * f for f in (0.45, 0.75)))
        model, _ = prepare_mesh(mesh, type_rule=(ByHeight(2, low=low), ByHeight(3, low=high)), comb=0.5)
        yield "stanford bunny", model, None


def _bench_model(name: str, bunny: Path):
    """The bench's unanimated model called ``name`` (the bunny read from ``bunny``)."""
    return next(m for n, m, a in _bench_models(bunny if name == "stanford bunny" else None) if n == name and a is None)


def _time_frames(ctx, renderer, fbo, frames: int) -> tuple[float, float]:
    """(wall seconds, process CPU seconds) of ``frames`` frames: orbit, dynamics, draw."""
    ctx.finish()
    wall, cpu = time.perf_counter(), time.process_time()
    for _ in range(frames):
        renderer.camera.rotate(0.02, 0.0)
        renderer.step(1.0 / 30.0)
        renderer.render(fbo)
    fbo.read(viewport=(0, 0, 1, 1))  # waits for the rasteriser
    return time.perf_counter() - wall, time.process_time() - cpu


def _bench_configs(quick: bool):
    """(size, distance, lod, msaa, shadows) of each row: the default (LOD on) at both sizes,
    then at 1280x960 LOD off beside on at three distances, MSAA 4x with alpha-to-coverage
    and the shadow map."""
    big = SIZES[-1]
    if quick:
        return [(big, 1.0, True, 0, False), (big, 1.0, False, 0, False)]
    configs = [(size, 1.0, True, 0, False) for size in SIZES]
    configs += [(big, distance, lod, 0, False) for distance in LOD_DISTANCES for lod in (False, True) if (distance, lod) != (1.0, True)]
    return configs + [(big, 1.0, True, 4, False), (big, 1.0, True, 0, True)]


def run_bench(args) -> dict:
    from ..render import create_context
    from ..render._gl_model import ModelRenderer, OrbitCamera
    from ._common import progress

    ctx = create_context()
    typesets = _bench_typesets(args.types)
    if len({t.shells.shape[0] for t in typesets}) != 1:
        raise InvalidInput("--types must all have the same number of shells")
    rows = []
    models = list(_bench_models(args.bunny))
    configs = _bench_configs(args.quick)
    # The animated creature: the default row at 1280x960 only (skinning's cost beside it).
    plans = [(name, model, animation, configs if animation is None else [(SIZES[-1], 1.0, True, 0, False)]) for name, model, animation in models]
    bar = progress(total=sum(len(plan[3]) for plan in plans), desc="viewer bench")
    for name, model, animation, model_configs in plans:
        renderer = ModelRenderer(ctx, model, typesets, wind=(0.6, 0.0, 0.2), per_pixel_lighting=args.per_pixel, animation=animation)
        try:
            for (width, height), distance, lod, msaa, shadows in model_configs:
                renderer.lod, renderer.msaa, renderer.shadows = lod, msaa, shadows
                renderer.camera = OrbitCamera.framing(renderer.geometry.center, renderer.geometry.radius, distance=3.2 * distance)
                fbo = renderer.framebuffer((width, height))
                best = {False: (math.inf, math.inf), True: (math.inf, math.inf)}
                renderer.floor = False
                _time_frames(ctx, renderer, fbo, 1)  # the row's first frame: the fins column is its count
                fins = renderer.last_fin_count  # (they change as the camera orbits)
                for floor in (False, True):  # warm-up: compile programs, first uploads
                    renderer.floor = floor
                    _time_frames(ctx, renderer, fbo, 2 if floor else 1)  # the full program has drawn one above
                for _ in range(args.rounds):  # interleaved, best kept: the machine is shared
                    for floor in (False, True):
                        renderer.floor = floor
                        wall, cpu = _time_frames(ctx, renderer, fbo, args.frames)
                        best[floor] = (min(best[floor][0], wall), min(best[floor][1], cpu))
                fps, floor_fps = args.frames / best[False][0], args.frames / best[True][0]
                rows.append({
                    "model": name,
                    "size": f"{width}x{height}",
                    "lod": "on" if lod else "off",
                    "msaa": msaa,
                    "shadows": "on" if shadows else "off",
                    "animation": animation or "none",
                    "fps": fps,
                    "floor_fps": floor_fps,
                    "share": fps / floor_fps,
                    "distance": distance,
                    "lod_levels": [round(level, 2) for level in renderer.last_lod[: len(typesets)]],
                    "coarse_blend": round(renderer.last_coarse, 2),
                    "faces": int(renderer.geometry.face_count),
                    "shells": renderer.shell_count,
                    "layers_drawn": [t.layers for t in renderer.textures],
                    "shell_layers": [t.shell_layers for t in renderer.textures],
                    "lighting": "pixel" if renderer.per_pixel_lighting else "vertex",
                    "types": len(typesets),
                    "fins": int(fins),
                    "dynamics": renderer.dynamics,
                    "cpu_ms_per_frame": 1000.0 * best[False][1] / args.frames,
                    "floor_cpu_ms_per_frame": 1000.0 * best[True][1] / args.frames,
                })  # fmt: skip
                bar.update()
        finally:
            renderer.release()
    bar.close()
    default = {(r["model"], r["size"]): r for r in rows if r["lod"] == "on" and r["msaa"] == 0 and r["distance"] == 1.0 and r["shadows"] == "off" and r["animation"] == "none"}
    creature, bunny = default.get(("demo creature", "1280x960")), default.get(("stanford bunny", "1280x960"))
    return {
        "renderer": ctx.info["GL_RENDERER"],
        "cpu_count": os.cpu_count(),
        "load_average": list(os.getloadavg()),
        "frames_per_round": args.frames,
        "rounds": args.rounds,
        "rows": rows,
        "target": {"creature_1280x960_share": CREATURE_SHARE, "bunny_1280x960_fps": BUNNY_FPS, "bunny_1280x960_share": BUNNY_SHARE},
        "target_met": {
            "creature": None if creature is None else bool(creature["share"] >= CREATURE_SHARE),
            "bunny": None if bunny is None else bool(bunny["fps"] >= BUNNY_FPS and bunny["share"] >= BUNNY_SHARE),
        },
    }

"""``furfit view`` (the interactive window) and ``furfit bench viewer`` (frames per second
of the GL fur renderer beside its fill-rate floor)."""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

from .._errors import FurfitError, InvalidInput
from ._common import add_command, number

#: Where the Stanford bunny lives beside the project (never copied into it).
BUNNY = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "stanford-bunny" / "bunny.obj"
SIZES = ((1024, 768), (1280, 960))
#: The issue's targets for llvmpipe: fps of the creature at 1280x960, share of the floor.
TARGET_FPS, TARGET_FLOOR_SHARE = 25.0, 0.5


def add_parser(subparsers) -> None:
    parser = add_command(subparsers, "view", run, help="view a furry model in an interactive window")
    parser.add_argument("model", type=Path, help="a .fo furry model")
    parser.add_argument("--types", nargs="+", type=Path, metavar="FTS", help="one to three .fts type sets")


def run(args) -> dict:
    raise FurfitError("the interactive viewer is not built yet; use `furfit render` for a headless image")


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


def _bench_typesets(paths):
    from ._render import load_typeset

    if paths:
        return [load_typeset(path) for path in paths]
    from ..model import FurParams, generate_typeset, preset

    params = (preset("rabbit"), FurParams(density=1.0, thickness=0.35, curliness=0.6), FurParams(density=0.5, thickness=0.3, curliness=0.1))
    return [generate_typeset(seed, p) for seed, p in enumerate(params, start=1)]


def _bench_models(bunny: Path):
    from ..model import ByHeight, demo_creature, load_mesh, prepare_mesh

    yield "demo creature", demo_creature()
    if bunny is not None and bunny.exists():
        mesh = load_mesh(bunny)
        y = mesh.positions[:, 1]
        low, high = (float(v) for v in (y.min() + (y.max() - y.min()) * f for f in (0.45, 0.75)))
        model, _ = prepare_mesh(mesh, type_rule=(ByHeight(2, low=low), ByHeight(3, low=high)), comb=0.5)
        yield "stanford bunny", model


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


def run_bench(args) -> dict:
    from ..render import create_context
    from ..render._gl_model import ModelRenderer
    from ._common import progress

    ctx = create_context()
    typesets = _bench_typesets(args.types)
    if len({t.shells.shape[0] for t in typesets}) != 1:
        raise InvalidInput("--types must all have the same number of shells")
    rows = []
    models = list(_bench_models(args.bunny))
    bar = progress(total=len(models) * len(SIZES), desc="viewer bench")
    for name, model in models:
        renderer = ModelRenderer(ctx, model, typesets, wind=(0.6, 0.0, 0.2))
        try:
            for width, height in SIZES:
                fbo = renderer.framebuffer((width, height))
                best = {False: (math.inf, math.inf), True: (math.inf, math.inf)}
                fins = 0
                for floor in (False, True):  # warm-up: compile programs, first uploads
                    renderer.floor = floor
                    _time_frames(ctx, renderer, fbo, 2)
                for _ in range(args.rounds):  # interleaved, best kept: the machine is shared
                    for floor in (False, True):
                        renderer.floor = floor
                        wall, cpu = _time_frames(ctx, renderer, fbo, args.frames)
                        best[floor] = (min(best[floor][0], wall), min(best[floor][1], cpu))
                        fins = fins if floor else renderer.last_fin_count
                fps, floor_fps = args.frames / best[False][0], args.frames / best[True][0]
                rows.append({
                    "model": name,
                    "size": f"{width}x{height}",
                    "faces": int(renderer.geometry.face_count),
                    "shells": renderer.shell_count,
                    "layers_drawn": [t.layers for t in renderer.textures],
                    "types": len(typesets),
                    "fins": int(fins),
                    "dynamics": renderer.dynamics,
                    "fps": fps,
                    "floor_fps": floor_fps,
                    "floor_share": fps / floor_fps,
                    "cpu_ms_per_frame": 1000.0 * best[False][1] / args.frames,
                    "floor_cpu_ms_per_frame": 1000.0 * best[True][1] / args.frames,
                })  # fmt: skip
                bar.update()
        finally:
            renderer.release()
    bar.close()
    creature = next((r for r in rows if r["model"] == "demo creature" and r["size"] == "1280x960"), None)
    return {
        "renderer": ctx.info["GL_RENDERER"],
        "cpu_count": os.cpu_count(),
        "load_average": list(os.getloadavg()),
        "frames_per_round": args.frames,
        "rounds": args.rounds,
        "rows": rows,
        "target": {"creature_1280x960_fps": TARGET_FPS, "floor_share": TARGET_FLOOR_SHARE},
        "target_met": None if creature is None else bool(creature["fps"] >= TARGET_FPS and creature["floor_share"] >= TARGET_FLOOR_SHARE),
    }

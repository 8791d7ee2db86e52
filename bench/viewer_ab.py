"""A commit's real-time renderer against the working tree's, in one process, rounds
alternated (docs/viewer.md, "Speed"): the way to time a change to ``_gl_model.py`` or the
shaders on a shared machine, where two separate runs differ by more than most changes.

    python bench/viewer_ab.py HEAD "stanford bunny" --rounds 8
    python bench/viewer_ab.py 53cf991 "demo creature" --rounds 8 --floor

REV's ``furfit/render/_gl_model.py`` and ``glsl/`` (``git show``) are loaded beside the
working tree's, each renderer in its own GL context (programs are cached per context). Both
draw the bench's frame as ``furfit bench viewer`` does (the camera orbiting, dynamics on,
wind (0.6, 0, 0.2)), from the same start, the same number of frames each round; the
first image of each is compared (max and mean |Δ| in 1/255), and the vertex shader
invocations and triangles of one frame counted (a GL pipeline-statistics query). Printed per round and as
medians: wall-clock and process CPU ms a frame, with ``--floor`` also each one's fill-rate
floor, and the load average before and after.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import furfit.render._gl as gl
import furfit.render._gl_model as gm
from furfit._cli._view import _bench_model, _bench_typesets
from furfit.render import create_context

ROOT = Path(__file__).resolve().parent.parent


def load_revision(rev: str, folder: Path):
    """REV's _gl_model module (as ``furfit.render._gl_model_<rev>``) and its glsl folder."""
    glsl = folder / "glsl"
    glsl.mkdir(parents=True)
    names = subprocess.run(["git", "ls-tree", "--name-only", f"{rev}:furfit/render/glsl"], cwd=ROOT, check=True, capture_output=True, text=True).stdout.split()
    for name in names:
        (glsl / name).write_bytes(subprocess.run(["git", "show", f"{rev}:furfit/render/glsl/{name}"], cwd=ROOT, check=True, capture_output=True).stdout)
    source = folder / "_gl_model.py"
    source.write_bytes(subprocess.run(["git", "show", f"{rev}:furfit/render/_gl_model.py"], cwd=ROOT, check=True, capture_output=True).stdout)
    spec = importlib.util.spec_from_file_location(f"furfit.render._gl_model_{rev.replace('~', '_')}", source, submodule_search_locations=None)
    module = importlib.util.module_from_spec(spec)
    module.__package__ = "furfit.render"
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module, glsl


@contextlib.contextmanager
def shaders_from(folder: Path):
    """Compile any program made meanwhile from ``folder``'s shader text."""
    previous = gl.GLSL_DIR
    gl.GLSL_DIR = folder
    try:
        yield
    finally:
        gl.GLSL_DIR = previous


def vertex_shader_invocations(renderer, fbo) -> int:
    """GL_VERTEX_SHADER_INVOCATIONS (ARB_pipeline_statistics_query, through libOpenGL) of one
    more render of the renderer's current frame."""
    import ctypes

    lib = ctypes.CDLL("libOpenGL.so.0")
    query, result = ctypes.c_uint(), ctypes.c_uint64()
    renderer.render(fbo)  # makes its context current
    lib.glGenQueries(1, ctypes.byref(query))
    lib.glBeginQuery(0x82F0, query)  # GL_VERTEX_SHADER_INVOCATIONS
    renderer.render(fbo)
    lib.glEndQuery(0x82F0)
    lib.glGetQueryObjectui64v(query, 0x8866, ctypes.byref(result))  # GL_QUERY_RESULT: waits for it
    lib.glDeleteQueries(1, ctypes.byref(query))
    return int(result.value)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("rev", help="the git revision to compare with the working tree")
    parser.add_argument("model", choices=("demo creature", "stanford bunny"))
    parser.add_argument("--rounds", type=int, default=8)
    parser.add_argument("--frames", type=int, default=8, help="frames per renderer and round")
    parser.add_argument("--size", default="1280x960")
    parser.add_argument("--distance", type=float, default=1.0, help="times the bench's framing distance")
    parser.add_argument("--lod", choices=("on", "off"), default="on")
    parser.add_argument("--floor", action="store_true", help="also time each one's fill-rate floor")
    parser.add_argument("--bunny", type=Path, default=Path("../shared/data/stanford-bunny/bunny.obj"))
    args = parser.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    print(f"load {os.getloadavg()} before; {args.model} {size} LOD {args.lod}, distance {args.distance}", flush=True)

    typesets = _bench_typesets(None)
    model = _bench_model(args.model, args.bunny)
    with tempfile.TemporaryDirectory() as tmp:
        base_module, base_glsl = load_revision(args.rev, Path(tmp))
        sides = {}
        for name, module, glsl in ((args.rev, base_module, base_glsl), ("working tree", gm, gl.GLSL_DIR)):
            ctx = create_context()
            with shaders_from(glsl):
                r = module.ModelRenderer(ctx, model, typesets, wind=(0.6, 0.0, 0.2), lod=args.lod == "on")
                r.camera = module.OrbitCamera.framing(r.geometry.center, r.geometry.radius, distance=3.2 * args.distance)
                fbo = r.framebuffer(size)
                first = r.render_image(size)
            sides[name] = (ctx, r, fbo, glsl, first, r.camera)
        for name, (ctx, r, fbo, glsl, _, _) in sides.items():
            with shaders_from(glsl):
                invocations = vertex_shader_invocations(r, fbo)
            print(f"{name}: {invocations:,} vertex shader invocations and {r.last_triangles:,} triangles submitted in the first frame", flush=True)
        a, b = (sides[n][4] for n in sides)
        d = np.abs(a.astype(np.float64) - b.astype(np.float64)) * 255.0
        print(f"first frame, working tree vs {args.rev}: max {d.max():.0f}/255, mean {d.mean():.4f}/255, pixels changed {(d.max(axis=2) > 0.5).sum()}", flush=True)

        modes = [(n, floor) for n in sides for floor in ((False, True) if args.floor else (False,))]
        times = {mode: [] for mode in modes}
        for round_ in range(args.rounds):
            for name, floor in modes if round_ % 2 == 0 else modes[::-1]:
                ctx, r, fbo, glsl, _, _ = sides[name]
                with shaders_from(glsl):
                    r.floor = floor
                    ctx.finish()
                    wall, cpu = time.perf_counter(), time.process_time()
                    for _ in range(args.frames):
                        r.camera.rotate(0.02, 0.0)
                        r.step(1.0 / 30.0)
                        r.render(fbo)
                    fbo.read(viewport=(0, 0, 1, 1))  # waits for the rasteriser
                    times[(name, floor)].append((1000 * (time.perf_counter() - wall) / args.frames, 1000 * (time.process_time() - cpu) / args.frames))
        base = np.array([c for _, c in times[(args.rev, False)]])
        for (name, floor), values in times.items():
            wall, cpu = np.array(values).T
            label = f"{name}{' floor' if floor else ''}"
            print(f"{label:20s} CPU ms/frame {' '.join(f'{v:.0f}' for v in cpu)} | median CPU {np.median(cpu):.1f}, wall {np.median(wall):.1f} "
                  f"({1000 / np.median(wall):.1f} fps, best {1000 / wall.min():.1f})" + ("" if floor else f" | CPU below {args.rev}'s in {(cpu < base).sum()} of {len(cpu)} rounds"), flush=True)  # fmt: skip
    print(f"load {os.getloadavg()} after", flush=True)


if __name__ == "__main__":
    main()

"""The shell-map fetch of ``fur.frag``, varied one change at a time (docs/viewer.md, "The
shell-map fetch"): in one process, one GL context, the bench's frame drawn again and again
with each variant, rounds alternated (forwards, then backwards), so that the shared
machine's load falls on all of them alike.

    python bench/viewer_fetch.py "demo creature" --rounds 10
    python bench/viewer_fetch.py "stanford bunny" --rounds 8

The frame is frozen after two bench frames (the same faces and fins every time, no
dynamics, no per-frame Python): what is timed is GL's work alone. Each variant's image is
compared with the current code's (max and mean |Δ| in 1/255) and, with ``--supersample N``,
both with an N×N-supersampled render of the same frame at the same level-of-detail plan,
box-filtered down: the image that a filter which loses nothing would give. An experiment,
not a mode: it swaps shader text and sampler state of a live ``ModelRenderer``.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import moderngl
import numpy as np

import furfit.render._gl as gl
import furfit.render._gl_model as gm
from furfit._cli._view import _bench_model, _bench_typesets, _time_frames
from furfit.render import create_context

FETCH = "vec4 texel = texture(shell_maps, tex);"
LINEAR, NEAREST = moderngl.LINEAR, moderngl.NEAREST
#: name: (fur.frag replacements, the shell maps' (min, mag) filter, fins without mip-maps)
VARIANTS = {
    "current": ({}, (LINEAR, LINEAR), False),
    "nearest": ({}, (NEAREST, NEAREST), False),
    "texelFetch": ({FETCH: "ivec2 size = textureSize(shell_maps, 0).xy; vec4 texel = texelFetch(shell_maps, ivec3(min(ivec2(fract(tex.xy) * vec2(size)), size - 1), int(tex.z)), 0);"}, (LINEAR, LINEAR), False),
    "textureLod0": ({FETCH: "vec4 texel = textureLod(shell_maps, tex, 0.0);"}, (LINEAR, LINEAR), False),
    "mip_linear_nearest": ({}, (moderngl.LINEAR_MIPMAP_NEAREST, LINEAR), False),
    "mip_shells_only": ({}, (moderngl.LINEAR_MIPMAP_NEAREST, LINEAR), True),
    "mip_nearest_linear": ({}, (moderngl.NEAREST_MIPMAP_LINEAR, LINEAR), False),
    "mip_trilinear": ({}, (moderngl.LINEAR_MIPMAP_LINEAR, LINEAR), False),
    # exact: eq. 3.5's threshold is at most 2e (dominance <= 1), so above it no texel can exist
    "early_discard": ({FETCH: "if (h > 2.0 * v_fur.z + 1e-5 || v_fur.w <= 0.0) discard;\n    " + FETCH}, (LINEAR, LINEAR), False),
    "floor": ({}, (LINEAR, LINEAR), False),  # floor.frag: the fill-rate floor, for scale
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("model", choices=("demo creature", "stanford bunny"))
    parser.add_argument("--variants", default="current,nearest,texelFetch,textureLod0,mip_linear_nearest,mip_shells_only,early_discard,floor")
    parser.add_argument("--rounds", type=int, default=8)
    parser.add_argument("--frames", type=int, default=6, help="frames per variant and round")
    parser.add_argument("--size", default="1280x960")
    parser.add_argument("--supersample", type=int, default=4, help="N for the N x N reference (0: none)")
    parser.add_argument("--bunny", type=Path, default=Path("../shared/data/stanford-bunny/bunny.obj"))
    args = parser.parse_args()
    names = args.variants.split(",")
    size = tuple(int(v) for v in args.size.split("x"))

    ctx = create_context()
    typesets = _bench_typesets(None)
    model = _bench_model(args.model, args.bunny)
    r = gm.ModelRenderer(ctx, model, typesets, wind=(0.6, 0.0, 0.2))
    r.camera = gm.OrbitCamera.framing(r.geometry.center, r.geometry.radius, distance=3.2)
    fbo = r.framebuffer(size)
    for floor in (False, True):
        r.floor = floor
        _time_frames(ctx, r, fbo, 2)
    # frozen per mesh (the model's, the coarse one's): the first frame's faces and fins
    drawn_faces, select_fins, drawn, fins = r._drawn_faces, gm.select_fins, {}, {}
    r._drawn_faces = lambda heights=(), *, coarse=None: drawn.setdefault(coarse is None, drawn_faces(coarse=coarse))
    gm.select_fins = lambda geometry, camera: fins.setdefault(id(geometry), select_fins(geometry, camera))

    replacements, source = {}, gl.glsl_source

    def patched_source(name, defines=()):
        text = source(name, defines)
        for old, new in replacements.items():
            if name == "fur.frag" and old not in text:
                raise SystemExit(f"fur.frag has no {old!r}: the variant is stale")
            text = text.replace(old, new)
        return text

    gl.glsl_source = patched_source
    plain = ctx.sampler(filter=(LINEAR, LINEAR), repeat_x=True, repeat_y=True)
    fins_plain = []
    draw_fins = r._draw_fins

    def draw_fins_sampled(*a):
        if fins_plain:
            plain.use(gl.TypeSetTextures.SHELL_UNIT)
        draw_fins(*a)
        if fins_plain:
            plain.clear(gl.TypeSetTextures.SHELL_UNIT)

    r._draw_fins = draw_fins_sampled
    mipped = []

    def use(name: str) -> None:
        replace, filter_, plain_fins = VARIANTS[name]
        replacements.clear()
        replacements.update(replace)
        fins_plain[:] = [True] * plain_fins
        if filter_[0] not in (LINEAR, NEAREST) and not mipped:
            for t in r.textures:
                t.shells.build_mipmaps()  # the min filter LINEAR/NEAREST never reads them
            mipped.append(True)
        for t in r.textures:
            t.shells.filter = filter_
        gl._PROGRAMS.pop(ctx, None)
        for vao in r._vaos.values():
            vao.release()
        r._vaos.clear()
        r.floor = name == "floor"
        r.render(fbo)
        ctx.finish()

    def image(target=fbo, shape=size):
        r.render(target)
        return np.frombuffer(target.read(components=3), np.uint8).reshape(shape[1], shape[0], 3).astype(np.float64)

    print(f"load {os.getloadavg()} {args.model} {size} LOD levels {[round(v, 2) for v in r.last_lod[:3]]}", flush=True)
    images = {}
    for name in names:
        use(name)
        images[name] = image()
    for name in names:
        d = images[name] - images["current"]
        print(f"{name:19s} vs current: max {np.abs(d).max():.0f}/255 mean {np.abs(d).mean():.3f}/255 signed {d.mean():+.3f}/255 pixels changed {(np.abs(d).max(axis=2) > 0).sum()}", flush=True)
    if args.supersample:
        n = args.supersample
        big_size = (size[0] * n, size[1] * n)
        big = ctx.framebuffer(color_attachments=[ctx.renderbuffer(big_size, 4)], depth_attachment=ctx.depth_renderbuffer(big_size))
        levels = list(r.last_lod)
        use("current")
        r.lod_bias = float(np.log2(n))  # the same level-of-detail plan at n times the pixels
        truth = image(big, big_size).reshape(size[1], n, size[0], n, 3).mean(axis=(1, 3))
        r.lod_bias = 0.0
        assert np.allclose(r.last_lod[: len(levels)], levels)
        for name in names:
            if name != "floor":
                e = np.abs(images[name] - truth)
                print(f"{name:19s} vs current supersampled {n}x{n}: mean {e.mean():.3f}/255, 99th percentile {np.percentile(e, 99):.1f}/255", flush=True)
    times = {name: [] for name in names}
    for round_ in range(args.rounds):
        for name in names if round_ % 2 == 0 else names[::-1]:
            use(name)
            ctx.finish()
            wall, cpu = time.perf_counter(), time.process_time()
            for _ in range(args.frames):
                r.render(fbo)
            fbo.read(viewport=(0, 0, 1, 1))
            times[name].append((1000 * (time.perf_counter() - wall) / args.frames, 1000 * (time.process_time() - cpu) / args.frames))
    base = np.array([c for _, c in times["current"]])
    for name, values in times.items():
        wall, cpu = np.array(values).T
        print(f"{name:19s} CPU ms/frame {' '.join(f'{v:.0f}' for v in cpu)} | median CPU {np.median(cpu):.1f} wall {np.median(wall):.1f} | "
              f"lower than current in {(cpu < base).sum()} of {len(cpu)} rounds", flush=True)  # fmt: skip
    print(f"load {os.getloadavg()}", flush=True)


if __name__ == "__main__":
    main()

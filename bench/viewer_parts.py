"""What each part of the bench's frame costs (docs/viewer.md, "Speed"): in one process, one
GL context, the bench's frame (the camera orbiting, dynamics on, wind (0.6, 0, 0.2)) drawn
with a part left out, or with fur types' shells moved onto the coarse mesh from a lower
layer than the sag check allows, rounds alternated (forwards, then backwards), so that the
shared machine's load falls on all of them alike.

    python bench/viewer_parts.py "stanford bunny" --rounds 6
    python bench/viewer_parts.py "stanford bunny" --first-coarse 0,0,0 --first-coarse 2,2,2

Printed per mode: process CPU ms a frame per round and the median, and the mean |Δ| (1/255)
of its first image from the whole frame's. An experiment, not a mode of the viewer: it
hides parts of a live ``ModelRenderer`` and overrides its coarse mesh's first layers (a
coarse shell below them sinks under the skin, so those images are wrong).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

import furfit.render._gl_model as gm
from furfit._cli._view import _bench_model, _bench_typesets, _time_frames
from furfit.render import create_context

PARTS = ("everything", "no skin", "no fins", "no shells on the model's mesh", "no shells on the coarse mesh")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("model", choices=("demo creature", "stanford bunny"))
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--frames", type=int, default=8, help="frames per mode and round")
    parser.add_argument("--size", default="1280x960")
    parser.add_argument("--first-coarse", action="append", default=[], metavar="L1,L2,L3", help="a mode with these first coarse layers per type")
    parser.add_argument("--bunny", type=Path, default=Path("../shared/data/stanford-bunny/bunny.obj"))
    args = parser.parse_args()
    model = _bench_model(args.model, args.bunny)
    size = tuple(int(v) for v in args.size.split("x"))
    print(f"load {os.getloadavg()} before; {args.model} {size} LOD on", flush=True)
    typesets = _bench_typesets(None)
    ctx = create_context()
    renderer = gm.ModelRenderer(ctx, model, typesets, wind=(0.6, 0.0, 0.2))
    renderer.camera = gm.OrbitCamera.framing(renderer.geometry.center, renderer.geometry.radius)
    fbo = renderer.framebuffer(size)
    first = list(renderer._coarse_first)
    modes = {part: first for part in PARTS} | {f"coarse from layers {layers}": [int(v) for v in layers.split(",")] for layers in args.first_coarse}
    shell_ranges = gm.ModelRenderer._shell_ranges
    hidden = {"mesh": None}

    def some_shell_ranges(self, buffer, offset, triangles, *rest):
        mesh = "model's" if triangles is self.frame_geometry.triangles else "coarse"
        return {} if mesh == hidden["mesh"] else shell_ranges(self, buffer, offset, triangles, *rest)

    gm.ModelRenderer._shell_ranges = some_shell_ranges

    def use(mode: str) -> None:
        renderer.show_skin, renderer.show_fins = mode != "no skin", mode != "no fins"
        hidden["mesh"] = "model's" if mode == PARTS[3] else "coarse" if mode == PARTS[4] else None
        renderer._coarse_first = modes[mode]

    start = renderer.camera.yaw
    images = {}
    for mode in modes:
        use(mode)
        renderer.camera.yaw = start
        images[mode] = renderer.render_image(size).astype(np.float64)
    times = {mode: [] for mode in modes}
    for round_ in range(args.rounds):
        for mode in list(modes) if round_ % 2 == 0 else list(modes)[::-1]:
            use(mode)
            _time_frames(ctx, renderer, fbo, 2)  # this mode's index buffers and programs in place
            times[mode].append(1000 * _time_frames(ctx, renderer, fbo, args.frames)[1] / args.frames)
    for mode, values in times.items():
        difference = 255 * np.abs(images[mode] - images["everything"]).mean()
        print(f"{mode:40s} CPU ms/frame {' '.join(f'{v:.0f}' for v in values)} | median {np.median(values):.1f} | first image mean |Δ| {difference:.2f}/255", flush=True)
    renderer.release()
    print(f"load {os.getloadavg()} after", flush=True)


if __name__ == "__main__":
    main()

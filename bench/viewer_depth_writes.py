"""The fur with and without depth writes (docs/viewer.md, "The fur writes no depth"): the
bench's first frame of the creature and the bunny (1280×960, LOD on, after two bench
frames) drawn both ways in one process, the pixels that change counted, and the window
where most change cropped side by side (with writes | without | |Δ| × 3), 2× enlarged:

    python bench/viewer_depth_writes.py -o docs/gallery/viewer-depth-writes.png

"With writes" is the renderer before the change (8290a59): the framebuffer's
``depth_mask`` forced on around the fur, an experiment, not a mode.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import moderngl
import numpy as np
from PIL import Image
from scipy.ndimage import uniform_filter

import furfit.render._gl_model as gm
from furfit._cli._view import _bench_models, _bench_typesets, _time_frames
from furfit.render import create_context

WINDOW = 120


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("-o", "--output", type=Path, required=True)
    parser.add_argument("--bunny", type=Path, default=Path("../shared/data/stanford-bunny/bunny.obj"))
    args = parser.parse_args()
    mask = moderngl.Framebuffer.depth_mask
    forced = {"on": False}
    moderngl.Framebuffer.depth_mask = property(mask.fget, lambda fbo, value: mask.fset(fbo, bool(value) or forced["on"]))
    print(f"load {os.getloadavg()}", flush=True)
    ctx = create_context()
    typesets = _bench_typesets(None)
    rows = []
    for name, model, animation in _bench_models(args.bunny):
        if animation is not None:
            continue
        renderer = gm.ModelRenderer(ctx, model, typesets, wind=(0.6, 0.0, 0.2))
        renderer.camera = gm.OrbitCamera.framing(renderer.geometry.center, renderer.geometry.radius, distance=3.2)
        _time_frames(ctx, renderer, renderer.framebuffer((1280, 960)), 2)
        images = {}
        for writes in (True, False):
            forced["on"] = writes
            images[writes] = renderer.render_image((1280, 960))
        forced["on"] = False
        renderer.release()
        delta = np.abs(images[True] - images[False]).max(axis=2) * 255.0
        model_pixels = np.abs(images[True] - 1.0).max(axis=2) > 0.01
        darker = (images[False] - images[True]).mean(axis=2)[delta > 0.5].mean() * 255.0
        print(f"{name}: {(delta > 0.5).sum()} pixels change (of the model's {model_pixels.sum()}), max {delta.max():.0f}/255, "
              f"mean over the model {delta[model_pixels].mean():.3f}/255; without writes the changed pixels are {darker:+.1f}/255 in mean", flush=True)  # fmt: skip
        density = uniform_filter((delta > 0.5).astype(np.float64), WINDOW)
        y, x = np.unravel_index(density.argmax(), density.shape)
        y0, x0 = int(np.clip(y - WINDOW // 2, 0, 960 - WINDOW)), int(np.clip(x - WINDOW // 2, 0, 1280 - WINDOW))
        crop = lambda a: a[y0 : y0 + WINDOW, x0 : x0 + WINDOW]  # noqa: E731
        diff = np.repeat(np.clip(crop(delta) * 3.0, 0, 255)[..., None], 3, axis=2)
        rows.append(np.concatenate([crop(images[True]) * 255.0, crop(images[False]) * 255.0, diff], axis=1))
        print(f"  cropped at ({x0}, {y0})", flush=True)
    picture = np.round(np.concatenate(rows, axis=0)).astype(np.uint8)
    Image.fromarray(picture).resize((picture.shape[1] * 2, picture.shape[0] * 2), Image.NEAREST).save(args.output)


if __name__ == "__main__":
    main()

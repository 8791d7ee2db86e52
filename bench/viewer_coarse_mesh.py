"""The coarse mesh for the fins and the upper shells (docs/viewer.md, "The coarse mesh"):
the bench's first frame (1280×960, LOD on, after two bench frames) of the bunny at 1, 2 and
4 times the framing distance and of the creature at 1 and 4, drawn with ``coarse_fur`` off
(the renderer before it) and on, beside ``lod`` off, in one process; per view the
triangles and fins submitted, the blend, and against ``lod`` off the mean |Δ| over the
model's pixels, the same over 8×8-pixel blocks (coverage, not where each strand lies), the
signed mean and the fur's darkening of the skin. The picture: the bunny at the bench's
distance, off | on, then the 160-pixel window where most changes, off | on | |Δ| × 3, 2×:

    python bench/viewer_coarse_mesh.py -o docs/gallery/viewer-coarse-mesh.png
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
from PIL import Image
from scipy.ndimage import uniform_filter

import furfit.render._gl_model as gm
from furfit._cli._view import _bench_models, _bench_typesets, _time_frames
from furfit.render import create_context

SIZE = (1280, 960)
WINDOW = 160
VIEWS = {"demo creature": (1.0, 4.0), "stanford bunny": (1.0, 2.0, 4.0)}


def blocks(image: np.ndarray, n: int = 8) -> np.ndarray:
    """(H/n, W/n, C) the mean of each n×n block of ``image`` (H, W, C)."""
    h, w = image.shape[0] // n * n, image.shape[1] // n * n
    return image[:h, :w].reshape(h // n, n, w // n, n, -1).mean(axis=(1, 3))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("-o", "--output", type=Path, required=True)
    parser.add_argument("--bunny", type=Path, default=Path("../shared/data/stanford-bunny/bunny.obj"))
    args = parser.parse_args()
    print(f"load {os.getloadavg()}", flush=True)
    ctx = create_context()
    typesets = _bench_typesets(None)
    picture = None
    for name, model, animation in _bench_models(args.bunny):
        if animation is not None:
            continue
        renderer = gm.ModelRenderer(ctx, model, typesets, wind=(0.6, 0.0, 0.2))
        for distance in VIEWS[name]:
            renderer.camera = gm.OrbitCamera.framing(renderer.geometry.center, renderer.geometry.radius, distance=3.2 * distance)
            _time_frames(ctx, renderer, renderer.framebuffer(SIZE), 2)
            images, counts = {}, {}
            for mode, lod, coarse in (("lod off", False, False), ("coarse off", True, False), ("coarse on", True, True), ("skin", True, False)):
                renderer.lod, renderer.coarse_fur = lod, coarse
                renderer.show_shells = renderer.show_fins = mode != "skin"
                images[mode] = renderer.render_image(SIZE)
                counts[mode] = (renderer.last_triangles, renderer.last_fin_count, renderer.last_coarse)
            renderer.show_shells = renderer.show_fins = renderer.coarse_fur = True
            off, skin = images["lod off"], images["skin"]
            pixels = np.abs(off - 1.0).max(axis=2) > 0.01
            fur = np.abs(off - skin).max(axis=2) > 0.02
            block_pixels = blocks(pixels[..., None].astype(float))[..., 0] > 0.5
            print(f"{name}, {distance:g}x the framing distance (LOD levels {[round(v, 2) for v in renderer.last_lod[:3]]}):", flush=True)
            for mode in ("lod off", "coarse off", "coarse on"):
                triangles, fins, blend = counts[mode]
                image = images[mode]
                delta = np.abs(image - off).max(axis=2) * 255.0
                block_delta = np.abs(blocks(image) - blocks(off)).max(axis=2) * 255.0
                signed = (image - off).mean(axis=2)[pixels].mean() * 255.0
                darkening = (skin - image)[fur].mean() * 255.0
                print(f"  {mode:10s}: {triangles:6,} triangles, {fins:5,} fins, coarse blend {blend:.2f}; against lod off: mean |Δ| {delta[pixels].mean():5.2f}/255, "
                      f"8x8 blocks {block_delta[block_pixels].mean():4.2f}/255, signed {signed:+.2f}/255; the fur darkens the skin by {darkening:.2f}/255", flush=True)  # fmt: skip
            if name == "stanford bunny" and distance == 1.0:
                before, after = images["coarse off"] * 255.0, images["coarse on"] * 255.0
                ys, xs = np.nonzero(pixels)
                whole = np.concatenate([before[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1], after[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1]], axis=1)
                delta = np.abs(after - before).max(axis=2)
                density = uniform_filter(delta, WINDOW)
                y, x = np.unravel_index(density.argmax(), density.shape)
                y0, x0 = int(np.clip(y - WINDOW // 2, 0, SIZE[1] - WINDOW)), int(np.clip(x - WINDOW // 2, 0, SIZE[0] - WINDOW))
                crop = lambda a: a[y0 : y0 + WINDOW, x0 : x0 + WINDOW]  # noqa: E731
                diff = np.repeat(np.clip(crop(delta) * 3.0, 0, 255)[..., None], 3, axis=2)
                window = np.kron(np.concatenate([crop(before), crop(after), diff], axis=1), np.ones((2, 2, 1)))
                print(f"  window at ({x0}, {y0})", flush=True)
                width = max(whole.shape[1], window.shape[1])
                pad = lambda a: np.pad(a, ((0, 0), (0, width - a.shape[1]), (0, 0)), constant_values=255.0)  # noqa: E731
                picture = np.concatenate([pad(whole), pad(window)], axis=0)
        renderer.release()
    if picture is not None:
        Image.fromarray(np.round(picture).astype(np.uint8)).save(args.output)
    print(f"load {os.getloadavg()}", flush=True)


if __name__ == "__main__":
    main()

"""How far the level of detail takes the image from ``--lod off`` (docs/viewer.md,
"Rendering options"): the bench's frame (after two bench frames, 1280×960) of the
creature and the bunny at 1 and 2 times the framing distance, drawn with every layer
(``--lod off``), with the type's level alone (``fade_edge_on`` off) and with the default
(the edge-on fade too); per model: the triangles submitted, the mean |Δ| over the model's
pixels against ``--lod off`` (1/255), and what the fade changes.

    python bench/viewer_lod_compare.py
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

import furfit.render._gl_model as gm
from furfit._cli._view import _bench_models, _bench_typesets, _time_frames
from furfit.render import create_context


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bunny", type=Path, default=Path("../shared/data/stanford-bunny/bunny.obj"))
    parser.add_argument("--distances", default="1,2")
    args = parser.parse_args()
    print(f"load {os.getloadavg()}", flush=True)
    ctx = create_context()
    typesets = _bench_typesets(None)
    for name, model, animation in _bench_models(args.bunny):
        if animation is not None:
            continue
        renderer = gm.ModelRenderer(ctx, model, typesets, wind=(0.6, 0.0, 0.2))
        for distance in (float(d) for d in args.distances.split(",")):
            renderer.camera = gm.OrbitCamera.framing(renderer.geometry.center, renderer.geometry.radius, distance=3.2 * distance)
            _time_frames(ctx, renderer, renderer.framebuffer((1280, 960)), 2)
            images, triangles = {}, {}
            for key, lod, fade in (("off", False, False), ("type level", True, False), ("default", True, True)):
                renderer.lod, renderer.fade_edge_on = lod, fade
                images[key], triangles[key] = renderer.render_image((1280, 960)), renderer.last_triangles
            mask = np.abs(images["off"] - 1.0).max(axis=2) > 0.01
            delta = lambda a, b: np.abs(images[a] - images[b]).max(axis=2)[mask] * 255.0  # noqa: E731
            fade = delta("default", "type level")
            lighter = (images["default"] - images["type level"]).mean(axis=2)[mask].mean() * 255.0
            print(f"{name}, distance {distance:g}: levels {[round(v, 2) for v in renderer.last_lod[:len(typesets)]]}; triangles "
                  f"off {triangles['off']:,}, type level {triangles['type level']:,}, default {triangles['default']:,}; "
                  f"mean |d| against --lod off over the model's {mask.sum():,} pixels: type level {delta('type level', 'off').mean():.2f}/255, "
                  f"default {delta('default', 'off').mean():.2f}/255; the fade changes {(fade > 0.5).sum():,} pixels (max {fade.max():.0f}/255, "
                  f"{lighter:+.2f}/255 in mean)", flush=True)  # fmt: skip
        renderer.release()


if __name__ == "__main__":
    main()

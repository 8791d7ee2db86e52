"""``furfit bench photos``: fits of real photo crops judged by an independent texture
distance against the floor between neighbouring crops and against the thesis's presets
(issue 18 item 4; furfit.fit._judge)."""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path

from ._common import add_command, progress
from ._fit import _add_fit_options, _options, enable_compilation_cache


def add_bench(bench_subparsers) -> None:
    parser = add_command(
        bench_subparsers, "photos", run_bench, help="judge fits of real photo crops (held out and bundled) by an independent texture distance",
        description="Fit each crop of furfit.fit._judge.PHOTOS as `furfit fit` does, then measure the texture distance "
        "(random-filter sliced Wasserstein, nothing the fitter's loss uses) from the crop to the fit's GL render.png, "
        "beside the floor (the crop against a neighbouring crop of the same coat) and the best of the five thesis "
        "presets (drawn by the generator and GL at the crop's size, scaled to the crop's mean colour), and the "
        "CIEDE2000 difference of the mean colours.",
    )  # fmt: skip
    parser.add_argument("--only", choices=("all", "held-out", "bundled"), default="all", help="which crops (default all)")
    parser.add_argument("--keep", type=Path, metavar="DIR", help="keep each crop's fit folder (fitted.json, fitted.fts, render.png, …) in DIR/NAME (default: a scratch folder, removed)")
    _add_fit_options(parser)


def _preset_distances(photo, ctx) -> dict[str, float]:
    import numpy as np

    from ..fit import _judge
    from ..fit import FIT_SETTINGS
    from ..model import PRESETS, generate_typeset
    from ..render import PatchView
    from ..render._gl import render_patch_gl

    view = PatchView(height=photo.shape[0], width=photo.shape[1])
    distances = {}
    for name, params in PRESETS.items():
        render = np.asarray(render_patch_gl(generate_typeset(0, params, settings=FIT_SETTINGS), view, ctx=ctx))
        distances[name] = _judge.texture_distance(photo, _judge.at_mean_colour(render, photo))
    return distances


def run_bench(args) -> dict | None:
    import jax

    from .._images import load_image
    from ..fit import FUR, _judge, fit_photo
    from ..render import create_context
    from ..fit import write_fit

    enable_compilation_cache()
    ctx = create_context()
    photos = [p for p in _judge.PHOTOS if args.only == "all" or p.held_out == (args.only == "held-out")]
    table = {"options": _options(args), "seed": args.seed, "cpu_count": os.cpu_count(), "load_before": os.getloadavg(), "rows": []}
    t_all = time.perf_counter()
    bar = progress(total=len(photos), desc="bench photos", enabled=not args.json)
    try:
        with tempfile.TemporaryDirectory(prefix="furfit-bench-photos-") as scratch:
            for entry in photos:
                bar.set_postfix_str(entry.name)
                source = _judge.source_photo(entry.source)
                crop, neighbour = _judge.cut(source, entry.box), _judge.cut(source, entry.neighbour)
                t0 = time.perf_counter()
                result = fit_photo(crop, key=jax.random.key(args.seed), **_options(args))
                folder = (args.keep or Path(scratch)) / entry.name
                folder.mkdir(parents=True, exist_ok=True)
                write_fit(folder, result, crop, seed=args.seed, ctx=ctx)
                seconds = time.perf_counter() - t0
                render = load_image(folder / "render.png")
                presets = _preset_distances(crop, ctx)
                best = min(presets, key=presets.get)
                distance, floor = _judge.texture_distance(crop, render), _judge.texture_distance(crop, neighbour)
                table["rows"].append(
                    {
                        "photo": entry.name, "distance": distance, "floor": floor, "ratio": distance / floor,
                        "best_preset": best, "best_preset_distance": presets[best], "colour_delta_e": _judge.colour_delta_e(crop, render),
                        "seconds": seconds, "held_out": entry.held_out, "box": list(entry.box), "neighbour": list(entry.neighbour),
                        "floor_colour_delta_e": _judge.colour_delta_e(crop, neighbour), "preset_distances": presets,
                        "fitted": {name: float(result.values[name]) for name in FUR}, "fit_result": result.result,
                        "coat": result.values.get("coat"), "coat_seconds": (result.coat_fit or {}).get("seconds"),
                    }
                )  # fmt: skip
                bar.write(f"{entry.name}: {json.dumps(table['rows'][-1])}", file=sys.stderr)  # a long run's rows survive an interruption
                bar.update(1)
    finally:
        bar.close()
    table.update(bench_seconds=time.perf_counter() - t_all, load_after=os.getloadavg())
    if args.json:
        return table
    print(f"furfit bench photos: options {table['options']}, seed {args.seed}, {table['cpu_count']} CPUs, load {table['load_before'][0]:.1f} -> {table['load_after'][0]:.1f}, {table['bench_seconds']:.0f} s")
    print(f"{'photo':22s} {'distance':>8s} {'floor':>6s} {'ratio':>6s} {'best_preset':>14s} {'preset_d':>8s} {'ΔE':>5s} {'floor ΔE':>8s} {'seconds':>7s}")
    for row in table["rows"]:
        mark = "" if row["held_out"] else " (bundled)"
        print(f"{row['photo']:22s} {row['distance']:8.3f} {row['floor']:6.3f} {row['ratio']:6.2f} {row['best_preset']:>14s} {row['best_preset_distance']:8.3f} {row['colour_delta_e']:5.1f} {row['floor_colour_delta_e']:8.1f} {row['seconds']:7.1f}{mark}")
    return None

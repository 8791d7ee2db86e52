"""The amortised start against the global screen on real crops: the fitter's loss and the
judge's texture distance (furfit.fit._judge, nothing the loss uses) of each start's fit.

    python bench/compare_starts.py [--photos NAME,...] [--json]

For each crop of ``furfit.fit._judge.PHOTOS`` named (default: the held-out chelsea brow and
cheek and the bundled crown, one fit size), fits it as ``furfit fit`` does (seed 0, default
options) with ``start="amortised"`` then ``start="screen"``, alternating, and prints each
fit's loss, seed-to-seed floor, seconds and the judge's distance from the crop to its GL
render.png (and the crop's floor: against its neighbouring crop).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parent.parent)]

import jax  # noqa: E402

from furfit._cli._fit import enable_compilation_cache  # noqa: E402
from furfit._images import load_image  # noqa: E402
from furfit.fit import FUR, PHOTOS, fit_photo, write_fit  # noqa: E402
from furfit.fit import _judge  # noqa: E402
from furfit.render import default_context  # noqa: E402

DEFAULT = ("chelsea-brow-left", "chelsea-cheek-left", "chelsea-crown")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--photos", default=",".join(DEFAULT))
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    enable_compilation_cache()
    ctx = default_context()
    entries = {entry.name: entry for entry in PHOTOS}
    rows = []
    table = {"load_before": os.getloadavg(), "rows": rows}
    with tempfile.TemporaryDirectory() as scratch:
        for name in args.photos.split(","):
            entry = entries[name]
            source = _judge.source_photo(entry.source)
            crop, neighbour = _judge.cut(source, entry.box), _judge.cut(source, entry.neighbour)
            floor = _judge.texture_distance(crop, neighbour)
            for start in ("amortised", "screen"):
                t0 = time.perf_counter()
                result = fit_photo(crop, key=jax.random.key(0), start=start)
                seconds = time.perf_counter() - t0
                folder = Path(scratch) / f"{name}-{start}"
                folder.mkdir()
                write_fit(folder, result, crop, seed=0, ctx=ctx)
                render = load_image(folder / "render.png")
                rows.append({
                    "photo": name, "start": start, "loss": result.loss, "seed_floor": result.seed_floor, "seconds": round(seconds, 1),
                    "distance": _judge.texture_distance(crop, render), "floor": floor, "colour_delta_e": _judge.colour_delta_e(crop, render),
                    "fitted": {n: float(result.values[n]) for n in FUR + ("pixels_per_texel",)}, "load": os.getloadavg()[0],
                })  # fmt: skip
                print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    table["load_after"] = os.getloadavg()
    print(json.dumps(table, indent=1) if args.json else "\n".join(f"{r['photo']:20s} {r['start']:9s} loss {r['loss']:.2f} (floor {r['seed_floor']:.2f}) distance {r['distance']:.3f} (floor {r['floor']:.3f}) {r['seconds']:.0f} s" for r in rows))


if __name__ == "__main__":
    main()

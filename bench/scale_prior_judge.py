"""The scale prior (issue 17 item 4) on real photos, by the judge: each tuning crop of
``bench/coat_tuning.py`` and each bundled crop fitted as ``furfit fit`` does with the
prior's default sd and with none (``scale_prior=0``), alternating, then the judge's ratio
of the GL ``render.png`` to the crop's floor. Never a held-out crop.

    python bench/scale_prior_judge.py [--out bench/results/scale-prior-judge.json] [--seed 0]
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

from coat_tuning import TUNING  # noqa: E402
from furfit._images import load_image  # noqa: E402
from furfit._io import write_text_atomic  # noqa: E402
from furfit.fit import fit_photo, write_fit, _judge  # noqa: E402
from furfit.fit._fit import SCALE_PRIOR_SD  # noqa: E402
from furfit.render import create_context  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench/results/scale-prior-judge.json"))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    ctx = create_context()
    crops = [*TUNING, *(p for p in _judge.PHOTOS if not p.held_out)]
    rows = []
    table = {"load_before": os.getloadavg(), "cpu_count": os.cpu_count(), "rows": rows}
    with tempfile.TemporaryDirectory() as scratch:
        for entry in crops:
            source = _judge.source_photo(entry.source)
            crop, neighbour = _judge.cut(source, entry.box), _judge.cut(source, entry.neighbour)
            floor = _judge.texture_distance(crop, neighbour)
            for sd in (SCALE_PRIOR_SD, 0.0):
                t0 = time.perf_counter()
                result = fit_photo(crop, key=jax.random.key(args.seed), scale_prior=sd)
                folder = Path(scratch) / f"{entry.name}-{sd}"
                folder.mkdir()
                write_fit(folder, result, crop, seed=args.seed, ctx=ctx)
                ratio = _judge.texture_distance(crop, load_image(folder / "render.png")) / floor
                rows.append({"photo": entry.name, "scale_prior": sd, "ratio": ratio, "pixels_per_texel": float(result.values["pixels_per_texel"]), "seconds": time.perf_counter() - t0})
                print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    table["load_after"] = os.getloadavg()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out, json.dumps(table, indent=1))


if __name__ == "__main__":
    main()

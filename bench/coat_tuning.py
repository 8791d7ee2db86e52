"""The coat stage's tuning crops (issue 18 item 2), and the judge's numbers on them.

    python bench/coat_tuning.py [--out bench/results/coat-tuning.json] [--seed 0]

Chosen (by looking at where the source photos show fur or grass) and written down here
*before* any measurement of the coat stage; none overlaps a held-out crop of
``furfit bench photos`` (``furfit.fit._judge.PHOTOS``, data/PHOTOS.md), a bundled crop,
or any of their neighbours. Every choice of the coat stage (furfit/fit/_coat.py) was made
on these crops only; the held-out crops were measured once, at the end.

For each crop: the photo fitted once as ``furfit fit`` does, then the judge's texture
distance and mean-colour ΔE of the GL render of the fit without the coat stage (the
thesis's colour model) and with it, beside the crop's floor (its neighbour), and the
judge's ratio of every candidate the stage scored (its composed render: for the tuning
record only; the stage chooses by the fit's statistics and never sees the judge).
``--only`` also takes the bundled crops' names (chelsea-crown, chelsea-forehead, grass),
which may be tuned on; never a held-out crop's.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parent.parent)]

from furfit._io import write_text_atomic  # noqa: E402
from furfit.fit._judge import HeldOutCrop  # noqa: E402

#: The tuning crops: (name, source, box, neighbour), boxes (x, y, w, h) in pixels.
TUNING = (
    HeldOutCrop("chelsea-temple-right", "chelsea", (296, 0, 48, 40), (296, 40, 48, 40), held_out=False),
    HeldOutCrop("chelsea-nose-left", "chelsea", (200, 168, 64, 48), (264, 168, 32, 40), held_out=False),
    HeldOutCrop("chelsea-cheek-right", "chelsea", (300, 168, 48, 48), (300, 216, 48, 40), held_out=False),
    HeldOutCrop("grass-mid-left", "grass", (0, 300, 96, 96), (0, 396, 96, 96), held_out=False),
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="bench/results/coat-tuning.json")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--only", nargs="*", default=None, help="crop names (default all)")
    args = parser.parse_args()

    import jax

    from furfit.fit import _judge, fit_photo, gl_render
    from furfit.fit._coat import fit_coat
    from furfit.model import generate_typeset
    from furfit.render import create_context

    from furfit.fit import _coat

    ctx = create_context()
    rows = []
    bundled = tuple(entry for entry in _judge.PHOTOS if not entry.held_out)
    for entry in TUNING + bundled:
        if (args.only is None and entry in bundled) or (args.only and entry.name not in args.only):
            continue
        source = _judge.source_photo(entry.source)
        crop, neighbour = _judge.cut(source, entry.box), _judge.cut(source, entry.neighbour)
        row = {"photo": entry.name, "box": list(entry.box), "neighbour": list(entry.neighbour), "floor": _judge.texture_distance(crop, neighbour), "floor_colour_delta_e": _judge.colour_delta_e(crop, neighbour)}
        t0 = time.perf_counter()
        thesis = fit_photo(crop, key=jax.random.key(args.seed), coat=False)
        row["fit_seconds"] = time.perf_counter() - t0
        scored, score = [], _coat._score

        def judged(result, photo, values, bases, seconds):  # the judge of each candidate, recorded beside the stage
            candidate = score(result, photo, values, bases, seconds)
            scored.append({"values": values, "loss": candidate.loss, "ratio": _judge.texture_distance(crop, candidate.render) / row["floor"]})
            return candidate

        _coat._score = judged
        try:
            coated = fit_coat(thesis, crop, seed=jax.random.key(args.seed), ctx=ctx)
        finally:
            _coat._score = score
        row["candidates"] = scored
        for stage, result in (("thesis", thesis), ("coat", coated)):
            render = gl_render(generate_typeset(args.seed, result.params, settings=result.settings), result, ctx=ctx)
            row[stage] = {"distance": _judge.texture_distance(crop, render), "colour_delta_e": _judge.colour_delta_e(crop, render)}
            row[stage]["ratio"] = row[stage]["distance"] / row["floor"]
            if result.coat_fit:
                row[stage] |= {"seconds": result.coat_fit["seconds"], "seconds_by_part": result.coat_fit["seconds_by_part"], "chosen": result.coat_fit["chosen"]}
        rows.append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
    out = {"seed": args.seed, "load": os.getloadavg(), "rows": rows}
    write_text_atomic(Path(args.out), json.dumps(out, indent=2))


if __name__ == "__main__":
    main()

"""The coat stage's structure re-screen (issue 18 item 2) on synthetic coat targets: the
structural fit's density and thickness, chosen under the thesis's colour model, against
those the stage draws when it re-screens them wearing the chosen coat.

    python bench/coat_structure.py [--out bench/results/coat-structure.json] [--targets bench|tuning]
                                   [--keep FITS.pkl] [--only VARIANT ...]

``--targets tuning`` (default): :data:`TUNING_TARGETS`, written down here before the
re-screen's grid and rounds were chosen, on seeds apart from ``furfit bench fit``'s
(targets 10 000+, floors 20 000+); ``bench``: ``furfit bench fit --coat --targets 3
--spread``'s own targets and seeds (the measurement, not the tuning). Each target is drawn
as that bench draws it (the discrete generator through GL, one view, white fur colour,
its comb, length, scale and colours given), fitted once structurally (``coat=False``,
the default fit options), then the coat stage is run on that one fit with each variant of
its rounds (:data:`VARIANTS`). Per variant: the drawn density and thickness, the stage's
loss beside the stage's loss of a second seed of the truth wearing its true coat (the
floor the stage could reach), every candidate's loss, and its seconds. ``--keep``: the
structural fits pickled there, read back when the file exists (to run other variants on
the same fits).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pickle
import sys
import time
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parent.parent)]

#: (density, thickness, curliness, index into COAT_TARGETS, seed): the tuning targets, apart
#: from the bench's grid points and seeds.
TUNING_TARGETS = (
    (0.35, 0.5, 0.3, 0, 60_000),
    (0.75, 0.35, 0.25, 1, 60_001),
    (0.2, 0.65, 0.4, 2, 60_002),
    (0.6, 0.6, 0.2, 1, 60_003),
)
#: Floors of the tuning targets: the same truth on these seeds.
TUNING_FLOOR_SEED = 61_000


def variants():
    """The rounds each variant of the stage runs (names → rounds): the re-screen as built
    (``_coat.ROUNDS + _coat.STRUCTURE``; the stage's default is ``_coat.ROUNDS``) and those
    tried beside it."""
    from furfit.fit import _coat

    by_density = tuple({"density": d, "density_factor": 1.0} for d in _coat.DENSITIES)
    by_thickness = tuple({"thickness": t, "thickness_factor": 1.0} for t in _coat.THICKNESSES)
    curliness = tuple({"curliness": c} for c in (0.1, 0.35, 0.6, 0.85))
    grid = (_coat.STRUCTURE_GRID,)
    return {
        "coat only": _coat.ROUNDS,
        "coat, then structure": _coat.ROUNDS + (by_density, by_thickness),
        "structure, then coat": (by_density, by_thickness) + _coat.ROUNDS,
        "coat, structure twice": _coat.ROUNDS + (by_density, by_thickness) * 2,
        "coat, then grid": _coat.ROUNDS + grid,
        "coat, grid, coat": _coat.ROUNDS + grid + _coat.ROUNDS,
        "coat, grid, curliness, coat": _coat.ROUNDS + grid + (curliness,) + _coat.ROUNDS,
        "coat, grid, refine (the stage's)": _coat.ROUNDS + _coat.STRUCTURE,
        "grid, refine, then coat": _coat.STRUCTURE + _coat.ROUNDS,
        "coat, at the true structure": _coat.ROUNDS,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="bench/results/coat-structure.json")
    parser.add_argument("--targets", choices=("tuning", "bench"), default="tuning")
    parser.add_argument("--only", nargs="*", default=None, help="variant names (default all)")
    parser.add_argument("--keep", default=None, help="a pickle of the structural fits: read when present, else written")
    args = parser.parse_args()

    import jax
    import jax.numpy as jnp
    import numpy as np

    from furfit._io import write_text_atomic
    from furfit.fit import FIT_SETTINGS, fit_photos, reference_images
    from furfit.fit._coat import _loss, fit_coat
    from furfit.model import FurParams
    from furfit.render import create_context
    from furfit.validate import _bench

    view = dataclasses.replace(_bench.BENCH_VIEW, fur_colour=jnp.ones(3))
    if args.targets == "bench":
        grid = _bench.bench_grid(3, spread=True)
        targets = [(*dtc, i % len(_bench.COAT_TARGETS), _bench.TARGET_SEED + i, _bench.FLOOR_SEED + i) for i, dtc in enumerate(grid)]
    else:
        targets = [(d, t, c, coat, seed, TUNING_FLOOR_SEED + i) for i, (d, t, c, coat, seed) in enumerate(TUNING_TARGETS)]

    def image(dtc, coat, seed):
        return reference_images(seed, FurParams(*dtc), [view], settings=dataclasses.replace(FIT_SETTINGS, coat=_bench.COAT_TARGETS[coat]))[0]

    truth = _bench._nuisance_truth(view)
    options = {"supersample": 1, "fit_size": max(view.height, view.width), "coat": False}
    key = jax.random.key(0)
    t0 = time.perf_counter()
    kept = Path(args.keep) if args.keep else None
    if kept is not None and kept.exists():
        structural = pickle.loads(kept.read_bytes())
    else:
        structural = fit_photos([image(t[:3], t[3], t[4]) for t in targets], key=key, fixed=truth, settings=FIT_SETTINGS, view=view, **options)
        if kept is not None:
            try:
                kept.write_bytes(pickle.dumps(structural))
            except Exception as error:  # noqa: BLE001 — a cache only: the bench goes on without it
                print(f"--keep: not kept ({error})", file=sys.stderr)
    fit_seconds = time.perf_counter() - t0
    ctx = create_context()
    chosen = {name: rounds for name, rounds in variants().items() if args.only is None or name in args.only}
    rows = []
    for (d, t, c, coat, seed, floor_seed), result in zip(targets, structural):
        photo = image((d, t, c), coat, seed)
        floor = image((d, t, c), coat, floor_seed)
        row = {"truth": [d, t, c], "coat": coat, "seed": seed, "structural": [float(result.values[n]) for n in ("density", "thickness", "curliness")], "structural_loss": result.loss, "stage_floor": _loss(result, floor), "variants": {}}
        at_truth = dataclasses.replace(result, values={**result.values, "density": d, "thickness": t, "curliness": c})
        for name, rounds in chosen.items():
            coated = fit_coat(at_truth if "true structure" in name else result, photo, seed=key, ctx=ctx, rounds=rounds)
            drawn = coated.coat_fit["drawn"]
            row["variants"][name] = {"density": drawn["density"], "thickness": drawn["thickness"], "curliness": drawn["curliness"], "loss": coated.coat_fit["loss"], "chosen": coated.coat_fit["chosen"], "seconds": coated.coat_fit["seconds"], "seconds_by_part": coated.coat_fit["seconds_by_part"], "candidates": coated.coat_fit["candidates"]}
            print(json.dumps({"truth": [d, t, c], "variant": name, **{k: v for k, v in row["variants"][name].items() if k in ("density", "thickness", "curliness", "loss", "seconds")}, "stage_floor": row["stage_floor"]}), file=sys.stderr, flush=True)
        rows.append(row)
    summary = {}
    for name in chosen:
        errors = np.array([[abs(r["variants"][name]["density"] - r["truth"][0]), abs(r["variants"][name]["thickness"] - r["truth"][1])] for r in rows])
        summary[name] = {"density_mae": float(errors[:, 0].mean()), "thickness_mae": float(errors[:, 1].mean()), "loss_over_stage_floor": [r["variants"][name]["loss"] / r["stage_floor"] for r in rows]}
    out = {"targets": args.targets, "fit_seconds": fit_seconds, "load": os.getloadavg(), "summary": summary, "rows": rows}
    print(json.dumps(summary, indent=1), file=sys.stderr)
    write_text_atomic(Path(args.out), json.dumps(out, indent=2))


if __name__ == "__main__":
    main()

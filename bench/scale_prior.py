"""Choose the scale prior's sd (issue 17 item 4) on tuning targets, never on the held-out ones.

A target made at the default patch scale (``furfit.validate.DEFAULT_SCENE``: 1 pixel a
texel), fitted with nothing else given (every nuisance value free), as ``furfit bench fit
--scene default --nuisance`` does — but on *tuning* targets of its own, written down here
before any fit:

* tuning: grid points (0.2, 0.55, 0.55), (0.55, 0.9, 0.2), (0.9, 0.55, 0.55), target seeds
  40000, 40001, 40002 (no other bench uses them);
* held out (not fitted here): ``furfit bench fit --scene default --nuisance --targets 4
  --spread`` — grid points (0.2, 0.2, 0.2), (0.2, 0.9, 0.2), (0.55, 0.55, 0.55),
  (0.9, 0.2, 0.9) at target seeds 10000–10003 — measured once, with the chosen sd.

    python bench/scale_prior.py --sd 0.1 0.3 [--targets 3] [-o bench/results/scale-prior-tuning.json]
    python bench/scale_prior.py --photos --sd 0 0.1 -o bench/results/scale-prior-photos.json

``--photos``: instead, the bundled crops (``data/chelsea-crown.png``, ``chelsea-forehead``,
``grass``; never the held-out crops of ``furfit/fit/_judge.py``) fitted as ``furfit fit``
does (the coat stage off: it moves no value here), with each sd in turn (photo by photo, alternating): the loss of the statistics
(without the prior's entry), the fitted values and scale — does the prior wreck real photos?

Prints, per sd, each target's fitted density, thickness and scale and the MAE; the coat
stage is off (it does not move density or thickness). Options as the bench's: supersample
1, fit size 128 (the scene's), the fitter's key 0.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import numpy as np

from furfit._io import write_text_atomic
from furfit.fit import FIT_SETTINGS, FUR, fit_photos, reference_images
from furfit.model import FurParams
from furfit.validate._bench import DEFAULT_SCENE

TUNING_TARGETS = ((0.2, 0.55, 0.55), (0.55, 0.9, 0.2), (0.9, 0.55, 0.55))
TUNING_SEED = 40_000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sd", type=float, nargs="+", default=[0.1, 0.3], help="scale prior sds to try (0: none)")
    parser.add_argument("--targets", type=int, default=len(TUNING_TARGETS), help="how many of the tuning targets")
    parser.add_argument("-o", "--output", default="bench/results/scale-prior-tuning.json")
    parser.add_argument("--photos", action="store_true", help="fit the bundled crops instead (see above)")
    parser.add_argument("--names", nargs="+", default=["chelsea-crown", "chelsea-forehead", "grass"], help="with --photos: which bundled crops")
    args = parser.parse_args()
    if args.photos:
        return photos(args)
    truths = TUNING_TARGETS[: args.targets]
    images = [reference_images(TUNING_SEED + i, FurParams(*dtc), (DEFAULT_SCENE,), settings=FIT_SETTINGS)[0] for i, dtc in enumerate(truths)]
    out = {"load_before": os.getloadavg(), "truths": [list(t) for t in truths], "seed": TUNING_SEED, "runs": []}
    for sd in args.sd:
        t0 = time.perf_counter()
        results = fit_photos(images, key=jax.random.key(0), view=DEFAULT_SCENE, settings=FIT_SETTINGS, supersample=1, fit_size=128, coat=False, scale_prior=sd)
        rows = []
        for dtc, result in zip(truths, results):
            fitted = [float(result.values[name]) for name in FUR]
            rows.append({
                "truth": list(dtc), "fitted": fitted, "pixels_per_texel": float(result.values["pixels_per_texel"]),
                "loss": result.loss, "statistics_loss": result.scale.get("statistics_loss"), "seed_floor": result.seed_floor,
                "sd": {name: result.sd.get(name) for name in (*FUR, "pixels_per_texel")},
            })  # fmt: skip
        errors = np.abs(np.array([[f - t for f, t in zip(row["fitted"], row["truth"])] for row in rows]))
        run = {"sd": sd, "seconds": time.perf_counter() - t0, "load": os.getloadavg(), "mae": {name: float(errors[:, i].mean()) for i, name in enumerate(FUR)}, "rows": rows}
        out["runs"].append(run)
        print(f"sd {sd}: MAE " + ", ".join(f"{k} {v:.3f}" for k, v in run["mae"].items()) + f"  ({run['seconds']:.0f} s, load {run['load'][0]:.1f})", flush=True)
        for row in rows:
            print(f"  truth {row['truth']} fitted {np.round(row['fitted'], 3).tolist()} scale {row['pixels_per_texel']:.3f} loss {row['loss']:.3f} floor {row['seed_floor']:.3f}", flush=True)
        write_text_atomic(args.output, json.dumps(out, indent=1))


def photos(args) -> None:
    from furfit.fit import bundled_photo

    out = {"load_before": os.getloadavg(), "rows": []}
    for name in args.names:
        for sd in args.sd:
            t0 = time.perf_counter()
            result = fit_photos([bundled_photo(name)], key=jax.random.key(0), coat=False, scale_prior=sd)[0]
            row = {
                "photo": name, "sd": sd, "statistics_loss": result.scale.get("statistics_loss"), "loss": result.loss, "seed_floor": result.seed_floor,
                "fitted": {k: float(result.values[k]) for k in (*FUR, "pixels_per_texel", "fur_length")}, "seconds": time.perf_counter() - t0, "load": os.getloadavg()[0],
            }  # fmt: skip
            out["rows"].append(row)
            print(f"{name} sd {sd}: statistics loss {row['statistics_loss']:.3f} (floor {row['seed_floor']:.3f}) fitted " + ", ".join(f"{k} {v:.3f}" for k, v in row["fitted"].items()) + f"  ({row['seconds']:.0f} s, load {row['load']:.1f})", flush=True)
            write_text_atomic(args.output, json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

"""Can soft renders train the curliness regression that reads discrete + GL images?

    python bench/curl_training_samples.py D T [--samples N] [--json]

At density D and thickness T, in the bench's two views (``BENCH_VIEW``, ``TOP_VIEW``),
draws N training samples of the fitter's design (``curl_design``: curliness stratified
over [0.02, 0.98], density and thickness within ±0.04) three ways — discrete type sets
drawn by GL, soft renders with each pool's collision outcome (``place_hairs``), soft
renders without it (every hair's first attempt) — and N discrete + GL *test* images of an
independent design and seeds. Prints the mean absolute curliness error on the test images
of the ridge regression (``ridge_loo``) trained on each kind of sample, beside the
leave-one-out error of the GL-trained regression on the test images themselves (what the
fitter's ``curliness_sd`` reports) and the prior's (always answering the mean).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parent.parent)]

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from furfit.fit import FIT_SETTINGS, curl_design, image_statistics, reference_statistics, ridge_loo  # noqa: E402
from furfit.model import FurParams, place_hairs  # noqa: E402
from furfit.render import render_patch_soft, soft_shell_maps  # noqa: E402
from furfit.validate import BENCH_VIEW, TOP_VIEW  # noqa: E402
from furfit.validate._bench import REGRESSION_SEED  # noqa: E402

VIEWS = (BENCH_VIEW, TOP_VIEW)
SETTINGS = FIT_SETTINGS


@jax.jit
def soft_stats(key, fur, attempt):
    """Statistics of the soft render in every view; ``attempt`` the collision outcome or
    ``None`` (every hair's first attempt)."""
    maps = soft_shell_maps(key, FurParams(fur[0], fur[1], fur[2]), settings=SETTINGS, placement=attempt)
    return jnp.concatenate([image_statistics(render_patch_soft(maps, view)) for view in VIEWS])


def gl_stats(design, first_seed):
    return np.asarray([reference_statistics(first_seed + i, FurParams(*map(float, fur)), VIEWS, settings=SETTINGS) for i, fur in enumerate(design)])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("density", type=float)
    parser.add_argument("thickness", type=float)
    parser.add_argument("--samples", type=int, default=96)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    n = args.samples
    train = curl_design(np.random.default_rng(REGRESSION_SEED), n, args.density, args.thickness)
    test = curl_design(np.random.default_rng(REGRESSION_SEED + 1), n, args.density, args.thickness)
    seconds = {}
    clock = time.perf_counter()
    test_stats = gl_stats(test, REGRESSION_SEED + n)
    training = {"gl": gl_stats(train, REGRESSION_SEED)}
    seconds["gl"] = (time.perf_counter() - clock) / (2 * n)
    keys = jax.random.split(jax.random.key(REGRESSION_SEED), n)
    clock = time.perf_counter()
    training["soft"] = np.asarray([np.asarray(soft_stats(k, jnp.asarray(fur, jnp.float32), jnp.asarray(place_hairs(k, FurParams(*map(float, fur)), settings=SETTINGS).attempt))) for k, fur in zip(keys, train)])
    seconds["soft"] = (time.perf_counter() - clock) / n
    clock = time.perf_counter()
    training["soft without collisions"] = np.asarray([np.asarray(soft_stats(k, jnp.asarray(fur, jnp.float32), None)) for k, fur in zip(keys, train)])
    seconds["soft without collisions"] = (time.perf_counter() - clock) / n
    truth = test[:, 2]
    out = {
        "density": args.density, "thickness": args.thickness, "samples": n,
        "test_loo_mae": float(np.abs(np.clip(ridge_loo(test_stats, truth).loo, 0, 1) - truth).mean()),
        "prior_mae": float(np.abs(truth - truth.mean()).mean()),
        "trained_on": {name: float(np.abs(np.clip([ridge_loo(stats, train[:, 2]).predict(s) for s in test_stats], 0, 1) - truth).mean()) for name, stats in training.items()},
        "seconds_per_sample": {name: round(value, 3) for name, value in seconds.items()},
    }
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        errors = ", ".join(f"{name} {value:.3f}" for name, value in out["trained_on"].items())
        print(f"(d, t) = ({args.density}, {args.thickness}), {n} samples: test MAE trained on {errors}; GL leave-one-out {out['test_loo_mae']:.3f}, prior {out['prior_mae']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

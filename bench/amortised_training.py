"""Build the amortised start's regressor (``data/amortised-start.npz``, furfit/fit/_amortised.py).

    python bench/amortised_training.py samples --first 0 --count N OUT.npz   # draw samples
    python bench/amortised_training.py train TRAIN.npz... --held-out HELD.npz [--penalty P]

Samples come from the discrete generator drawn by GL (``reference_images``: never the soft
renderer, so the regressor is not trained on the model it starts), each with its own seed:
training seeds are ``TRAIN_SEED + i``, held-out seeds ``HELD_OUT_SEED + i`` (written down
before training; the held-out samples are never used to fit or to choose the penalty, which
is chosen by 5-fold cross-validation on the training samples). Each seed also draws the
sample's values (``sample_design``). Deterministic: the same seeds give the same file.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parent.parent)]

import numpy as np  # noqa: E402

from furfit.fit import FIT_SETTINGS, reference_images  # noqa: E402
from furfit.fit import _amortised  # noqa: E402
from furfit.model import FurParams  # noqa: E402

TRAIN_SEED = 600_000
HELD_OUT_SEED = 700_000
PENALTIES = (0.3, 1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0)


def draw(seed: int) -> tuple[np.ndarray, dict]:
    design = _amortised.sample_design(seed)
    settings = dataclasses.replace(FIT_SETTINGS, variance_range=(design["variance_low"], float(FIT_SETTINGS.variance_range[1])))
    params = FurParams(design["density"], design["thickness"], design["curliness"])
    image = reference_images(seed, params, [_amortised.sample_scene(design)], settings=settings, supersample=design["supersample"])[0]
    return _amortised.features(image), design


def samples(args) -> None:
    base = HELD_OUT_SEED if args.held_out else TRAIN_SEED
    feats, designs = [], []
    t0 = time.perf_counter()
    for i in range(args.first, args.first + args.count):
        f, d = draw(base + i)
        feats.append(f)
        designs.append(d)
        if (len(feats) % 20) == 0:
            print(f"{len(feats)} samples, {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    np.savez(args.out, features=np.asarray(feats), designs=np.asarray(json.dumps(designs)), seeds=np.arange(base + args.first, base + args.first + args.count))
    print(f"{args.count} samples in {time.perf_counter() - t0:.1f} s -> {args.out}", file=sys.stderr)


def load(paths):
    feats, designs, seeds = [], [], []
    for path in paths:
        with np.load(path) as data:
            feats.append(data["features"])
            designs += json.loads(str(data["designs"]))
            seeds.append(data["seeds"])
    return np.concatenate(feats), designs, np.concatenate(seeds)


def train(args) -> None:
    X, designs, seeds = load(args.train)
    Y = np.stack([_amortised.design_targets(d) for d in designs])
    finite = np.isfinite(X).all(axis=1)
    X, Y, designs = X[finite], Y[finite], [d for d, ok in zip(designs, finite) if ok]
    folds = np.arange(len(X)) % 5
    scores = {}
    for penalty in PENALTIES:
        error = 0.0
        for k in range(5):
            arrays = _amortised.fit_regressor(X[folds != k], Y[folds != k], penalty=penalty)
            start = _amortised.AmortisedStart(sd={}, spread=np.zeros(1), info={}, **arrays)
            pred = ((X[folds == k] - start.mean) / start.scale) @ start.weights + start.intercept
            error += float(np.sum((pred - Y[folds == k]) ** 2 / Y.var(axis=0)))
        scores[penalty] = error / len(X)
    penalty = min(scores, key=scores.get)
    arrays = _amortised.fit_regressor(X, Y, penalty=penalty)
    HX, held_designs, held_seeds = load(args.held_out)
    ok = np.isfinite(HX).all(axis=1)
    start = _amortised.AmortisedStart(sd={}, spread=np.zeros(1), info={}, **arrays)
    held = _amortised.held_out_sd(start, HX[ok], [d for d, o in zip(held_designs, ok) if o])
    info = {
        "train_seeds": [int(seeds.min()), int(seeds.max())], "train_samples": int(len(X)), "held_out_seeds": [int(held_seeds.min()), int(held_seeds.max())],
        "held_out_samples": int(ok.sum()), "penalty": penalty, "cv_score": scores, "held_out_value_mae": held["value_mae"], "held_out_value_sd": held["value_sd"], "script": "bench/amortised_training.py",
    }
    _amortised.save_regressor(args.out, arrays, sd=held["sd"], spread=X.std(axis=0), info=info)
    print(json.dumps({"penalty": penalty, "cv": scores, **held}, indent=1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    s = sub.add_parser("samples")
    s.add_argument("out")
    s.add_argument("--first", type=int, default=0)
    s.add_argument("--count", type=int, default=100)
    s.add_argument("--held-out", action="store_true", help="held-out seeds (HELD_OUT_SEED + i) instead of training seeds")
    t = sub.add_parser("train")
    t.add_argument("train", nargs="+")
    t.add_argument("--held-out", nargs="+", required=True)
    t.add_argument("--out", default=str(Path(__file__).resolve().parent.parent / "data" / _amortised.REGRESSOR_NAME))
    args = parser.parse_args()
    samples(args) if args.command == "samples" else train(args)


if __name__ == "__main__":
    main()

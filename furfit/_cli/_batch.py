"""``furfit batch DIR… -o OUT`` (fit a photo library on a Dask cluster, issue 20) and
``furfit bench batch`` (its photos per minute with 1 and 2 local workers)."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from .._errors import FitFailed, InvalidInput
from ._common import add_command, number, progress
from ._fit import _add_fit_options, _options, _photo_paths


def add_parser(subparsers) -> None:
    parser = add_command(
        subparsers, "batch", run, help="fit a library of fur photos on a Dask cluster, resumably, into one results table",
        description="Fit every photo (files, or folders whose images are all fitted) with the fitter of `furfit fit`, "
        "one Dask task a photo, on the scheduler at --scheduler or a local cluster of --workers processes. Each "
        "photo's results go into OUT/<name>/ as `furfit fit` writes them; OUT/results.csv and OUT/results.jsonl "
        "hold one row a photo. Photos already fitted with the same content and options are skipped (--redo refits); "
        "a photo that fails gets its error row and the batch goes on.",
    )  # fmt: skip
    parser.add_argument("photos", nargs="+", type=Path, metavar="PHOTO", help="photo files, or folders whose images are all fitted")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler, e.g. tcp://10.0.0.5:8786 (workers must see the photo and output paths)")
    where.add_argument("--workers", type=number(1, 256, int), default=None, metavar="N", help="local worker processes when no --scheduler is given (default 1)")
    parser.add_argument("--redo", action="store_true", help="refit photos whose results are already complete")
    _add_fit_options(parser)
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="OUTDIR", help="folder of the results (made if missing; each photo's sub-folder replaced atomically)")


def add_bench(bench_subparsers) -> None:
    parser = add_command(
        bench_subparsers, "batch", run_bench, help="photos per minute of `furfit batch` with 1 and 2 local workers",
        description="Fit the same crops of the bundled photos with a local cluster of each worker count; each worker "
        "first fits one untimed photo (its compilation, or the persistent cache's load, is reported apart), then the "
        "timed photos give photos per minute and the per-photo seconds.",
    )  # fmt: skip
    parser.add_argument("--photos", type=number(1, 1000, int), default=4, metavar="N", help="timed photos per worker count (default 4)")
    parser.add_argument("--workers", type=lambda text: tuple(int(part) for part in text.split(",")), default=(1, 2), metavar="N[,N]", help="worker counts (default 1,2)")
    _add_fit_options(parser)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def run(args) -> dict:
    from ..fit import _batch

    paths = _photo_paths(args.photos)
    bar = progress(total=len(paths), desc="batch", enabled=not args.json)
    many = len(paths) > 1

    def report(row, counts):
        bar.update(1)
        bar.set_postfix_str(f"{counts['failed']} failed, {counts['photos_per_minute']:.2f} photos/min")
        if row["status"] == _batch.FAILED and many:
            bar.write(f"furfit batch: {row['name']}: {_one_line(row['error'])}", file=sys.stderr)

    try:
        summary = _batch.fit_batch(paths, args.output, scheduler=args.scheduler, workers=args.workers, redo=args.redo, seed=args.seed, progress=report, **_options(args))
    finally:
        bar.close()
    if summary.fitted + summary.skipped == 0:
        reasons = summary.as_dict()["failures"]
        detail = next(iter(reasons.values())) if len(reasons) == 1 else f"{len(reasons)} photos failed (see {summary.output / _batch.TABLE_CSV})"
        raise InvalidInput(f"no photo could be fitted: {_one_line(detail)}")
    return summary.as_dict()


def bench_photos(count: int) -> list:
    """``count`` distinct 64-pixel crops of the bundled photos' sources (the cat's coat
    and grass), in a fixed order."""
    import numpy as np
    import skimage.data

    sources = [skimage.data.chelsea().astype(np.float32) / 255.0, skimage.data.grass().astype(np.float32) / 255.0]
    crops = []
    for i in range(count):
        image = sources[i % 2]
        if image.ndim == 2:
            image = np.repeat(image[..., None], 3, axis=2)
        step = i // 2
        y, x = (24 * step) % (image.shape[0] - 64), (40 * step) % (image.shape[1] - 64)
        crops.append(image[y : y + 64, x : x + 64])
    return crops


def run_bench(args) -> dict:
    from .._images import save_png
    from ..fit import _batch

    import tempfile

    table = {"options": _options(args), "photos": args.photos, "cpu_count": os.cpu_count(), "load_before": os.getloadavg(), "runs": []}
    with tempfile.TemporaryDirectory(prefix="furfit-bench-batch-") as scratch:
        scratch = Path(scratch)
        for workers in args.workers:
            if workers < 1:
                raise InvalidInput(f"--workers: worker counts must be >= 1, got {workers}")
            photos = scratch / f"photos-{workers}"
            photos.mkdir()
            paths = []
            for i, crop in enumerate(bench_photos(workers + args.photos)):
                paths.append(photos / f"crop-{i:03d}.png")
                save_png(paths[-1], crop)
            with _batch.connect(workers=workers) as client:
                t0 = time.perf_counter()
                warm = _batch.fit_batch(paths[:workers], scratch / f"warm-{workers}", scheduler=client, seed=args.seed, **_options(args))
                warm_seconds = time.perf_counter() - t0
                timed = _batch.fit_batch(paths[workers:], scratch / f"out-{workers}", scheduler=client, seed=args.seed, **_options(args))
            seconds = [row["seconds"] for row in timed.rows.values() if row["status"] == _batch.FITTED]
            if not seconds:  # nothing to time: say why instead of a table of zeros
                errors = [row.get("error") for row in (*warm.rows.values(), *timed.rows.values()) if row.get("error")]
                raise FitFailed(f"bench batch: every photo failed with {workers} worker{'s' * (workers > 1)}; the first: {errors[0] if errors else 'no error recorded'}")
            table["runs"].append(
                {
                    "workers": workers, "warm_up_seconds": warm_seconds, "warm_up_failed": warm.failed,
                    "photos": len(timed.rows), "failed": timed.failed, "seconds": timed.seconds,
                    "photos_per_minute": timed.photos_per_minute,
                    "seconds_per_photo_on_a_worker": sum(seconds) / len(seconds) if seconds else None,
                }
            )  # fmt: skip
    table["load_after"] = os.getloadavg()
    if args.json:
        return table
    print(f"furfit bench batch: {args.photos} timed photos (64 px crops) per worker count, options {table['options']}, {table['cpu_count']} CPUs, load {table['load_before'][0]:.1f} -> {table['load_after'][0]:.1f}")
    print("workers  photos/min  s/photo (worker)  warm-up s  failed")
    for run in table["runs"]:
        per = run["seconds_per_photo_on_a_worker"]
        print(f"{run['workers']:7d}  {run['photos_per_minute']:10.2f}  {'-' if per is None else f'{per:16.1f}'}  {run['warm_up_seconds']:9.1f}  {run['failed']:6d}")
    return None

"""``furfit fit PHOTO… -o OUTDIR`` (fit fur to photos) and ``furfit bench fit`` (the
no-inverse-crime validation of issue 6)."""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from .._errors import FurfitError, InvalidInput
from ._common import _one_line, add_command, number, progress

#: Image file suffixes taken from a folder given to ``furfit fit DIR``.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".gif", ".webp")


def _crop(text: str) -> tuple[int, int, int, int]:
    try:
        values = tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,W,H (four integers), got {text!r}") from None
    if len(values) != 4 or values[0] < 0 or values[1] < 0 or values[2] <= 0 or values[3] <= 0:
        raise argparse.ArgumentTypeError(f"expected X,Y,W,H with X, Y >= 0 and W, H > 0, got {text!r}")
    return values


def _fix(text: str) -> tuple[str, object]:
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE (e.g. pixels_per_texel=0.3 or fur_colour=0.8,0.6,0.4), got {text!r}")
    try:
        numbers = [float(part) for part in value.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--fix {name}: expected a number or comma-separated numbers, got {value!r}") from None
    return name.strip(), numbers[0] if len(numbers) == 1 else numbers


def _add_fit_options(parser, *, fit_size: bool = True) -> None:
    parser.add_argument(
        "--start", choices=("amortised", "screen"), default="screen",
        help="where the fit starts: the global screen of the whole box (default), or the shipped regressor's prediction from the "
        "photo's statistics, screened around, one round (faster; one view of fur only, else the screen; docs/fitting.md measures both)",
    )  # fmt: skip
    parser.add_argument("--starts", type=number(1, 64, int), default=None, metavar="K", help="refined starts, the screen's best K (default 2)")
    parser.add_argument("--screen", type=number(0, 4096, int), default=None, metavar="N", help="screen points: quasi-random over the box (default 32), or with --start amortised around the regressor's prediction and over the box (default 6)")
    parser.add_argument("--steps", type=number(1, 1000, int), default=6, metavar="N", help="Levenberg-Marquardt steps per round (default 6)")
    parser.add_argument("--rounds", type=number(1, 20, int), default=None, metavar="N", help="rounds, the correction refreshed before each (default 2; 1 with --start amortised)")
    parser.add_argument(
        "--correction", choices=("gl", "collisions", "none"), default="gl",
        help="what corrects the smooth soft model each round: the fitter's own hairs through the discrete generator and GL "
        "(default), the generator's collisions only (no GL needed), or nothing",
    )  # fmt: skip
    parser.add_argument(
        "--curl-samples", type=number(0, 1024, int), default=32, metavar="N",
        help="soft samples (with the generator's collisions) per round for the curliness regression (default 32; more: steadier curliness, slower; 0: the solver fits curliness)",
    )  # fmt: skip
    parser.add_argument(
        "--scale-prior", type=number(0.0, 10.0), default=None, metavar="SD",
        help="without --pixels-per-texel: the sd, in log scale, of the weak prior holding the fitted scale near the view's 1 photo pixel a texel "
        "(default 0: none, the scale as free as the statistics leave it; 0.1: the width chosen on synthetic targets, docs/fitting.md)",
    )  # fmt: skip
    if fit_size:
        parser.add_argument("--fit-size", type=number(16, 512, int), default=64, metavar="PX", help="longest side of the image the statistics see (default 64)")
    parser.add_argument("--seed", type=number(0, 2**32 - 1, int), default=0, metavar="S", help="the fitter's randomness: jax.random.key(S) (default 0)")
    parser.add_argument("--no-coat", action="store_true", help="skip the coat stage: keep the thesis's colour model (fur colour × grey variance) instead of fitting root/tip colours, brightness spread and lengths")


def add_parser(subparsers) -> None:
    parser = add_command(
        subparsers, "fit", run, help="fit density, thickness, curliness (and colour, lighting) to fur photos",
        description="Fit the fur generator's parameters to photos of fur by matching texture statistics of the "
        "soft renderer's flat patch (docs/fitting.md). Writes fitted.json, fitted.fts, render.png, compare.png and "
        "loss.png into OUTDIR (one sub-folder per photo when there are several).",
    )  # fmt: skip
    parser.add_argument("photos", nargs="+", type=Path, metavar="PHOTO", help="photo files, or folders whose images are all fitted")
    parser.add_argument("--crop", type=_crop, metavar="X,Y,W,H", help="fit only this rectangle of each photo (pixels)")
    parser.add_argument("--what", choices=("fur", "lighting", "all"), default="fur", help="fur parameters and nuisance (default), lighting weights, or both")
    parser.add_argument("--fix", type=_fix, action="append", default=[], metavar="NAME=VALUE", help="hold a parameter (repeatable), e.g. pixels_per_texel=0.3, comb_tilt=1.2, fur_colour=0.8,0.6,0.4")
    parser.add_argument(
        "--pixels-per-texel", type=number(1e-3, 1e3), default=None, metavar="PX",
        help="the photo's scale, photo pixels per texel of the 256-texel type set (default: fitted, and the output says what that leaves open)",
    )  # fmt: skip
    parser.add_argument("--fit-view", action="store_true", help="also fit the view elevation (otherwise the patch view's 0.6 rad)")
    parser.add_argument(
        "--shells", type=number(2, 128, int), default=None, metavar="N",
        help="shells of the fitted fur (default the thesis's 16; long combed-over fur needs more, e.g. 64, to be drawn as strokes, at a proportional cost)",
    )  # fmt: skip
    _add_fit_options(parser)
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="OUTDIR", help="folder to write: made new, or replaced as a whole if an earlier furfit run wrote it")
    parser.add_argument("--force", action="store_true", help="replace OUTDIR even if it holds files furfit did not write (never '.', home, '/' or a folder containing the current one)")


def add_bench(bench_subparsers) -> None:
    parser = add_command(
        bench_subparsers, "fit", run_bench, help="validate the fitter on discrete-generator + GL targets (no inverse crime)",
        description="Fit >= 27 targets made by the discrete generator and the GL renderer with seeds the fitter never "
        "sees, (d, t, c) on a 3x3x3 grid over [0.2, 0.9]^3; print the error per parameter, the share within 0.05, the "
        "fitted loss over the seed-to-seed noise floor and the seconds per fit.",
    )  # fmt: skip
    parser.add_argument("--targets", type=number(1, 1000, int), default=27, metavar="N", help="number of targets (default 27: the whole grid; more repeat it with new seeds)")
    parser.add_argument("--spread", action="store_true", help="with fewer than 27 targets: spread them over the grid (default: its first N, the thin corner)")
    parser.add_argument("--coat", action="store_true", help="targets wearing coats (root/tip/band colours, brightness spread, stack lengths; furfit.validate.COAT_TARGETS); the coat values' errors are reported beside the fur's")
    parser.add_argument("--nuisance", action="store_true", help="also fit the nuisance parameters (comb, fur length, scale, colours, hair brightness) instead of giving their true values")
    parser.add_argument(
        "--known", type=lambda text: tuple(name for name in text.split(",") if name), default=(), metavar="NAME[,NAME]",
        help="with --nuisance: give these nuisance values their truth and fit the rest (comb_tilt, comb_azimuth, fur_length, pixels_per_texel, variance_low, fur_colour, skin_colour)",
    )  # fmt: skip
    parser.add_argument(
        "--cramer-rao-seeds", type=number(0, 64, int), default=4, metavar="N",
        help="seeds of each target's Cramér–Rao bound (default 4; 0: skip the bounds)",
    )  # fmt: skip
    parser.add_argument(
        "--scene", choices=("bench", "default"), default="bench",
        help="bench: the bench's patch (0.5 pixels a texel, --views); default: one view of the default patch, at the scale `furfit fit` "
        "assumes when none is given (with --nuisance: a photo fitted with nothing else given, issue 17 item 4)",
    )  # fmt: skip
    parser.add_argument("--views", type=number(1, 2, int), default=None, metavar="N", help="views per target: 1 (the angled patch, as a photo) or 2 (also straight down; default, but 1 with --coat: the coat stage fits one-view photos)")
    parser.add_argument(
        "--lighting", nargs="?", const="both", choices=("patch", "sphere", "both"), default=None,
        help="also validate the lighting-weight fit: on flat patches under four lights, on furry spheres under three, or both (default with no value)",
    )  # fmt: skip
    parser.add_argument("--identify", action="store_true", help="instead of fitting, print what each view's statistics identify (Cramér–Rao standard deviations from the GL ensemble, and the curliness error a regression on GL samples reaches; the fit options do not apply)")
    _add_fit_options(parser, fit_size=False)
    cli = add_command(
        bench_subparsers, "cli", run_bench_cli, help="time `furfit fit` as a user runs it: N fresh processes, each on a photo it has never seen",
        description="Write N different 96x96 crops of skimage's chelsea photo, then run `furfit fit CROP -o DIR --json` in a new "
        "process for each, one after another, and print each process's wall time (imports, compilation or loading the compile "
        "cache, fitting and writing). With --cold the processes share a new, empty compile cache: the first compiles, the rest load.",
    )  # fmt: skip
    cli.add_argument("--processes", type=number(1, 64, int), default=4, metavar="N", help="fresh processes, one photo each (default 4)")
    cli.add_argument("--cold", action="store_true", help="start from an empty compile cache (default: the user's cache as it is)")


# ----------------------------------------------------------------------------- furfit fit


def enable_compilation_cache() -> Path | None:
    """JAX's persistent compile cache (``furfit._cli.compile_cache_folder``; the one
    switch is ``FURFIT_NO_CACHE=1``), also where JAX is already imported (bench scripts):
    the first fit of a size compiles for about a minute, later runs skip it. Returns the
    folder or ``None``."""
    import jax

    from . import compile_cache_folder

    folder = compile_cache_folder()
    if folder is not None:
        jax.config.update("jax_compilation_cache_dir", str(folder))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)  # every step of the fit, however quick: a new process retraces nothing
    return folder


#: Seconds the first fit of a size costs on top of the fit itself on the 2-core reference
#: machine: with an empty compile cache (a quiet first process, 155 s, less the ≈ 32 s of
#: warm fitting; docs/fitting.md, "Time per photo"), and with one an earlier process
#: filled (the steps loaded, not compiled: a process's first fit against its second,
#: ≈ 14 s at load 3–4; docs/fitting.md, "Where a fresh process spends its time").
COMPILE_SECONDS = {"cold": 120, "cached": 15}


class StageBars:
    """The fit's progress on stderr: one tqdm bar per stage with its real count and ETA
    (``report(stage, done, total)``, the fitter's ``progress``), and a line when the first
    fit of a size compiles."""

    def __init__(self, *, enabled: bool, cache: Path | None):
        self.enabled, self.cache, self.stage, self.bar = enabled, cache, None, None

    def report(self, stage: str, done: int, total: int) -> None:
        if stage == "compiling":
            warm = self.cache is not None and any(self.cache.iterdir())
            how = f"about {COMPILE_SECONDS['cached']} s from the compile cache" if warm else f"about {COMPILE_SECONDS['cold']} s, kept in the compile cache for later runs"
            print(f"furfit fit: compiling the fit's steps ({how}), once", file=sys.stderr)
            return
        if stage != self.stage:
            self.close()
            self.stage, self.bar = stage, progress(total=max(total, 1), desc=stage, enabled=self.enabled)
        self.bar.n = min(done, self.bar.total)
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        self.stage = self.bar = None


def _photo_paths(paths: list[Path]) -> list[Path]:
    from .._io import check_path_length

    found: list[Path] = []
    for path in paths:
        check_path_length(path, what="photo")
        if path.is_dir():
            images = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
            if not images:
                raise InvalidInput(f"{path}: folder holds no images ({', '.join(IMAGE_SUFFIXES)})")
            found += images
        else:
            found.append(path)
    return found


def checked_photo(path: Path, crop=None):
    """The crop of the photo at ``path`` that ``fit`` would fit, checked as the fit will
    check it (readable, decodable, at least 16 px, not flat, at most 4096 px a side for
    the renders at its size); errors name the photo."""
    from types import SimpleNamespace

    from .._images import load_image
    from .._io import check_readable
    from ..fit import crop_image
    from ..render._patch import check_image_size

    try:
        image = crop_image(load_image(check_readable(path, what="photo"), min_size=16), crop)
    except FurfitError as error:
        message = str(error) if str(path) in str(error) else f"photo {path}: {error}"
        raise type(error)(message, hint=error.hint) from None
    height, width = image.shape[:2]
    try:
        check_image_size(SimpleNamespace(height=height, width=width))
    except InvalidInput:
        raise InvalidInput(f"photo {path}: the image to fit is {width}×{height} pixels; the fit renders it at that size, at most 4096 a side", hint="crop it with --crop X,Y,W,H or downscale it") from None
    return image


def _options(args) -> dict:
    options = dict(
        start=args.start, starts=args.starts, screen=args.screen, steps=args.steps, rounds=args.rounds, correction=args.correction,
        curl_samples=args.curl_samples, coat=not args.no_coat, scale_prior=args.scale_prior,
    )  # fmt: skip
    options = {name: value for name, value in options.items() if value is not None}  # left out: the start's default
    if hasattr(args, "fit_size"):
        options["fit_size"] = args.fit_size
    return options


def run(args) -> dict:
    from .._io import atomic_directory, check_output_folder

    check_output_folder(args.output, force=args.force)  # before anything slow
    import jax

    from .. import fit
    from ..render import default_context

    paths = _photo_paths(args.photos)
    # Every input is read and checked before any fitting, and GL before any writing; of
    # several photos a bad one is reported and skipped.
    checked = []
    for path in paths:
        try:
            checked.append((path, checked_photo(path, args.crop)))
        except FurfitError as error:
            if len(paths) == 1:
                raise
            print(f"furfit fit: skipping {path}: {_one_line(str(error))}", file=sys.stderr, flush=True)
    if not checked:
        raise InvalidInput(f"none of the {len(paths)} photos can be fitted (each reason is above)")
    paths, crops = [path for path, _ in checked], [crop for _, crop in checked]
    fixed = dict(args.fix)
    if args.pixels_per_texel is not None:
        fixed["pixels_per_texel"] = args.pixels_per_texel
    ctx = default_context()  # the one context of the process: the fit's GL correction draws with it too
    cache = enable_compilation_cache()
    bar = StageBars(enabled=not args.json, cache=cache)
    report = bar.report
    with fit.CompileCount() as compiles:  # what this process compiles, for --json and bench cli
        try:
            settings = fit.FIT_SETTINGS if args.shells is None else dataclasses.replace(fit.FIT_SETTINGS, shells=args.shells)
            results = fit.fit_photos(crops, key=jax.random.key(args.seed), what=args.what, fixed=fixed, fit_view=args.fit_view, settings=settings, progress=report, **_options(args))
            bar.report("writing", 0, 1)
            with atomic_directory(args.output, force=args.force) as folder:
                names = fit.folder_names(paths)
                summaries = []
                for path, crop, result, name in zip(paths, crops, results, names):
                    out = folder if len(results) == 1 else folder / name
                    out.mkdir(exist_ok=True)
                    summary = fit.write_fit(out, result, crop, seed=args.seed, ctx=ctx, source=path, crop_box=args.crop)
                    summaries.append(summary)
        finally:
            bar.close()
    for path, result in zip(paths, results):
        print(f"furfit fit: {path}: {result.outcome}", file=sys.stderr)
        if not result.scale["given"]:
            print(f"furfit fit: {path}: {result.scale['note']}", file=sys.stderr)
    compilation = compiles.as_dict()  # 0 cache misses: everything came from the compile cache
    if len(summaries) == 1:
        return {**summaries[0], "output": str(args.output), "compilation": compilation}
    return {"count": len(summaries), "seconds": sum(s["seconds"] for s in summaries) / len(summaries), "output": str(args.output), "compilation": compilation, "fits": summaries}


# ----------------------------------------------------------------------------- bench fit


def cli_crops(count: int, size: int = 96):
    """``count`` different ``size``² crops of ``skimage.data.chelsea()`` (RGB in [0, 1]),
    their corners spread over the photo's fur."""
    import numpy as np
    from skimage import data

    photo = data.chelsea().astype(np.float32) / 255.0
    height, width = photo.shape[:2]
    rng = np.random.default_rng(17)
    corners = rng.integers(0, [height - size + 1, width - size + 1], size=(count, 2))
    return [photo[y : y + size, x : x + size] for y, x in corners]


def run_bench_cli(args) -> dict:
    import json
    import os
    import resource
    import subprocess
    import tempfile

    from .._images import save_png

    rows = []
    with tempfile.TemporaryDirectory(prefix="furfit-bench-cli-") as work:
        work = Path(work)
        env = dict(os.environ)
        if args.cold:
            env.pop("FURFIT_NO_CACHE", None)
            env["JAX_COMPILATION_CACHE_DIR"] = str(work / "jax-cache")
        for i, crop in enumerate(cli_crops(args.processes)):
            photo = work / f"crop{i}.png"
            save_png(photo, crop)
            start, children = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
            done = subprocess.run([sys.executable, "-m", "furfit", "fit", str(photo), "-o", str(work / f"out{i}"), "--json"], env=env, capture_output=True, text=True)
            seconds = time.perf_counter() - start
            used = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = used.ru_utime + used.ru_stime - children.ru_utime - children.ru_stime
            if done.returncode != 0:
                raise InvalidInput(f"bench cli: process {i} failed (exit {done.returncode}): {done.stderr.strip().splitlines()[-1] if done.stderr.strip() else ''}")
            fit = json.loads(done.stdout)
            compilation = fit.get("compilation", {})
            rows.append({
                "photo": i, "wall_seconds": round(seconds, 2), "cpu_seconds": round(cpu, 2), "fit_seconds": round(fit["seconds"], 2), "loss": fit["loss"],
                "cache_misses": compilation.get("cache_misses"), "trace_seconds": compilation.get("trace_seconds"),
            })  # fmt: skip
            if not args.json:
                print(f"process {i}: {seconds:.1f} s wall, {cpu:.1f} s CPU ({fit['seconds']:.1f} s fitting), {rows[-1]['cache_misses']} compiles not in the cache, loss {fit['loss']:.3g}", file=sys.stderr)
    walls = [row["wall_seconds"] for row in rows]
    cpus = [row["cpu_seconds"] for row in rows]
    table = {
        "processes": len(rows), "cold_cache": bool(args.cold), "first_wall_seconds": walls[0],
        "later_median_wall_seconds": float(sorted(walls[1:])[len(walls[1:]) // 2]) if len(walls) > 1 else None,
        "later_median_cpu_seconds": float(sorted(cpus[1:])[len(cpus[1:]) // 2]) if len(cpus) > 1 else None,
        "load_average": os.getloadavg()[0], "rows": rows,
    }
    if args.json:
        return table
    print(f"{'process':>8} {'wall s':>8} {'CPU s':>8} {'fit s':>8} {'compiles':>9} {'loss':>8}")
    for row in rows:
        print(f"{row['photo']:>8} {row['wall_seconds']:>8.1f} {row['cpu_seconds']:>8.1f} {row['fit_seconds']:>8.1f} {row['cache_misses']!s:>9} {row['loss']:>8.3g}")
    later = "" if table["later_median_wall_seconds"] is None else f", later processes {table['later_median_wall_seconds']:.1f} s (median)"
    print(f"first process {walls[0]:.1f} s ({'empty' if args.cold else 'existing'} compile cache){later}; load {table['load_average']:.1f}")
    return None


def run_bench(args) -> dict:
    from .. import validate

    enable_compilation_cache()
    t0 = time.perf_counter()
    bar = progress(total=None, desc="bench fit", enabled=not args.json)
    try:
        if args.identify:
            table = validate.identifiability_table(progress=lambda stage, done, total: bar.set_postfix_str(f"{stage} {done}/{total}"))
        else:
            views = (validate.DEFAULT_SCENE,) if args.scene == "default" else (validate.BENCH_VIEW, validate.TOP_VIEW)[: args.views or (1 if args.coat else 2)]
            table = validate.validate(
                count=args.targets, nuisance=args.nuisance, known=args.known, views=views, seed=args.seed, cramer_rao_seeds=args.cramer_rao_seeds, spread=args.spread, coat_targets=args.coat,
                progress=lambda stage, done, total: bar.set_postfix_str(f"{stage} {done}/{total}"), **_options(args),
            )
        if args.lighting in ("patch", "both"):
            table["lighting"] = validate.validate_lighting(progress=lambda stage, done, total: bar.set_postfix_str(f"lighting {stage} {done}/{total}"))
        if args.lighting in ("sphere", "both"):
            table["lighting_sphere"] = validate.validate_sphere_lighting(seed=args.seed, progress=lambda stage, done, total: bar.set_postfix_str(f"sphere lighting {stage} {done}/{total}"))
    finally:
        bar.close()
    table["bench_seconds"] = time.perf_counter() - t0
    if args.json:
        return table
    print(validate.format_identifiability(table) if args.identify else validate.format_table(table))
    if "lighting" in table:
        print(validate.format_lighting(table["lighting"]))
    if "lighting_sphere" in table:
        print(validate.format_sphere_lighting(table["lighting_sphere"]))
    return None

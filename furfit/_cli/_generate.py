"""``furfit generate``, ``furfit inspect FILE.fts`` (via :func:`inspect_typeset`) and
``furfit bench generate``: the FurMak type-set generator (thesis ch. 4.2)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from .._errors import InvalidInput
from ._common import add_command, number

#: ``furfit.model.PRESETS``'s names, spelled out so that ``furfit --help`` need not import
#: JAX (tests/test_cli_generate.py checks that they agree).
PRESET_NAMES = ("border-collie", "chinchilla", "forearm", "rabbit", "synthetic")

#: The thesis's test rows (tables 4.2 and 4.3): (d, t, c) -> (fast s, complete s).
THESIS_ROWS = (
    ((0.0, 0.0, 0.0), (0.659, 0.67)),
    ((0.3, 0.8, 0.5), (0.806, 67.0)),
    ((0.8, 0.2, 0.2), (1.987, 378.0)),
    ((1.0, 1.0, 1.0), (13.0, 91.0)),
)


def add_parser(subparsers) -> None:
    parser = add_command(
        subparsers,
        "generate",
        run,
        help="generate a fur type set (.fts) from density, thickness and curliness",
        description="Generate a FurMak type set (thesis ch. 4.2): shell, fin and normal maps in one .fts file.",
    )
    parser.add_argument("--preset", choices=PRESET_NAMES, help="a fur the thesis fitted (ch. 6.2.1)")
    parser.add_argument("--density", type=number(0.0, 1.0), metavar="D", help="hair density in [0, 1]")
    parser.add_argument("--thickness", type=number(0.0, 1.0), metavar="T", help="hair thickness in [0, 1]")
    parser.add_argument("--curliness", type=number(0.0, 1.0), metavar="C", help="hair curliness in [0, 1]")
    parser.add_argument("--seed", type=number(0, 2**32 - 1, int), default=0, metavar="S", help="random seed: jax.random.key(S) (default 0)")
    _add_size_arguments(parser)
    parser.add_argument("--fin-height", type=number(2, 4096, int), default=64, metavar="PX", help="fin map height (default 64)")
    parser.add_argument("--max-hairs", type=number(1, 100_000, int), default=1500, metavar="M", help="mh of eq. 4.1 (default 1500)")
    parser.add_argument("--no-fill", action="store_true", help="skip the 'complete' fill of empty texels (the thesis's fast texturing)")
    parser.add_argument("--thin-hairs", action="store_true", help="keep sub-texel hairs (antialiased) instead of truncating radii (beyond the thesis)")
    parser.add_argument("--clumping", type=number(0.0, 1.0), default=0.0, metavar="K", help="gather hairs around guide paths, 0..1 (beyond the thesis; default 0)")
    coat = parser.add_argument_group("coat (beyond the thesis; any of these makes a version-2 type set with colour layers)")
    from ..model import Coat

    for flag, metavar, text in COAT_FLAGS:
        name = flag.replace("-", "_")
        kind = str if name in Coat.COLOURS else number(*Coat.RANGES[name])  # NaN and out-of-range refused by argparse
        coat.add_argument(f"--{flag}", metavar=metavar, default=None, type=kind, help=text)
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="OUT.fts", help="the type set file to write")


#: ``furfit generate``'s coat flags: (flag, metavar, help); flag ``a-b`` sets Coat.a_b.
COAT_FLAGS = (
    ("length-mean", "L", "mean hair length, fraction of the stack (thesis 0.25)"),
    ("length-spread", "S", "hair lengths U[mean - S, mean + S] (thesis 0.25)"),
    ("undercoat-density", "D", "undercoat: share of 2 x --max-hairs fine short hairs beneath the guard hairs (default 0)"),
    ("undercoat-length", "L", "undercoat hair length, fraction of the stack, <= 0.5 (default 0.25)"),
    ("undercoat-thickness", "T", "undercoat hair thickness in [0, 1] (default 0.25)"),
    ("root-colour", "R,G,B", "hair colour at the root, each in [0, 1] (default 0.35,0.25,0.2)"),
    ("tip-colour", "R,G,B", "hair colour at the tip (default 0.85,0.7,0.55)"),
    ("band-colour", "R,G,B", "agouti band colour (default 0.95,0.85,0.6)"),
    ("band-position", "P", "band centre, relative height along the hair (default 0.75)"),
    ("band-width", "W", "band width, relative height (default 0: no band)"),
    ("brightness-spread", "B", "per-hair brightness 1 - B*U (default 0)"),
    ("skin-cover", "C", "opacity of the bottom layer where no hair covers the skin (default 1: no bare skin)"),
)


def _coat(args):
    """The :class:`~furfit.model.Coat` of the coat flags, or None if none is given."""
    from ..model._params import Coat

    given = {flag.replace("-", "_"): getattr(args, flag.replace("-", "_"), None) for flag, _, _ in COAT_FLAGS}
    given = {name: value for name, value in given.items() if value is not None}
    if not given:
        return None
    for name in Coat.COLOURS:
        if name in given:
            try:
                given[name] = tuple(float(part) for part in given[name].split(","))
            except ValueError:
                raise InvalidInput(f"--{name.replace('_', '-')} must be three numbers R,G,B, got {given[name]!r}") from None
    if given.get("undercoat_density", 0.0) > 0.0:
        given["undercoat_hairs"] = 2 * args.max_hairs
    return Coat(**given)


def _add_size_arguments(parser) -> None:
    parser.add_argument("--shells", type=number(2, 256, int), default=16, metavar="N", help="number of shells (default 16)")
    parser.add_argument(
        "--size", type=number(16, 4096, int), default=256, metavar="PX",
        help="shell map size, a power of two (default 256; below 32 the 6-texel maximum hair radius becomes size/4)",
    )


def _settings(args, **fields):
    """Generator settings for the shared size flags. The thesis's 6-texel maximum radius
    must be at most size/4 (``GeneratorSettings``), so maps below 32 texels use size/4 —
    recorded in the manifest like every setting."""
    from ..model._params import GeneratorSettings

    return GeneratorSettings(shells=args.shells, size=args.size, max_radius=min(GeneratorSettings.max_radius, args.size / 4), **fields)


def _params(args):
    from ..model._params import FurParams, preset

    explicit = {name: getattr(args, name) for name in FurParams.NAMES}
    given = [name for name, value in explicit.items() if value is not None]
    if args.preset is not None:
        if given:
            raise InvalidInput(f"give either --preset or --density/--thickness/--curliness, not both (got --preset and --{given[0]})")
        return preset(args.preset)
    missing = [name for name, value in explicit.items() if value is None]
    if missing:
        raise InvalidInput("give --preset NAME or all of --density, --thickness and --curliness (missing " + ", ".join(f"--{name}" for name in missing) + ")")
    return FurParams(**explicit)


def _check_output(path: Path) -> None:
    from .._io import check_output_file

    if path.suffix.lower() != ".fts":
        raise InvalidInput(f"output {path} must end in .fts")
    check_output_file(path)


def run(args) -> dict:
    params = _params(args)
    settings = _settings(
        args,
        fin_height=args.fin_height,
        max_hairs=args.max_hairs,
        fill=not args.no_fill,
        thin_hairs=args.thin_hairs,
        clumping=args.clumping,
        coat=_coat(args),
    )
    _check_output(args.output)  # before the work, so that bad paths cost nothing

    from ..model._generator import generate_typeset
    from ..model._typeset import save_typeset

    start = time.perf_counter()
    typeset = generate_typeset(args.seed, params, settings=settings, progress=not args.json)
    save_typeset(typeset, args.output)
    manifest = typeset.manifest
    return {
        "path": str(args.output),
        "hairs_requested": manifest["hairs_requested"],
        "hairs_placed": manifest["hairs_placed"],
        "hairs_dropped": manifest["hairs_dropped"],
        "seconds": time.perf_counter() - start,
        "params": manifest["params"],
        "seed": manifest["seed"],
        "density": manifest["density"],
        "weight": manifest["weight"],
        "coverage": manifest["coverage"],
    }


# ----------------------------------------------------------------------------------------
# furfit inspect FILE.fts


def _flatten(mapping: dict, prefix: str = "") -> dict:
    """Nested manifest entries as ``a.b`` keys, so that each prints on its own line."""
    flat = {}
    for key, value in mapping.items():
        if isinstance(value, dict):
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def inspect_typeset(path: Path, *, sheet: Path | None = None) -> dict:
    """The manifest of the type set at ``path`` (flattened to ``a.b`` keys, layer
    lists omitted) and, with ``sheet``, a PNG contact sheet of every shell, the fin
    and the normal maps, written atomically."""
    import numpy as np

    from ..model._typeset import load_typeset

    if sheet is not None and sheet.suffix.lower() != ".png":
        raise InvalidInput(f"--sheet {sheet} must end in .png")
    typeset = load_typeset(path)
    manifest = {key: value for key, value in typeset.manifest.items() if key != "layers"}
    result = {"path": str(path), **_flatten(manifest)}
    alpha = typeset.shells[..., 2]
    result["shell_coverage"] = [round(float(np.count_nonzero(layer)) / layer.size, 4) for layer in alpha]
    if sheet is not None:
        from .._io import write_bytes_atomic

        write_bytes_atomic(sheet, contact_sheet(typeset))
        result["sheet"] = str(sheet)
    return result


def contact_sheet(typeset) -> bytes:
    """A PNG of every layer as stored (shells and fin: R variance, G dominance, B alpha,
    with texels of alpha 0 dimmed to 40 % so that the hairs stand out from the fill;
    normal maps as encoded), labelled, eight to a row, then the fin maps."""
    import io

    import numpy as np
    from PIL import Image, ImageDraw

    shells, normals = typeset.shells, typeset.normals
    S, H, W, _ = shells.shape
    scale = max(1, W // 128)  # tiles of at most 128 texels across
    tile_w, tile_h, label, gap, per_row = W // scale, H // scale, 12, 4, 8
    fin_h = max(1, typeset.fin.shape[0] // scale)
    rows = 2 * -(-S // per_row)
    width = per_row * (tile_w + gap) + gap
    height = rows * (tile_h + label + gap) + 2 * (fin_h + label + gap) + gap
    canvas = Image.new("RGB", (width, height), (40, 40, 40))
    draw = ImageDraw.Draw(canvas)

    def dimmed(layer):
        return np.where(layer[..., 2:3] > 0, layer, (layer * 0.4).astype(np.uint8))

    def paste(array, x, y, text):
        small = array[::scale, ::scale]
        draw.text((x, y), text, fill=(230, 230, 230))
        canvas.paste(Image.fromarray(np.ascontiguousarray(small), "RGB"), (x, y + label))

    y = gap
    for name, stack in (("shell", dimmed(shells)), ("normals", normals)):
        for index in range(S):
            column = index % per_row
            if index and column == 0:
                y += tile_h + label + gap
            paste(stack[index], gap + column * (tile_w + gap), y, f"{name} {index}")
        y += tile_h + label + gap
    paste(dimmed(typeset.fin), gap, y, "fin")
    paste(typeset.fin_normals, gap, y + fin_h + label + gap, "fin normals")
    buffer = io.BytesIO()
    canvas.save(buffer, format="PNG")
    return buffer.getvalue()


# ----------------------------------------------------------------------------------------
# furfit bench generate


def add_bench(bench_subparsers) -> None:
    parser = add_command(
        bench_subparsers,
        "generate",
        run_bench,
        help="time the type-set generator on the thesis's four test rows (tables 4.2, 4.3)",
    )
    parser.add_argument("--repeats", type=number(1, 100, int), default=5, metavar="N", help="timed runs per row; the median is reported (default 5)")
    _add_size_arguments(parser)


def run_bench(args: argparse.Namespace) -> dict:
    import statistics

    from ..model import FurParams, generate_typeset, typeset_bytes
    from ._common import progress

    complete = _settings(args)
    modes = {"seconds": complete, "fast_seconds": _settings(args, fill=False), "thin_seconds": _settings(args, thin_hairs=True)}

    start = time.perf_counter()
    generate_typeset(0, FurParams(1.0, 1.0, 1.0), settings=complete, timings={})
    first_call = time.perf_counter() - start

    rows = []
    bar = progress(total=len(THESIS_ROWS) * len(modes) * args.repeats, desc="bench generate", enabled=not args.json)
    for (d, t, c), (thesis_fast, thesis_complete) in THESIS_ROWS:
        params = FurParams(d, t, c)
        row = {"density": d, "thickness": t, "curliness": c}
        for field, settings in modes.items():
            runs, cpu, stages = [], [], []
            for _ in range(args.repeats):
                timings = {}
                clock, cpu_clock = time.perf_counter(), time.process_time()
                typeset = generate_typeset(0, params, settings=settings, timings=timings)
                runs.append(time.perf_counter() - clock)
                cpu.append(time.process_time() - cpu_clock)
                stages.append(timings)
                bar.update()
            row[field] = statistics.median(runs)
            if field == "seconds":
                # CPU time of all threads: less sensitive than wall time to a busy machine.
                row["cpu_seconds"] = statistics.median(cpu)
                row["stages"] = {name: statistics.median(s[name] for s in stages) for name in stages[0]}
                row["hairs_placed"] = typeset.manifest["hairs_placed"]
                row["hairs_dropped"] = typeset.manifest["hairs_dropped"]
                clock = time.perf_counter()
                typeset_bytes(typeset)
                row["encode_seconds"] = time.perf_counter() - clock
        row["thesis_fast_seconds"] = thesis_fast
        row["thesis_complete_seconds"] = thesis_complete
        rows.append(row)
    bar.close()
    slowest = max(rows, key=lambda row: row["seconds"])
    stage, share = max(slowest["stages"].items(), key=lambda item: item[1])
    note = (
        f"complete type set ({args.shells} shells, {args.size}^2, fin, normals, fill), median of {args.repeats} warm runs; "
        f"first call incl. JAX compile {first_call:.2f} s. Slowest row ({slowest['density']:g}, {slowest['thickness']:g}, "
        f"{slowest['curliness']:g}) spends most in '{stage}' ({share:.3f} of {slowest['seconds']:.3f} s). "
        "encode_seconds (PNG + zip, not part of 'seconds') is what saving adds; "
        "cpu_seconds is the process CPU time of the complete run (all threads)."
    )
    return {"first_call_seconds": first_call, "repeats": args.repeats, "rows": rows, "note": note}

"""Run every ``furfit bench NAME --json`` (and ``furfit bend --json``) and write
``docs/benchmarks.md``: per bench a table of our numbers beside the thesis's, the command,
the machine and the date.

    python bench/run_benchmarks.py [--out docs/benchmarks.md] [--only NAME ...]
                                   [--args NAME=FLAGS ...] [--from-json NAME=FILE ...]
                                   [--timeout NAME=SECONDS ...] [--dry-run]

Benches run one after another, each in its own process with a timeout; a bench that
fails, times out or is missing from the checkout is reported in its section, and the
others still run. ``--only`` runs some benches and keeps the other sections of the
existing page as they were (each section sits between ``<!-- bench:NAME -->`` markers).
``--from-json NAME=FILE`` puts in a result saved earlier (``furfit bench NAME --json >
FILE``), e.g. a long ``bench fit`` run; its section says so and gives the file's date.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import re
import shlex
import sys
from pathlib import Path
from typing import Callable

# The helpers beside this script, and the checkout's furfit when it is not installed.
sys.path[:0] = [str(Path(__file__).resolve().parent), str(Path(__file__).resolve().parent.parent)]

from _runner import REPO, load_average, machine, machine_line, run_furfit, run_main, shown  # noqa: E402

from furfit._cli._bench import thesis_fps  # noqa: E402  (the CLI's viewer table says the same)

# ---------------------------------------------------------------------- Markdown


def table(headers: list[str], rows: list[list[object]]) -> list[str]:
    """A Markdown table; floats with 3 significant digits, None as a dash."""
    def cell(value: object) -> str:
        if value is None:
            return "—"
        if isinstance(value, float):
            return f"{value:.3g}"
        return str(value)

    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    return lines + ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]


def ms(seconds: float | None) -> float | None:
    return None if seconds is None else seconds * 1e3


def ratio(slow: float | None, fast: float | None) -> str | None:
    """``slow / fast`` as '12×' (how many times faster we are), None if unknown."""
    if not slow or not fast:
        return None
    value = slow / fast
    return f"{value:,.0f}×" if value >= 100 else f"{value:.3g}×"


# ---------------------------------------------------------------------- formatters


def format_generate(result: dict) -> list[str]:
    rows = [
        [
            f"{r['density']:g}, {r['thickness']:g}, {r['curliness']:g}",
            r["seconds"], r.get("cpu_seconds"), r.get("fast_seconds"), r.get("thin_seconds"), r.get("encode_seconds"),
            f"{r.get('hairs_placed')}/{r.get('hairs_dropped')}",
            r.get("thesis_fast_seconds"), r.get("thesis_complete_seconds"),
            ratio(r.get("thesis_complete_seconds"), r["seconds"]),
        ]
        for r in result["rows"]
    ]  # fmt: skip
    return [
        *table(
            ["d, t, c", "complete s", "CPU s", "fast s", "thin-hair s", "encode s", "placed/dropped", "thesis fast s", "thesis complete s", "thesis complete / ours"],
            rows,
        ),
        "",
        "Thesis: tables 4.2 (fast texturing) and 4.3 (complete texturing), FurMak on a Pentium 4 at 2.6 GHz, "
        "16 shells of 256×256. Ours: `complete` is the thesis's complete texturing (fill of empty texels), `fast` "
        "without the fill, `thin-hair` with sub-texel hairs kept; `CPU s` is the process's CPU time (all threads) of "
        "the complete run; encoding (PNG + zip) is not in the times, as the thesis's times do not include saving.",
        "",
        f"The bench's own note: {result.get('note', '—')}",
    ]


def format_prepare(result: dict) -> list[str]:
    rows = [
        [r["name"], f"{r['faces']:,}", ms(r["seconds"]), f"{r['ns_per_face']:.0f}", r.get("thesis_faces"), ms(r.get("thesis_seconds")), ratio(r.get("thesis_seconds"), r["seconds"]), r.get("repeats")]
        for r in result["rows"]
    ]
    lines = table(["model", "faces", "ms (best)", "ns/face", "thesis polygons", "thesis ms", "thesis / ours", "runs"], rows)
    linearity = result.get("linearity")
    return [
        *lines,
        "",
        "Thesis: table 4.4, texture application (cube mapping with the per-polygon correction) on a Pentium 4 at "
        "2.6 GHz. Ours: `prepare_mesh` with parsing excluded, the best of the runs; our sphere, torus and knot are "
        "built to about the thesis's polygon counts (compare the two columns), and the rabbit row is our demo "
        "creature, not the thesis's model.",
        "",
        f"Target: {result.get('target', '—')}."
        + ("" if linearity is None else f" ns/face at the largest icosphere over the smallest: {linearity:.2f} (1.0 = linear)."),
    ]


def format_soft(result: dict) -> list[str]:
    speed = [
        ["value and gradient of a mean-squared render", result.get("seconds_value_and_grad"), result.get("min_seconds_value_and_grad"), result.get("compile_seconds"), result.get("xla_temp_mb")],
        ["… through the fitter's texture statistics", result.get("seconds_value_and_grad_with_statistics"), result.get("min_seconds_value_and_grad_with_statistics"), result.get("compile_seconds_with_statistics"), result.get("xla_temp_mb_with_statistics")],
    ]
    lines = [
        *table(["soft patch render", "median s", "best s", "compile s", "XLA temp MB"], speed),
        "",
        f"Settings {result.get('settings')}, image {result.get('image')}, mode {result.get('mode')}, σ {result.get('sigma')}, "
        f"collisions {result.get('collisions')}, device {result.get('device')}; peak RSS {result.get('peak_mb', 0):.0f} MB. "
        "The gradient is with respect to the fur parameters, every view number, the lighting weights and the bend.",
    ]
    if "table" in result:
        bias = [
            [f"{r['density']:g}, {r['thickness']:g}, {r['curliness']:g}", r["mean_abs_z"], r["max_abs_z"], f"`{r['worst_statistic']}`" if r.get("worst_statistic") else None,
             r.get("pixel_difference"), "bare skin (no hair drawn)" if r.get("bare_skin") else None]
            for r in result["table"]
        ]  # fmt: skip
        worst = [[f"`{r['statistic']}`", r["mean_abs_z"], r["max_abs_z"]] for r in result.get("worst_statistics", [])]
        overall = "no point with fur" if result["bias_mean_z"] is None else f"mean |z| {result['bias_mean_z']:.3g}, max |z| {result['bias_max_z']:.3g} over the points with fur"
        lines += [
            "",
            f"Bias of the soft render against the discrete generator + GL renderer{' (null calibration: GL against GL of other seeds)' if result.get('null') else ''}, "
            f"in seed-to-seed standard deviations (|z|) of the fitter's {result.get('statistics', '?')} statistics, "
            f"{result.get('seeds')} seeds a side: {overall}. A bare-skin point (no hair for any seed) has no spread, so no z; "
            "its pixel difference is given instead.",
            "",
            *table(["d, t, c", r"mean \|z\|", r"max \|z\|", "worst statistic", "mean \\|soft − GL\\| pixel", "note"], bias),
            "",
            "The statistics with the largest mean |z| over the grid:",
            "",
            *table(["statistic", r"mean \|z\|", r"max \|z\|"], worst),
        ]
    return [*lines, "", "Thesis: none; the thesis had no differentiable renderer (its fits were made by hand, ch. 6.2.1)."]


def format_fit(result: dict) -> list[str]:
    names = list(result["mae"])
    lines = table(
        ["", *names],
        [[label, *(result[key][n] for n in names)] for label, key in (("mean abs. error", "mae"), ("share within 0.05", "within_0.05"), ("max error", "max_error")) if key in result],
    )
    lines += [
        "",
        f"{result.get('targets')} targets (discrete generator + GL renderer, seeds the fitter never sees), nuisance "
        f"{'fitted' if result.get('nuisance_fitted') else 'given its true values'}; fitted loss over the seed-to-seed "
        f"floor (median) {result.get('loss_over_floor', float('nan')):.3g}; {result.get('seconds_per_fit', float('nan')):.3g} s per fit "
        f"(compile {result.get('compile_seconds', float('nan')):.3g} s once), whole bench {result.get('bench_seconds', float('nan')):.0f} s; "
        f"options {result.get('options')}; devices {result.get('devices')}.",
    ]
    coverage, bounds = result.get("sd_coverage") or {}, result.get("cramer_rao") or {}
    if coverage or bounds:
        lines += ["", *table(
            ["", "median sd", "share |error| ≤ sd", "share ≤ 2 sd", "mean Cramér–Rao bound", "MAE / bound"],
            [[n, coverage.get(n, {}).get("median_sd"), coverage.get(n, {}).get("within_1sd"), coverage.get(n, {}).get("within_2sd"), bounds.get(n, {}).get("mean_bound"), bounds.get(n, {}).get("mae_over_bound")] for n in names],
        )]  # fmt: skip
    if result.get("rows"):
        rows = [[" ".join(f"{v:.2f}" for v in r["truth"]), " ".join(f"{v:.3f}" for v in r["fitted"]), max(abs(e) for e in r["error"]), r["loss"], r["floor"], r["result"]] for r in result["rows"]]
        lines += ["", "<details><summary>Every target</summary>", "", *table(["truth d t c", "fitted d t c", "max error", "loss", "floor", "result"], rows), "", "</details>"]
    if "lighting" in result:
        lines += ["", "Lighting-weight validation:", "", "```", json.dumps(result["lighting"], indent=1)[:4000], "```"]
    return [*lines, "", "Thesis: no figure to compare; the thesis fitted density, thickness and curliness to its photos by eye (ch. 6.2.1)."]


def format_viewer(result: dict) -> list[str]:
    rows = [
        [r["model"], r["size"], r.get("lod", "off"), r.get("distance", 1.0), r.get("msaa", 0), "on" if r.get("shadows") in (True, "on") else "off", r.get("animation") or "-", f"{r['faces']:,}", f"{r['fins']:,}", r["fps"], r["floor_fps"],
         r.get("share", r.get("floor_share")), r["cpu_ms_per_frame"], r["floor_cpu_ms_per_frame"], thesis_fps(r)]
        for r in result["rows"]
    ]  # fmt: skip
    target = result.get("target", {})
    return [
        *table(["model", "size", "lod", "distance", "msaa", "shadows", "animation", "faces", "fins drawn", "fps", "floor fps", "fps / floor", "CPU ms/frame", "floor CPU ms/frame", "thesis fps"], rows),
        "",
        f"GL renderer {result.get('renderer')}, {result.get('cpu_count')} cores; best of {result.get('rounds')} rounds of "
        f"{result.get('frames_per_round')} frames (orbiting camera, dynamics, 16 shells, fins, three fur types), full "
        "and floor rounds interleaved. The floor is the same draws with a constant-colour fragment shader: what this "
        f"rasteriser can do at all. Targets at 1280×960: {target}; met: {result.get('target_met')}.",
        "",
        "Thesis (ch. 6, `docs/equations.md`): FurGLe drew the three-type bunny at 15–25 fps at 1280×960 on a "
        "Radeon 9600XT GPU (6 fps at worst), and aimed at ≥ 30 fps for a 1,000-polygon model. Ours is a software "
        "rasteriser (Mesa llvmpipe) on shared CPU cores, not a GPU: the rows compare the work, not the hardware.",
    ]


def format_bend(results: dict) -> list[str]:
    lines = []
    for base, result in sorted(results.items(), key=lambda item: BEND_BASES.index(item[0]) if item[0] in BEND_BASES else len(BEND_BASES)):
        rows = []
        for name in ("thesis", "refit", "better"):
            entry = result[name]
            coefficients = entry["coefficients"]
            if {"a", "b", "c", "d"} <= set(coefficients):
                shown_c = ", ".join(f"{coefficients[k]:.4f}" for k in "abcd")
            else:
                shown_c = f"{entry.get('family', result.get('family'))}: {sum(len(row) for rows_ in coefficients.values() for row in rows_)} numbers"
            label = {"thesis": "thesis (eqs. 3.14/3.15)", "refit": f"refit ({result['fit']})", "better": f"better ({result['family']})"}[name]
            rows.append([label, shown_c, entry["max_endpoint_error"], entry["rms_endpoint_error"], entry["max_curve_error"], entry["max_length_error"]])
        lines += [
            f"N = {result['shells']} shells, i = {'1..N' if result['index_base'] == 1 else '0..N−1'}, f in {result['fit_range']}, {result['samples']} forces "
            f"(`{results_command(base)}`):",
            "",
            *table(["curve", "a, b, c, d", "max end-point error", "RMS end-point", "max along the hair", "max length error"], rows),
            "",
        ]
    return lines + [
        "Errors are distances in the (wind, hair) plane of a unit hair to the summation curve of eqs. 2.13/2.14 "
        "(`docs/bend.md` has the definitions, the other families and which choice reproduces the thesis's numbers)."
    ]


def results_command(base: str) -> str:
    return shown(["bend", "--index-base", base, "--json"])


# ---------------------------------------------------------------------- the benches


@dataclasses.dataclass
class Bench:
    name: str
    title: str
    argv: list[str]  # furfit arguments (``--json`` is added)
    timeout: float
    module: str  # the command module that must exist in the checkout
    format: Callable[[dict], list[str]]


BENCHES = {
    bench.name: bench
    for bench in (
        Bench("generate", "Type-set generation (tables 4.2, 4.3)", ["bench", "generate"], 1200, "_generate", format_generate),
        Bench("prepare", "Mesh preparation (table 4.4)", ["bench", "prepare"], 1200, "_prepare", format_prepare),
        Bench("soft", "Soft renderer: value and gradient, and its bias", ["bench", "soft"], 3600, "_soft", format_soft),
        Bench("fit", "Fitting: the no-inverse-crime validation", ["bench", "fit"], 7200, "_fit", format_fit),
        Bench("viewer", "Real-time renderer: frames per second (ch. 6)", ["bench", "viewer"], 1800, "_view", format_viewer),
        Bench("bend", "The bend curve's errors (eqs. 3.14–3.16 against 2.13/2.14)", ["bend"], 600, "_bend", format_bend),
    )
}

#: ``furfit bend`` runs once per shell index base; the others once.
BEND_BASES = ("1", "0")

SECTION = re.compile(r"<!-- bench:(?P<name>\w+) -->\n.*?<!-- /bench:(?P=name) -->\n", re.S)


def existing_sections(doc: Path) -> dict[str, str]:
    if not doc.exists():
        return {}
    return {match["name"]: match[0] for match in SECTION.finditer(doc.read_text())}


def run_bench(bench: Bench, extra: list[str], timeout: float) -> tuple[dict | None, list[str], str | None, dict]:
    """(result, commands shown, error, timing) of one bench, run now."""
    if not (REPO / "furfit" / "_cli" / f"{bench.module}.py").exists():
        return None, [], f"furfit/_cli/{bench.module}.py is not in this checkout", {}
    runs = [[*bench.argv, "--index-base", base, *extra] for base in BEND_BASES] if bench.name == "bend" else [[*bench.argv, *extra]]
    results, commands, seconds = {}, [], 0.0
    before = load_average()
    for argv in runs:
        print(f"run_benchmarks: furfit {shlex.join(argv)} --json (timeout {timeout:g} s) …", file=sys.stderr, flush=True)
        outcome = run_furfit(argv, timeout=timeout)
        commands.append(shown([*argv, "--json"]))
        seconds += outcome.seconds
        if not outcome.ok:
            return None, commands, outcome.error, {"seconds": seconds, "load_before": before, "load_after": load_average()}
        results[argv[argv.index("--index-base") + 1] if bench.name == "bend" else ""] = outcome.result
    result = results if bench.name == "bend" else results[""]
    return result, commands, None, {"seconds": seconds, "load_before": before, "load_after": load_average()}


def section(bench: Bench, result: dict | None, commands: list[str], error: str | None, timing: dict, info: dict, source: str | None = None) -> str:
    lines = [f"<!-- bench:{bench.name} -->", f"## {bench.title}", ""]
    if source is not None:
        made_by = shown([*bench.argv, "--json"])
        lines += [f"From a result saved earlier, `{source}` (dated {timing.get('file_date')}), made by `{made_by} > {source}` on this page's machine ({info['cores']}-core {info['cpu']} CPU; the file name gives the commit), not run by this script's last run.", ""]
    elif commands:
        after = ", ".join(f"{v:g}" for v in timing.get("load_after", []))
        lines += [
            "```",
            *commands,
            "```",
            "",
            f"Ran on: {machine_line({**info, 'load_average': timing.get('load_before', info['load_average'])})}; "
            f"load average after: {after or '—'}; {timing.get('seconds', 0):.0f} s in all.",
            "",
        ]
    else:
        lines += [f"Not run ({info['date']}).", ""]
    if error is not None:
        lines += [f"**Failed: {error}.** No numbers from this run.", ""]
    else:
        try:
            lines += bench.format(result)
        except (KeyError, TypeError, ValueError) as problem:  # a bench's JSON changed shape: show it raw
            lines += [f"(The result's layout is not the one this script knows: {type(problem).__name__} {problem}; raw JSON below.)"]
        lines += ["", "<details><summary>Raw JSON</summary>", "", "```json", json.dumps(result, indent=1, default=str), "```", "", "</details>", ""]
    lines += [f"<!-- /bench:{bench.name} -->", ""]
    return "\n".join(lines)


def _not_run(bench: Bench) -> str:
    return "\n".join([f"<!-- bench:{bench.name} -->", f"## {bench.title}", "", f"Not run yet: `python bench/run_benchmarks.py --only {bench.name}`.", "", f"<!-- /bench:{bench.name} -->", ""])


def page(sections: dict[str, str], info: dict) -> str:
    head = [
        "# Benchmarks",
        "",
        "Every table below is regenerated by one command, from the repository root:",
        "",
        "```",
        "python bench/run_benchmarks.py            # all; --only NAME … for some",
        "```",
        "",
        "It runs each `furfit bench NAME --json` (and `furfit bend --json`) in turn and writes this page; the raw JSON "
        "of each bench is under its table. Thesis figures are from the thesis as restated in `docs/equations.md` "
        "(tables 4.2–4.4, ch. 6): a Pentium 4 at 2.6 GHz and a Radeon 9600XT in 2004.",
        "",
        f"**The numbers are noisy.** This machine ({info['cores']} cores, {info['cpu']}, GL through "
        f"{info['gl_renderer'] or 'no GL'}) is shared by several engineers running tests and benches at the same time: "
        "each section gives the load average when it ran (a load of 2 fills both cores). Benches keep the best or the "
        "median of several runs to soften this, but a quiet machine would be faster.",
        "",
    ]
    body = [sections.get(name) or _not_run(bench) for name, bench in BENCHES.items()]
    return "\n".join(head) + "\n" + "\n".join(body)


def _pairs(values: list[str], what: str) -> dict[str, str]:
    pairs = {}
    for value in values:
        name, sep, rest = value.partition("=")
        if not sep or name not in BENCHES:
            raise argparse.ArgumentTypeError(f"{what}: expected NAME=VALUE with NAME one of {', '.join(BENCHES)}, got {value!r}")
        pairs[name] = rest
    return pairs


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description="Run the furfit benches and write docs/benchmarks.md.")
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "benchmarks.md", help="the page to write (default docs/benchmarks.md)")
    parser.add_argument("--only", nargs="+", choices=list(BENCHES), metavar="NAME", help=f"run only these ({', '.join(BENCHES)}); keep the page's other sections")
    parser.add_argument("--args", action="append", default=[], metavar="NAME=FLAGS", help="extra flags for one bench, e.g. fit='--targets 9'")
    parser.add_argument("--timeout", action="append", default=[], metavar="NAME=SECONDS", help="override one bench's timeout")
    parser.add_argument("--from-json", action="append", default=[], metavar="NAME=FILE", help="use a saved `furfit bench NAME --json` result instead of running NAME")
    parser.add_argument("--dry-run", action="store_true", help="print the commands and exit")
    args = parser.parse_args(argv)
    try:
        args.args = {name: shlex.split(flags) for name, flags in _pairs(args.args, "--args").items()}
        args.timeout = {name: float(seconds) for name, seconds in _pairs(args.timeout, "--timeout").items()}
        args.from_json = {name: Path(file) for name, file in _pairs(args.from_json, "--from-json").items()}
    except (argparse.ArgumentTypeError, ValueError) as error:
        parser.error(str(error))
    for name, path in args.from_json.items():
        if not path.is_file():
            parser.error(f"--from-json {name}: no such file {path}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    # A bench given by --from-json is never also run (with or without --only).
    names = [name for name in (args.only or BENCHES) if name not in args.from_json]
    if args.dry_run:
        for name in names:
            bench = BENCHES[name]
            for base in BEND_BASES if name == "bend" else ("",):
                flags = ["--index-base", base] if base else []
                print(f"{name}: {shown([*bench.argv, *flags, *args.args.get(name, []), '--json'])}  (timeout {args.timeout.get(name, bench.timeout):g} s)")
        for name, path in args.from_json.items():
            print(f"{name}: from {path}")
        return 0
    from furfit._io import write_text_atomic

    sections = existing_sections(args.out)
    info = machine()
    failures = 0
    for name in names:
        bench = BENCHES[name]
        result, commands, error, timing = run_bench(bench, args.args.get(name, []), args.timeout.get(name, bench.timeout))
        failures += error is not None
        if error is not None:
            print(f"run_benchmarks: {name} failed: {error}", file=sys.stderr)
        sections[name] = section(bench, result, commands, error, timing, {**machine(renderer=info["gl_renderer"])})
        write_text_atomic(args.out, page(sections, info))  # after each bench: a later failure loses nothing
    for name, path in args.from_json.items():
        date = datetime.datetime.fromtimestamp(path.stat().st_mtime, datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        sections[name] = section(BENCHES[name], json.loads(path.read_text()), [], None, {"file_date": date}, info, source=str(path))
    write_text_atomic(args.out, page(sections, info))
    print(f"run_benchmarks: wrote {args.out} ({len(names) - failures} of {len(names)} run benches succeeded)", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(run_main(main))

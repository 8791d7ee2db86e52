"""``furfit bench NAME``: the benchmarks, one per area (never timed tests)."""

from __future__ import annotations

import functools
import importlib

from ._common import FurfitArgumentParser

#: benchmark name -> module whose ``add_bench(subparsers)`` registers it.
BENCHES = (
    ("generate", "furfit._cli._generate"),
    ("prepare", "furfit._cli._prepare"),
    ("soft", "furfit._cli._soft"),
    ("fit", "furfit._cli._fit"),
    ("batch", "furfit._cli._batch"),
    ("photos", "furfit._cli._judge"),
    ("viewer", "furfit._cli._view"),
)


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser("bench", help="run a benchmark and print its table")
    bench_subparsers = parser.add_subparsers(dest="bench", metavar="NAME", parser_class=FurfitArgumentParser, required=True)
    for _, module_name in BENCHES:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as error:
            # A bench's command module absent from this checkout (as ``furfit._cli`` skips a
            # missing command): list the others rather than stopping at the first gap.
            if (error.name or "") != module_name:
                raise
            continue
        module.add_bench(bench_subparsers)
    for name, bench_parser in bench_subparsers.choices.items():
        bench_parser.set_defaults(summarise=functools.partial(_print_report, name))


def _print_report(name: str, result: dict) -> None:
    print("\n".join(bench_report(name, result)))


# --- the tables printed without --json -------------------------------------------------------


def _cell(value) -> str:
    """A table cell: floats to 3 significant digits (thousands separated), None as a dash."""
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:,.0f}" if abs(value) >= 1000 else f"{value:.3g}"
    if isinstance(value, int):
        return f"{value:,}"
    return str(value)


def text_table(headers: list[str], rows: list[list]) -> list[str]:
    """``rows`` under ``headers`` in aligned columns: numbers right-aligned, text left."""
    cells = [[_cell(value) for value in row] for row in rows]
    numeric = [all(isinstance(row[i], (int, float)) or row[i] is None for row in rows) and rows for i in range(len(headers))]
    widths = [max([len(header), *(len(row[i]) for row in cells)]) for i, header in enumerate(headers)]

    def line(values) -> str:
        return "  ".join(v.rjust(w) if num else v.ljust(w) for v, w, num in zip(values, widths, numeric)).rstrip()

    return [line(headers), "  ".join("-" * w for w in widths), *(line(row) for row in cells)]


def _ratio(slow, fast) -> str | None:
    """``slow / fast`` as '12×' (how many times faster ours is), None where unknown."""
    return None if not slow or not fast else f"{slow / fast:,.0f}×" if slow / fast >= 100 else f"{slow / fast:.3g}×"


def thesis_fps(row: dict) -> str | None:
    """The thesis's frame rate for a ``bench viewer`` row (ch. 6): its three-type bunny at
    1280×960, or its aim for a model of about 1,000 polygons."""
    if row["model"] == "stanford bunny":
        return "15–25 (6 at worst)" if row["size"] == "1280x960" else None
    return "aim ≥ 30 (1,000 polygons)" if row["faces"] < 5000 else None


def _generate_table(result: dict) -> list[str]:
    rows = [[f"{r['density']:g}, {r['thickness']:g}, {r['curliness']:g}", r["seconds"], r.get("fast_seconds"), r.get("thin_seconds"),
             r.get("cpu_seconds"), f"{r.get('hairs_placed')}/{r.get('hairs_dropped')}", r.get("thesis_fast_seconds"),
             r.get("thesis_complete_seconds"), _ratio(r.get("thesis_complete_seconds"), r["seconds"])] for r in result["rows"]]  # fmt: skip
    headers = ["d, t, c", "complete s", "fast s", "thin-hair s", "CPU s", "placed/dropped", "thesis fast s", "thesis complete s", "thesis/ours"]
    return [*text_table(headers, rows), "", "thesis: table 4.2 (fast) and table 4.3 (complete texturing), FurMak on a Pentium 4 at 2.6 GHz, "
            "16 shells of 256x256; ours: median of warm runs, saving not included", f"note: {result.get('note', '—')}"]  # fmt: skip


def _prepare_table(result: dict) -> list[str]:
    rows = [[r["name"], r["faces"], 1e3 * r["seconds"], r["ns_per_face"], r.get("thesis_faces"),
             None if r.get("thesis_seconds") is None else 1e3 * r["thesis_seconds"], _ratio(r.get("thesis_seconds"), r["seconds"]), r.get("repeats")]
            for r in result["rows"]]  # fmt: skip
    lines = text_table(["model", "faces", "ms (best)", "ns/face", "thesis polygons", "thesis ms", "thesis/ours", "runs"], rows)
    lines += ["", "thesis: table 4.4, texture application (cube mapping with the per-polygon correction), Pentium 4 at 2.6 GHz"]
    if result.get("linearity") is not None:
        lines.append(f"ns/face at the largest icosphere over the smallest: {result['linearity']:.2f} (1.0 = linear)")
    return lines + [f"target: {result.get('target', '—')}"]


def _soft_table(result: dict) -> list[str]:
    speed = [["value and gradient", result.get("seconds_value_and_grad"), result.get("min_seconds_value_and_grad"), result.get("compile_seconds"), result.get("xla_temp_mb")],
             ["... with the fitter's statistics", result.get("seconds_value_and_grad_with_statistics"), result.get("min_seconds_value_and_grad_with_statistics"),
              result.get("compile_seconds_with_statistics"), result.get("xla_temp_mb_with_statistics")]]  # fmt: skip
    lines = text_table(["soft patch render", "median s", "best s", "compile s", "XLA temp MB"], speed)
    lines.append(f"settings {result.get('settings')}, image {result.get('image')}, mode {result.get('mode')}, device {result.get('device')}")
    if result.get("table"):
        rows = [[f"{r['density']:g}, {r['thickness']:g}, {r['curliness']:g}", r.get("mean_abs_z"), r.get("max_abs_z"), r.get("worst_statistic"),
                 r.get("pixel_difference"), "bare skin" if r.get("bare_skin") else None] for r in result["table"]]  # fmt: skip
        lines += ["", f"bias against the discrete generator + GL, in seed-to-seed standard deviations |z| of {result.get('statistics', '?')} statistics, "
                  f"{result.get('seeds')} seeds a side{' (null calibration: GL against GL)' if result.get('null') else ''}:",
                  *text_table(["d, t, c", "mean |z|", "max |z|", "worst statistic", "mean |soft - GL| pixel", "note"], rows)]  # fmt: skip
    return lines + ["", "thesis: none (it had no differentiable renderer; its fits were by eye, ch. 6.2.1)"]


def _viewer_table(result: dict) -> list[str]:
    rows = [[r["model"], r["size"], r["lod"], r["msaa"], r["shadows"], r["animation"], r.get("distance", 1.0), r["faces"], r["fins"], r["fps"], r["floor_fps"], r["share"],
             r["cpu_ms_per_frame"], thesis_fps(r)] for r in result["rows"]]  # fmt: skip
    target, met = result.get("target", {}), result.get("target_met")
    met = met if isinstance(met, dict) else {}  # results saved before issue 19 have one bool
    return [
        *text_table(["model", "size", "lod", "msaa", "shadows", "animation", "distance", "faces", "fins (1st frame)", "fps", "floor fps", "share", "CPU ms/frame", "thesis fps"], rows),
        "",
        f"GL renderer {result.get('renderer')}, {result.get('cpu_count')} cores, load {' '.join(f'{x:.2f}' for x in result.get('load_average') or [])}; best of {result.get('rounds')} rounds of {result.get('frames_per_round')} frames",
        f"targets at 1280x960: creature >= {target.get('creature_1280x960_share')} of its floor (met: {_cell(met.get('creature'))}); "
        f"bunny >= {target.get('bunny_1280x960_fps')} fps and >= {target.get('bunny_1280x960_share')} of its floor (met: {_cell(met.get('bunny'))})",
        "thesis (ch. 6): FurGLe on a Radeon 9600XT GPU; ours is a software rasteriser, so the rows compare the work, not the hardware",
    ]  # fmt: skip


def _generic_table(result: dict) -> list[str]:
    """Any result: its scalars as ``key: value`` lines, each list of records as a table."""
    lines = [f"{key}: {_cell(value)}" for key, value in result.items() if not isinstance(value, (list, dict))]
    for key, value in result.items():
        if isinstance(value, list) and value and all(isinstance(r, dict) for r in value):
            columns = [c for c in value[0] if all(not isinstance(r.get(c), (list, dict)) for r in value)]
            lines += ["", f"{key}:", *text_table(columns, [[r.get(c) for c in columns] for r in value])]
    return lines


#: bench name -> its table (the thesis's figures beside ours where the thesis has them);
#: ``bench fit`` prints its own tables (furfit.fit._identify) and returns no result.
TABLES = {"generate": _generate_table, "prepare": _prepare_table, "soft": _soft_table, "viewer": _viewer_table}


def bench_report(name: str, result: dict) -> list[str]:
    """The lines ``furfit bench NAME`` prints without ``--json``; a result whose layout its
    table does not know (a newer bench) is printed by the generic table instead."""
    try:
        return TABLES.get(name, _generic_table)(result)
    except (KeyError, TypeError, ValueError, AttributeError):
        return _generic_table(result)

"""``furfit bench NAME`` without ``--json`` prints a table (issue 21: ``bench viewer`` printed
``rows: [{"model": …`` cut off). The tables are checked on real results — the benches'
``--json`` outputs of the runs in docs/benchmarks.md, copied to tests/data/bench/, and the
fit bench's saved results — and two cheap benches run at their smallest settings."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from furfit._cli import main
from furfit._cli._bench import bench_report, text_table

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "data" / "bench"
FIT_RESULTS = HERE.parent / "bench" / "results"


def _result(name: str) -> dict:
    return json.loads((RESULTS / f"{name}.json").read_text())


def _cells(line: str) -> list[str]:
    return re.split(r"\s{2,}", line.strip())


def _row(lines: list[str], *first: str) -> list[str]:
    """The cells of the one table line whose first cells are ``first``."""
    found = [_cells(line) for line in lines if _cells(line)[: len(first)] == list(first)]
    assert len(found) == 1, (first, lines)
    return found[0]


def _assert_aligned(lines: list[str]) -> None:
    """Header, rule and rows: every column starts where its rule does."""
    rule = next(i for i, line in enumerate(lines) if line and set(line) <= {"-", " "})
    starts = [m.start() for m in re.finditer(r"-+", lines[rule])]
    for line in lines[rule - 1 : rule + 2]:
        for start in starts[1:]:
            assert line[start - 2 : start] == "  ", (line, start)


def test_text_table_aligns_numbers_right_and_text_left():
    lines = text_table(["name", "fps", "note"], [["a", 3.14159, None], ["longer", 1234.5, "x"]])
    assert lines == ["name      fps  note", "------  -----  ----", "a        3.14  —", "longer  1,234  x"]


def test_generate_table_has_ours_beside_tables_4_2_and_4_3():
    result = _result("generate")
    lines = bench_report("generate", result)
    _assert_aligned(lines)
    assert "thesis fast s" in lines[0] and "thesis complete s" in lines[0] and "table 4.2" in "\n".join(lines) and "table 4.3" in "\n".join(lines)
    row = result["rows"][2]  # 0.8, 0.2, 0.2: the thesis's complete texturing took 378 s
    cells = _row(lines, "0.8, 0.2, 0.2")
    assert cells[1] == f"{row['seconds']:.3g}" and cells[6] == f"{row['thesis_fast_seconds']:.3g}" and cells[7] == f"{row['thesis_complete_seconds']:.3g}"
    assert cells[8] == f"{row['thesis_complete_seconds'] / row['seconds']:,.0f}×"


def test_prepare_table_has_ours_beside_table_4_4():
    result = _result("prepare")
    lines = bench_report("prepare", result)
    _assert_aligned(lines)
    knot = next(r for r in result["rows"] if r["name"] == "knot")
    cells = _row(lines, "knot")
    assert cells[1:6] == [f"{knot['faces']:,}", f"{1e3 * knot['seconds']:.3g}", f"{knot['ns_per_face']:.3g}", f"{knot['thesis_faces']:,}", f"{1e3 * knot['thesis_seconds']:.3g}"]
    assert _row(lines, "stanford bunny")[4:6] == ["—", "—"]  # not in the thesis's table
    assert any("table 4.4" in line for line in lines) and any(f"{result['linearity']:.2f}" in line for line in lines)


def test_soft_table_has_the_timings_and_every_bias_point():
    result = _result("soft")
    lines = bench_report("soft", result)
    assert _row(lines, "value and gradient")[1] == f"{result['seconds_value_and_grad']:.3g}"
    for point in result["table"]:
        cells = _row(lines, f"{point['density']:g}, {point['thickness']:g}, {point['curliness']:g}")
        assert cells[1] == f"{point['mean_abs_z']:.3g}" and cells[3] == point["worst_statistic"]


def test_viewer_table_has_fps_and_the_thesis_figures():
    result = _result("viewer")
    lines = bench_report("viewer", result)
    _assert_aligned(lines)
    def key(row):  # the cells that tell a row from the others: model, size, lod, msaa, shadows, animation, distance
        return row["model"], row["size"], row["lod"], f"{row['msaa']}", row["shadows"], row["animation"], f"{row['distance']:.3g}"

    assert len({key(row) for row in result["rows"]}) == len(result["rows"]) > 4  # a real run: issue 19's rows
    for row in result["rows"]:
        cells = _row(lines, *key(row))
        assert cells[9] == f"{row['fps']:.3g}" and cells[10] == f"{row['floor_fps']:.3g}" and cells[11] == f"{row['share']:.3g}"
    bunny = next(row for row in result["rows"] if row["model"] == "stanford bunny" and row["size"] == "1280x960")
    assert _row(lines, *key(bunny))[-1] == "15–25 (6 at worst)"  # the thesis's bunny (ch. 6)
    assert "rows: [" not in "\n".join(lines)


def test_an_unknown_layout_falls_back_to_a_generic_table():
    lines = bench_report("viewer", {"rows": [{"model": "m", "fps": 12.5, "sizes": [1, 2]}], "note": "n"})
    assert lines[0] == "note: n" and lines[2] == "rows:" and lines[3].split() == ["model", "fps"] and lines[5].split() == ["m", "12.5"]


@pytest.mark.parametrize("saved", ["fit-d431ffe.json", "identify-55e148a.json"])
def test_fit_bench_prints_its_own_tables(saved):
    """``bench fit`` prints furfit.validate's tables (not the generic summary)."""
    from furfit import validate

    table = json.loads((FIT_RESULTS / saved).read_text())
    text = validate.format_identifiability(table) if saved.startswith("identify") else validate.format_table(table)
    if saved.startswith("fit"):
        assert f"{table['mae']['curliness']:.3f}" in text and f"{table['rows'][0]['loss']:.2f}" in text
    else:
        assert f"{table['rows'][0]['sd']['density']:.3f}" in text


@pytest.mark.parametrize("argv", [["prepare", "--max-faces", "1000", "--repeats", "1"], ["viewer", "--frames", "2", "--rounds", "1"]])
def test_bench_without_json_prints_its_table(argv, capsys, tmp_path):
    assert main(["bench", *argv, "--bunny", str(tmp_path / "no-bunny.obj")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert not any(line.startswith("rows:") for line in lines)
    if argv[0] == "prepare":
        assert _row(lines, "knot")[4] == "2,000" and any("table 4.4" in line for line in lines)
    else:
        cells = _row(lines, "demo creature", "1280x960", "on", "0", "off", "none", "1")
        assert float(cells[9]) > 0 and cells[-1] == "aim ≥ 30 (1,000 polygons)"

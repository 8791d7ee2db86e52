"""docs/equations.md restates every equation, table and figure that furfit cites (issue 21):
each "eq. N", "table N" and "fig. N" in the package, the README and docs/ (ranges such as
"eqs. 3.7–3.13" and lists such as "eqs. 2.13/2.14" expanded) has a row there, and nothing
points outside the repository for them any more."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
DOC = REPO / "docs" / "equations.md"
KINDS = {"eq": "eq", "eqs": "eq", "equation": "eq", "equations": "eq", "table": "table", "tables": "table", "fig": "fig", "figs": "fig", "figure": "fig"}
NUMBER = r"\d+\.\d+(?:\s*[–-]\s*\d+\.\d+)?"
CITATION = re.compile(rf"\b(eqs?|equations?|tables?|figs?|figure)\.?\s+({NUMBER}(?:(?:\s*,\s*|\s*/\s*|\s+and\s+){NUMBER})*)", re.IGNORECASE)


def _numbers(text: str) -> list[str]:
    """'3.7–3.13, 4.1' -> ['3.7', '3.8', …, '3.13', '4.1'] (a range stays inside one chapter)."""
    numbers = []
    for part in re.split(r"\s*,\s*|\s*/\s*|\s+and\s+", text.strip()):
        ends = re.split(r"\s*[–-]\s*", part)
        if len(ends) == 1:
            numbers.append(ends[0])
            continue
        (chapter, first), (_, last) = (end.split(".") for end in ends)
        numbers += [f"{chapter}.{n}" for n in range(int(first), int(last) + 1)]
    return numbers


def cited(text: str) -> set[tuple[str, str]]:
    return {(KINDS[m.group(1).lower()], n) for m in CITATION.finditer(text) for n in _numbers(m.group(2))}


def documented() -> set[tuple[str, str]]:
    """The first cells of the page's tables: 'eq. 4.1', 'table 4.4', 'fig. 4.4', or a bare
    number (a range too) in a table whose first column is headed 'eq.'."""
    rows, kind = set(), None
    for line in DOC.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")] if line.startswith("|") else None
        if not cells:
            kind = None
            continue
        if kind is None:  # the header row
            kind = "eq" if cells[0] == "eq." else "mixed"
            continue
        match = re.fullmatch(rf"(?:(eq|table|fig)\.?\s+)?({NUMBER})", cells[0])
        if match:
            rows |= {(match.group(1) or "eq", n) for n in _numbers(match.group(2))}
    return rows


def _sources():
    yield from sorted((REPO / "furfit").rglob("*.py"))
    yield from sorted((REPO / "furfit").rglob("*.glsl"))
    yield REPO / "README.md"
    yield from sorted(p for p in (REPO / "docs").glob("*.md") if p != DOC)


def test_the_citation_parser_expands_ranges_and_lists():
    assert cited("eqs. 3.7–3.13 and eq. 2.12; tables 4.2/4.3, Fig. 4.4, figs. 4.9 and 4.10") == {
        *(("eq", f"3.{n}") for n in range(7, 14)), ("eq", "2.12"), ("table", "4.2"), ("table", "4.3"), ("fig", "4.4"), ("fig", "4.9"), ("fig", "4.10")}  # fmt: skip


def test_every_cited_number_has_a_row_in_docs_equations():
    rows = documented()
    assert {("eq", "3.12"), ("eq", "3.10"), ("table", "4.1"), ("fig", "5.13")} <= rows  # the page parses
    missing = {}
    for path in _sources():
        for citation in cited(path.read_text()) - rows:
            missing.setdefault(citation, path.relative_to(REPO).as_posix())
    assert not missing, f"cited but not in docs/equations.md: {missing}"


def test_nothing_points_outside_the_repository_for_the_equations():
    outside = [p.relative_to(REPO).as_posix() for p in _sources() if "EQUATIONS.md" in p.read_text()]
    assert not outside, f"these still point at EQUATIONS.md outside the repository: {outside}"

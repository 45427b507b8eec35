"""One home per table: a table pasted into a page is marked as a copy and equals its source.

A results table lives in the file ``v2xplatoon publish`` wrote under ``docs/results/``.
A page that shows it inline puts ``<!-- copy of PATH -->`` (or ``PATH#N`` for the
file's N-th table) on the line right before the pasted table, ``PATH`` relative to
the repository root; the copy must equal the source table row for row, so a
republished table cannot leave a stale copy behind.
"""

import re
from pathlib import Path

from markdown_tables import table_problems, tables

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
_MARKER = re.compile(r"^\s*<!--\s*copy of\s+(\S+?)(?:#(\d+))?\s*-->\s*$")


def copy_problems(text: str, root: Path) -> list[str]:
    """Every marked copy in ``text`` that does not equal its source table, as one line each.

    ``root`` is the folder the markers' paths are relative to.
    """
    lines = text.splitlines()
    starts = {start: rows for start, rows in tables(text)}
    problems = []
    for i, line in enumerate(lines):
        m = _MARKER.match(line)
        if not m:
            continue
        where = f"line {i + 1} ({m.group(1)}{'#' + m.group(2) if m.group(2) else ''})"
        copy = starts.get(i + 1)
        if copy is None:
            problems.append(f"{where}: no table on the line after the marker")
            continue
        source = root / m.group(1)
        if not source.is_file():
            problems.append(f"{where}: source file not found")
            continue
        number = int(m.group(2) or 1)
        found = tables(source.read_text())
        if not 1 <= number <= len(found):
            problems.append(f"{where}: the source has {len(found)} table(s)")
        elif [r.strip() for r in copy] != [r.strip() for r in found[number - 1][1]]:
            problems.append(f"{where}: differs from the source table")
    return problems


def test_every_marked_copy_equals_its_source_table():
    problems = [
        f"{page.relative_to(ROOT)}: {p}"
        for page in PAGES
        for p in copy_problems(page.read_text(), ROOT)
    ]
    assert problems == []


def test_a_stale_or_misplaced_copy_is_flagged(tmp_path):
    first, second = "| a | b |\n|---|---|\n| 1 | 2 |\n", "| c |\n|---|\n| 3 |\n"
    (tmp_path / "t.md").write_text(f"# T\n\n{first}\n{second}")
    good = f"<!-- copy of t.md -->\n{first}\n<!-- copy of t.md#2 -->\n{second}"
    assert copy_problems(good, tmp_path) == []
    assert table_problems(good) == []  # the marker line may stand right before its table
    stale = "<!-- copy of t.md -->\n| a | b |\n|---|---|\n| 1 | 9 |\n"
    assert copy_problems(stale, tmp_path) == ["line 1 (t.md): differs from the source table"]
    assert copy_problems("<!-- copy of t.md#3 -->\n| c |\n|---|\n", tmp_path) == [
        "line 1 (t.md#3): the source has 2 table(s)"
    ]
    assert copy_problems("<!-- copy of gone.md -->\n| c |\n|---|\n", tmp_path) == [
        "line 1 (gone.md): source file not found"
    ]
    assert copy_problems("<!-- copy of t.md -->\n\n| a | b |\n", tmp_path) == [
        "line 1 (t.md): no table on the line after the marker"
    ]

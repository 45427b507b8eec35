"""A checker for the GitHub-flavoured Markdown tables the project writes (used by the tests).

A well-formed table is a header row, a delimiter row (cells ``---``, ``:--``,
``--:``, ``:-:``) and body rows, every one with as many cells as the header
(GitHub does not render a table whose delimiter row has another count, and
pads or cuts body rows silently). It needs a blank line (or the start of the
file, or a heading) before it and a blank line (or the end of the file) after
it: a text line right after the last row would render as one more row. An
HTML comment line (``<!-- ... -->``, e.g. the marker of a copied table) may stand
right before a table: it is a block of its own. Lines inside fenced code blocks
are not Markdown and are skipped.
"""

import re

_DELIMITER_CELL = re.compile(r"\s*:?-+:?\s*")
_COMMENT_LINE = re.compile(r"\s*<!--.*-->\s*")


def cells(row: str) -> list[str]:
    """The cells of a table row: split at unescaped pipes, the outer pipes dropped."""
    body = row.strip()
    if body.startswith("|"):
        body = body[1:]
    if body.endswith("|") and not body.endswith("\\|"):
        body = body[:-1]
    return re.split(r"(?<!\\)\|", body)


def is_delimiter(row: str) -> bool:
    """Whether ``row`` is a table's delimiter row."""
    return all(_DELIMITER_CELL.fullmatch(c) for c in cells(row))


def tables(text: str) -> list[tuple[int, list[str]]]:
    """Every table block of ``text`` outside code fences: (0-based first line, its rows)."""
    lines = text.splitlines()
    found: list[tuple[int, list[str]]] = []
    in_code = False
    i = 0
    while i < len(lines):
        if lines[i].lstrip().startswith("```"):
            in_code = not in_code
        if in_code or not lines[i].lstrip().startswith("|"):
            i += 1
            continue
        start = i
        while i < len(lines) and lines[i].lstrip().startswith("|"):
            i += 1
        found.append((start, lines[start:i]))
    return found


def table_problems(text: str) -> list[str]:
    """Every malformed table in ``text``, as ``"line N: what is wrong"``; empty if none."""
    lines = text.splitlines()
    problems: list[str] = []
    for start, block in tables(text):
        end = start + len(block)
        at = f"line {start + 1}"
        before = lines[start - 1] if start > 0 else ""
        if before.strip() and not before.startswith("#") and not _COMMENT_LINE.fullmatch(before):
            problems.append(f"{at}: no blank line before the table")
        if end < len(lines) and lines[end].strip():
            problems.append(f"line {end + 1}: text right after the table (renders as a row)")
        if len(block) < 2 or not is_delimiter(block[1]):
            problems.append(f"{at}: table header without a delimiter row below it")
            continue
        width = len(cells(block[0]))
        for j, row in enumerate(block[1:], start=start + 2):
            if len(cells(row)) != width:
                kind = "delimiter row" if j == start + 2 else "row"
                problems.append(f"line {j}: {kind} has {len(cells(row))} cells, header {width}")
    return problems

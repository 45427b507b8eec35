"""A checker for the GitHub-flavoured Markdown tables the project writes (used by the tests).

A well-formed table is a header row, a delimiter row (cells ``---``, ``:--``,
``--:``, ``:-:``) and body rows, every one with as many cells as the header
(GitHub does not render a table whose delimiter row has another count, and
pads or cuts body rows silently). It needs a blank line (or the start of the
file, or a heading) before it and a blank line (or the end of the file) after
it: a text line right after the last row would render as one more row.
Lines inside fenced code blocks are not Markdown and are skipped.
"""

import re

_DELIMITER_CELL = re.compile(r"\s*:?-+:?\s*")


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


def table_problems(text: str) -> list[str]:
    """Every malformed table in ``text``, as ``"line N: what is wrong"``; empty if none."""
    lines = text.splitlines()
    problems: list[str] = []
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
        block = lines[start:i]
        at = f"line {start + 1}"
        if start > 0 and lines[start - 1].strip() and not lines[start - 1].startswith("#"):
            problems.append(f"{at}: no blank line before the table")
        if i < len(lines) and lines[i].strip():
            problems.append(f"line {i + 1}: text right after the table (renders as a row)")
        if len(block) < 2 or not is_delimiter(block[1]):
            problems.append(f"{at}: table header without a delimiter row below it")
            continue
        width = len(cells(block[0]))
        for j, row in enumerate(block[1:], start=start + 2):
            if len(cells(row)) != width:
                kind = "delimiter row" if j == start + 2 else "row"
                problems.append(f"line {j}: {kind} has {len(cells(row))} cells, header {width}")
    return problems

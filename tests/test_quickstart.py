"""Every ```python block of docs/quickstart.md and README.md runs, and prints the numbers its
comments show (a comment that starts with a number, e.g. ``print(x)  # -1.8437``).

Each page runs in a fresh interpreter (its blocks in order, one namespace, the working
directory a temporary folder), so what a block registers cannot collide with another page's
or another test's.
"""

import ast
import contextlib
import io
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "docs" / "quickstart.md", ROOT / "README.md"]
_BLOCK = re.compile(r"^```python\n(.*?)^```$", re.S | re.M)
_CLAIM = re.compile(r"#\s*(-?\d+(?:\.\d+)?(?:\s*,\s*-?\d+(?:\.\d+)?)*)\s*$")
_NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e-?\d+)?")


def python_blocks(page: Path) -> list[str]:
    """The ```python blocks of a Markdown page, in order."""
    return _BLOCK.findall(page.read_text())


def claimed(line: str) -> list[str]:
    """The numbers a source line's trailing comment claims (``# -1.8437`` -> ``["-1.8437"]``)."""
    m = _CLAIM.search(line)
    return [] if m is None else [n.strip() for n in m.group(1).split(",")]


def matches(expected: str, printed: str) -> bool:
    """Whether ``printed`` shows a number equal to ``expected`` at ``expected``'s digits."""
    decimals = len(expected.partition(".")[2])
    return any(
        f"{float(p):.{decimals}f}" == f"{float(expected):.{decimals}f}"
        for p in _NUMBER.findall(printed)
    )


def run_blocks(blocks: list[str]) -> list[str]:
    """Execute ``blocks`` statement by statement; the claims that the output contradicts."""
    namespace: dict[str, object] = {"__name__": "__main__"}
    problems = []
    for n, source in enumerate(blocks):
        lines = source.splitlines()
        for stmt in ast.parse(source).body:
            out = io.StringIO()
            code = compile(ast.Module([stmt], []), f"<block {n}>", "exec")
            with contextlib.redirect_stdout(out):
                exec(code, namespace)  # noqa: S102 - the documentation's own code
            sys.stdout.write(out.getvalue())
            for expected in claimed(lines[stmt.end_lineno - 1]):
                if not matches(expected, out.getvalue()):
                    problems.append(
                        f"block {n} line {stmt.end_lineno}: claims {expected}, "
                        f"printed {out.getvalue().strip()!r}"
                    )
    return problems


def test_claims_are_read_from_comments_and_compared_at_their_digits():
    assert claimed("print(x)               # -1.8437") == ["-1.8437"]
    assert claimed("print(a, b)  # 0.5, -2") == ["0.5", "-2"]
    assert claimed("x = 1  # P1, P2, P3") == [] and claimed("x = 1  # dim 6") == []
    assert matches("-1.8437", "-1.84371234\n") and not matches("-1.8437", "-1.8438\n")
    assert matches("-1.4591", "LQR (P3): -1.4591\n")
    assert run_blocks(["x = 2\nprint(x * 1.5)  # 3.0\nprint(x)  # 5\n"]) == [
        "block 0 line 3: claims 5, printed '2'"
    ]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_python_block_runs_and_prints_what_it_claims(page, tmp_path):
    blocks = python_blocks(page)
    assert blocks, f"{page.name}: no python blocks"
    code = (
        "import sys, json; sys.path.insert(0, sys.argv[1]); "
        "from test_quickstart import python_blocks, run_blocks; from pathlib import Path; "
        "problems = run_blocks(python_blocks(Path(sys.argv[2]))); "
        "print(json.dumps(problems), file=sys.stderr); sys.exit(1 if problems else 0)"
    )
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    done = subprocess.run(
        [sys.executable, "-c", code, str(Path(__file__).parent), str(page)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert done.returncode == 0, f"{page.name}:\n{done.stdout}\n{done.stderr[-3000:]}"

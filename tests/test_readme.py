"""The README and docs/ as a reader of the clone sees them: links resolve, tables render."""

import re
import subprocess
from pathlib import Path

import pytest

from markdown_tables import table_problems

ROOT = Path(__file__).resolve().parents[1]
PAGES = [
    ROOT / "README.md",
    ROOT / "CHANGELOG.md",
    *sorted((ROOT / "docs").glob("*.md")),
    ROOT / "docs" / "results" / "README.md",
]
_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def _tracked() -> set[str] | None:
    """Files git tracks (``None`` outside a git checkout, e.g. an unpacked sdist)."""
    try:
        out = subprocess.run(
            ["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    return set(out.splitlines())


def _relative_targets(page: Path) -> list[str]:
    """Every relative link of ``page`` outside code, with its ``#fragment``."""
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)  # code is not Markdown
    links = [m.group(1) for m in _LINK.finditer(text)]
    return [t for t in links if t and not re.match(r"^[a-z]+:", t)]


def _relative_links(page: Path) -> list[str]:
    return [t for t in (t.split("#")[0] for t in _relative_targets(page)) if t]


def _anchors(page: Path) -> set[str]:
    """The fragment ids GitHub gives the headings of ``page`` (duplicates get -1, -2, ...)."""
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
    seen: dict[str, int] = {}
    ids = set()
    for m in re.finditer(r"^#{1,6}\s+(.+?)\s*#*\s*$", text, flags=re.M):
        slug = re.sub(r"[^\w\- ]", "", m.group(1).lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        ids.add(slug if n == 0 else f"{slug}-{n}")
    return ids


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_relative_link_is_a_committed_file(page):
    tracked = _tracked()
    missing = []
    for target in _relative_links(page):
        path = (page.parent / target).resolve()
        rel = path.relative_to(ROOT).as_posix() if path.is_relative_to(ROOT) else None
        if rel is None:
            missing.append(f"{target} (outside the repository)")
        elif tracked is None:
            if not path.exists():
                missing.append(target)
        elif rel not in tracked and not any(f.startswith(rel.rstrip("/") + "/") for f in tracked):
            missing.append(target)
    assert not missing, f"{page.name}: links to files that are not committed: {missing}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_heading_link_names_a_heading_of_its_page(page):
    broken = []
    for target in _relative_targets(page):
        path, _, fragment = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if fragment and dest.suffix == ".md" and dest.is_file():
            if fragment not in _anchors(dest):
                broken.append(target)
    assert not broken, f"{page.name}: links to headings that do not exist: {broken}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_table_renders(page):
    assert table_problems(page.read_text()) == []


def test_readme_opens_with_the_two_commands_ci_runs():
    lines = (ROOT / "README.md").read_text().splitlines()
    block = lines[lines.index("```bash") + 1 : lines.index("```")]
    assert len(block) == 2 and "pip install -e" in block[0] and "reproduce" in block[0]
    assert block[1] in (ROOT / ".ci" / "run").read_text()

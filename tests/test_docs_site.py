"""The documentation site: ``mkdocs build --strict`` builds every page and the API reference,
and links leaving docs/ are tolerated only where their target exists."""

import importlib.util
import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _hooks():
    spec = importlib.util.spec_from_file_location("mkdocs_hooks", ROOT / "mkdocs_hooks.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _level(page: str, url: str) -> int:
    """The level a "not found" report of ``url`` on ``page`` leaves the hook's filter with."""
    record = logging.LogRecord(
        "mkdocs.structure.pages",
        logging.WARNING,
        __file__,
        0,
        f"Doc file '{page}' contains a link '{url}', but the target is not found among "
        "documentation files.",
        None,
        None,
    )
    assert _hooks()._OutsideDocs(ROOT / "docs").filter(record)
    return record.levelno


def test_links_outside_docs_pass_only_where_the_file_exists():
    assert _level("README.md", "../README.md") == logging.INFO
    assert _level("fhddpg.md", "../studies/platoon-probes/README.md#paired-actions") == logging.INFO
    assert _level("results/two-vehicle/table3.md", "../../../src/v2xplatoon/seeds.py") == (
        logging.INFO
    )
    assert _level("README.md", "../no-such-file.md") == logging.WARNING
    assert _level("README.md", "no-such-page.md") == logging.WARNING  # inside docs/
    assert _level("api/sim.md", "../../README.md") == logging.INFO
    assert _level("model.md", "../../outside-the-repository.md") == logging.WARNING


def test_every_docs_page_is_in_the_nav():
    nav = (ROOT / "mkdocs.yml").read_text()
    pages = [p.relative_to(ROOT / "docs").as_posix() for p in (ROOT / "docs").rglob("*.md")]
    missing = [p for p in pages if f" {p}\n" not in nav]
    assert missing == [], f"mkdocs.yml's nav lacks {missing}"


@pytest.mark.skipif(
    any(
        importlib.util.find_spec(m) is None for m in ("mkdocs", "mkdocstrings_handlers", "material")
    ),
    reason="mkdocs, mkdocstrings-python or mkdocs-material missing (pip install -e '.[docs]')",
)
def test_the_site_builds_strictly(tmp_path):
    site = tmp_path / "site"
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    # no -q: it silences the warnings that --strict counts, and a broken link would pass
    command = [sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(site)]
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stdout + done.stderr
    assert (site / "index.html").exists() and (site / "fhddpg" / "index.html").exists()
    api = (site / "api" / "sim" / "index.html").read_text()
    assert "v2xplatoon.sim.params.PlatoonParams" in api  # rendered from the docstrings
    assert "paper_platoon" in api

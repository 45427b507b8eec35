"""MkDocs hook: links from the docs to repository files outside ``docs/`` are not errors.

The docs link to the README, the sources and the studies with relative paths
(``../README.md``, ``../src/v2xplatoon/seeds.py``), which work in the repository view but
lie outside ``docs_dir``, so MkDocs reports each as a missing page and ``--strict`` fails.
MkDocs 1.6's ``validation`` settings cannot tell those from links to missing pages inside
``docs/``. This hook lowers the report to INFO where the link leaves ``docs/`` and its
target exists in the repository; a link to a missing page in ``docs/``, or to a missing
file outside it, stays a warning (an error under ``--strict``).
"""

from __future__ import annotations

import logging
import re
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlsplit

_REPORT = re.compile(
    r"^Doc file '(?P<page>[^']+)' contains (?:a|an unrecognized relative) link '(?P<url>[^']+)'"
)


class _OutsideDocs(logging.Filter):
    """Lower "not found among documentation files" to INFO for existing files outside docs."""

    def __init__(self, docs_dir: Path) -> None:
        super().__init__()
        self.docs_dir = docs_dir.resolve()
        self.root = self.docs_dir.parent

    def filter(self, record: logging.LogRecord) -> bool:
        match = _REPORT.match(str(record.msg)) if record.levelno >= logging.WARNING else None
        if match is None:
            return True
        path = unquote(urlsplit(match["url"]).path)
        target = (self.docs_dir / match["page"]).parent.joinpath(path).resolve()
        outside = not target.is_relative_to(self.docs_dir) and target.is_relative_to(self.root)
        if outside and target.exists():
            record.levelno, record.levelname = logging.INFO, "INFO"
            record.msg = f"{record.msg} (a repository file outside docs/: kept as is)"
        return True


def on_config(config: Any) -> Any:
    """Install the filter on the logger that reports links (once per build)."""
    logger = logging.getLogger("mkdocs.structure.pages")
    for old in [f for f in logger.filters if isinstance(f, _OutsideDocs)]:
        logger.removeFilter(old)
    logger.addFilter(_OutsideDocs(Path(config["docs_dir"])))
    return config

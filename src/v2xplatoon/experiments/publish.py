"""``v2xplatoon publish RESULTS_DIR DEST``: copy a reproduction's shareable files elsewhere.

The tables, figures and figure data at the top of a results folder are small;
its ``runs/`` folder (checkpoints, policies) is not. :func:`publish` copies the
former, byte for byte, into a folder meant to be committed or mailed, e.g.
``docs/results/two-vehicle`` (docs/experiments.md §9).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from v2xplatoon.io import atomic_write_bytes
from v2xplatoon.provenance import PROVENANCE

__all__ = ["publish", "Published", "SHAREABLE", "MAX_BYTES", "UNPUBLISHED"]

SHAREABLE = (".md", ".csv", ".png", ".json")
"""Suffixes of the files that are copied."""
MAX_BYTES = 1_000_000
"""Files larger than this are skipped (and reported)."""
UNPUBLISHED = (PROVENANCE,)
"""Files never copied: ``provenance.json`` holds this session's timings, commit and
machine, which differ between reruns, so published folders stay byte-identical."""


@dataclass(frozen=True)
class Published:
    """What :func:`publish` did."""

    copied: list[Path]
    """The files written into the destination."""
    skipped: list[tuple[Path, int]]
    """``(source file, size in bytes)`` of every file left out for its size."""


def publish(results: str | Path, dest: str | Path, max_bytes: int = MAX_BYTES) -> Published:
    """Copy the top-level shareable files of ``results`` (not sub-folders, not
    :data:`UNPUBLISHED`) into ``dest``.

    Raises ``ValueError`` when ``results`` is not a folder, holds no such file, or
    is ``dest`` itself. Files already in ``dest`` are overwritten, others kept.
    """
    src, out = Path(results), Path(dest)
    if not src.is_dir():
        raise ValueError(f"publish: {src} is not a folder")
    if out.exists() and out.resolve() == src.resolve():
        raise ValueError(f"publish: the destination {out} is the results folder itself")
    files = sorted(
        p
        for p in src.iterdir()
        if p.is_file()
        and p.suffix in SHAREABLE
        and not p.name.startswith(".")
        and p.name not in UNPUBLISHED
    )
    if not files:
        kinds = ", ".join(f"*{s}" for s in SHAREABLE)
        raise ValueError(f"publish: no result files ({kinds}) at the top of {src}")
    copied: list[Path] = []
    skipped: list[tuple[Path, int]] = []
    for path in files:
        size = path.stat().st_size
        if size > max_bytes:
            skipped.append((path, size))
            continue
        copied.append(atomic_write_bytes(out / path.name, path.read_bytes()))
    return Published(copied, skipped)

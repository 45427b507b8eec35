"""Pieces shared by the reproductions: running training stages, collecting run files."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from v2xplatoon.io import read_rows, write_csv
from v2xplatoon.runs.backends import Job, run_jobs
from v2xplatoon.runs.progress import StepProgress
from v2xplatoon.runs.train import TrainSpec

__all__ = ["run_stages", "collect_returns", "concat_csv"]


def run_stages(
    stages: Sequence[Sequence[Job]], desc: str, backend: str, workers: int | None, quiet: bool
) -> None:
    """Run stages in order (the jobs of one stage in parallel) under one step progress bar.

    Progress counts the FH-DDPG steps of the jobs that are training runs.
    """
    train = [j for st in stages for j in st if j.fn == "v2xplatoon.runs.train:train_run"]
    specs = [TrainSpec.from_dict(j.spec) for j in train]
    steps = specs[0].platoon_params().horizon - 1 if specs else 0
    with StepProgress(
        [j.out_dir for j in train], steps, sum(len(s.members) for s in specs), desc, quiet
    ):
        for st in stages:
            run_jobs(st, backend=backend, workers=workers)


def collect_returns(run_dirs: list[Path]) -> dict[str, np.ndarray]:
    """SSDP -> ``(runs, episodes)`` from the runs' ``eval_returns.csv`` (runs ordered by seed)."""
    by: dict[str, dict[int, dict[int, float]]] = {}
    for d in run_dirs:
        for r in read_rows(d / "eval_returns.csv"):
            by.setdefault(r["ssdp"], {}).setdefault(int(r["seed"]), {})[int(r["episode"])] = float(
                r["return"]
            )
    return {
        s: np.array([[eps[e] for e in sorted(eps)] for _, eps in sorted(seeds.items())])
        for s, seeds in by.items()
    }


def concat_csv(run_dirs: list[Path], name: str, out: Path) -> Path:
    """Concatenate the runs' ``name`` CSV files into ``out``."""
    rows: list[dict[str, Any]] = []
    columns: list[str] = []
    for d in run_dirs:
        part = read_rows(d / name)
        if part and not columns:
            columns = list(part[0])
        rows += part
    return write_csv(out, rows, columns)

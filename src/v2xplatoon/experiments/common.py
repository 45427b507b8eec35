"""Pieces shared by the reproductions: running training jobs, collecting run files."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from v2xplatoon.io import read_rows, write_csv
from v2xplatoon.runs.backends import Job, JobOutcome, run_jobs
from v2xplatoon.runs.folder import RunFolder
from v2xplatoon.runs.progress import StepProgress
from v2xplatoon.runs.spec import TrainSpec
from v2xplatoon.runs.train import TRAIN_JOB

__all__ = ["run_all", "steps_total", "collect_returns", "concat_csv", "one_torch_thread"]


def run_all(
    jobs: Sequence[Job],
    desc: str,
    backend: str,
    workers: int | None,
    quiet: bool,
    on_outcome: Callable[[JobOutcome], None] | None = None,
) -> list[JobOutcome]:
    """Run ``jobs`` (each as soon as the jobs it needs have finished, list order as the
    priority) under one step progress bar; ``on_outcome`` is called as each job finishes
    (or is found finished).

    Progress counts the FH-DDPG steps (of every backward pass) of the jobs that are
    training runs. Returns every job's outcome, in job order.
    """
    train = [j for j in jobs if j.fn == TRAIN_JOB]
    specs = [TrainSpec.from_dict(j.spec) for j in train]
    steps = [steps_total(s) for s in specs]
    with StepProgress(
        [j.out_dir for j in train], steps, sum(len(s.members) for s in specs), desc, quiet
    ):
        return run_jobs(jobs, backend=backend, workers=workers, on_outcome=on_outcome)


def steps_total(spec: TrainSpec) -> int:
    """Steps a run trains: ``K - 1`` per backward pass (two with ``start_states="rollout"``)."""
    return spec.fhddpg_config().passes * (spec.platoon_params().horizon - 1)


def collect_returns(run_dirs: list[Path]) -> dict[str, np.ndarray]:
    """SSDP -> ``(runs, episodes)`` from the runs' ``eval_returns.csv`` (runs ordered by seed)."""
    by: dict[str, dict[int, np.ndarray]] = {}
    for d in run_dirs:
        for (ssdp, seed), returns in RunFolder(d).read_eval_returns().items():
            by.setdefault(ssdp, {})[seed] = returns
    return {s: np.array([r for _, r in sorted(seeds.items())]) for s, seeds in by.items()}


def concat_csv(parts: Sequence[Path], out: Path) -> Path:
    """Concatenate the CSV files ``parts`` (header of the first non-empty one) into ``out``."""
    rows: list[dict[str, Any]] = []
    columns: list[str] = []
    for path in parts:
        part = read_rows(path)
        if part and not columns:
            columns = list(part[0])
        rows += part
    return write_csv(out, rows, columns)


@contextmanager
def one_torch_thread() -> Iterator[None]:
    """Within the block torch runs on one thread (restored after).

    The evaluations of the experiments act on a few hundred episodes at a time: their
    forward passes are too small to share, and on a loaded machine two threads waiting on
    each other made a step thirty times slower (docs/emergency-braking.md §4; 2000
    recorded episodes of ``analyze best-linear`` 86 s -> 7 s). Forward passes give the same
    numbers; a training inside the block may differ in the last bits of its sums.
    """
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)

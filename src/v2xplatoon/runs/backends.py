"""Execution backends: run independent jobs serially, in a process pool, or on Ray.

A :class:`Job` is a pure function (named ``"module:function"``) of a JSON-able
spec that writes everything into its own folder and returns a JSON-able
summary. Because a job's result depends only on its spec, every backend
yields identical result files. A finished job leaves ``job.json`` (its spec
and summary) in its folder; rerunning skips it, so an interrupted or partly
failed command redoes only what is missing. A failed job is reported with its
error (and ``error.txt`` in its folder) without losing the others' results.
The file names are those of :mod:`v2xplatoon.runs.folder`.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import traceback
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from v2xplatoon.io import atomic_write_text
from v2xplatoon.runs.folder import RunFolder

__all__ = [
    "Job",
    "JobOutcome",
    "BACKENDS",
    "run_jobs",
    "JobsFailed",
    "default_workers",
]


@dataclass(frozen=True)
class Job:
    """One unit of work: ``fn(spec, out_dir) -> summary``."""

    name: str
    """Unique label (shown in progress and errors)."""
    fn: str
    """``"package.module:function"``, importable in a fresh worker process."""
    spec: dict[str, Any]
    """JSON-able arguments; their hash identifies the job."""
    out_dir: str
    """Folder the job owns."""

    @property
    def key(self) -> str:
        """Content hash of ``fn`` and ``spec``."""
        blob = json.dumps({"fn": self.fn, "spec": self.spec}, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


@dataclass
class JobOutcome:
    """What became of a job."""

    job: Job
    status: str
    """``"done"`` (ran now), ``"cached"`` (finished earlier) or ``"failed"``."""
    summary: dict[str, Any] = field(default_factory=dict)
    error: str = ""


class JobsFailed(RuntimeError):
    """Raised by :func:`run_jobs` (``raise_on_failure=True``) after every job has had its turn."""

    def __init__(self, outcomes: Sequence[JobOutcome]) -> None:
        self.outcomes = list(outcomes)
        failed = [o for o in outcomes if o.status == "failed"]
        lines = [f"{o.job.name}: {o.error.strip().splitlines()[-1]}" for o in failed]
        super().__init__(
            f"{len(failed)} of {len(outcomes)} job(s) failed (rerun the command to retry only "
            "those):\n  " + "\n  ".join(lines)
        )


def cached_summary(job: Job) -> dict[str, Any] | None:
    """The summary of a job finished earlier with the same spec, else ``None``."""
    path = RunFolder(job.out_dir).job_marker
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if data.get("key") != job.key:
        raise ValueError(
            f"{job.out_dir}: holds a finished job with different settings (key "
            f"{data.get('key')} != {job.key}); use another --out folder or delete it"
        )
    summary = data.get("summary", {})
    return summary if isinstance(summary, dict) else {}


def execute(job: Job) -> dict[str, Any]:
    """Run ``job`` in this process and write its marker (the worker entry point)."""
    module, _, name = job.fn.partition(":")
    fn: Callable[[dict[str, Any], str], dict[str, Any]] = getattr(
        importlib.import_module(module), name
    )
    Path(job.out_dir).mkdir(parents=True, exist_ok=True)
    summary = fn(job.spec, job.out_dir)
    record = {"name": job.name, "fn": job.fn, "key": job.key, "spec": job.spec, "summary": summary}
    atomic_write_text(
        RunFolder(job.out_dir).job_marker, json.dumps(record, indent=2, sort_keys=True)
    )
    return summary


def _safe_execute(job: Job) -> tuple[str, dict[str, Any], str]:
    try:
        return "done", execute(job), ""
    except Exception:  # noqa: BLE001 - reported per job, never lost
        err = traceback.format_exc()
        atomic_write_text(RunFolder(job.out_dir).job_error, err)
        return "failed", {}, err


def _init_worker() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass


def default_workers() -> int:
    """Process-pool size: the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


Runner = Callable[[Sequence[Job], int, Callable[[JobOutcome], None]], list[JobOutcome]]


def _serial(
    jobs: Sequence[Job], workers: int, report: Callable[[JobOutcome], None]
) -> list[JobOutcome]:
    out = []
    for job in jobs:
        status, summary, err = _safe_execute(job)
        outcome = JobOutcome(job, status, summary, err)
        report(outcome)
        out.append(outcome)
    return out


def _process(
    jobs: Sequence[Job], workers: int, report: Callable[[JobOutcome], None]
) -> list[JobOutcome]:
    import multiprocessing as mp

    results: dict[int, JobOutcome] = {}
    ctx = mp.get_context("spawn")  # no fork: torch and thread pools do not survive it
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker) as ex:
        futures = {ex.submit(_safe_execute, job): i for i, job in enumerate(jobs)}
        for fut in as_completed(futures):
            i = futures[fut]
            try:
                status, summary, err = fut.result()
            except Exception:  # noqa: BLE001 - e.g. a worker killed by the OS
                status, summary, err = "failed", {}, traceback.format_exc()
            results[i] = JobOutcome(jobs[i], status, summary, err)
            report(results[i])
    return [results[i] for i in range(len(jobs))]


def _ray(
    jobs: Sequence[Job], workers: int, report: Callable[[JobOutcome], None]
) -> list[JobOutcome]:
    try:
        import ray
    except ImportError as exc:
        raise ValueError(
            "backend: 'ray' needs Ray; install it with `pip install v2xplatoon[ray]`"
        ) from exc
    if not ray.is_initialized():
        address = os.environ.get("RAY_ADDRESS")
        kwargs: dict[str, Any] = {} if address else {"num_cpus": workers}
        ray.init(address=address or None, include_dashboard=False, log_to_driver=False, **kwargs)
    remote = ray.remote(num_cpus=1)(_safe_execute)
    refs = {remote.remote(job): i for i, job in enumerate(jobs)}
    results: dict[int, JobOutcome] = {}
    pending = list(refs)
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        i = refs[ready[0]]
        try:
            status, summary, err = ray.get(ready[0])
        except Exception:  # noqa: BLE001
            status, summary, err = "failed", {}, traceback.format_exc()
        results[i] = JobOutcome(jobs[i], status, summary, err)
        report(results[i])
    return [results[i] for i in range(len(jobs))]


BACKENDS: dict[str, Runner] = {"serial": _serial, "process": _process, "ray": _ray}
"""Backend name -> runner."""


def run_jobs(
    jobs: Iterable[Job],
    backend: str = "process",
    workers: int | None = None,
    on_outcome: Callable[[JobOutcome], None] | None = None,
    raise_on_failure: bool = True,
) -> list[JobOutcome]:
    """Run every job not finished before; return outcomes in job order.

    Parameters
    ----------
    jobs : the jobs; names and folders must be unique.
    backend : ``"serial"``, ``"process"`` (default; one single-threaded worker per core)
        or ``"ray"`` (connects to ``RAY_ADDRESS`` when set, else starts a local Ray).
    workers : pool size (default: the machine's cores).
    on_outcome : called once per job as it finishes (progress bars).
    raise_on_failure : raise :class:`JobsFailed` after all jobs ran if any failed.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend: unknown backend {backend!r}; available: {sorted(BACKENDS)}")
    jobs = list(jobs)
    if len({j.out_dir for j in jobs}) != len(jobs):
        raise ValueError("jobs: two jobs share an output folder")
    report = on_outcome or (lambda _o: None)
    outcomes: dict[int, JobOutcome] = {}
    todo: list[tuple[int, Job]] = []
    for i, job in enumerate(jobs):
        cached = cached_summary(job)
        if cached is not None:
            outcomes[i] = JobOutcome(job, "cached", cached)
            report(outcomes[i])
        else:
            todo.append((i, job))
    if todo:
        n_workers = workers or default_workers()
        runner = (
            _serial
            if backend == "process" and (len(todo) == 1 or n_workers == 1)
            else BACKENDS[backend]
        )
        for (i, _), outcome in zip(
            todo, runner([j for _, j in todo], n_workers, report), strict=True
        ):
            outcomes[i] = outcome
    ordered = [outcomes[i] for i in range(len(jobs))]
    if raise_on_failure and any(o.status == "failed" for o in ordered):
        raise JobsFailed(ordered)
    return ordered

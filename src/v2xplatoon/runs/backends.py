"""Execution backends: run jobs serially, in a process pool, or on Ray.

A :class:`Job` is a pure function (named ``"module:function"``) of a JSON-able
spec that writes everything into its own folder and returns a JSON-able
summary. A job may name the jobs it needs (``after``, e.g. a vehicle trained
behind its trained predecessors): it starts as soon as they have finished, so
the pool never waits for a stage to drain (Ray gets the dependencies as object
references). Because a job's result depends only on its spec, every backend
yields identical result files. A finished job leaves ``job.json`` (its spec
and summary) in its folder; rerunning skips it, so an interrupted or partly
failed command redoes only what is missing. A failed job is reported with its
error (and ``error.txt`` in its folder) without losing the others' results.
The file names are those of :mod:`v2xplatoon.runs.folder`.

SIGINT and SIGTERM end a command cleanly (docs/experiments.md §8): while jobs
run, SIGTERM raises :class:`Interrupted` in the main process like SIGINT raises
``KeyboardInterrupt``; the backend then ends every worker it started (pool
processes terminated, Ray tasks cancelled and a local Ray shut down). Workers
ignore SIGINT, so a Ctrl-C in a terminal reaches them only through the parent.
A local Ray listens on the loopback address only.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import json
import os
import signal
import threading
import traceback
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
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
    "Interrupted",
    "INTERRUPTED_MESSAGE",
    "interruptible",
    "exit_status",
    "check_workers",
    "default_workers",
    "JobGraph",
    "execute",
]

INTERRUPTED_MESSAGE = "interrupted; rerun the same command to resume"
"""What a command prints (one line, stderr) when SIGINT or SIGTERM ends it."""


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
    after: tuple[str, ...] = ()
    """Names of the jobs (of the same :func:`run_jobs` call) that must finish first. If
    one fails, this job is not run and fails too. Not part of :attr:`key`."""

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


class Interrupted(KeyboardInterrupt):
    """SIGTERM arrived: raised in the main thread so that cleanup runs as for Ctrl-C.

    A ``KeyboardInterrupt`` (not an ``Exception``), so no ``except Exception`` of a
    job swallows it.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


_received: list[int] = []
"""The signals :func:`interruptible` caught, in order (Ray re-raises an interrupt as a
plain ``KeyboardInterrupt``, so the exception alone does not tell which came)."""


def _raise_interrupted(signum: int, _frame: Any) -> None:
    _received.append(signum)
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise Interrupted(signum)


@contextmanager
def interruptible() -> Iterator[None]:
    """Within the block, SIGTERM raises :class:`Interrupted` and SIGINT
    ``KeyboardInterrupt`` in the main thread, and :func:`exit_status` knows which came.

    Restores the previous handlers on exit; does nothing outside the main thread
    (Python runs signal handlers only there).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _received.clear()  # a signal before this point is already on its way up
    previous = {s: signal.signal(s, _raise_interrupted) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def exit_status(exc: KeyboardInterrupt) -> int:
    """Shell convention ``128 + signal``: 130 for SIGINT (Ctrl-C), 143 for SIGTERM."""
    signum = getattr(exc, "signum", None) or (_received[-1] if _received else signal.SIGINT)
    return 128 + signum


def check_workers(workers: int | None) -> None:
    """``ValueError`` unless ``workers`` is ``None`` (all cores) or at least 1."""
    if workers is not None and workers < 1:
        raise ValueError(f"--workers: must be at least 1, got {workers}")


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
            f"{data.get('key')} != {job.key}); use another results folder or delete it"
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
    folder = RunFolder(job.out_dir)
    atomic_write_text(folder.job_marker, json.dumps(record, indent=2, sort_keys=True))
    folder.job_error.unlink(missing_ok=True)  # an earlier attempt's error is stale now
    return summary


def _safe_execute(job: Job) -> tuple[str, dict[str, Any], str]:
    try:
        return "done", execute(job), ""
    except Exception:  # noqa: BLE001 - reported per job, never lost
        err = traceback.format_exc()
        with contextlib.suppress(ValueError):  # e.g. the disk is full: the error is reported
            atomic_write_text(RunFolder(job.out_dir).job_error, err)
        return "failed", {}, err


def _init_worker() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when workers end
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


class JobGraph:
    """Which of ``jobs`` may start: those whose ``after`` jobs have all finished.

    Jobs outside ``jobs`` (finished before) count as done. Ready jobs come in list
    order, so the caller's order is the priority. Every backend schedules with it
    (take :meth:`pop_ready`, run, :meth:`finish`); ``benchmarks/replay_schedule.py``
    replays the same schedule on measured run times.
    """

    def __init__(self, jobs: Sequence[Job]) -> None:
        index = {j.name: i for i, j in enumerate(jobs)}
        self.needs = [{index[n] for n in j.after if n in index} for j in jobs]
        self.waiting = list(range(len(jobs)))
        self.failed: set[int] = set()
        self.names = [j.name for j in jobs]

    def pop_ready(self) -> int | None:
        """The first waiting job whose predecessors are all done, removed; else ``None``."""
        for i in self.waiting:
            if not self.needs[i]:
                self.waiting.remove(i)
                return i
        return None

    def pop_blocked(self) -> tuple[int, str] | None:
        """A waiting job with a failed predecessor (removed) and that predecessor's name."""
        for i in self.waiting:
            bad = sorted(self.needs[i] & self.failed)
            if bad:
                self.waiting.remove(i)
                return i, self.names[bad[0]]
        return None

    def finish(self, i: int, ok: bool) -> None:
        """Record job ``i``'s end; its dependants may become ready."""
        if not ok:
            self.failed.add(i)
            return
        for needs in self.needs:
            needs.discard(i)


def _not_run(job: Job, predecessor: str) -> JobOutcome:
    return JobOutcome(job, "failed", {}, f"not run: {predecessor} failed\n")


def _serial(
    jobs: Sequence[Job], workers: int, report: Callable[[JobOutcome], None]
) -> list[JobOutcome]:
    return _scheduled(jobs, 1, report, None)


def _process(
    jobs: Sequence[Job], workers: int, report: Callable[[JobOutcome], None]
) -> list[JobOutcome]:
    import multiprocessing as mp

    ctx = mp.get_context("spawn")  # no fork: torch and thread pools do not survive it
    others = {p.pid for p in mp.active_children()}
    ex = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker)
    try:
        outcomes = _scheduled(jobs, workers, report, ex)
    except BaseException:  # Ctrl-C, SIGTERM or a bug: end the workers, do not wait for them
        ex.shutdown(wait=False, cancel_futures=True)
        _terminate([p for p in mp.active_children() if p.pid not in others])
        raise
    ex.shutdown(wait=True)
    return outcomes


def _terminate(processes: Sequence[Any], grace: float = 5.0) -> None:
    """SIGTERM each of ``processes`` (``multiprocessing`` children), SIGKILL what outlives
    ``grace`` seconds. A job killed mid-step leaves its folder resumable: every file
    is written atomically (:mod:`v2xplatoon.io`)."""
    for proc in processes:
        proc.terminate()
    for proc in processes:
        proc.join(grace)
        if proc.is_alive():
            proc.kill()
            proc.join()


def _scheduled(
    jobs: Sequence[Job],
    workers: int,
    report: Callable[[JobOutcome], None],
    pool: ProcessPoolExecutor | None,
) -> list[JobOutcome]:
    """Keep up to ``workers`` ready jobs running (in ``pool``, or here one at a time)."""
    graph = JobGraph(jobs)
    results: dict[int, JobOutcome] = {}
    running: dict[Future[tuple[str, dict[str, Any], str]], int] = {}

    def record(i: int, outcome: JobOutcome) -> None:
        results[i] = outcome
        graph.finish(i, outcome.status != "failed")
        report(outcome)

    while len(results) < len(jobs):
        while (blocked := graph.pop_blocked()) is not None:
            record(blocked[0], _not_run(jobs[blocked[0]], blocked[1]))
        while len(running) < workers and (i := graph.pop_ready()) is not None:
            if pool is None:
                record(i, JobOutcome(jobs[i], *_safe_execute(jobs[i])))
            else:
                running[pool.submit(_safe_execute, jobs[i])] = i
        if not running:
            continue
        done, _ = wait(running, return_when=FIRST_COMPLETED)
        for fut in done:
            i = running.pop(fut)
            try:
                status, summary, err = fut.result()
            except Exception:  # noqa: BLE001 - e.g. a worker killed by the OS
                status, summary, err = "failed", {}, traceback.format_exc()
            record(i, JobOutcome(jobs[i], status, summary, err))
    return [results[i] for i in range(len(jobs))]


def _execute_after(job: Job, *before: tuple[str, dict[str, Any], str]) -> tuple[str, dict, str]:
    """Ray task: run ``job`` unless one of its predecessors' results ``before`` failed."""
    for (status, _, _), name in zip(before, job.after, strict=True):
        if status == "failed":
            return "failed", {}, f"not run: {name} failed\n"
    return _safe_execute(job)


def _ray(
    jobs: Sequence[Job], workers: int, report: Callable[[JobOutcome], None]
) -> list[JobOutcome]:
    try:
        import ray
    except ImportError as exc:
        raise ValueError(
            "backend: 'ray' needs Ray; install it with `pip install v2xplatoon[ray]`"
        ) from exc
    started = not ray.is_initialized()
    if started:
        _ray_init(ray, workers)
    try:
        return _ray_run(ray, jobs, report)
    except BaseException:
        if started:
            ray.shutdown()  # stops the local Ray's processes, or leaves a cluster's job
        raise


def _ray_init(ray: Any, workers: int) -> None:
    """Connect to ``RAY_ADDRESS``, else start a local Ray of ``workers`` CPUs whose GCS,
    raylet, object manager and workers listen on 127.0.0.1 only (docs/experiments.md §8)."""
    address = os.environ.get("RAY_ADDRESS")
    kwargs: dict[str, Any] = {}
    if not address:
        from ray._private import ray_constants

        # ray.init replaces a 127.0.0.1 node address by the machine's own unless Ray's
        # multi-node switch is off (as on macOS and Windows, where Ray keeps a single
        # node on the loopback address; env RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 when
        # set before `import ray`). tests/test_ray_bind.py checks every listening socket.
        ray_constants.ENABLE_RAY_CLUSTER = False
        kwargs = {"num_cpus": workers, "_node_ip_address": "127.0.0.1"}
    handler = signal.getsignal(signal.SIGTERM)
    ray.init(address=address or None, include_dashboard=False, log_to_driver=False, **kwargs)
    if threading.current_thread() is threading.main_thread() and handler is not None:
        signal.signal(signal.SIGTERM, handler)  # ray.init installs its own: keep ours


def _ray_run(
    ray: Any, jobs: Sequence[Job], report: Callable[[JobOutcome], None]
) -> list[JobOutcome]:
    """Submit ``jobs`` as Ray tasks (dependencies as object references); collect them."""
    remote = ray.remote(num_cpus=1)(_execute_after)
    by_name: dict[str, Any] = {}
    refs: dict[Any, int] = {}
    for i in _topological(jobs):  # Ray starts a task once the results it is given exist
        job = jobs[i]
        inside = tuple(n for n in job.after if n in by_name)
        ref = remote.remote(replace(job, after=inside), *(by_name[n] for n in inside))
        by_name[job.name] = ref
        refs[ref] = i
    results: dict[int, JobOutcome] = {}
    pending = list(refs)
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            i = refs[ready[0]]
            try:
                status, summary, err = ray.get(ready[0])
            except Exception:  # noqa: BLE001
                status, summary, err = "failed", {}, traceback.format_exc()
            results[i] = JobOutcome(jobs[i], status, summary, err)
            report(results[i])
    except BaseException:  # interrupted: end the tasks still running on the cluster
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    return [results[i] for i in range(len(jobs))]


def _topological(jobs: Sequence[Job]) -> list[int]:
    """Job indices, every job after the jobs it needs (list order otherwise)."""
    graph, order = JobGraph(jobs), []
    while (i := graph.pop_ready()) is not None:
        order.append(i)
        graph.finish(i, True)
    return order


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
    jobs : the jobs; names and folders must be unique. A job's ``after`` names jobs of
        this list (finished before or not); the list order is the priority among jobs
        that are ready at the same time (put the long ones first).
    backend : ``"serial"``, ``"process"`` (default; one single-threaded worker per core,
        a list of one job in this process with every thread) or ``"ray"`` (connects to
        ``RAY_ADDRESS`` when set, else starts a local Ray on 127.0.0.1).
    workers : pool size, at least 1 (default: the machine's cores).
    on_outcome : called once per job as it finishes (progress bars).
    raise_on_failure : raise :class:`JobsFailed` after all jobs ran if any failed.

    SIGTERM raises :class:`Interrupted` while the jobs run; it and ``KeyboardInterrupt``
    end every worker this call started before they propagate.
    """
    check_workers(workers)
    if backend not in BACKENDS:
        raise ValueError(f"backend: unknown backend {backend!r}; available: {sorted(BACKENDS)}")
    jobs = list(jobs)
    if len({j.out_dir for j in jobs}) != len(jobs):
        raise ValueError("jobs: two jobs share an output folder")
    _check_graph(jobs)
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
        # A command of one job runs it here with every thread. Decided on all the jobs,
        # not those left: torch's sums depend on the thread count, so the rerun of an
        # interrupted command must run its last job on a one-thread worker as before.
        runner = (
            _serial
            if backend == "process" and (len(jobs) == 1 or n_workers == 1)
            else BACKENDS[backend]
        )
        with interruptible():
            done = runner([j for _, j in todo], n_workers, report)
        for (i, _), outcome in zip(todo, done, strict=True):
            outcomes[i] = outcome
    ordered = [outcomes[i] for i in range(len(jobs))]
    if raise_on_failure and any(o.status == "failed" for o in ordered):
        raise JobsFailed(ordered)
    return ordered


def _check_graph(jobs: Sequence[Job]) -> None:
    """``ValueError`` for duplicate names, unknown ``after`` names or a cycle."""
    names = [j.name for j in jobs]
    if len(set(names)) != len(names):
        raise ValueError("jobs: two jobs share a name")
    for job in jobs:
        unknown = sorted(set(job.after) - set(names))
        if unknown:
            raise ValueError(f"jobs: {job.name!r} runs after unknown job(s) {unknown}")
    if len(_topological(jobs)) != len(jobs):
        raise ValueError("jobs: the 'after' relations form a cycle")

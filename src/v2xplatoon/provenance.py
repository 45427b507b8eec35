"""``provenance.json``: what produced a results folder, on which machine, in how long.

Every ``v2xplatoon train`` and ``v2xplatoon reproduce`` records, beside its results
(the ``--out`` folder), one *session* per invocation: the git commit of the checkout
and whether its tree was dirty, the versions of the packages that compute the
results, the CPU model, cores and torch threads, the backend and its workers, the
command line, start and end (UTC) and the wall and CPU seconds of the process and of
its children (the process pool's workers, counted once they have exited; Ray's
workers are not children and are not counted). A rerun that resumes the folder
appends its session, so a run that took three sessions records each one and the
totals. The file is rewritten atomically when a session ends, also when it ends by an
error or an interrupt (``status``). Timings belong here, not in the result files:
those stay byte-identical between reruns, and ``v2xplatoon publish`` leaves this
file out (:mod:`v2xplatoon.experiments.publish`).
"""

from __future__ import annotations

import contextlib
import datetime as dt
import importlib.metadata
import os
import platform
import resource
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from v2xplatoon.io import atomic_write_json, read_json

__all__ = [
    "PROVENANCE",
    "PACKAGES",
    "recording",
    "machine",
    "checkout",
    "cpu_seconds",
    "versions",
]

PROVENANCE = "provenance.json"
"""File name, at the top of the ``--out`` folder."""
PACKAGES = ("v2xplatoon", "torch", "numpy", "scipy", "gymnasium")
"""Distributions whose versions are recorded (plus Python's)."""


def _utc_now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


def checkout(where: str | Path | None = None) -> dict[str, Any]:
    """``{"commit": sha or None, "dirty": bool or None}`` of the git checkout holding this
    package (``None`` for both outside a git checkout or without git)."""
    root = Path(where) if where is not None else Path(__file__).resolve().parent

    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(
                ["git", *args], cwd=root, capture_output=True, text=True, timeout=10, check=True
            )
        except (OSError, subprocess.SubprocessError):
            return None
        return out.stdout

    commit = git("rev-parse", "HEAD")
    if commit is None:
        return {"commit": None, "dirty": None}
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit.strip(), "dirty": None if status is None else bool(status.strip())}


def versions(packages: Sequence[str] = PACKAGES) -> dict[str, str | None]:
    """Python's version and each of ``packages``' installed version (``None``: not installed)."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in packages:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def _cpu_model() -> str:
    """``model name`` of /proc/cpuinfo (Linux), else :func:`platform.processor`."""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, sep, value = line.partition(":")
            if sep and key.strip() == "model name":
                return value.strip()
    return platform.processor() or platform.machine()


def machine() -> dict[str, Any]:
    """The CPU model, logical cores and torch threads of this process, and the platform."""
    import torch

    return {
        "cpu_model": _cpu_model(),
        "logical_cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "platform": platform.platform(),
    }


def cpu_seconds() -> dict[str, float]:
    """CPU seconds (user + system) so far of this process and of its exited children."""
    t = os.times()
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return {"process": t.user + t.system, "children": children.ru_utime + children.ru_stime}


def _previous_sessions(path: Path) -> list[dict[str, Any]]:
    """The sessions an earlier ``provenance.json`` holds (none if absent or unreadable)."""
    if not path.exists():
        return []
    try:
        data = read_json(path)
    except ValueError:
        return []  # a corrupt record must not stop a run; the new one replaces it
    sessions = data.get("sessions") if isinstance(data, Mapping) else None
    return [s for s in sessions if isinstance(s, dict)] if isinstance(sessions, list) else []


def _totals(sessions: list[dict[str, Any]]) -> dict[str, float]:
    def total(key: str) -> float:
        return round(sum(float(s.get(key) or 0.0) for s in sessions), 3)

    return {
        "sessions": len(sessions),
        "wall_seconds": total("wall_seconds"),
        "cpu_seconds": total("cpu_seconds"),
    }


@contextlib.contextmanager
def recording(
    out_dir: str | Path, backend: str | None = None, workers: int | None = None
) -> Iterator[dict[str, Any]]:
    """Record one session of the command writing into ``out_dir`` (``with`` block).

    ``workers``: the pool size asked for (``None`` with the process backend records the
    default, one per usable core). Yields the session's dict (a caller may add entries).
    On exit - normal, error or
    interrupt - appends it to ``out_dir/provenance.json`` with the earlier sessions
    and the totals, written atomically.
    """
    if workers is None and backend == "process":
        from v2xplatoon.runs.backends import default_workers

        workers = default_workers()  # the pool's size when none is asked for
    session: dict[str, Any] = {
        "command": list(sys.argv),
        "start": _utc_now(),
        "backend": backend,
        "workers": workers,
        **checkout(),
        "versions": versions(),
    }
    wall0, cpu0 = time.perf_counter(), cpu_seconds()
    status = "interrupted"
    try:
        yield session
        status = "finished"
    except Exception as exc:
        status = f"failed: {type(exc).__name__}"
        raise
    finally:
        cpu1 = cpu_seconds()
        cpu = {k: round(cpu1[k] - cpu0[k], 3) for k in cpu1}
        session.update(
            end=_utc_now(),
            status=status,
            wall_seconds=round(time.perf_counter() - wall0, 3),
            cpu_seconds=round(cpu["process"] + cpu["children"], 3),
            cpu_seconds_process=cpu["process"],
            cpu_seconds_children=cpu["children"],
            machine=machine(),
        )
        path = Path(out_dir) / PROVENANCE
        sessions = [*_previous_sessions(path), session]
        with contextlib.suppress(OSError):  # e.g. the folder was never created
            if path.parent.is_dir():
                atomic_write_json(path, {"sessions": sessions, "total": _totals(sessions)})

"""SIGTERM and SIGINT end a command and every worker it started; the rerun resumes to the
same bytes as an uninterrupted run. Real signals sent to real `v2xplatoon` processes."""

import importlib.util
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from test_experiments import TINY_TOML
from v2xplatoon.runs.backends import (
    INTERRUPTED_MESSAGE,
    Interrupted,
    exit_status,
    interruptible,
)

RUN_RESULTS = ("eval_returns.csv", "eval.json", "convergence.csv", "progress.json", "job.json")
"""A run folder's result files (metrics.csv holds wall times)."""


@pytest.mark.parametrize(("sig", "status"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_interruptible_turns_a_signal_into_an_exception_and_its_exit_status(sig, status):
    before = signal.getsignal(sig)
    with pytest.raises(KeyboardInterrupt) as info, interruptible():
        os.kill(os.getpid(), sig)
        time.sleep(5)  # the handler raises at the next bytecode
    assert isinstance(info.value, Interrupted) == (sig == signal.SIGTERM)
    assert exit_status(info.value) == status
    assert exit_status(KeyboardInterrupt()) == status  # as Ray re-raises it
    assert signal.getsignal(sig) is before


def _stat(pid: int) -> tuple[str, int, int] | None:
    """``(state, parent pid, start time)`` of ``pid`` from /proc, ``None`` when gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rfind(")") + 2 :].split()
    return fields[0], int(fields[1]), int(fields[19])


def _descendants(root: int) -> dict[int, int]:
    """Every process below ``root`` now: pid -> start time."""
    stats = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and (st := _stat(int(entry.name))) is not None:
            stats[int(entry.name)] = st
    found, frontier = {}, [root]
    while frontier:
        parent = frontier.pop()
        for pid, (_, ppid, start) in stats.items():
            if ppid == parent and pid not in found:
                found[pid] = start
                frontier.append(pid)
    return found


def _alive(processes: dict[int, int]) -> list[int]:
    """Those of ``processes`` (pid -> start time) still running (zombies count as ended)."""
    out = []
    for pid, start in processes.items():
        st = _stat(pid)
        if st is not None and st[2] == start and st[0] != "Z":
            out.append(pid)
    return out


def _command(args: list[str]) -> list[str]:
    return [sys.executable, "-m", "v2xplatoon.cli", *args]


def _run_fresh(args: list[str]) -> None:
    """``v2xplatoon ARGS`` in a fresh process, as the interrupted runs are: torch's thread
    count in this test process depends on the tests that ran before (and so do its sums)."""
    done = subprocess.run(_command(args), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def _results(out: Path, run: bool) -> dict[str, bytes]:
    """The result files there are of a results folder (``run=False``) or of a run folder."""
    if run:
        paths = [out / name for name in RUN_RESULTS]
    else:
        # the results, not the folder's lock, marker or timings (provenance.json)
        skip = {".lock", ".folder.json", "provenance.json"}
        paths = [p for p in sorted(out.iterdir()) if p.is_file() and p.name not in skip]
        paths += [p for name in RUN_RESULTS for p in sorted(out.glob(f"runs/*/{name}"))]
    return {str(p.relative_to(out)): p.read_bytes() for p in paths if p.exists()}


def _interrupt(args: list[str], out: Path, sig: int, group: bool, timeout: float = 600):
    """Start ``v2xplatoon ARGS``, send ``sig`` once a first checkpoint exists (to the
    process, or to its whole group as a terminal's Ctrl-C does) and return
    ``(exit status, stderr, seconds to exit, descendants seen, those still alive)``."""
    proc = subprocess.Popen(
        _command(args), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True
    )
    seen: dict[int, int] = {}
    deadline = time.monotonic() + timeout
    while not next(out.rglob("checkpoints/step_*.pt"), None):
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.monotonic() < deadline, "no checkpoint in time"
        seen.update(_descendants(proc.pid))
        time.sleep(0.1)
    seen.update(_descendants(proc.pid))
    if group:
        os.killpg(proc.pid, sig)
    else:
        proc.send_signal(sig)
    sent = time.monotonic()
    _, err = proc.communicate(timeout=120)
    took = time.monotonic() - sent
    left = _alive(seen)
    for _ in range(20):  # a grace of 2 s for processes the OS is still tearing down
        if not left:
            break
        time.sleep(0.1)
        left = _alive(seen)
    return proc.returncode, err.decode(), took, seen, left


def _check_interrupted_then_resumed(args, out, reference, run, sig, group, workers_min=0):
    status, err, took, seen, left = _interrupt(args, out, sig, group)
    assert status == 128 + sig, err
    assert err.strip().splitlines()[-1] == INTERRUPTED_MESSAGE
    assert "Traceback" not in err, err
    assert took < 30, f"took {took:.1f} s to exit"
    assert len(seen) >= workers_min, seen
    assert not left, f"still alive after the command ended: {left} of {sorted(seen)}"
    assert _results(out, run) != reference  # stopped before the end
    done = subprocess.run(_command(args), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert _results(out, run) == reference


@pytest.fixture(scope="module")
def train_reference(tmp_path_factory):
    root = tmp_path_factory.mktemp("train")
    (root / "tiny.toml").write_text(TINY_TOML)
    argv = ["train", "--config", str(root / "tiny.toml"), "--out", str(root / "full")]
    _run_fresh([*argv, "--backend", "serial", "--quiet"])
    return root / "tiny.toml", _results(root / "full", run=True)


def test_sigterm_ends_serial_train_and_the_rerun_resumes_to_the_same_bytes(
    tmp_path, train_reference
):
    config, reference = train_reference
    args = ["train", "--config", str(config), "--out", str(tmp_path / "run"), "--quiet"]
    _check_interrupted_then_resumed(
        [*args, "--backend", "serial"], tmp_path / "run", reference, True, signal.SIGTERM, False
    )


@pytest.mark.slow
def test_ctrl_c_ends_train_with_status_130(tmp_path, train_reference):
    config, reference = train_reference
    args = ["train", "--config", str(config), "--out", str(tmp_path / "run"), "--quiet"]
    _check_interrupted_then_resumed(args, tmp_path / "run", reference, True, signal.SIGINT, True)


def _smoke(out: Path, backend: str) -> list[str]:
    return [
        *("reproduce", "two-vehicle", "--preset", "smoke", "--out", str(out), "--quiet"),
        *("--backend", backend, "--workers", "2"),
    ]


@pytest.fixture(scope="module")
def smoke_reference(tmp_path_factory):
    """An uninterrupted run on one-thread workers, as the pool's and Ray's (torch's sums
    depend on the thread count, so the serial backend's bytes may differ)."""
    out = tmp_path_factory.mktemp("smoke")
    _run_fresh(_smoke(out, "process"))
    return _results(out, run=False)


@pytest.mark.parametrize(
    ("sig", "group"),
    [(signal.SIGTERM, False), pytest.param(signal.SIGINT, True, marks=pytest.mark.slow)],
    ids=["SIGTERM", "Ctrl-C"],
)
def test_signal_ends_the_process_pool_and_the_rerun_resumes(tmp_path, smoke_reference, sig, group):
    out = tmp_path / "out"
    _check_interrupted_then_resumed(
        _smoke(out, "process"), out, smoke_reference, False, sig, group, workers_min=2
    )


@pytest.mark.slow  # a rerun once died of a Ray-internal check on a loaded machine (CI keeps it out)
@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray not installed")
def test_sigterm_ends_the_local_ray_and_the_rerun_resumes(tmp_path, smoke_reference, monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    out = tmp_path / "out"
    _check_interrupted_then_resumed(
        _smoke(out, "ray"), out, smoke_reference, False, signal.SIGTERM, False, workers_min=3
    )

"""Backends: identical result files, failures kept apart, reruns redo only what is missing."""

import importlib.util
import os
from pathlib import Path

import pytest

from v2xplatoon.runs.backends import Job, JobsFailed, run_jobs


def _jobs(root: Path, fail: bool = False) -> list[Job]:
    specs = [{"ssdp": s, "episodes": 20, "seed": 1} for s in ("P1", "P2", "P3")]
    if fail:
        specs.append({"ssdp": "P3", "episodes": 5, "fail": "on purpose"})
    return [
        Job(f"job{i}", "v2xplatoon.runs.jobs:evaluate_reference", s, str(root / f"job{i}"))
        for i, s in enumerate(specs)
    ]


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*.csv"))}


def test_serial_and_process_give_identical_files(tmp_path):
    a = run_jobs(_jobs(tmp_path / "serial"), backend="serial")
    b = run_jobs(_jobs(tmp_path / "process"), backend="process", workers=2)
    assert [o.status for o in a] == ["done"] * 3 == [o.status for o in b]
    fa, fb = _files(tmp_path / "serial"), _files(tmp_path / "process")
    assert fa == fb and len(fa) == 3


def test_failed_job_is_reported_and_others_kept_then_rerun_skips_done(tmp_path):
    with pytest.raises(JobsFailed, match="job3: ValueError: job asked to fail") as info:
        run_jobs(_jobs(tmp_path, fail=True), backend="serial")
    statuses = [o.status for o in info.value.outcomes]
    assert statuses == ["done", "done", "done", "failed"]
    assert (tmp_path / "job3" / "error.txt").exists()
    again = run_jobs(_jobs(tmp_path), backend="serial")
    assert [o.status for o in again] == ["cached"] * 3


def test_changed_spec_in_same_folder_is_an_error(tmp_path):
    run_jobs(_jobs(tmp_path)[:1], backend="serial")
    changed = Job(
        "job0", "v2xplatoon.runs.jobs:evaluate_reference", {"ssdp": "P2"}, str(tmp_path / "job0")
    )
    with pytest.raises(ValueError, match="different settings"):
        run_jobs([changed], backend="serial")


def test_unknown_backend():
    with pytest.raises(ValueError, match="unknown backend"):
        run_jobs([], backend="slurm")


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray not installed")
def test_ray_matches_serial(tmp_path):
    run_jobs(_jobs(tmp_path / "serial"), backend="serial")
    run_jobs(_jobs(tmp_path / "ray"), backend="ray", workers=2)
    assert _files(tmp_path / "serial") == _files(tmp_path / "ray")


def _after(job: Job, *names: str) -> Job:
    return Job(job.name, job.fn, job.spec, job.out_dir, names)


@pytest.mark.parametrize("backend", ["serial", "process"])
def test_a_job_starts_only_after_the_jobs_it_names(tmp_path, backend):
    jobs = _jobs(tmp_path / "deps")
    jobs = [_after(jobs[0], "job2"), jobs[1], _after(jobs[2], "job1")]
    order: list[str] = []
    out = run_jobs(jobs, backend=backend, workers=2, on_outcome=lambda o: order.append(o.job.name))
    assert [o.status for o in out] == ["done"] * 3 and [o.job for o in out] == jobs
    assert order.index("job1") < order.index("job2") < order.index("job0")
    marker = {j.name: (tmp_path / "deps" / j.name / "job.json").stat().st_mtime_ns for j in jobs}
    assert marker["job1"] <= marker["job2"] <= marker["job0"]
    run_jobs(_jobs(tmp_path / "free"), backend="serial")
    assert _files(tmp_path / "deps") == _files(tmp_path / "free")


@pytest.mark.parametrize("backend", ["serial", "process"])
def test_a_failed_job_stops_its_dependants_only(tmp_path, backend):
    jobs = _jobs(tmp_path, fail=True)
    jobs = [
        _after(jobs[0], "job3"),
        jobs[1],
        jobs[2],
        jobs[3],
        _after(Job("job4", jobs[1].fn, jobs[1].spec, str(tmp_path / "job4")), "job0"),
    ]
    with pytest.raises(JobsFailed, match="job0: not run: job3 failed") as info:
        run_jobs(jobs, backend=backend, workers=2)
    statuses = {
        o.job.name: (o.status, o.error.splitlines()[-1] if o.error else "")
        for o in info.value.outcomes
    }
    assert statuses["job1"] == statuses["job2"] == ("done", "")
    assert statuses["job3"][0] == "failed" and "asked to fail" in statuses["job3"][1]
    assert statuses["job0"] == ("failed", "not run: job3 failed")
    assert statuses["job4"] == ("failed", "not run: job0 failed")
    assert not (tmp_path / "job0").exists() and not (tmp_path / "job4").exists()


def test_a_predecessor_finished_before_counts_as_done(tmp_path):
    jobs = _jobs(tmp_path)
    run_jobs(jobs[1:2], backend="serial")
    out = run_jobs([_after(jobs[0], "job1"), jobs[1]], backend="process", workers=2)
    assert [o.status for o in out] == ["done", "cached"]


def test_unknown_predecessors_and_cycles_are_errors(tmp_path):
    jobs = _jobs(tmp_path)
    with pytest.raises(ValueError, match="runs after unknown job"):
        run_jobs([_after(jobs[0], "nope")], backend="serial")
    with pytest.raises(ValueError, match="cycle"):
        run_jobs([_after(jobs[0], "job1"), _after(jobs[1], "job0")], backend="serial")
    with pytest.raises(ValueError, match="share a name"):
        run_jobs([jobs[0], Job("job0", jobs[1].fn, jobs[1].spec, str(tmp_path / "x"))])
    assert not any(tmp_path.iterdir())


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray not installed")
def test_ray_honours_after(tmp_path):
    jobs = _jobs(tmp_path / "ray", fail=True)
    jobs = [
        _after(jobs[0], "job2"),
        jobs[1],
        jobs[2],
        jobs[3],
        _after(Job("job4", jobs[1].fn, jobs[1].spec, str(tmp_path / "ray" / "job4")), "job3"),
    ]
    with pytest.raises(JobsFailed) as info:
        run_jobs(jobs, backend="ray", workers=2)
    statuses = [o.status for o in info.value.outcomes]
    assert statuses == ["done", "done", "done", "failed", "failed"]
    assert info.value.outcomes[4].error.strip() == "not run: job3 failed"
    marker = {n: (tmp_path / "ray" / n / "job.json").stat().st_mtime_ns for n in ("job0", "job2")}
    assert marker["job2"] <= marker["job0"]


def test_workers_must_be_at_least_one(tmp_path, capsys):
    with pytest.raises(ValueError, match="--workers: must be at least 1, got 0"):
        run_jobs(_jobs(tmp_path), backend="process", workers=0)
    assert not any(tmp_path.iterdir())
    from v2xplatoon.cli import main

    for command in (["train", "--config", "x.toml"], ["reproduce", "two-vehicle"]):
        argv = [*command, "--out", str(tmp_path / "o"), "--workers", "-1"]
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err == f"v2xplatoon {command[0]}: error: --workers: must be at least 1, got -1\n"
    assert not (tmp_path / "o").exists()


def pid_job(spec, out_dir):
    """A job reporting the process it ran in."""
    return {"pid": os.getpid()}


def test_the_rerun_of_an_interrupted_command_runs_its_last_job_on_a_worker(tmp_path):
    """Torch's sums depend on the thread count: the job left runs as it would have."""
    jobs = [
        Job(f"j{i}", "test_backends:pid_job", {"i": i}, str(tmp_path / f"j{i}")) for i in (0, 1)
    ]
    run_jobs(jobs[:1], backend="serial")  # the command stopped after its first job
    out = run_jobs(jobs, backend="process", workers=2)
    assert out[0].status == "cached" and out[1].status == "done"
    assert out[1].summary["pid"] != os.getpid()
    (alone,) = run_jobs([Job("one", jobs[0].fn, {}, str(tmp_path / "one"))], workers=2)
    assert alone.summary["pid"] == os.getpid()  # a command of one job: here, every thread

"""Backends: identical result files, failures kept apart, reruns redo only what is missing."""

import importlib.util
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


def test_chain_job_runs_its_jobs_in_order_and_stops_at_a_failure(tmp_path):
    from v2xplatoon.runs.jobs import chain_job, chained_jobs

    inner = _jobs(tmp_path / "a")
    chain = chain_job("chain", inner, str(tmp_path / "chain"))
    assert chained_jobs(chain) == inner and chained_jobs(inner[0]) == [inner[0]]
    (out,) = run_jobs([chain], backend="process", workers=2)
    assert out.status == "done" and list(out.summary) == ["job0", "job1", "job2"]
    direct = run_jobs(_jobs(tmp_path / "b"), backend="serial")
    assert [o.status for o in direct] == ["done"] * 3
    strip = {str(p.relative_to(tmp_path / "a")) for p in (tmp_path / "a").rglob("*.csv")}
    assert _files(tmp_path / "a") == {k: v for k, v in _files(tmp_path / "b").items() if k in strip}
    # inner jobs finished before are skipped; a failing link stops the chain before the next
    bad = _jobs(tmp_path / "c", fail=True)
    bad = [bad[0], bad[3], bad[1]]
    with pytest.raises(JobsFailed, match="job asked to fail"):
        run_jobs([chain_job("bad", bad, str(tmp_path / "badchain"))], backend="serial")
    assert (tmp_path / "c" / "job0" / "job.json").exists()
    assert not (tmp_path / "c" / "job1").exists()

"""benchmarks/replay_schedule.py replays list scheduling with dependencies."""

import importlib.util
from pathlib import Path

from v2xplatoon.runs.backends import Job

spec = importlib.util.spec_from_file_location(
    "replay_schedule", Path(__file__).parents[1] / "benchmarks" / "replay_schedule.py"
)
assert spec is not None and spec.loader is not None
replay = importlib.util.module_from_spec(spec)
spec.loader.exec_module(replay)


def _job(name: str, *after: str) -> Job:
    return Job(name, "m:f", {}, name, after)


def test_makespan_waits_for_predecessors_and_follows_the_list_order():
    seconds = {"a": 3.0, "b": 10.0, "c": 4.0, "d": 5.0}
    jobs = [_job("a"), _job("b"), _job("c", "a"), _job("d", "a")]
    # a | b on two workers; c starts at 3 (list order before d), d when a worker frees at 7
    assert replay.makespan(jobs, seconds, 2) == 12.0
    assert replay.makespan([jobs[0], jobs[1], jobs[3], jobs[2]], seconds, 2) == 12.0
    assert replay.makespan(jobs, seconds, 1) == 22.0
    assert replay.makespan([_job("a"), _job("d", "a")], seconds, 2) == 8.0  # d waits for a

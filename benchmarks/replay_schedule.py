"""Replay the platoon reproduction's schedule on measured run times.

Reads every run's training seconds (the ``seconds`` column of ``metrics.csv``, summed over
its steps) from a finished ``reproduce platoon`` folder and replays the process pool's list
scheduling (a run starts when its ``after`` runs are done and a worker is free; among ready
runs the list order decides) for the reproduction's order and for the order before it, beside
the lower bound ``sum / workers``. Evaluation and table writing are not included.

Usage::

    python benchmarks/replay_schedule.py results/platoon [--workers 2]
"""

from __future__ import annotations

import argparse
import heapq
from pathlib import Path

from v2xplatoon.experiments.platoon import plan
from v2xplatoon.experiments.presets import preset
from v2xplatoon.io import read_rows
from v2xplatoon.runs.backends import Job, JobGraph


def run_seconds(folder: Path) -> float:
    """Training seconds of the run in ``folder`` (one value per step and pass; one-pass runs
    have no ``pass`` column)."""
    rows = read_rows(folder / "metrics.csv")
    steps = {(r["k"], r.get("pass", "1")): float(r["seconds"]) for r in rows}
    return sum(steps.values())


def makespan(jobs: list[Job], seconds: dict[str, float], workers: int) -> float:
    """When the last job ends under the pool's list scheduling of ``jobs`` (the backends'
    own ready-job graph) on ``workers`` workers."""
    graph = JobGraph(jobs)
    running: list[tuple[float, int]] = []
    now = 0.0
    while True:
        while len(running) < workers and (i := graph.pop_ready()) is not None:
            heapq.heappush(running, (now + seconds[jobs[i].name], i))
        if not running:
            return now
        now, i = heapq.heappop(running)
        graph.finish(i, True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path, help="a finished reproduce platoon folder")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    jobs = plan(args.results, preset("platoon", "quick")["spec"]).jobs()
    seconds = {j.name: run_seconds(Path(j.out_dir)) for j in jobs}
    by = {j.name: j for j in jobs}
    before = ["vehicle1_P4", "vehicle4_linear", "vehicle2_P4", "vehicle3_P4", "vehicle4_P4"]
    before += ["vehicle4_PF2-PLF-TPF", "vehicle5_P4", "vehicle4_TPLF-P5", "vehicle4_P6"]
    bound = sum(seconds.values()) / args.workers
    print("| order | makespan [s] | / lower bound |")
    print("|---|---:|---:|")
    for label, order in (
        ("now", jobs),
        ("PF2-PLF-TPF right after vehicle 4", [by[n] for n in before]),
    ):
        span = makespan(order, seconds, args.workers)
        print(f"| {label} | {span:.0f} | {span / bound:.3f} |")
    print(f"| lower bound (sum / {args.workers}) | {bound:.0f} | 1.000 |")


if __name__ == "__main__":
    main()

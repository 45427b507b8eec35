"""How fast a reproduction could possibly train on this machine: its matmul work against the
measured peak.

For every training job of ``reproduce {two-vehicle, platoon, channel} --preset P`` (the
jobs the command itself builds) the script

* counts the floating-point operations of the matmul kernels the run executes, with
  :class:`torch.utils.flop_counter.FlopCounterMode` around one real update (critic and actor
  step) and one real ``Q'(s', mu'(s'))`` pass of an ensemble of the job's size, width,
  networks and batch, multiplied by the run's number of updates and of target rows (every
  step: ``E`` updates, ``E * B`` fresh target rows with fresh sampling, plus
  ``target_norm_samples``; no target rows at the myopic step ``K-2``; the DDPG baseline: one
  update and one target minibatch per environment step after ``learning_starts``);
* times that same update and target pass on one thread (the rate the job's own process gets
  from the pool, one thread per worker);
* measures this machine's fp32 matmul peak at 2048^3 on all threads and on one.

It prints, per job and in total, the time the matmuls alone take at the 2048^3 peak and at
the measured rate of the job's own update, and the reproduction's lower bounds on
``workers`` cores: ``sum / workers`` and the longest chain of runs that wait for each other,
combined by the pool's own list scheduling (:func:`replay_schedule.makespan`). The
simulator (numpy), Adam, elementwise work and the networks' one-unit output layers (a
mul-sum, under 1 % of the FLOPs at these widths) are not counted, so each bound is below
what any implementation of these matmuls can reach. With ``--results DIR`` (a finished run
folder of the same command) it adds each run's measured training seconds (``metrics.csv``)
and the GFLOP/s the run achieved.

Usage::

    OMP_NUM_THREADS=1 python benchmarks/flop_bound.py platoon --preset quick
    OMP_NUM_THREADS=1 python benchmarks/flop_bound.py channel --preset quick
    OMP_NUM_THREADS=1 python benchmarks/flop_bound.py two-vehicle --results results/two-vehicle
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor
from torch.utils.flop_counter import FlopCounterMode

from bench_fhddpg import matmul_peak, timeit  # same folder: run as `python benchmarks/...`
from replay_schedule import makespan, run_seconds
from v2xplatoon.cli import parse_overrides
from v2xplatoon.experiments.channel_exp import channel_jobs
from v2xplatoon.experiments.platoon import plan
from v2xplatoon.experiments.presets import preset
from v2xplatoon.experiments.two_vehicle import two_vehicle_jobs
from v2xplatoon.fhddpg.ddpg import DDPGConfig
from v2xplatoon.fhddpg.networks import EnsembleActor, EnsembleCritic, draw_initial
from v2xplatoon.fhddpg.update import EnsembleUpdate
from v2xplatoon.io import read_rows
from v2xplatoon.runs.backends import Job
from v2xplatoon.runs.spec import TrainSpec
from v2xplatoon.runs.train import DDPG_JOB

GOALS_S = {"two-vehicle": 120.0, "platoon": 600.0, "channel": 1800.0}
"""The wall-time goals of the ``quick`` presets on 2 cores [s] (README "Performance")."""
CHUNK = 4096
"""Target rows per timed ``Q'(s', mu'(s'))`` pass (one chunk of the sampler)."""


@dataclass(frozen=True)
class Shape:
    """What fixes an ensemble update's matmuls."""

    members: int
    width: int
    actor: tuple[int, ...]
    critic: tuple[int, ...]
    batch: int
    paired: bool
    actor_half: bool
    critic_half: bool = False


@dataclass(frozen=True)
class Work:
    """A job's matmul work: its shape, and how many updates and target rows it runs (in
    whole-ensemble units: with an adaptive budget a member's update counts ``1 / R``)."""

    name: str
    shape: Shape
    updates: float
    target_rows: float
    check_rows: float = 0.0
    """Rows of the adaptive budget's checks (one actor and one critic forward each, the
    matmuls of a target row)."""


def reproduction_jobs(
    scenario: str, name: str, out: Path, overrides: dict[str, Any] | None = None
) -> list[Job]:
    """The training jobs of ``reproduce scenario --preset name --out out`` with FHDDPGConfig
    ``overrides`` (``--set``), as the command builds them."""
    if scenario == "channel":
        return channel_jobs(out, name, overrides)
    if scenario == "platoon":
        return plan(out, preset("platoon", name, overrides)["spec"]).jobs()
    jobs, baseline = two_vehicle_jobs(out, preset("two-vehicle", name, overrides))
    return jobs + baseline


def job_work(job: Job) -> Work:
    """Counts of ``job``'s updates and target rows, and its ensemble's shape."""
    ddpg = job.fn == DDPG_JOB
    spec = TrainSpec.from_dict(job.spec["train"] if ddpg else job.spec)
    width = max(spec.task(s, seed, check_others=False).obs_dim for s, seed in spec.members)
    horizon, members = spec.platoon_params().horizon, len(spec.members)
    if ddpg:
        d = DDPGConfig.from_dict(job.spec["ddpg"])
        shape = Shape(members, width, d.actor_hidden, d.critic_hidden, d.batch_size, False, False)
        updates = d.episodes * horizon - d.learning_starts + 1
        return Work(job.name, shape, updates, updates * d.batch_size)
    cfg = spec.fhddpg_config()
    shape = Shape(
        members,
        width,
        cfg.actor_hidden,
        cfg.critic_hidden,
        cfg.batch_size,
        bool(cfg.paired_actions),
        bool(cfg.actor_distinct_states),
        bool(cfg.critic_distinct_states),
    )
    rows = 1 if cfg.sampling == "replay" else cfg.batch_size
    if cfg.budget == "adaptive":
        return _adaptive_work(job, shape, cfg, horizon, rows)
    updates = target_rows = 0
    for p in range(cfg.passes):
        e = cfg.rollout_pass_episodes if p == 1 and cfg.rollout_pass_episodes > 0 else None
        e = e or cfg.episodes_per_step
        last = cfg.last_step_episodes or e  # the pass's first step, K-2, is myopic
        updates += e * (horizon - 2) + last
        norm = cfg.target_norm_samples if cfg.target_norm == "std" else 0
        target_rows += (e * rows + norm) * (horizon - 2)
    return Work(job.name, shape, updates, target_rows)


def engine(shape: Shape, device: str = "cpu", bf16: bool = False) -> EnsembleUpdate:
    """An eager ensemble update of ``shape`` on ``device`` (the trainer's own class; every
    call the same initial weights)."""
    dims = [shape.width] * shape.members
    actor = EnsembleActor(dims, shape.actor, [2.6] * shape.members, device=device)
    critic = EnsembleCritic(dims, shape.critic, device=device)
    draw_initial(actor, critic, [torch.Generator().manual_seed(r) for r in range(shape.members)])
    return EnsembleUpdate(
        actor,
        critic,
        1e-4,
        1e-3,
        bf16=bf16,
        pair_weight=1.0 if shape.paired else 0.0,
        actor_half=shape.actor_half,
        critic_half=shape.critic_half,
    )


@dataclass(frozen=True)
class Rates:
    """Matmul FLOPs of one update and of one target row, and their measured one-thread rates."""

    update_flops: float
    row_flops: float
    update_s: float
    row_s: float


def batches(shape: Shape, n: int) -> list[tuple[Tensor, Tensor, Tensor]]:
    """``n`` minibatches ``(obs, action, target)`` of ``shape`` on the CPU, fixed seed."""
    g = torch.Generator().manual_seed(11)
    members, batch, width = shape.members, shape.batch, shape.width
    out = []
    for _ in range(n):
        obs = torch.randn(members, batch, width, generator=g)
        if shape.paired:  # rows j + B/2 repeat the states of rows j
            obs[:, batch // 2 :] = obs[:, : batch // 2]
        action = torch.randn(members, batch, 1, generator=g)
        out.append((obs, action, torch.randn(members, batch, 1, generator=g)))
    return out


def measure(shape: Shape, min_time: float) -> Rates:
    """Count and time one update and one chunk of targets of ``shape`` (per member-set)."""
    eng = engine(shape)
    obs, act, tgt = batches(shape, 1)[0]
    nxt = torch.randn(shape.members, CHUNK, shape.width)
    with FlopCounterMode(display=False) as count:
        eng.update(obs, act, tgt)
    update_flops = count.get_total_flops()
    with FlopCounterMode(display=False) as count:
        eng.target_value(nxt)
    row_flops = count.get_total_flops() / CHUNK
    update_s = timeit(lambda: eng.update(obs, act, tgt), min_time, 20)
    row_s = timeit(lambda: eng.target_value(nxt), min_time) / CHUNK
    return Rates(float(update_flops), float(row_flops), update_s, row_s)


def measure_all(shapes: Sequence[Shape], min_time: float, rounds: int = 3) -> dict[Shape, Rates]:
    """:func:`measure` of every shape, ``rounds`` times in turn (side by side: a host whose
    speed drifts slows every shape alike); the fastest round of each."""
    best: dict[Shape, Rates] = {}
    for _ in range(rounds):
        for shape in shapes:
            r = measure(shape, min_time)
            old = best.get(shape)
            best[shape] = r if old is None else min(old, r, key=lambda x: x.update_s + x.row_s)
    return best


@dataclass(frozen=True)
class Bounds:
    """A reproduction's matmul work and its lower bounds on the wall time [s]."""

    flops: float
    at_peak: float
    at_rates: float
    scheduled: float
    measured: float | None


def _adaptive_work(job: Job, shape: Shape, cfg: Any, horizon: int, rows: int) -> Work:
    """:class:`Work` of a run with ``budget="adaptive"`` from the updates each member used
    at each step (its folder's ``metrics.csv``); before the run has trained, every member
    at every step's ``E`` (an upper bound)."""
    folder = Path(job.out_dir)
    if (folder / "metrics.csv").exists():
        used = [
            (int(r["k"]), int(r["episodes"]), int(r["updates"]))
            for r in read_rows(folder / "metrics.csv")
        ]
    else:
        used = []
        for p in range(cfg.passes):
            e = (cfg.rollout_pass_episodes if p == 1 else 0) or cfg.episodes_per_step
            last = cfg.last_step_episodes or e
            used += [
                (k, last if k == horizon - 2 else e, 0) for k in range(horizon - 1)
            ] * shape.members
        used = [(k, e, e) for k, e, _ in used]
    updates = target_rows = check_rows = 0
    every, probe = cfg.budget_check_every, cfg.budget_probe_size
    for k, e, u in used:
        updates += u
        checks = u // every + 1 if u < e else (e - 1) // every + 1
        check_rows += checks * probe
        if k == horizon - 2:  # myopic: no target pass
            continue
        chunk = max(1, min(e, CHUNK // rows))
        if cfg.exploration == "ou":  # targets per episode, of the members still training
            simulated = u
        else:  # a chunk's targets at once, for the members training when it is drawn
            simulated = min(-(-u // chunk) * chunk, e)
        norm = cfg.target_norm_samples if cfg.target_norm == "std" else 0
        target_rows += simulated * rows + norm + probe
    r = shape.members
    return Work(job.name, shape, updates / r, target_rows / r, check_rows / r)


def report(
    label: str,
    jobs: Sequence[Job],
    works: Sequence[Work],
    rates: dict[Shape, Rates],
    peaks: tuple[float, float],
    workers: int,
    results: bool,
) -> Bounds:
    """Print the job table of one reproduction and return its bounds."""
    peak1, peak_all = peaks
    print(f"`{label}`: {len(jobs)} training jobs\n")
    head = "| job | R | width | updates | target rows | TFLOP | at 1-thread peak [s] "
    head += "| update rate [GFLOP/s] | at that rate [s] |"
    cols = 9
    if results:
        head += " measured [s] | achieved [GFLOP/s] |"
        cols += 2
    print(head)
    print("|---|" + "---:|" * (cols - 1))
    total = 0.0
    at_rate: dict[str, float] = {}
    measured: dict[str, float] = {}
    for job, w in zip(jobs, works, strict=True):
        rt = rates[w.shape]
        rows = w.target_rows + w.check_rows
        flops = w.updates * rt.update_flops + rows * rt.row_flops
        seconds = w.updates * rt.update_s + rows * rt.row_s
        total += flops
        at_rate[job.name] = seconds
        s = w.shape
        line = (
            f"| {job.name} | {s.members} | {s.width} | {w.updates:,.0f} | {rows:,.0f} "
            f"| {flops / 1e12:.2f} | {flops / peak1:.0f} | {flops / seconds / 1e9:.1f} "
            f"| {seconds:.0f} |"
        )
        if results:
            m = _measured(job)
            if m is not None:
                measured[job.name] = m
            line += f" {m:.0f} | {flops / m / 1e9:.1f} |" if m else " - | - |"
        print(line)
    print(f"\ntotal {total / 1e12:.2f} TFLOP of matmuls\n")
    return Bounds(
        total,
        total / peak_all,
        sum(at_rate.values()) / workers,
        makespan(list(jobs), at_rate, workers),
        makespan(list(jobs), measured, workers) if len(measured) == len(jobs) else None,
    )


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", choices=sorted(GOALS_S))
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="as in `reproduce`")
    ap.add_argument(
        "--baseline", action="store_true", help="beside it, the preset without the --set values"
    )
    ap.add_argument("--workers", type=int, default=2, help="cores of the pool (default 2)")
    ap.add_argument("--results", type=Path, help="a finished folder of the same command")
    ap.add_argument("--min-time", type=float, default=0.3, help="seconds per timing")
    args = ap.parse_args(argv)

    out = args.results or Path(tempfile.mkdtemp())
    sets = "".join(f" --set {item}" for item in args.set or [])
    command = f"reproduce {args.scenario} --preset {args.preset}"
    variants = [(command + sets, parse_overrides(args.set))]
    if args.baseline:
        variants.append((command, {}))
    runs = []
    for label, overrides in variants:
        jobs = reproduction_jobs(args.scenario, args.preset, out, overrides)
        runs.append((label, jobs, [job_work(j) for j in jobs]))
    torch.set_num_threads(1)
    shapes = list(dict.fromkeys(w.shape for _, _, works in runs for w in works))
    rates = measure_all(shapes, args.min_time)
    peak1 = 1e9 * matmul_peak(2048, 2048, 2048, torch.float32, 2 * args.min_time)  # FLOP/s
    torch.set_num_threads(args.workers)
    peak_all = 1e9 * matmul_peak(2048, 2048, 2048, torch.float32, 2 * args.min_time)

    print(
        f"torch {torch.__version__}, {torch.backends.cpu.get_cpu_capability()}, "
        f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}; fp32 2048^3 peak "
        f"{peak_all / 1e9:.1f} GFLOP/s on {args.workers} threads, {peak1 / 1e9:.1f} on one\n"
    )
    bounds = [
        report(
            label,
            jobs,
            works,
            rates,
            (peak1, peak_all),
            args.workers,
            i == 0 and bool(args.results),
        )
        for i, (label, jobs, works) in enumerate(runs)
    ]
    goal = GOALS_S[args.scenario]
    names = [label for label, _, _ in runs]
    print(f"Lower bounds on the wall time [min]; the quick preset's goal: {goal / 60:.0f} min\n")
    head = "| bound | " + " | ".join(f"`{n}`" for n in names) + " |"
    if len(runs) == 2:
        head += " ratio |"
    print(head)
    print("|---|" + "---:|" * (len(names) + (len(runs) == 2)))
    rows = [
        ("matmul work [TFLOP]", [b.flops / 1e12 for b in bounds]),
        (
            f"all matmuls at the 2048^3 peak on {args.workers} threads",
            [b.at_peak / 60 for b in bounds],
        ),
        (f"at the jobs' own update rates, sum / {args.workers}", [b.at_rates / 60 for b in bounds]),
        ("the same, the pool's schedule", [b.scheduled / 60 for b in bounds]),
    ]
    if bounds[0].measured is not None:
        rows.append(("measured run times, the pool's schedule", [bounds[0].measured / 60]))
    for label, values in rows:
        cells = " | ".join(f"{v:.1f}" for v in values) + " |" * (len(names) - len(values))
        ratio = (
            f" {values[0] / values[1]:.2f} |"
            if len(values) == 2
            else (" |" if len(runs) == 2 else "")
        )
        print(f"| {label} | {cells} |{ratio}")
    return 0


def _measured(job: Job) -> float | None:
    """The run's training seconds from its ``metrics.csv`` (None without one)."""
    folder = Path(job.out_dir)
    if not (folder / "metrics.csv").exists():
        return None
    return run_seconds(folder)


if __name__ == "__main__":
    sys.exit(main())

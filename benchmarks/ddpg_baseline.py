"""The DDPG baseline's members one at a time against all of them batched, side by side.

The two-vehicle presets train the DDPG baseline (``train_ddpg``) on P3 for several seeds.
Its members train as one ensemble: their episodes step as one simulator batch and their
updates as one stacked update (docs/fhddpg.md §13). This script trains the preset's
members, in one run and on the same threads,

* one at a time: one ``train_ddpg`` call per member (an ensemble of one, the way a
  one-member-per-job baseline would run);
* batched: one ``train_ddpg`` call with every member;

and prints the wall and CPU seconds, the CPU time per update step (one env step, target
pass, critic and actor step and soft update of every member in the call) and per
member-update, their ratios (CPU time is the steadier measure on a shared host: it leaves
out the time the process waits for a core), and the largest weight difference of each
member between the two (the batched member trains as it does alone, up to float rounding).

Usage::

    python benchmarks/ddpg_baseline.py                     # quick preset, 6 episodes, 1 thread
    python benchmarks/ddpg_baseline.py --episodes 20 --rounds 3
    python benchmarks/ddpg_baseline.py --preset smoke --episodes 40
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import torch

from v2xplatoon.experiments.presets import preset
from v2xplatoon.fhddpg import DDPGConfig, DDPGPolicy, train_ddpg
from v2xplatoon.runs.spec import TrainSpec
from v2xplatoon.sim.task import VehicleTask

Member = tuple[VehicleTask, int]


def baseline(name: str, episodes: int, seeds: int) -> tuple[list[Member], DDPGConfig]:
    """The DDPG members and config of two-vehicle preset ``name`` with ``episodes``
    episodes and its first ``seeds`` seeds (all with 0)."""
    cfg = preset("two-vehicle", name)
    ddpg = cfg["ddpg"]
    chosen = ddpg["seeds"][:seeds] if seeds > 0 else ddpg["seeds"]
    spec = TrainSpec.from_dict({**cfg["spec"], "ssdps": ddpg["ssdps"], "seeds": chosen})
    members = [(spec.task(s, seed), seed) for s, seed in spec.members]
    return members, DDPGConfig.from_dict({**ddpg["config"], "episodes": episodes})


def weights(policy: DDPGPolicy) -> list[torch.Tensor]:
    """Every weight and bias of a policy's actor and critic."""
    return [t for pair in policy.actor + policy.critic for t in pair]


def timed(members: Sequence[Member], config: DDPGConfig) -> tuple[float, float, list[DDPGPolicy]]:
    """Wall and CPU seconds of one ``train_ddpg`` call, and its policies."""
    wall, cpu = time.perf_counter(), time.process_time()
    policies = train_ddpg(members, config)
    return time.perf_counter() - wall, time.process_time() - cpu, policies


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", default="quick", choices=["smoke", "quick"])
    parser.add_argument("--episodes", type=int, default=6, help="episodes (default 6)")
    parser.add_argument("--seeds", type=int, default=0, help="first N seeds (0: all)")
    parser.add_argument("--rounds", type=int, default=2, help="rounds, fastest kept (default 2)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.rounds < 1 or args.threads < 1:
        parser.error("--episodes, --rounds and --threads: must be >= 1")
    torch.set_num_threads(args.threads)
    members, config = baseline(args.preset, args.episodes, args.seeds)
    horizon = members[0][0].params.horizon
    updates = config.episodes * horizon - config.learning_starts + 1
    if updates < 1:
        parser.error(f"--episodes: {args.episodes} x K = {horizon} steps leave no update")
    alone = batched = (float("inf"), float("inf"))
    diff = 0.0
    for _ in range(args.rounds):  # alternate, so that a change of the host's load hits both
        runs = [timed([m], config) for m in members]
        wall, cpu = sum(r[0] for r in runs), sum(r[1] for r in runs)
        alone = (min(alone[0], wall), min(alone[1], cpu))
        wall, cpu, together = timed(members, config)
        batched = (min(batched[0], wall), min(batched[1], cpu))
        for (_, _, (one,)), pol in zip(runs, together, strict=True):
            for a, b in zip(weights(one), weights(pol), strict=True):
                diff = max(diff, float((a - b).abs().max()))
    r = len(members)
    print(
        f"DDPG baseline of two-vehicle `{args.preset}`: R = {r} members, {config.episodes} "
        f"episodes of K = {horizon}, {updates} updates each, {args.threads} thread(s), "
        f"fastest of {args.rounds} round(s)\n"
    )
    print(
        "| run | members per call | wall s | CPU s | CPU ms per update step "
        "| CPU ms per member-update |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    for name, per_call, (wall, cpu), steps in (
        ("one at a time", 1, alone, r * updates),
        ("batched", r, batched, updates),
    ):
        print(
            f"| {name} | {per_call} | {wall:.2f} | {cpu:.2f} | {cpu / steps * 1e3:.3f} "
            f"| {cpu / (r * updates) * 1e3:.3f} |"
        )
    print(
        f"\nratio batched / one at a time: wall {batched[0] / alone[0]:.2f}, "
        f"CPU {batched[1] / alone[1]:.2f}"
    )
    print(f"largest weight difference, batched against alone: {diff:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

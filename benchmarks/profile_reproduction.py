"""Split a reproduction's wall time into updates, simulation, evaluation and the rest.

Runs ``reproduce {two-vehicle,platoon,platoon-ablation}``, or ``train`` on one config,
in this process (serial backend, so every job is seen) with timers wrapped around the
functions that do each kind of work, and prints one table of *exclusive* seconds (a nested timed
call is charged to its own category, not to its caller's):

* ``updates``: :meth:`EnsembleUpdate.update` (critic and actor steps, Adam) of
  FH-DDPG and DDPG;
* ``simulation + targets``: FH-DDPG's transition sampling apart from the two parts
  below: the other followers' and the leader's inputs, one simulator step (with the
  channel), the targets ``r + Q'(s', mu'(s'))``, i.e. what the trainer's episode iterator
  does;
* ``start states and draws``: :meth:`Sampler.draw`, the start states (with their held
  messages under a channel), the leader's inputs, the behaviour actions and the first
  observations of every chunk of fresh transitions;
* ``target networks``: the forward pass ``Q'(s', mu'(s'))`` of the targets (FH-DDPG's
  and the DDPG baseline's);
* ``target statistics``: the per-step batch of ``target_norm`` (apart from its draws and
  target networks, charged above);
* ``pass-2 roll-outs``: the roll-outs that fit pass 2's start states;
* ``evaluation``: every test-set roll-out (per member, references, Fig 4 points);
* ``DDPG (other)``: the DDPG baseline apart from its updates and target networks;
* ``rest``: everything else (checkpoints, files, tables, figures, set-up).

Usage::

    python benchmarks/profile_reproduction.py two-vehicle --preset quick
    python benchmarks/profile_reproduction.py platoon --preset smoke --set episodes_per_step=20
    python benchmarks/profile_reproduction.py platoon-ablation --rows preset --ssdps P4  # one run
    python benchmarks/profile_reproduction.py train --config CONFIG  # one `train` config

with, e.g., ``CONFIG = studies/channel-probes/profile-q0.7.toml`` (a lossy channel's ensemble).

The timers cost a few microseconds per call; the shares, not the absolute times,
are what transfers to another machine.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from typing import Any

from v2xplatoon.cli import parse_overrides


class Timers:
    """Exclusive wall time per category of nested timed calls."""

    def __init__(self) -> None:
        self.seconds: defaultdict[str, float] = defaultdict(float)
        self.calls: defaultdict[str, int] = defaultdict(int)
        self._stack: list[list[Any]] = []

    def _enter(self, category: str) -> None:
        self._stack.append([category, time.perf_counter(), 0.0])

    def _leave(self) -> None:
        category, start, children = self._stack.pop()
        elapsed = time.perf_counter() - start
        self.seconds[category] += elapsed - children
        self.calls[category] += 1
        if self._stack:
            self._stack[-1][2] += elapsed

    def wrap(self, category: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        """``fn`` timed as ``category``."""

        def timed(*args: Any, **kwargs: Any) -> Any:
            self._enter(category)
            try:
                return fn(*args, **kwargs)
            finally:
                self._leave()

        return timed

    def wrap_iterator(self, category: str, fn: Callable[..., Iterator[Any]]) -> Callable[..., Any]:
        """A generator function whose every ``next`` is timed as ``category`` (the
        consumer's work between items is not)."""

        def timed(*args: Any, **kwargs: Any) -> Iterator[Any]:
            it = fn(*args, **kwargs)
            while True:
                self._enter(category)
                try:
                    item = next(it)
                except StopIteration:
                    return
                finally:
                    self._leave()
                yield item

        return timed


def instrument(timers: Timers) -> None:
    """Patch the functions of every category in place (this process only)."""
    from v2xplatoon.fhddpg import ddpg, sampling, starts, trainer, update
    from v2xplatoon.sim import evaluation

    update.EnsembleUpdate.update = timers.wrap("updates", update.EnsembleUpdate.update)
    sampling.Sampler.episodes = timers.wrap_iterator(
        "simulation + targets", sampling.Sampler.episodes
    )
    sampling.Sampler.target_batch = timers.wrap("target statistics", sampling.Sampler.target_batch)
    sampling.Sampler.draw = timers.wrap("start states and draws", sampling.Sampler.draw)
    update.EnsembleUpdate.target_value = timers.wrap(
        "target networks", update.EnsembleUpdate.target_value
    )
    trainer.record_rollouts = timers.wrap("pass-2 roll-outs", starts.record_rollouts)
    evaluation.evaluate = timers.wrap("evaluation", evaluation.evaluate)
    ddpg.train_ddpg = timers.wrap("DDPG (other)", ddpg.train_ddpg)


def _train(out: str, preset: str, *, config: str, overrides: Any = None, **_: Any) -> None:
    """``v2xplatoon train --config CONFIG`` into ``out`` (``preset`` and ``overrides`` unused:
    the config is the whole spec)."""
    from v2xplatoon.runs.backends import execute
    from v2xplatoon.runs.spec import load_spec
    from v2xplatoon.runs.train import train_job

    if overrides:
        raise SystemExit("--set does not apply to train: edit the config")
    execute(train_job("train", load_spec(config), out))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("experiment", choices=["two-vehicle", "platoon", "platoon-ablation", "train"])
    ap.add_argument("--preset", default="quick", choices=["smoke", "quick", "paper"])
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="FH-DDPG override")
    ap.add_argument("--out", default=None, help="results folder (default: a temporary one)")
    ap.add_argument("--rows", default=None, help="platoon-ablation: rows (default all)")
    ap.add_argument("--ssdps", default="P4,P5", help="platoon-ablation: vehicle 4's SSDPs")
    ap.add_argument("--config", default=None, help="train: the TOML config (as `v2xplatoon train`)")
    args = ap.parse_args()
    if (args.experiment == "train") != (args.config is not None):
        ap.error("--config goes with the train experiment, and only with it")
    timers = Timers()
    instrument(timers)
    from v2xplatoon.experiments.ablation import reproduce_ablation
    from v2xplatoon.experiments.platoon import reproduce_platoon
    from v2xplatoon.experiments.two_vehicle import reproduce_two_vehicle

    run = {
        "two-vehicle": reproduce_two_vehicle,
        "platoon": reproduce_platoon,
        "platoon-ablation": reproduce_ablation,
        "train": _train,
    }[args.experiment]
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or tmp
        start = time.perf_counter()
        extra: dict[str, Any] = {}
        if args.experiment == "platoon-ablation":
            rows = None if args.rows is None else args.rows.split(",")
            extra = {"rows": rows, "ssdps": args.ssdps.split(",")}
        if args.experiment == "train":
            extra = {"config": args.config}
        overrides = parse_overrides(args.set)
        run(out, args.preset, backend="serial", quiet=True, overrides=overrides, **extra)
        total = time.perf_counter() - start
    timed = sum(timers.seconds.values())
    rows = sorted(timers.seconds.items(), key=lambda kv: -kv[1])
    rows.append(("rest", total - timed))
    what = (
        f"train {args.config}"
        if args.config
        else f"reproduce {args.experiment} --preset {args.preset}"
    )
    print(f"{what}: {total:.1f} s wall, serial")
    print("| part | seconds | share | calls |")
    print("|---|---:|---:|---:|")
    for name, sec in rows:
        calls = timers.calls.get(name, "")
        print(f"| {name} | {sec:.1f} | {100 * sec / total:.1f} % | {calls} |")


if __name__ == "__main__":
    main()

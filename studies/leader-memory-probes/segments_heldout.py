"""Runs trained on drive-cycle segments, scored on the held-out cycles, paired by seed.

Usage: ``python studies/leader-memory-probes/segments_heldout.py A B [--fit-episodes N]``
(two finished ``v2xplatoon train`` runs of the same members, trained on segments of the
training cycles, e.g. ``results/probes/seg-preset`` and ``results/probes/seg-starts``).

As ``reproduce leader-memory`` scores its segment runs, on the validation seed: every
member of both runs is re-scored behind windows of the held-out cycles (US06, WLTC; the
run's ``eval_episodes`` of the validation seed, 2022), and per SSDP the best linear feedback
is fitted behind the training cycles (``N`` episodes, 2000 by default) and scored on the
same episodes. Per
SSDP the script prints that reference, both runs' seed-averaged returns and gaps below it,
and the paired difference ``B - A`` over the seeds with its 95 % t-interval.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from v2xplatoon.experiments.leader_memory import SEGMENTS_TEST, best_linear_returns
from v2xplatoon.runs.spec import TrainSpec, load_policies, read_spec
from v2xplatoon.seeds import VALIDATION_SEED
from v2xplatoon.sim.evaluation import evaluate_task
from v2xplatoon.stats import mean_interval


def held_out_returns(run: Path) -> tuple[TrainSpec, dict[tuple[str, int], float]]:
    """The run's spec and ``(ssdp, seed) ->`` each member's average return behind the
    held-out cycles (the run's ``eval_episodes`` episodes of the validation seed)."""
    spec = read_spec(run)
    test = TrainSpec.from_dict({**spec.to_dict(), "leader": SEGMENTS_TEST})
    out = {}
    for (ssdp, seed), policy in sorted(load_policies(run).items()):
        res = evaluate_task(test.task(ssdp, seed), policy, test.eval_episodes, VALIDATION_SEED)
        out[(ssdp, seed)] = float(res.returns.mean())
    return spec, out


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path, help="a finished run trained on segments (the baseline)")
    ap.add_argument("b", type=Path, help="a finished run of the same members (the variant)")
    ap.add_argument("--fit-episodes", type=int, default=2000, help="episodes of each fit")
    return ap.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> None:
    """Print one line per SSDP (see the module doc)."""
    args = parse_args(argv)
    spec, a = held_out_returns(args.a)
    _, b = held_out_returns(args.b)
    test = TrainSpec.from_dict({**spec.to_dict(), "leader": SEGMENTS_TEST})
    for ssdp in spec.ssdps:
        seeds = sorted(s for (name, s) in a if name == ssdp and (name, s) in b)
        fit_on, score_on = spec.task(ssdp, seeds[0]), test.task(ssdp, seeds[0])
        ref = best_linear_returns(
            fit_on, score_on.leader, args.fit_episodes, test.eval_episodes, VALIDATION_SEED
        ).mean()
        ra = np.array([a[(ssdp, s)] for s in seeds])
        rb = np.array([b[(ssdp, s)] for s in seeds])
        gaps = [100.0 * (ref - r.mean()) / abs(ref) for r in (ra, rb)]
        d = mean_interval(rb - ra)
        print(
            f"{ssdp}: best linear {ref:.7f}; A {ra.mean():.7f} ({gaps[0]:.2f} %), "
            f"B {rb.mean():.7f} ({gaps[1]:.2f} %); B - A {d.mean:+.4f} "
            f"[{d.low:+.4f}, {d.high:+.4f}] over {len(seeds)} seeds"
        )


if __name__ == "__main__":
    main()

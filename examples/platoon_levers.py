"""Measure FH-DDPG training options on vehicle 4 of the linear platoon against each SSDP's optimum.

Every other follower runs clipped LQR(P4), so each SSDP's optimum is known
(``optimal-linear`` for P4, PF2, PLF, TPF, TPLF; ``lqr-full`` for P5, P6;
docs/references.md). The members (SSDPs x seeds) train as one ensemble with
the platoon ``quick`` preset plus the given overrides, and are scored on the
common test set (200 episodes, seed 2022). Prints, per SSDP, the gap of every
seed to the optimum, the mean gap and the worst run / reference ratio, and,
with P4 and P5, the paired P5 - P4 difference across seeds (95 % t-interval).

    OMP_NUM_THREADS=1 python examples/platoon_levers.py --ssdps P4,P5 \\
        --set '{"target_norm": "std", "start_states": "rollout", "rollout_widen": 1.5}'
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from v2xplatoon.analysis.stats import mean_interval
from v2xplatoon.control.registry import make_task_controller
from v2xplatoon.experiments.presets import preset
from v2xplatoon.fhddpg import FHDDPGConfig, FHDDPGTrainer
from v2xplatoon.scenarios import make_task
from v2xplatoon.sim.evaluation import evaluate_task

OPTIMUM = {"P5": "lqr-full", "P6": "lqr-full"}
"""Reference controller per SSDP; the others: ``optimal-linear``."""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ssdps", default="P4,P5", help="comma-separated SSDPs of vehicle 4")
    ap.add_argument("--seeds", default="0,1,2,3,4", help="comma-separated training seeds")
    ap.add_argument("--set", default="{}", help="JSON overrides of the quick preset's FH-DDPG")
    args = ap.parse_args()
    ssdps, seeds = args.ssdps.split(","), [int(s) for s in args.seeds.split(",")]
    cfg = FHDDPGConfig.from_dict(
        {**preset("platoon", "quick")["spec"]["fhddpg"], **json.loads(args.set)}
    )
    tasks = {s: make_task("platoon", ssdp=s, vehicle=4) for s in ssdps}
    members = [(s, seed) for s in ssdps for seed in seeds]
    start = time.perf_counter()
    trainer = FHDDPGTrainer([(tasks[s], seed) for s, seed in members], cfg)
    trainer.train()
    returns = {
        m: evaluate_task(tasks[m[0]], trainer.policy(i), 200, 2022).returns
        for i, m in enumerate(members)
    }
    print(f"trained and evaluated {len(members)} members in {time.perf_counter() - start:.0f} s")
    for s in ssdps:
        name = OPTIMUM.get(s, "optimal-linear")
        ref = float(
            evaluate_task(
                tasks[s], make_task_controller(name, tasks[s], 1.0), 200, 2022
            ).returns.mean()
        )
        means = np.array([returns[(s, seed)].mean() for seed in seeds])
        gaps = 100 * (ref - means) / abs(ref)
        per_seed = ", ".join(f"{g:.1f}" for g in gaps)
        print(
            f"{s}: optimum {name} {ref:.5f}; gap per seed [%] {per_seed}; "
            f"mean {gaps.mean():.2f} %; worst run / reference {means.min() / ref:.3f}"
        )
    if "P4" in ssdps and "P5" in ssdps:
        diff = [float((returns[("P5", seed)] - returns[("P4", seed)]).mean()) for seed in seeds]
        print(f"P5 - P4 across seeds: {mean_interval(diff)}")


if __name__ == "__main__":
    main()

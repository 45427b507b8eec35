"""Cost of the safety filter (docs/safety.md §6): its time per simulated step as a share of
a roll-out step, measured side by side in one run.

The paper's 6-vehicle platoon on Gaussian-leader episodes, every follower on clipped LQR
with P4 information (the cheapest controller: a learned policy makes the roll-out step
dearer and the share smaller). For each batch size ``B`` it times

* a roll-out step without filter (:func:`v2xplatoon.sim.rollout.iterate`),
* the filter's own work per step, :meth:`SafetyFilter.bounds` on the same states plus the
  per-follower ``min`` and clip,

and prints the filter's time as a percentage of the unfiltered step (the target is
<= 5 %), beside the measured time of a filtered roll-out step.

    python benchmarks/safety_filter.py            # B = 1, 100, 10000
    python benchmarks/safety_filter.py --quick    # B = 1, 100
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from v2xplatoon.control.lqr import default_controllers
from v2xplatoon.control.safety import parse_safety
from v2xplatoon.seeds import VALIDATION_SEED
from v2xplatoon.sim import dynamics, rollout
from v2xplatoon.sim.leader import make_leader
from v2xplatoon.sim.params import paper_platoon


def _rollout_seconds(p, ctrls, inputs, safety=None) -> tuple[float, list]:  # type: ignore[no-untyped-def]
    """Seconds of one roll-out and its states (for the filter-only timing)."""
    states = []
    t0 = time.perf_counter()
    for _, state, _, _ in rollout.iterate(p, ctrls, inputs, safety=safety):
        states.append(state)
    return time.perf_counter() - t0, states


def measure(batch: int, repeats: int) -> dict[str, float]:
    """Median per-step seconds of the roll-out, the filtered roll-out and the filter."""
    p = paper_platoon()
    ctrls = default_controllers(p)
    inputs = make_leader(p).sample(np.random.default_rng(VALIDATION_SEED), batch, p.horizon)
    safety = parse_safety("cbf")
    assert safety is not None
    plain, filtered, alone = [], [], []
    for _ in range(repeats):
        sec, states = _rollout_seconds(p, ctrls, inputs)
        plain.append(sec / p.horizon)
        sec, _ = _rollout_seconds(p, ctrls, inputs, safety)
        filtered.append(sec / p.horizon)
        u = np.zeros((batch, p.n_vehicles))
        t0 = time.perf_counter()
        for k, state in enumerate(states[: p.horizon]):
            caps = safety.bounds(state, k, p)
            for j in range(1, p.n_vehicles):  # what fill_inputs adds per follower
                u[:, j] = dynamics.clip_input(np.minimum(u[:, j], caps[:, j]), p)
        alone.append((time.perf_counter() - t0) / p.horizon)
    return {
        "step_s": float(np.median(plain)),
        "filtered_step_s": float(np.median(filtered)),
        "filter_s": float(np.median(alone)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="B = 1, 100 only")
    ap.add_argument("--repeats", type=int, default=5, help="repeats per batch size (median)")
    args = ap.parse_args()
    batches = [1, 100] if args.quick else [1, 100, 10_000]
    print("B       roll-out step   filtered step   filter alone   filter / step")
    for b in batches:
        m = measure(b, args.repeats)
        share = 100 * m["filter_s"] / m["step_s"]
        print(
            f"{b:<7d} {1e6 * m['step_s']:10.1f} us   {1e6 * m['filtered_step_s']:10.1f} us"
            f"   {1e6 * m['filter_s']:9.1f} us   {share:8.2f} %"
        )


if __name__ == "__main__":
    main()

"""Cost of the safety filter (docs/safety.md §6): its time per simulated step as a share of
a roll-out step, measured side by side in one run.

The paper's 6-vehicle platoon on Gaussian-leader episodes, every follower on one
controller with P4 information: clipped LQR (the cheapest controller), or FH-DDPG actors
of the ``quick`` (64-64) or ``paper`` (400-300-100, Table 2) networks. The actors' weights
are drawn, not trained: a forward pass costs the same whatever the weights, and the
filter's work does not depend on the controller. For each batch size ``B`` it times

* a roll-out step without filter (:func:`v2xplatoon.sim.rollout.iterate`),
* the filter's own work per step on the same states and inputs:
  :meth:`SafetyFilter.bounds`, then per follower the roll-out's cap (``min`` and clip,
  :func:`~v2xplatoon.sim.rollout.cap_input`) and :meth:`SafetyFilter.refine`,

and prints the filter's time as a percentage of the unfiltered step (the target is
<= 5 %), beside the measured time of a filtered roll-out step and its overhead over the
unfiltered one (which adds the roll-out's ``refine`` passes, docs/safety.md §2.2, and
depends on how often the closed loop brakes hard).

    python benchmarks/safety_filter.py                          # clipped LQR, B = 1, 100, 10000
    python benchmarks/safety_filter.py --quick                  # B = 1, 100
    python benchmarks/safety_filter.py --controller fhddpg-paper --batches 1 100 1000
    python benchmarks/safety_filter.py --safety cbf:latch=on    # the latched filter
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from v2xplatoon.control.lqr import default_controllers
from v2xplatoon.control.safety import parse_safety
from v2xplatoon.fhddpg.config import preset
from v2xplatoon.fhddpg.networks import draw_mlp
from v2xplatoon.fhddpg.policy import FHDDPGPolicy
from v2xplatoon.seeds import VALIDATION_SEED
from v2xplatoon.sim import rollout
from v2xplatoon.sim.leader import make_leader
from v2xplatoon.sim.params import PlatoonParams, paper_platoon
from v2xplatoon.sim.ssdp import get_ssdp

CONTROLLERS = ("lqr", "fhddpg-quick", "fhddpg-paper")
"""``--controller`` choices: clipped LQR(P4), or FH-DDPG actors of a preset's networks."""


def _controllers(p: PlatoonParams, name: str) -> dict:  # type: ignore[type-arg]
    """Every follower's controller: clipped LQR(P4), or P4 actors (drawn weights, one per
    step, as a trained policy holds them) of the ``quick`` or ``paper`` preset."""
    if name == "lqr":
        return default_controllers(p)
    hidden = list(preset(name.removeprefix("fhddpg-")).actor_hidden)
    gen = torch.Generator().manual_seed(VALIDATION_SEED)
    ssdp = get_ssdp("P4")
    out = {}
    for j in range(1, p.n_vehicles):
        dim = ssdp.dim(j, p.n_vehicles)
        steps = [draw_mlp(gen, [dim, *hidden], [*hidden, 1]) for _ in range(p.horizon - 1)]
        actor = [
            (torch.stack([s[i][0] for s in steps]), torch.stack([s[i][1] for s in steps]))
            for i in range(len(hidden) + 1)
        ]
        out[j] = FHDDPGPolicy(
            ssdp, j, p.n_vehicles, p.horizon, actor, None, (p.u_min, p.u_max), (0.1, 0.1, 1.0)
        )
    return out


def _rollout_seconds(p, ctrls, inputs, safety=None) -> tuple[float, list]:  # type: ignore[no-untyped-def]
    """Seconds of one roll-out and its steps ``(state, applied inputs)`` (for the
    filter-only timing)."""
    steps = []
    t0 = time.perf_counter()
    for _, state, u, _ in rollout.iterate(p, ctrls, inputs, safety=safety):
        steps.append((state, u))
    return time.perf_counter() - t0, steps[: p.horizon]


def measure(
    batch: int, repeats: int, controller: str = "lqr", text: str = "cbf"
) -> dict[str, float]:
    """Median per-step seconds of the roll-out, the filtered roll-out and the filter
    ``text`` (``--safety`` syntax)."""
    p = paper_platoon()
    ctrls = _controllers(p, controller)
    inputs = make_leader(p).sample(np.random.default_rng(VALIDATION_SEED), batch, p.horizon)
    safety = parse_safety(text)
    assert safety is not None
    plain, filtered, alone = [], [], []
    for _ in range(repeats):
        sec, steps = _rollout_seconds(p, ctrls, inputs)
        plain.append(sec / p.horizon)
        sec, _ = _rollout_seconds(p, ctrls, inputs, safety)
        filtered.append(sec / p.horizon)
        asked = [u.copy() for _, u in steps]  # the controllers' inputs, capped in place below
        t0 = time.perf_counter()
        memory = None  # a latched filter's (docs/safety.md §2.4), carried as the roll-out does
        for k, ((state, _), u) in enumerate(zip(steps, asked, strict=True)):
            state = state._replace(safety_memory=memory)
            caps = safety.bounds(state, k, p, u[:, 0])
            for j in range(1, p.n_vehicles):  # what fill_inputs adds per follower
                rollout.cap_input(state, u, k, j, p, caps, safety.refine)
            memory = safety.remember(state, k, p)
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
    ap.add_argument("--controller", choices=CONTROLLERS, default="lqr")
    ap.add_argument("--batches", type=int, nargs="+", help="batch sizes (default 1 100 10000)")
    ap.add_argument("--safety", default="cbf", help="the filter, --safety syntax (default cbf)")
    args = ap.parse_args()
    batches = args.batches or ([1, 100] if args.quick else [1, 100, 10_000])
    print(
        f"controller {args.controller}, filter {args.safety}, "
        f"torch threads {torch.get_num_threads()}"
    )
    print("B       roll-out step   filtered step   filter alone   filter / step   overhead")
    for b in batches:
        m = measure(b, args.repeats, args.controller, args.safety)
        share = 100 * m["filter_s"] / m["step_s"]
        overhead = 100 * (m["filtered_step_s"] / m["step_s"] - 1)
        print(
            f"{b:<7d} {1e6 * m['step_s']:10.1f} us   {1e6 * m['filtered_step_s']:10.1f} us"
            f"   {1e6 * m['filter_s']:9.1f} us   {share:8.2f} %     {overhead:7.1f} %"
        )


if __name__ == "__main__":
    main()

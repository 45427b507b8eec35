"""The latched filter's ``grace`` and ``recover``, chosen on the validation seed.

For each ``--safety`` text: the emergency-braking campaign (both platoons, both channels,
every controller, with the filter; the lossy channel's losses drawn from the validation
seed) and the cost of safety on 200 validation-seed Gaussian episodes of the paper's
platoon, per controller (FH-DDPG: every seed of ``--platoon-dir``, time-indexed actors).
Prints one line per filter: the cost per controller [%] and (without ``--costs-only``) the
filtered runs that collided per platoon and their smallest gap (docs/safety.md §4).

    python studies/safety/latch_grid.py --platoon-dir results/platoon \\
        --filters "cbf:brake=full;cbf:latch=on;cbf:latch=on,grace=2"
    python studies/safety/latch_grid.py --first-certified --filters "cbf:latch=on"
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from v2xplatoon.control.deploy import platoon_controllers
from v2xplatoon.control.lqr import default_controllers
from v2xplatoon.control.safety import parse_safety
from v2xplatoon.experiments.drive_cycles import trained_policies
from v2xplatoon.experiments.emergency_braking import (
    CHANNELS,
    EB_PRESETS,
    FILTERS,
    campaign_start,
    gaussian_cost,
    platoon_drives,
    run_campaign,
    stack_drives,
)
from v2xplatoon.seeds import VALIDATION_SEED
from v2xplatoon.sim.channel import parse_channel
from v2xplatoon.sim.evaluation import test_leader_inputs
from v2xplatoon.sim.leader import make_leader
from v2xplatoon.sim.params import paper_platoon
from v2xplatoon.sim.rollout import iterate

CRUISE_SECONDS = 10.0
"""[s] How long every campaign scenario cruises before the leader brakes."""


def _latest_first_certified(
    flt: Any, params: Any, ctrls: Any, inputs: Any, initial: Any, steps: int
) -> Any:
    """``(N-1,)``: per follower, the latest over the episodes of the first step ``< steps``
    at which ``flt`` counts it certified (-1 where some episode never is)."""
    first = np.full((inputs.shape[0], params.n_vehicles - 1), -1)
    for k, state, _, _ in iterate(params, ctrls, inputs, initial, safety=flt):
        if k >= steps:
            break
        first = np.where((first < 0) & flt.certified(state, params), k, first)
    return np.where((first < 0).any(axis=0), -1, first.max(axis=0))


def first_certified(text: str, settings: Mapping[str, Any]) -> None:
    """Print, per platoon and channel of the campaign, the first step at which each follower
    on clipped LQR is certified under the latched filter ``text`` (the latest over the
    runs; -1: not within the 10 s cruise before the stop); then the same on 200
    validation-seed Gaussian episodes of the paper's start (finite-horizon LQR)."""
    flt = parse_safety(text)
    assert flt is not None and flt.latched, "--first-certified needs a latched filter"
    for pname, p, _, drives in platoon_drives(paper_platoon(), settings):
        for cname, channel in CHANNELS.items():
            cfg = parse_channel(channel)
            batch = stack_drives(p, drives, 1 if cfg is None else int(settings["channel_episodes"]))
            ctrls = platoon_controllers("lqr", batch.params)
            initial = campaign_start(batch, ctrls, cfg, VALIDATION_SEED)
            cruise = int(round(CRUISE_SECONDS / p.dt))
            late = _latest_first_certified(flt, batch.params, ctrls, batch.inputs, initial, cruise)
            h0 = flt.full_braking.barrier(initial, batch.params).min(axis=0)
            print(
                f"{text}, {pname} platoon, {cname} channel: first certified step {late} "
                f"(lowest full-braking barrier at the start {np.round(h0, 2)} m)"
            )
    p = paper_platoon()  # the paper's start: 1 m/s faster than the predecessor
    inputs = test_leader_inputs(make_leader(p, 1.0), 200, p.horizon, VALIDATION_SEED)
    late = _latest_first_certified(flt, p, default_controllers(p), inputs, None, p.horizon)
    print(f"{text}, 200 validation Gaussian episodes (LQR): first certified step {late}")


def main(argv: Sequence[str] | None = None) -> None:
    """Print each filter's campaign collisions and Gaussian cost (see the module doc)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--platoon-dir", help="a `reproduce platoon` folder (FH-DDPG)")
    ap.add_argument("--filters", default="cbf:latch=on", help="';'-separated --safety texts")
    ap.add_argument("--k-star", type=int, default=50, help="the FH-DDPG actor deployed")
    ap.add_argument("--preset", default="quick", choices=sorted(EB_PRESETS))
    ap.add_argument("--costs-only", action="store_true", help="skip the campaign")
    ap.add_argument(
        "--first-certified", action="store_true", help="when clipped LQR's followers certify"
    )
    args = ap.parse_args(argv)
    if not (args.first_certified or args.platoon_dir):
        ap.error("--platoon-dir is needed (except with --first-certified)")
    if args.first_certified:
        for text in filter(None, (t.strip() for t in args.filters.split(";"))):
            first_certified(text, EB_PRESETS[args.preset])
        return
    spec, fh = trained_policies(Path(args.platoon_dir))
    spec = dataclasses.replace(spec, eval_seed=VALIDATION_SEED)
    base, seed = spec.platoon_params(), VALIDATION_SEED
    for text in filter(None, (t.strip() for t in args.filters.split(";"))):
        flt = parse_safety(text)
        costs = {
            f"{r['controller']}{'' if r['seed'] == '-' else r['seed']}": r["cost_percent"]
            for r in gaussian_cost(spec, fh, flt)
        }
        line = f"{text}: Gaussian cost " + ", ".join(f"{n} {c:.2f} %" for n, c in costs.items())
        if not args.costs_only:
            rows, _ = run_campaign(base, fh, args.k_star, EB_PRESETS[args.preset], flt, seed)
            on = [r for r in rows if r["filter"] == FILTERS[1]]
            hits = {
                pl: f"{sum(r['collided'] for r in on if r['platoon'] == pl)}/"
                f"{sum(1 for r in on if r['platoon'] == pl)}"
                for pl in dict.fromkeys(r["platoon"] for r in on)
            }
            low = min(r["min_gap"] for r in on)
            line += f"; campaign collided {hits}, min gap {low:.2f} m"
        print(line, flush=True)


if __name__ == "__main__":
    main()

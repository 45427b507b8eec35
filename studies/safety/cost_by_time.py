"""Where the safety filter's cost falls on the paper's Gaussian episodes (validation seed).

Every follower runs clipped LQR(P4) on 200 validation-seed episodes of the paper's
platoon and start; the followers' summed return is compared without and with each
filter, split by time window. Prints, per filter, the share of follower-steps it acted
on and the return lost in each window as % of the whole return without the filter
(docs/emergency-braking.md §8).

    python studies/safety/cost_by_time.py [--episodes 200] [--filters "cbf:brake=full;cbf"]
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from v2xplatoon.control.lqr import lqr_controller
from v2xplatoon.control.safety import parse_safety
from v2xplatoon.seeds import VALIDATION_SEED
from v2xplatoon.sim.evaluation import test_leader_inputs
from v2xplatoon.sim.leader import make_leader
from v2xplatoon.sim.params import paper_platoon
from v2xplatoon.sim.rollout import rollout

WINDOWS = ((0, 10), (10, 30), (30, None))
"""Step windows [k0, k1) of the split; ``None``: to the horizon."""


def main(argv: Sequence[str] | None = None) -> None:
    """Print each filter's cost split by time window (see the module doc)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--filters", default="cbf:brake=full;cbf", help="';'-separated --safety texts")
    args = ap.parse_args(argv)
    p = paper_platoon()
    u0 = test_leader_inputs(make_leader(p, 1.0), args.episodes, p.horizon, VALIDATION_SEED)
    ctrls = {j: lqr_controller(p, j, "P4") for j in range(1, p.n_vehicles)}
    off = rollout(p, ctrls, u0).rewards[:, :, 1:].sum(axis=2)  # (K, B)
    whole = abs(off.sum(axis=0).mean())
    for spec in args.filters.split(";"):
        traj = rollout(p, ctrls, u0, safety=parse_safety(spec))
        on = traj.rewards[:, :, 1:].sum(axis=2)
        acted = 100 * (traj.interventions[:, :, 1:] > 1e-9).mean()
        parts = []
        for k0, k1 in WINDOWS:
            lost = (off[k0:k1] - on[k0:k1]).sum(axis=0).mean()
            parts.append(f"steps {k0}-{k1 or p.horizon}: {100 * lost / whole:.2f} %")
        total = 100 * (off - on).sum(axis=0).mean() / whole
        print(
            f"{spec}: cost {total:.2f} %, acted on {acted:.1f} % of follower-steps; "
            + ", ".join(parts)
        )


if __name__ == "__main__":
    main()

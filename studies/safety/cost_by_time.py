"""Where the safety filter's cost falls on the paper's Gaussian episodes (validation seed).

Every follower runs clipped LQR(P4) on 200 validation-seed episodes of the paper's
platoon and start; the followers' summed return is compared without and with each
filter, split by time window. Prints, per filter, the share of follower-steps it acted
on and the return lost in each window as % of the whole return without the filter
(docs/emergency-braking.md §8).

``--announce A1,A2,...`` adds, per level ``A`` [m/s^2], the default filter with a stop
announcement: a follower whose predecessor applies at most ``-A`` in the step (the leader's
input reaches follower 1, each follower's the next, before they decide) brakes at
``u_min``, so one hard stop of the leader brakes the whole platoon at once (the first of
the two designs docs/emergency-braking.md §8 leaves open).

    python studies/safety/cost_by_time.py [--episodes 200] [--filters "cbf:brake=full;cbf"]
    python studies/safety/cost_by_time.py --filters "" --announce 2.6,2.4,2.2,2.0
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import Any

import numpy as np

from v2xplatoon.control.lqr import lqr_controller
from v2xplatoon.control.safety import SafetyFilter, parse_safety
from v2xplatoon.seeds import VALIDATION_SEED
from v2xplatoon.sim.evaluation import test_leader_inputs
from v2xplatoon.sim.leader import make_leader
from v2xplatoon.sim.params import PlatoonParams, paper_platoon
from v2xplatoon.sim.rollout import rollout

WINDOWS = ((0, 10), (10, 30), (30, None))
"""Step windows [k0, k1) of the split; ``None``: to the horizon."""


class Announced:
    """The default filter plus a stop announcement at ``level`` [m/s^2] (module doc); an
    :class:`~v2xplatoon.sim.rollout.InputFilter` without a channel."""

    def __init__(self, level: float) -> None:
        self.level = level
        self.base = SafetyFilter()

    def bounds(self, state: Any, k: int, params: PlatoonParams, leader_u: Any = None) -> Any:
        """The default caps, ``u_min`` for follower 1 where the leader announces a stop."""
        caps = self.base.bounds(state, k, params, leader_u)
        if leader_u is not None:
            caps[:, 1] = np.where(np.asarray(leader_u) <= -self.level, params.u_min, caps[:, 1])
        return caps

    def refine(self, state: Any, k: int, params: PlatoonParams, u: Any, j: int, caps: Any) -> None:
        """The default refinement, then ``u_min`` behind a vehicle ``j`` that announces."""
        self.base.refine(state, k, params, u, j, caps)
        if 1 <= j < params.n_vehicles - 1:
            stop = u[:, j] <= -self.level + 1e-12
            caps[:, j + 1] = np.where(stop, params.u_min, caps[:, j + 1])


def main(argv: Sequence[str] | None = None) -> None:
    """Print each filter's cost split by time window (see the module doc)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--filters", default="cbf:brake=full;cbf", help="';'-separated --safety texts")
    ap.add_argument("--announce", default="", help="','-separated stop-announcement levels")
    args = ap.parse_args(argv)
    p = paper_platoon()
    u0 = test_leader_inputs(make_leader(p, 1.0), args.episodes, p.horizon, VALIDATION_SEED)
    ctrls = {j: lqr_controller(p, j, "P4") for j in range(1, p.n_vehicles)}
    off = rollout(p, ctrls, u0).rewards[:, :, 1:].sum(axis=2)  # (K, B)
    whole = abs(off.sum(axis=0).mean())
    filters: list[tuple[str, Any]] = [(s, parse_safety(s)) for s in args.filters.split(";") if s]
    filters += [(f"cbf+announce={a}", Announced(float(a))) for a in args.announce.split(",") if a]
    for spec, safety in filters:
        traj = rollout(p, ctrls, u0, safety=safety)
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

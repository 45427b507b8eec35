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

``--switched`` adds a filter that switches on the barrier's sign: ``cbf:brake=full`` for a
follower whose full-braking barrier is certified now (``h >= -1e-9`` m), the default filter
for the others. ``--dips`` prints, per follower, the lowest barrier ``cbf:brake=full``
reaches after the follower was first certified, over a perfect channel and under the
emergency-braking campaign's lossy one: where it dips below 0 a stateless switch hands a
follower whose proof is still running to the weaker rule.

    python studies/safety/cost_by_time.py [--episodes 200] [--filters "cbf:brake=full;cbf"]
    python studies/safety/cost_by_time.py --filters "" --announce 2.6,2.4,2.2,2.0
    python studies/safety/cost_by_time.py --filters "" --switched --dips
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from v2xplatoon.control.lqr import lqr_controller
from v2xplatoon.control.safety import SafetyFilter, parse_safety
from v2xplatoon.seeds import VALIDATION_SEED
from v2xplatoon.sim import channel as chan
from v2xplatoon.sim.evaluation import channel_start, test_leader_inputs
from v2xplatoon.sim.leader import make_leader
from v2xplatoon.sim.params import PlatoonParams, paper_platoon
from v2xplatoon.sim.rollout import iterate, rollout

LOSSY = "delay=2,loss=0.2,burst=10"
"""The emergency-braking campaign's lossy channel (docs/emergency-braking.md)."""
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


class Switched:
    """``cbf:brake=full`` where a follower's barrier is certified, the default filter
    elsewhere (module doc); an :class:`~v2xplatoon.sim.rollout.InputFilter`."""

    def __init__(self) -> None:
        self.full, self.weak = SafetyFilter(brake=math.inf), SafetyFilter()

    def bounds(self, state: Any, k: int, params: PlatoonParams, leader_u: Any = None) -> Any:
        """The full filter's caps where certified, the default's elsewhere."""
        caps = self.full.bounds(state, k, params, leader_u)
        weak = self.weak.bounds(state, k, params, leader_u)
        certified = self.full.barrier(state, params) >= -1e-9
        caps[:, 1:] = np.where(certified, caps[:, 1:], weak[:, 1:])
        return caps

    def refine(self, state: Any, k: int, params: PlatoonParams, u: Any, j: int, caps: Any) -> None:
        """The default filter's refinement for an uncertified follower ``j + 1``."""
        if 1 <= j < params.n_vehicles - 1:
            trial = caps.copy()
            self.weak.refine(state, k, params, u, j, trial)
            certified = self.full.barrier(state, params)[:, j] >= -1e-9
            caps[:, j + 1] = np.where(certified, caps[:, j + 1], trial[:, j + 1])


def barrier_dips(p: PlatoonParams, ctrls: Any, u0: Any, channel: str | None) -> Any:
    """``(N-1,)`` lowest barrier [m] of ``cbf:brake=full`` after each follower's first
    certified step (0 if it never dips), over the paper's start and ``channel``."""
    full = SafetyFilter(brake=math.inf)
    initial = None
    if channel is not None:  # the channel's draws from the keys of seed 0
        initial = channel_start(p, ctrls, chan.parse_channel(channel), u0.shape[0], 0)
    seen, low = None, None
    for k, state, _, _ in iterate(p, ctrls, u0, initial, safety=full):
        if k == p.horizon:
            break
        h = full.barrier(state, p)
        seen = h >= 0 if seen is None else seen | (h >= 0)
        dip = np.where(seen & (h < 0), h, 0.0)
        low = dip if low is None else np.minimum(low, dip)
    assert low is not None
    return low.min(axis=0)


def main(argv: Sequence[str] | None = None) -> None:
    """Print each filter's cost split by time window (see the module doc)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--filters", default="cbf:brake=full;cbf", help="';'-separated --safety texts")
    ap.add_argument("--announce", default="", help="','-separated stop-announcement levels")
    ap.add_argument("--switched", action="store_true", help="the filter switched on h's sign")
    ap.add_argument("--dips", action="store_true", help="cbf:brake=full's barrier dips")
    args = ap.parse_args(argv)
    p = paper_platoon()
    u0 = test_leader_inputs(make_leader(p, 1.0), args.episodes, p.horizon, VALIDATION_SEED)
    ctrls = {j: lqr_controller(p, j, "P4") for j in range(1, p.n_vehicles)}
    off = rollout(p, ctrls, u0).rewards[:, :, 1:].sum(axis=2)  # (K, B)
    whole = abs(off.sum(axis=0).mean())
    filters: list[tuple[str, Any]] = [(s, parse_safety(s)) for s in args.filters.split(";") if s]
    filters += [(f"cbf+announce={a}", Announced(float(a))) for a in args.announce.split(",") if a]
    filters += [("switched", Switched())] if args.switched else []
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
    if args.dips:
        for channel in (None, LOSSY):
            low = barrier_dips(p, ctrls, u0, channel)
            print(f"barrier dips after certification, {channel or 'perfect'}: {np.round(low, 3)}")


if __name__ == "__main__":
    main()

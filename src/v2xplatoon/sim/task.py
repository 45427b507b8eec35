"""One follower's control task inside a platoon: the pure core of the envs and trainers.

A :class:`VehicleTask` fixes the platoon parameters, the controlled follower
``vehicle``, its SSDP, the controllers of every other follower and the leader
input model. Its two pure functions split a coordinated step (paper Sec. IV-B)
around the controlled vehicle's decision:

* :meth:`VehicleTask.observe` - the leader's input is given, predecessors
  ``1..i-1`` decide, and the observation of vehicle ``i`` is formed;
* :meth:`VehicleTask.advance` - vehicle ``i`` applies its action, followers
  ``i+1..N-1`` decide, every vehicle moves one step and ``i``'s reward is returned.

:meth:`VehicleTask.sample_start` sweeps start states uniformly from a box, as
backward induction needs (SPEC §4 item 3).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.sim import dynamics
from v2xplatoon.sim.dynamics import PlatoonState
from v2xplatoon.sim.leader import GaussianLeader, LeaderModel
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.rollout import Controller, check_controllers, fill_inputs
from v2xplatoon.sim.ssdp import SSDP, get_ssdp

__all__ = ["StartBox", "VehicleTask", "default_controllers"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class StartBox:
    """Uniform box from which start states are swept (SPEC §4 item 3)."""

    spacing_error: tuple[float, float] = (-5.0, 5.0)
    """Range of e_p [m] for every follower."""
    speed_error: tuple[float, float] = (-3.0, 3.0)
    """Range of e_v [m/s] for every follower."""
    acc: tuple[float, float] | None = None
    """Range of the controlled vehicle's acc [m/s^2]; ``None`` = ``[acc_min, acc_max]``."""
    other_acc: tuple[float, float] | None = None
    """Range of every other vehicle's acc [m/s^2]; ``None`` = the same as ``acc``. A range
    close to what the other vehicles reach on test episodes concentrates the sweep there."""

    def __post_init__(self) -> None:
        for name in ("spacing_error", "speed_error", "acc", "other_acc"):
            lo_hi = getattr(self, name)
            if lo_hi is not None and not (len(lo_hi) == 2 and lo_hi[0] <= lo_hi[1]):
                raise ValueError(f"box.{name}: needs [low, high] with low <= high, got {lo_hi}")


def default_controllers(params: PlatoonParams, skip: int | None = None) -> dict[int, Controller]:
    """Clipped LQR on P4 information for every follower except ``skip`` (issue 2 item 4)."""
    from v2xplatoon.control.lqr import lqr_controller

    return {j: lqr_controller(params, j, "P4") for j in range(1, params.n_vehicles) if j != skip}


@dataclass(frozen=True)
class VehicleTask:
    """Follower ``vehicle`` learning on ``ssdp`` while the other followers run ``controllers``."""

    params: PlatoonParams
    vehicle: int
    ssdp: SSDP
    controllers: Mapping[int, Controller] = field(default_factory=dict)
    """Controllers of every follower other than ``vehicle``."""
    leader: LeaderModel = field(default_factory=GaussianLeader)

    def __post_init__(self) -> None:
        object.__setattr__(self, "ssdp", get_ssdp(self.ssdp))
        self.ssdp.columns(self.vehicle, self.params.n_vehicles)  # validates vehicle and SSDP
        check_controllers(self.controllers, self.params, skip=(self.vehicle,))

    @property
    def obs_dim(self) -> int:
        """Observation dimension of the controlled vehicle."""
        return self.ssdp.dim(self.vehicle, self.params.n_vehicles)

    def observe(self, state: PlatoonState, leader_u: Array, k: int) -> tuple[Array, Array]:
        """Predecessors decide at step ``k``; returns ``(u (B, N), obs (B, dim))``.

        ``leader_u`` is ``(B,)``; columns ``> i - 1`` of ``u`` are still 0.
        """
        batch = state.acc.shape[0]
        u = np.zeros((batch, self.params.n_vehicles))
        u[:, 0] = dynamics.clip_input(np.asarray(leader_u, dtype=np.float64), self.params)
        fill_inputs(state, u, k, self.controllers, range(1, self.vehicle), self.params)
        return u, self.ssdp.observe(state, u, self.vehicle)

    def advance(
        self, state: PlatoonState, u: Array, action: Array, k: int
    ) -> tuple[PlatoonState, Array, Array]:
        """Apply ``action (B,)`` for vehicle ``i``, let the rest decide, step once.

        Returns ``(next_state, reward (B,) scaled, u (B, N) applied)``.
        """
        u = u.copy()
        u[:, self.vehicle] = dynamics.clip_input(np.asarray(action, dtype=np.float64), self.params)
        fill_inputs(
            state,
            u,
            k,
            self.controllers,
            range(self.vehicle + 1, self.params.n_vehicles),
            self.params,
        )
        r = dynamics.reward(state, u, self.params)[:, self.vehicle]
        return dynamics.step(state, u, self.params), r, u

    def sample_start(self, rng: np.random.Generator, batch: int, box: StartBox) -> PlatoonState:
        """``batch`` start states with every vehicle's errors and acc uniform in ``box``."""
        n = self.params.n_vehicles
        own = box.acc if box.acc is not None else (self.params.acc_min, self.params.acc_max)
        other = box.other_acc if box.other_acc is not None else own
        e_p = rng.uniform(*box.spacing_error, size=(batch, n))
        e_v = rng.uniform(*box.speed_error, size=(batch, n))
        lo, hi = np.full(n, float(other[0])), np.full(n, float(other[1]))
        lo[self.vehicle], hi[self.vehicle] = own
        acc = rng.uniform(lo, hi, size=(batch, n))
        return dynamics.state_from_errors(e_p, e_v, acc, self.params)

    def sample_leader(self, rng: np.random.Generator, batch: int) -> Array:
        """``(batch,)`` leader inputs for one step from the leader model."""
        return self.leader.sample(rng, batch, 1)[:, 0]

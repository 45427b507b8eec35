"""Test-episode evaluation with common random numbers (paper Sec. VI; docs/model.md §11)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.memory import check_memory, evaluation_bytes
from v2xplatoon.sim import dynamics
from v2xplatoon.sim.channel import (
    ChannelConfig,
    channel_history,
    channel_links,
    init_channel,
    test_keys,
)
from v2xplatoon.sim.leader import LeaderModel, leader_preview
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.rollout import Controller, InputFilter, Trajectory, rollout
from v2xplatoon.sim.state import SimState

__all__ = [
    "EvalResult",
    "test_leader_inputs",
    "channel_start",
    "evaluate",
    "evaluate_task",
    "return_to_go",
]


def test_leader_inputs(
    leader: LeaderModel, episodes: int, horizon: int, seed: int
) -> NDArray[np.float64]:
    """The ``(episodes, horizon + H)`` leader inputs of the test set ``seed`` (``H`` the
    leader's preview, :func:`~.leader.leader_preview`; usually 0).

    Every controller and SSDP evaluated with the same ``seed`` sees the same
    inputs (common random numbers), so their returns are paired.
    """
    if episodes < 1:
        raise ValueError(f"episodes: must be >= 1, got {episodes}")
    if seed < 0:
        raise ValueError(f"seed: must be an integer >= 0, got {seed}")
    return leader.sample(np.random.default_rng(seed), episodes, horizon)


@dataclass(frozen=True)
class EvalResult:
    """Performance of one vehicle over a test set."""

    vehicle: int
    returns: NDArray[np.float64]
    """Scaled return per episode, ``(episodes,)``."""
    trajectory: Trajectory = field(repr=False)
    seed: int = 0

    def summary(self) -> dict[str, Any]:
        """``mean``, ``std`` (across episodes), ``episodes``, safety and string stability."""
        out = self.trajectory.summary(self.vehicle)
        out.update(vehicle=self.vehicle, seed=self.seed)
        return out


def evaluate(
    params: PlatoonParams,
    controllers: Mapping[int, Controller],
    vehicle: int,
    leader: LeaderModel,
    episodes: int = 200,
    seed: int = 0,
    channel: ChannelConfig | None = None,
    safety: InputFilter | None = None,
) -> EvalResult:
    """Roll out ``episodes`` noise-free test episodes and score follower ``vehicle``.

    Under a ``channel`` its draws come from the test seed's own child seed
    (:func:`~.channel.test_keys`): every controller sees the same losses and delays.
    ``safety`` filters every follower's input (docs/safety.md); the summary then reports
    its interventions.
    """
    if episodes >= 1:  # before allocating (test_leader_inputs rejects episodes < 1)
        check_memory(
            f"episodes = {episodes} (x {params.horizon} steps, {params.n_vehicles} vehicles)",
            evaluation_bytes(episodes, params.horizon, params.n_vehicles),
        )
    inputs = test_leader_inputs(leader, episodes, params.horizon, seed)
    initial = (
        None if channel is None else channel_start(params, controllers, channel, episodes, seed)
    )
    traj = rollout(params, controllers, inputs, initial, leader_preview(leader), safety)
    return EvalResult(vehicle, traj.returns(vehicle), traj, seed)


def channel_start(
    params: PlatoonParams,
    controllers: Mapping[int, Controller],
    channel: ChannelConfig,
    episodes: int,
    seed: int,
    vehicles: dynamics.PlatoonState | None = None,
) -> SimState:
    """The start state of ``episodes`` test episodes with ``channel``'s state on the links
    ``controllers`` read, its draws from ``seed``'s child seed (:func:`~.channel.test_keys`).
    ``vehicles``: the physical start, fields ``(episodes, N)``; default the paper's."""
    if vehicles is None:
        vehicles = dynamics.initial_state(params, episodes)
    links = channel_links(params.n_vehicles, controllers)
    history = channel_history(params.n_vehicles, controllers)
    keys = test_keys(seed, episodes)
    return SimState(vehicles, init_channel(channel, vehicles, keys, links=links, history=history))


def evaluate_task(
    task: Any,
    controller: Controller,
    episodes: int = 200,
    seed: int = 0,
    safety: InputFilter | None = None,
) -> EvalResult:
    """Evaluate ``controller`` as the controlled follower of a :class:`~.task.VehicleTask`
    (the task's other followers, leader model and channel unchanged); ``safety`` filters
    every follower's input (default the task's own filter, ``task.safety``)."""
    ctrls = {**task.controllers, task.vehicle: controller}
    if safety is None:
        safety = getattr(task, "safety", None)
    channel = getattr(task, "channel", None)
    return evaluate(task.params, ctrls, task.vehicle, task.leader, episodes, seed, channel, safety)


@dataclass(frozen=True)
class _FromStep:
    """``inner`` asked at decision ``k + start`` when a roll-out starting at step ``start``
    asks at ``k``."""

    inner: Controller
    start: int

    @property
    def ssdp(self) -> Any:
        return self.inner.ssdp

    def act(self, obs: NDArray[np.float64], k: int) -> NDArray[np.float64]:
        return self.inner.act(obs, k + self.start)


def return_to_go(
    params: PlatoonParams,
    controllers: Mapping[int, Controller],
    vehicle: int,
    leader_inputs: NDArray[np.float64],
    start: int,
    state: dynamics.PlatoonState,
    preview: int = 0,
) -> NDArray[np.float64]:
    """``(B,)`` scaled return of ``vehicle`` over steps ``start..K-1`` from ``state`` (fields
    ``(B, N)``, the platoon at step ``start``), the leader driving ``leader_inputs[:, start:]``
    of its ``(B, K + preview)`` inputs (``preview``: the planned inputs it broadcasts);
    every controller is asked at the true decision index."""
    if not 0 <= start < params.horizon:
        raise ValueError(f"start: must be a decision step in 0..{params.horizon - 1}, got {start}")
    shifted = {j: _FromStep(c, start) for j, c in controllers.items()}
    rest = np.asarray(leader_inputs, dtype=np.float64)[:, start:]
    traj = rollout(params, shifted, rest, SimState(state), preview)
    return traj.returns(vehicle)

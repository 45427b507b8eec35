"""The two scenarios of the paper as :class:`~v2xplatoon.sim.task.VehicleTask` factories.

``two-vehicle`` (paper Sec. VI-B): follower 1 behind a leader whose input is
Gaussian. ``platoon`` (Sec. VI-C): the 5-follower platoon of Table 5, every
follower but the controlled one on clipped LQR with P4 information unless given
other controllers. The envs, the training runs and the experiments build their
tasks here, so a scenario's defaults are written once.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from v2xplatoon.control.lqr import default_controllers
from v2xplatoon.sim.channel import ChannelConfig, observed_ssdp
from v2xplatoon.sim.leader import LeaderModel, make_leader, parse_leader
from v2xplatoon.sim.params import PlatoonParams, paper_platoon, two_vehicle
from v2xplatoon.sim.rollout import Controller, InputFilter
from v2xplatoon.sim.ssdp import SSDP
from v2xplatoon.sim.task import VehicleTask

__all__ = ["SCENARIOS", "scenario_params", "make_task"]

SCENARIOS = ("two-vehicle", "platoon")


def scenario_params(scenario: str) -> PlatoonParams:
    """The paper's parameters of ``scenario`` (docs/model.md §9)."""
    if scenario not in SCENARIOS:
        raise ValueError(f"scenario: must be one of {list(SCENARIOS)}, got {scenario!r}")
    return two_vehicle() if scenario == "two-vehicle" else paper_platoon()


def make_task(
    scenario: str = "two-vehicle",
    ssdp: str | SSDP | None = None,
    vehicle: int | None = None,
    params: PlatoonParams | None = None,
    controllers: Mapping[int, Controller] | None = None,
    leader_std: float = 1.0,
    leader: LeaderModel | str | None = None,
    channel: ChannelConfig | None = None,
    safety: InputFilter | None = None,
) -> VehicleTask:
    """Build the :class:`VehicleTask` behind the envs.

    Defaults: two-vehicle -> vehicle 1 on P3; platoon -> vehicle 4 on P4, every
    other follower on clipped LQR with P4 information. ``channel`` (docs/channel.md;
    text is read by :func:`~v2xplatoon.sim.channel.parse_channel`) puts every vehicle's
    V2X fields through a channel; the controlled vehicle observes
    :func:`~v2xplatoon.sim.channel.observed_ssdp` of ``ssdp`` (its age variant under
    ``age=on``). ``leader`` is a LeaderModel or a spec read by
    :func:`~v2xplatoon.sim.leader.parse_leader` (``"gauss-markov:rho=0.9,std=1"``,
    docs/leaders.md); default the i.i.d. Gaussian of std ``leader_std``. ``safety`` (an
    input filter, e.g. :func:`~v2xplatoon.control.safety.parse_safety`'s) filters every
    follower's input in the task's steps (docs/safety.md §8).
    """
    if channel is not None and not isinstance(channel, ChannelConfig):
        raise TypeError(
            f"channel: needs a ChannelConfig (text: parse_channel), got {type(channel).__name__}"
        )
    if params is None:
        params = scenario_params(scenario)
    elif scenario not in SCENARIOS:
        raise ValueError(f"scenario: must be one of {list(SCENARIOS)}, got {scenario!r}")
    if vehicle is None:
        vehicle = 1 if scenario == "two-vehicle" else min(4, params.n_vehicles - 1)
    if ssdp is None:
        ssdp = "P3" if scenario == "two-vehicle" else "P4"
    if not isinstance(vehicle, int | np.integer) or not 1 <= vehicle < params.n_vehicles:
        raise ValueError(
            f"vehicle: must be a follower index in 1..{params.n_vehicles - 1}, got {vehicle!r}"
        )
    others = dict(controllers) if controllers is not None else default_controllers(params, vehicle)
    if isinstance(leader, str):
        leader = parse_leader(leader, params)
    lead = leader if leader is not None else make_leader(params, leader_std)
    observed = observed_ssdp(ssdp, channel)
    return VehicleTask(params, int(vehicle), observed, others, lead, channel, safety)

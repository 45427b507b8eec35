"""Tasks and evaluations whose leader drives a speed profile (docs/driving.md).

:func:`profile_task` is :func:`~v2xplatoon.scenarios.make_task` with the leader on a
drive cycle or manoeuvre: the episode lasts the profile (``K = duration / T``), starts
at the profile's first speed with the platoon in formation, and every follower other
than the controlled one runs the stationary clipped LQR(P4) (docs/driving.md §4). The
CLI (``evaluate --leader-profile``) and the Gymnasium envs (``leader_profile=``) use it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from v2xplatoon.control.deploy import platoon_controllers
from v2xplatoon.scenarios import make_task, scenario_params
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.profiles import PROFILE_STANDSTILL, LeaderDrive, leader_drive
from v2xplatoon.sim.rollout import Controller, InputFilter
from v2xplatoon.sim.ssdp import SSDP
from v2xplatoon.sim.task import VehicleTask

__all__ = ["profile_task"]


def profile_task(
    scenario: str,
    leader_profile: str | Path,
    ssdp: str | SSDP | None = None,
    vehicle: int | None = None,
    params: PlatoonParams | None = None,
    controllers: Mapping[int, Controller] | None = None,
    at_rest: bool = True,
    standstill_mode: str | None = PROFILE_STANDSTILL,
    **unused: Any,
) -> tuple[VehicleTask, LeaderDrive]:
    """``(task, drive)``: the scenario's task with the leader driving ``leader_profile``.

    ``leader_profile`` is a built-in name (``v2xplatoon.sim.profiles.PROFILE_NAMES``) or
    a CSV file (time [s], speed [m/s]). ``params`` default to the scenario's; their
    horizon and initial speed are replaced by the profile's (and the initial errors by
    zero when ``at_rest``) and their ``standstill_mode`` by ``standstill_mode`` (default
    ``"hold"``; ``None`` keeps ``params``'). ``leader_std``/``leader`` are not accepted with
    a profile.
    """
    clash = sorted(set(unused) & {"leader", "leader_std"})
    if clash:
        raise ValueError(f"leader_profile: cannot be combined with {clash}")
    if unused:
        raise ValueError(f"profile_task: unknown argument(s) {sorted(unused)}")
    base = params if params is not None else scenario_params(scenario)
    p, drive = leader_drive(leader_profile, base, at_rest, standstill_mode)
    if controllers is None:
        own = vehicle
        if own is None:  # make_task's default follower
            own = 1 if scenario == "two-vehicle" else min(4, p.n_vehicles - 1)
        controllers = platoon_controllers("lqr", p, "P4", skip=(own,))
    task = make_task(
        scenario,
        ssdp=ssdp,
        vehicle=vehicle,
        params=p,
        controllers=controllers,
        leader=drive.leader(),
    )
    return task, drive


def evaluate_profile(
    scenario: str,
    leader_profile: str | Path,
    controller: str,
    ssdp: str | None = None,
    vehicle: int | None = None,
    standstill_mode: str = PROFILE_STANDSTILL,
    safety: InputFilter | None = None,
) -> dict[str, Any]:
    """One episode of ``leader_profile`` with reference ``controller`` on the controlled
    follower; the summary of :func:`~v2xplatoon.sim.evaluation.evaluate_task` plus the
    driving metrics of every follower and how the leader tracks the profile.
    ``standstill_mode``: docs/model.md §5; ``safety`` filters every follower's input
    (docs/safety.md), its interventions are in the summary.

    ``controller`` uses its long-episode form when it has one (``lqr``: stationary gains;
    :data:`~v2xplatoon.control.deploy.LONG_EPISODE_CONTROLLERS`), else the registry's.
    """
    import time

    from v2xplatoon.control.deploy import LONG_EPISODE_CONTROLLERS
    from v2xplatoon.control.registry import make_task_controller
    from v2xplatoon.sim.evaluation import evaluate_task
    from v2xplatoon.sim.metrics import driving_metrics, per_vehicle_rows

    task, drive = profile_task(
        scenario, leader_profile, ssdp=ssdp, vehicle=vehicle, standstill_mode=standstill_mode
    )
    if controller in LONG_EPISODE_CONTROLLERS:
        ctrl = LONG_EPISODE_CONTROLLERS[controller](task.params, task.vehicle, task.ssdp, {})
    else:
        ctrl = make_task_controller(controller, task, 1.0)
    start = time.perf_counter()
    res = evaluate_task(task, ctrl, episodes=1, seed=0, safety=safety)
    wall = time.perf_counter() - start
    metrics = driving_metrics(res.trajectory, task.params)
    out = {
        "controller": controller,
        "scenario": scenario,
        "ssdp": task.ssdp.name,
        **res.summary(),
        "profile": drive.name,
        "steps": drive.horizon,
        "dt": drive.dt,
        "leader": drive.tracking(),
        "wall_s": wall,
        "vehicles": per_vehicle_rows(metrics),
        "standstill_mode": task.params.standstill_mode,
    }
    if safety is not None:
        spec = getattr(safety, "spec", None)
        out["safety"] = spec() if callable(spec) else type(safety).__name__
    return _finite_or_none(out)


def _finite_or_none(value: Any) -> Any:
    """``value`` with every non-finite float replaced by ``None`` (valid JSON)."""
    if isinstance(value, dict):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite_or_none(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value

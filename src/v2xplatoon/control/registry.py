"""Registry of reference controllers selectable by name (``--controller`` in the CLI).

A factory takes ``(params, vehicle, ssdp, context)`` and returns a
:class:`~v2xplatoon.sim.rollout.Controller` for follower ``vehicle`` acting on
``ssdp``. ``context`` carries what some controllers need: the controllers of
the other followers (``"others"``: ``dict[int, Controller]``) and the leader's
input standard deviation (``"leader_std"``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from v2xplatoon.control.lqr import lqr_controller
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.rollout import Controller
from v2xplatoon.sim.ssdp import SSDP

__all__ = [
    "ControllerFactory",
    "CONTROLLERS",
    "register_controller",
    "make_controller",
    "make_task_controller",
]

ControllerFactory = Callable[[PlatoonParams, int, SSDP, Mapping[str, Any]], Controller]

CONTROLLERS: dict[str, tuple[ControllerFactory, str]] = {}
"""name -> (factory, one-line description)."""


def register_controller(
    name: str, description: str
) -> Callable[[ControllerFactory], ControllerFactory]:
    """Decorator adding a controller factory to :data:`CONTROLLERS`."""

    def deco(fn: ControllerFactory) -> ControllerFactory:
        CONTROLLERS[name] = (fn, description)
        return fn

    return deco


def make_controller(
    name: str,
    params: PlatoonParams,
    vehicle: int,
    ssdp: SSDP,
    context: Mapping[str, Any] | None = None,
) -> Controller:
    """Build controller ``name``; ``ValueError`` lists the registered names when unknown."""
    if name not in CONTROLLERS:
        raise ValueError(
            f"controller: unknown controller {name!r}; available: {sorted(CONTROLLERS)}"
        )
    return CONTROLLERS[name][0](params, vehicle, ssdp, context or {})


def make_task_controller(name: str, task: Any, leader_std: float) -> Controller:
    """Controller ``name`` for the controlled follower of a VehicleTask; its context holds
    the task's other followers and ``leader_std``."""
    context = {"others": dict(task.controllers), "leader_std": leader_std}
    return make_controller(name, task.params, task.vehicle, task.ssdp, context)


@register_controller(
    "lqr",
    "clipped finite-horizon LQR on the predecessor-follower state "
    "(optimal for P2/P3; P3 gains on the shared columns otherwise)",
)
def _lqr(params: PlatoonParams, vehicle: int, ssdp: SSDP, context: Mapping[str, Any]) -> Controller:
    return lqr_controller(params, vehicle, ssdp)


@register_controller("zero", "u = 0 at every step (the myopic policy; a floor)")
def _zero(
    params: PlatoonParams, vehicle: int, ssdp: SSDP, context: Mapping[str, Any]
) -> Controller:
    import numpy as np

    from v2xplatoon.control.lqr import LinearController

    gains = np.zeros((params.horizon, ssdp.dim(vehicle, params.n_vehicles)))
    return LinearController(ssdp, vehicle, gains, params.u_min, params.u_max, name="zero")

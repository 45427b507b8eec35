"""Registry of reference controllers selectable by name (``--controller`` in the CLI).

:data:`CONTROLLERS` is an explicit table: every built-in controller is listed
below, and nothing registers itself when a module is imported. A factory takes
``(params, vehicle, ssdp, context)`` and returns a
:class:`~v2xplatoon.sim.rollout.Controller` for follower ``vehicle`` acting on
``ssdp``. ``context`` carries what some controllers need:

* ``"others"``: ``dict[int, Controller]``, the other followers' controllers
  (lqr-full, optimal-linear; default clipped LQR(P4));
* ``"leader_std"``: ``float``, std of the leader's input [m/s^2] (optimal-linear; default 1);
* ``"leader"``: the task's :class:`~v2xplatoon.sim.leader.LeaderModel` (lqr-full,
  optimal-linear): under a leader with memory lqr-full is the exact LQR of the state
  augmented with the leader's and optimal-linear the linear feedback fitted on the clipped
  problem (docs/leaders.md §5); under an i.i.d. Gaussian one (or none) both are today's;
* ``"delay"``: ``int``, a fixed V2X delay [steps] without loss (optimal-linear under an
  i.i.d. leader: the exact optimum under the delay, docs/channel.md §7; default 0);
* ``"mpc_horizon"``: ``int``, prediction horizon (mpc; default 20);
* ``"cacc_gains"``: :class:`~v2xplatoon.control.cacc.CACCGains` (cacc, cacc-plf).

What each built-in computes is described in docs/references.md (§10: this
registry). Add your own with :func:`register_controller`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from v2xplatoon.control.cacc import PLF_DEFAULT, PLOEG_2011, cacc_controller
from v2xplatoon.control.clipped_fit import fitted_linear_controller
from v2xplatoon.control.leader_process import LeaderProcess, is_memoryless, leader_process
from v2xplatoon.control.lqr import LinearController, lqr_controller
from v2xplatoon.control.lqr_full import lqr_full_controller
from v2xplatoon.control.mpc import mpc_controller
from v2xplatoon.control.optimal_linear import optimal_linear_controller
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.rollout import Controller
from v2xplatoon.sim.ssdp import SSDP

__all__ = [
    "CONTROLLERS",
    "ControllerFactory",
    "make_controller",
    "make_task_controller",
    "register_controller",
]

ControllerFactory = Callable[[PlatoonParams, int, SSDP, Mapping[str, Any]], Controller]


def _lqr(params: PlatoonParams, vehicle: int, ssdp: SSDP, context: Mapping[str, Any]) -> Controller:
    return lqr_controller(params, vehicle, ssdp)


def _process(params: PlatoonParams, context: Mapping[str, Any]) -> LeaderProcess | None:
    """The context leader's process, or ``None`` where today's i.i.d. references apply."""
    leader = context.get("leader")
    return None if leader is None or is_memoryless(leader) else leader_process(leader, params)


def _lqr_full(
    params: PlatoonParams, vehicle: int, ssdp: SSDP, context: Mapping[str, Any]
) -> Controller:
    process = _process(params, context)
    return lqr_full_controller(params, vehicle, ssdp, context.get("others"), process)


def _optimal_linear(
    params: PlatoonParams, vehicle: int, ssdp: SSDP, context: Mapping[str, Any]
) -> Controller:
    leader = context.get("leader")
    if leader is not None and not is_memoryless(leader):
        return fitted_linear_controller(params, vehicle, ssdp, leader, context.get("others"))
    leader_std = float(context.get("leader_std", 1.0))
    delay = int(context.get("delay", 0))
    others = context.get("others")
    return optimal_linear_controller(params, vehicle, ssdp, others, leader_std, delay=delay)


def _mpc(params: PlatoonParams, vehicle: int, ssdp: SSDP, context: Mapping[str, Any]) -> Controller:
    return mpc_controller(params, vehicle, ssdp, int(context.get("mpc_horizon", 20)))


def _cacc(
    params: PlatoonParams, vehicle: int, ssdp: SSDP, context: Mapping[str, Any]
) -> Controller:
    return cacc_controller(params, vehicle, ssdp, context.get("cacc_gains", PLOEG_2011))


def _cacc_plf(
    params: PlatoonParams, vehicle: int, ssdp: SSDP, context: Mapping[str, Any]
) -> Controller:
    if (0, "u") not in ssdp.columns(vehicle, params.n_vehicles):
        raise ValueError(f"cacc-plf: ssdp {ssdp.name} does not observe the leader's input u[0]")
    return cacc_controller(params, vehicle, ssdp, context.get("cacc_gains", PLF_DEFAULT))


def _zero(
    params: PlatoonParams, vehicle: int, ssdp: SSDP, context: Mapping[str, Any]
) -> Controller:
    gains = np.zeros((params.horizon, ssdp.dim(vehicle, params.n_vehicles)))
    return LinearController(ssdp, vehicle, gains, params.u_min, params.u_max, name="zero")


CONTROLLERS: dict[str, tuple[ControllerFactory, str]] = {
    "lqr": (
        _lqr,
        "clipped finite-horizon LQR on the predecessor-follower state "
        "(optimal for P2/P3; P3 gains on the shared columns otherwise)",
    ),
    "lqr-full": (
        _lqr_full,
        "exact LQR on a full-information SSDP (P5, P6, P3) given the "
        "other followers' linear controllers (context 'others', "
        "default clipped LQR(P4)), clipped",
    ),
    "optimal-linear": (
        _optimal_linear,
        "time-varying linear feedback maximising the exact "
        "expected return on any SSDP (context 'others', "
        "'leader_std'; under a fixed delay 'delay'), clipped",
    ),
    "mpc": (
        _mpc,
        "certainty-equivalent constrained MPC on the predecessor-follower "
        "model (context 'mpc_horizon', default 20)",
    ),
    "cacc": (
        _cacc,
        "classical PF CACC: PD on the spacing error + predecessor input "
        "feed-forward, Ploeg et al. 2011 gains (context 'cacc_gains')",
    ),
    "cacc-plf": (
        _cacc_plf,
        "PLF CACC: as 'cacc' with the feed-forward split between "
        "predecessor and leader input (needs u of the leader, e.g. PLF)",
    ),
    "zero": (_zero, "u = 0 at every step (the myopic policy; a floor)"),
}
"""name -> (factory, one-line description), in the order ``v2xplatoon controllers list`` shows."""


def register_controller(
    name: str, description: str, factory: ControllerFactory, overwrite: bool = False
) -> ControllerFactory:
    """Add ``factory`` to :data:`CONTROLLERS` under ``name``; returns ``factory``.

    Refuses to replace an existing name (a built-in included) unless ``overwrite``.
    """
    if not (isinstance(name, str) and name):
        raise ValueError(f"controller: name must be a non-empty string, got {name!r}")
    if not callable(factory):
        raise ValueError(f"controller {name!r}: factory must be callable, got {factory!r}")
    if name in CONTROLLERS and not overwrite:
        raise ValueError(f"controller: {name!r} is already registered (pass overwrite=True)")
    CONTROLLERS[name] = (factory, description)
    return factory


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
    the task's other followers, its leader model, ``leader_std`` and its channel's fixed
    delay where nothing is lost."""
    ch = task.channel
    delay = ch.fixed_delay if ch is not None and ch.loss == 0.0 else None
    context = {
        "others": dict(task.controllers),
        "leader_std": leader_std,
        "leader": task.leader,
        "delay": delay or 0,
    }
    return make_controller(name, task.params, task.vehicle, task.ssdp, context)

"""Frozen, validated platoon parameters (paper Tables 1 and 5; docs/model.md §9).

Every physical constant carries its unit. Two presets reproduce the paper's
scenarios: :func:`two_vehicle` (Sec. VI-B) and :func:`paper_platoon`
(Sec. VI-C, Table 5).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "PlatoonParams",
    "two_vehicle",
    "paper_platoon",
    "PRESETS",
    "from_dict",
    "reject_unknown_keys",
    "STANDSTILL_MODES",
]

STANDSTILL_MODES = ("none", "hold")
"""Values of :attr:`PlatoonParams.standstill_mode` (docs/model.md §5)."""


def reject_unknown_keys(cls: type, data: Mapping[str, Any], where: str) -> None:
    """Raise ``ValueError`` naming every key of ``data`` that ``cls`` has no field for."""
    allowed = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; allowed keys are {sorted(allowed)}")


@dataclass(frozen=True)
class PlatoonParams:
    """Parameters of a longitudinal platoon of ``N`` vehicles (vehicle 0 leads).

    Per-vehicle tuples have length ``N``; the leader's entries of ``time_gap``
    and ``standstill`` are unused (it has no predecessor).
    """

    driveline_tau: tuple[float, ...] = (0.45, 0.5)
    """Driveline time constant tau_i of each vehicle [s] (eq4); > 0."""
    time_gap: tuple[float, ...] = (0.3, 0.3)
    """Desired time gap h_i of the constant time-headway policy [s] (eq6); >= 0."""
    standstill: tuple[float, ...] = (2.0, 2.0)
    """Standstill distance r_i [m] (eq6); only used for absolute positions."""
    length: tuple[float, ...] = (4.0, 4.0)
    """Vehicle length L_i [m] (eq5); only used for absolute positions."""
    dt: float = 0.1
    """Time step T [s] of the forward-Euler discretisation; > 0 and <= every
    ``driveline_tau`` (the discretised eq4 overshoots for T > tau)."""
    horizon: int = 100
    """Decisions per episode K (k = 0..K-1); >= 1."""
    u_min: float = -2.6
    """Lower bound on the control input [m/s^2] (eq44)."""
    u_max: float = 2.6
    """Upper bound on the control input [m/s^2] (eq44)."""
    acc_min: float = -2.6
    """Lower bound on the acceleration [m/s^2] (eq43)."""
    acc_max: float = 2.6
    """Upper bound on the acceleration [m/s^2] (eq43)."""
    alpha: float = 0.1
    """Weight of the squared speed error in the reward (eq13); >= 0."""
    beta: float = 0.1
    """Weight of the squared control input in the reward (eq13); >= 0."""
    reward_scale: float = 5e-3
    """Factor applied to rewards and reported returns (paper Table 2); > 0."""
    initial_error: tuple[float, float, float] = (2.5, 2.5, 0.0)
    """Every follower's initial [e_p [m], e_v [m/s], acc [m/s^2]]."""
    initial_speed: float = 20.0
    """Leader's initial speed [m/s]; only used for absolute positions."""
    leader_acc0: float = 0.0
    """Leader's initial acceleration [m/s^2]."""
    standstill_mode: str = "none"
    """What a vehicle does at 0 m/s (docs/model.md §5): ``"none"``, the paper's linear model
    (speeds may turn negative: a car braking to a stop reverses), or ``"hold"``, a vehicle
    reaching 0 m/s stays there (acc 0) until its command turns positive; one of
    ``STANDSTILL_MODES``."""
    name: str = field(default="custom", compare=False)
    """Human-readable label (not part of equality)."""

    def __post_init__(self) -> None:
        n = len(self.driveline_tau)
        if n < 2:
            raise ValueError(f"driveline_tau: a platoon needs N >= 2 vehicles, got N = {n}")
        for fname in ("time_gap", "standstill", "length"):
            if len(getattr(self, fname)) != n:
                raise ValueError(
                    f"{fname}: needs one entry per vehicle (N = {n}), "
                    f"got {len(getattr(self, fname))}"
                )
        for i, tau in enumerate(self.driveline_tau):
            if not (math.isfinite(tau) and tau > 0):
                raise ValueError(f"driveline_tau[{i}]: must be > 0 [s], got {tau}")
        for i, h in enumerate(self.time_gap):
            if not (math.isfinite(h) and h >= 0):
                raise ValueError(f"time_gap[{i}]: must be >= 0 [s], got {h}")
        _positive("dt", self.dt)
        for i, tau in enumerate(self.driveline_tau):
            # forward Euler of eq4: acc_{k+1} = (1 - T/tau) acc_k + (T/tau) u_k; with T > tau
            # the factor 1 - T/tau < 0 makes acc overshoot u and alternate in sign each step
            # (unstable for T > 2 tau). T = tau (acc = u after one step) stays allowed: the
            # paper's platoon has tau_4 = 0.1 s = T (Table 5).
            if self.dt > tau:
                raise ValueError(
                    f"dt: must be <= every driveline_tau (the Euler step of eq4 overshoots "
                    f"for T > tau), got dt = {self.dt} s > driveline_tau[{i}] = {tau} s"
                )
        _positive("reward_scale", self.reward_scale)
        if not isinstance(self.horizon, int | np.integer) or self.horizon < 1:
            raise ValueError(f"horizon: must be an integer >= 1, got {self.horizon!r}")
        if not self.u_min < self.u_max:
            raise ValueError(f"u_min/u_max: need u_min < u_max, got {self.u_min}, {self.u_max}")
        if not self.acc_min < self.acc_max:
            raise ValueError(
                f"acc_min/acc_max: need acc_min < acc_max, got {self.acc_min}, {self.acc_max}"
            )
        for fname in ("alpha", "beta"):
            v = getattr(self, fname)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{fname}: must be >= 0, got {v}")
        if len(self.initial_error) != 3:
            raise ValueError("initial_error: needs [e_p, e_v, acc]")
        for fname in ("standstill", "length"):
            if any(not math.isfinite(x) for x in getattr(self, fname)):
                raise ValueError(f"{fname}: entries must be finite")
        if self.standstill_mode not in STANDSTILL_MODES:
            raise ValueError(
                f"standstill_mode: must be one of {list(STANDSTILL_MODES)}, "
                f"got {self.standstill_mode!r}"
            )

    @property
    def n_vehicles(self) -> int:
        """Number of vehicles N, leader included."""
        return len(self.driveline_tau)

    def replace(self, **changes: Any) -> PlatoonParams:
        """Return a copy with ``changes`` applied (validated again)."""
        reject_unknown_keys(PlatoonParams, changes, "PlatoonParams")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """JSON/TOML-ready dict (tuples become lists). ``standstill_mode`` is left out when it
        is the paper's ``"none"``, so records written before the option keep their bytes."""
        out = {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()
        }
        if out["standstill_mode"] == "none":
            del out["standstill_mode"]
        return out


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name}: must be > 0, got {value}")


def from_dict(data: Mapping[str, Any]) -> PlatoonParams:
    """Build parameters from a dict (e.g. a TOML table); unknown keys are rejected."""
    reject_unknown_keys(PlatoonParams, data, "params")
    conv = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    return PlatoonParams(**conv)  # type: ignore[arg-type]


def two_vehicle(**changes: Any) -> PlatoonParams:
    """The paper's two-vehicle scenario (Sec. VI-B): tau_0 = 0.45 s, tau_1 = 0.5 s,
    initial follower state [2.5, 2.5, 0]."""
    base = PlatoonParams(name="two-vehicle")
    return base.replace(**changes) if changes else base


def paper_platoon(**changes: Any) -> PlatoonParams:
    """The paper's platoon (Sec. VI-C, Table 5): leader + 5 followers with
    tau = 0.45, 0.5, 0.25, 0.2, 0.1, 0.3 s and initial follower state [1.5, -1, 0]."""
    n = 6
    base = PlatoonParams(
        driveline_tau=(0.45, 0.5, 0.25, 0.2, 0.1, 0.3),
        time_gap=(0.3,) * n,
        standstill=(2.0,) * n,
        length=(4.0,) * n,
        initial_error=(1.5, -1.0, 0.0),
        name="platoon",
    )
    return base.replace(**changes) if changes else base


PRESETS = {"two-vehicle": two_vehicle, "platoon": paper_platoon}
"""Scenario presets by CLI name."""

"""Graceful degradation under message loss: fall back to on-board control (docs/channel.md §10).

Under a V2X channel (docs/channel.md) a follower's V2X fields are the newest messages it
holds, possibly old. :class:`FallbackController` wraps a controller that reads V2X
fields (the *primary*) and an on-board-only controller (P1's own ``[e_p, e_v, acc]``):
per episode of the batch it decides every step which one acts, from the ages of the
messages the primary reads (hysteresis, :func:`fallback_step`):

* V2X mode -> on-board when the newest message of some sender the primary reads is older
  than ``age`` steps;
* on-board -> V2X once every such message has been at most ``age`` steps old for ``back``
  consecutive steps.

The on-board law of a reference controller is constant time-headway ACC
(:func:`acc_controller`: CACC without the feed-forward, on the gap error and its rate
from on-board sensors); a learned controller falls back to a P1 policy where the run has
one. The wrapper observes the age variant of the primary's SSDP (its age columns clipped
at ``max(age + 1, the primary's clip)``, so "older than ``age``" is visible) and hands the
primary exactly the observation it was built for, so without a channel (every age 0) it
acts as the primary does (to the rounding of a product on the copied observation).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.control.cacc import PLOEG_2011, CACCGains, cacc_controller
from v2xplatoon.control.lqr import LinearController
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.rollout import Controller
from v2xplatoon.sim.ssdp import SSDP, get_ssdp, with_age, without_age

__all__ = [
    "DEFAULT_BACK",
    "ONBOARD",
    "FallbackConfig",
    "parse_fallback",
    "fallback_step",
    "fallback_modes",
    "acc_controller",
    "reads_v2x",
    "FallbackController",
    "onboard_reference",
    "with_fallback",
]

Array = NDArray[np.float64]

DEFAULT_BACK = 1
"""Default ``back`` [steps]: chosen on the validation seed (docs/channel.md §10)."""

ONBOARD = ("auto", "acc", "p1")
"""On-board laws: ``auto`` (a P1 policy for a learned controller when the run has one, else
ACC), ``acc`` (:func:`acc_controller`), ``p1`` (the same controller on P1: the reference
built on P1, or the run's P1 policy)."""

_KEYS = ("age", "back", "onboard")


@dataclass(frozen=True)
class FallbackConfig:
    """When to fall back to on-board control, and to which law."""

    age: int
    """Threshold ``N`` [steps], >= 1: fall back when a message the controller reads is older."""
    back: int = DEFAULT_BACK
    """Hysteresis ``M`` [steps], >= 1: switch back after ``M`` consecutive fresh steps."""
    onboard: str = "auto"
    """The on-board law, one of :data:`ONBOARD`."""

    def __post_init__(self) -> None:
        for name in ("age", "back"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise ValueError(f"fallback.{name}: must be an integer >= 1 [steps], got {v!r}")
        if self.onboard not in ONBOARD:
            raise ValueError(
                f"fallback.onboard: must be one of {list(ONBOARD)}, got {self.onboard!r}"
            )

    def spec(self) -> str:
        """The ``--fallback`` text of this config (:func:`parse_fallback` reads it back)."""
        return f"age={self.age},back={self.back},onboard={self.onboard}"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        return dataclasses.asdict(self)


def parse_fallback(text: str | None) -> FallbackConfig | None:
    """``"age=N[,back=M][,onboard=acc|p1|auto]"`` -> :class:`FallbackConfig` (``None`` -> ``None``).

    Errors are one line naming the field, e.g. ``fallback.age: must be an integer >= 1
    [steps], got 0`` or ``fallback: unknown key 'ag'; allowed: ['age', 'back', 'onboard']``.
    """
    if text is None:
        return None
    values: dict[str, Any] = {}
    for part in text.split(","):
        key, sep, val = part.strip().partition("=")
        key, val = key.strip(), val.strip()
        if key not in _KEYS:
            raise ValueError(f"fallback: unknown key {key!r}; allowed: {list(_KEYS)}")
        if not sep or not val:
            raise ValueError(f"fallback.{key}: needs a value ({key}=...)")
        if key in values:
            raise ValueError(f"fallback.{key}: given twice")
        if key == "onboard":
            values[key] = val
            continue
        try:
            values[key] = int(val)
        except ValueError:
            raise ValueError(
                f"fallback.{key}: must be an integer >= 1 [steps], got {val!r}"
            ) from None
    if "age" not in values:
        raise ValueError("fallback.age: missing; e.g. --fallback age=3 (threshold [steps])")
    return FallbackConfig(**values)


def fallback_step(
    active: NDArray[np.bool_], fresh: NDArray[np.int64], stale: NDArray[np.bool_], back: int
) -> tuple[NDArray[np.bool_], NDArray[np.int64]]:
    """One step of the hysteresis, per episode ``(B,)``.

    ``active``: on-board mode before the step; ``fresh``: consecutive steps with every
    needed message at most ``age`` old before it; ``stale``: whether some needed message
    is older now. Returns ``(active, fresh)`` of this step: on-board when stale, or when it
    was on-board and has been fresh for fewer than ``back`` steps.
    """
    fresh = np.where(stale, 0, fresh + 1)
    return stale | (active & (fresh < back)), fresh


def fallback_modes(ages: Array, age: int, back: int) -> NDArray[np.bool_]:
    """On-board mode ``(K, B)`` for a sequence of the largest needed age ``(K, B)`` [steps],
    starting in V2X mode (what :class:`FallbackController` decides step by step)."""
    ages = np.asarray(ages)
    active = np.zeros(ages.shape[1:], dtype=bool)
    fresh = np.zeros(ages.shape[1:], dtype=np.int64)
    out = np.empty(ages.shape, dtype=bool)
    for k in range(ages.shape[0]):
        active, fresh = fallback_step(active, fresh, ages[k] > age, back)
        out[k] = active
    return out


def reads_v2x(ssdp: SSDP, vehicle: int, n_vehicles: int) -> bool:
    """Whether ``ssdp`` reads a field of another vehicle for observer ``vehicle``."""
    return any(j != vehicle for j, _ in ssdp.columns(vehicle, n_vehicles))


def acc_controller(
    params: PlatoonParams, vehicle: int, gains: CACCGains = PLOEG_2011
) -> LinearController:
    """Constant time-headway ACC of follower ``vehicle`` on P1 (on-board sensors only):
    ``u = k_p e_p + k_d (e_v - h acc)``, CACC without feed-forward (docs/references.md §5),
    clipped."""
    ctrl = cacc_controller(params, vehicle, "P1", gains)
    return dataclasses.replace(ctrl, name="acc")


class FallbackController:
    """``primary`` while its V2X messages are fresh, ``onboard`` while they are stale.

    Per episode of the batch the mode follows :func:`fallback_step` on the ages of the
    messages ``primary`` reads. The mode resets to V2X at decision ``k = 0`` (a new
    roll-out) or when the batch size changes. :attr:`onboard_steps` and :attr:`switches`
    count, per episode ``(B,)`` of the latest roll-out, the decisions taken on board and
    the switches to on-board.
    """

    def __init__(
        self,
        primary: Controller,
        onboard: Controller,
        config: FallbackConfig,
        vehicle: int,
        n_vehicles: int,
    ) -> None:
        base = without_age(primary.ssdp)
        if not reads_v2x(primary.ssdp, vehicle, n_vehicles):
            raise ValueError(
                f"fallback: the controller's SSDP {primary.ssdp.name} reads no V2X field; "
                "nothing to fall back from"
            )
        clip = max(config.age + 1, primary.ssdp.age_max)
        self.ssdp: SSDP = with_age(base, clip)
        self.primary = primary
        self.onboard = onboard
        self.config = config
        self.vehicle = vehicle
        layout = self.ssdp.columns(vehicle, n_vehicles)
        self._ages = [c for c, (_, q) in enumerate(layout) if q == "age"]
        base_cols = [c for c, (_, q) in enumerate(layout) if q != "age"]
        self._primary_cols = base_cols + (self._ages if primary.ssdp.age_max else [])
        self._primary_clip = primary.ssdp.age_max
        onboard_layout = onboard.ssdp.columns(vehicle, n_vehicles)
        missing = [key for key in onboard_layout if key[0] != vehicle or key not in layout]
        if missing:
            raise ValueError(
                f"fallback: the on-board controller's SSDP {onboard.ssdp.name} reads "
                f"{missing}, which are not on-board fields of vehicle {vehicle}"
            )
        self._onboard_cols = [layout.index(key) for key in onboard_layout]
        self.name = f"{getattr(primary, 'name', 'controller')}+fallback"
        self._active = np.zeros(0, dtype=bool)
        self._fresh = np.zeros(0, dtype=np.int64)
        self.onboard_steps = np.zeros(0, dtype=np.int64)
        self.switches = np.zeros(0, dtype=np.int64)
        self.decisions = 0

    def act(self, obs: Array, k: int) -> Array:
        """``(B,)`` inputs [m/s^2] for observations ``(B, dim)`` of :attr:`ssdp` at ``k``."""
        batch = obs.shape[0]
        if k == 0 or self._active.shape[0] != batch:
            self._active = np.zeros(batch, dtype=bool)
            self._fresh = np.zeros(batch, dtype=np.int64)
            self.onboard_steps = np.zeros(batch, dtype=np.int64)
            self.switches = np.zeros(batch, dtype=np.int64)
            self.decisions = 0
        stale = np.asarray((obs[:, self._ages] > self.config.age).any(axis=1))
        was = self._active
        self._active, self._fresh = fallback_step(was, self._fresh, stale, self.config.back)
        self.switches += self._active & ~was
        self.onboard_steps += self._active
        self.decisions += 1
        primary_obs = obs[:, self._primary_cols]
        if self._primary_clip:
            n_base = len(self._primary_cols) - len(self._ages)
            primary_obs[:, n_base:] = np.minimum(primary_obs[:, n_base:], self._primary_clip)
        u = np.asarray(self.primary.act(primary_obs, k), dtype=np.float64)
        if not self._active.any():
            return u
        u_onboard = np.asarray(self.onboard.act(obs[:, self._onboard_cols], k), dtype=np.float64)
        return np.where(self._active, u_onboard, u)

    def stats(self) -> dict[str, float]:
        """``onboard_fraction`` (share of the latest roll-out's decisions taken on board) and
        ``switches`` (mean switches to on-board per episode)."""
        if self.decisions == 0:
            return {"onboard_fraction": 0.0, "switches": 0.0}
        return {
            "onboard_fraction": float(self.onboard_steps.mean() / self.decisions),
            "switches": float(self.switches.mean()),
        }


def onboard_reference(
    controller: str, task: Any, config: FallbackConfig, leader_std: float = 1.0
) -> Controller:
    """The on-board law of reference ``controller`` (a :data:`CONTROLLERS` name) for the
    controlled follower of ``task``: ACC (``auto``, ``acc``) or ``controller`` built on P1
    (``p1``, e.g. LQR gains on the own state)."""
    if config.onboard != "p1":
        return acc_controller(task.params, task.vehicle)
    from v2xplatoon.control.registry import make_task_controller

    return make_task_controller(
        controller, dataclasses.replace(task, ssdp=get_ssdp("P1")), leader_std
    )


def with_fallback(
    primary: Controller, onboard: Controller, config: FallbackConfig, task: Any
) -> FallbackController:
    """``primary`` wrapped in a :class:`FallbackController` for the controlled follower of
    ``task`` (a :class:`~v2xplatoon.sim.task.VehicleTask`)."""
    return FallbackController(primary, onboard, config, task.vehicle, task.params.n_vehicles)

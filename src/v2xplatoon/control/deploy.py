"""Controllers on episodes longer than the training horizon K (docs/driving.md §4).

* **FH-DDPG** learns ``K - 1`` actors ``mu_k`` for a ``K``-step episode; actor ``k`` is
  optimal for ``K - k`` steps to go. :class:`RecedingActor` deploys one of them,
  ``mu_{k*}``, at every step of a longer episode (receding-horizon use), and
  :func:`select_k_star` chooses ``k*`` by measurement on long Gaussian-leader episodes.
* **LQR**: :func:`stationary_lqr_controller` uses the stationary gains, the limit of the
  backward Riccati recursion far from the end (the infinite-horizon LQR).
* **MPC** is receding by construction (its horizon is truncated at the episode end only);
  **CACC** and the stationary **DDPG** baseline ignore ``k``.

:func:`platoon_controllers` builds one kind of controller for every follower.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.control.lqr import LinearController, embed_gains, follower_model, riccati
from v2xplatoon.sim.leader import LeaderModel
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.rollout import Controller, rollout
from v2xplatoon.sim.ssdp import SSDP, get_ssdp

__all__ = [
    "RecedingActor",
    "stationary_lqr_gains",
    "stationary_lqr_controller",
    "platoon_controllers",
    "LONG_EPISODE_CONTROLLERS",
    "select_k_star",
]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class RecedingActor:
    """Actor ``k_star`` of a time-indexed policy applied at every step (Controller protocol).

    ``policy`` is any controller whose ``act(obs, k)`` accepts ``k = k_star`` (an
    :class:`~v2xplatoon.fhddpg.policy.FHDDPGPolicy`); the episode step is ignored.
    """

    policy: Any
    k_star: int

    def __post_init__(self) -> None:
        horizon = getattr(self.policy, "horizon", None)
        if horizon is not None and not 0 <= self.k_star < horizon - 1:
            raise ValueError(
                f"k_star: must index a trained actor, 0..{horizon - 2}, got {self.k_star}"
            )

    @property
    def ssdp(self) -> SSDP:
        """The policy's state space."""
        return self.policy.ssdp

    def act(self, obs: Array, k: int) -> Array:
        """``(B,)`` inputs [m/s^2] of actor ``k_star`` for observations ``(B, dim)``."""
        return np.asarray(self.policy.act(obs, self.k_star), dtype=np.float64)


def stationary_lqr_gains(
    params: PlatoonParams, vehicle: int, tol: float = 1e-10, max_steps: int = 100_000
) -> Array:
    """``(5,)`` stationary LQR gains of follower ``vehicle`` on the augmented model.

    The backward Riccati recursion of :func:`~v2xplatoon.control.lqr.riccati` is run in
    blocks of 1000 steps until the gains of successive blocks agree to ``tol``.
    ``ValueError`` if they do not within ``max_steps``.
    """
    a, b, q, r = follower_model(params, vehicle)
    steps = 1000
    previous = None
    while steps <= max_steps:
        gains, _ = riccati(a, b, q, r, steps)
        if previous is not None and np.max(np.abs(gains[0] - previous)) < tol:
            return np.asarray(gains[0, 0], dtype=np.float64)
        previous = gains[0].copy()
        steps *= 2
    raise ValueError(f"stationary LQR: no convergence within {max_steps} steps")


def stationary_lqr_controller(
    params: PlatoonParams, vehicle: int, ssdp: str | SSDP = "P4"
) -> LinearController:
    """Clipped stationary (infinite-horizon) LQR of ``vehicle`` on ``ssdp``'s observation."""
    s = get_ssdp(ssdp)
    layout = s.columns(vehicle, params.n_vehicles)
    gains = embed_gains(stationary_lqr_gains(params, vehicle)[None, :], layout, vehicle)
    return LinearController(
        s, vehicle, gains, params.u_min, params.u_max, name=f"lqr-stationary[{s.name}]"
    )


def _lqr(params: PlatoonParams, vehicle: int, ssdp: SSDP, context: Mapping[str, Any]) -> Controller:
    return stationary_lqr_controller(params, vehicle, ssdp)


def _registry(name: str) -> Any:
    def build(
        params: PlatoonParams, vehicle: int, ssdp: SSDP, context: Mapping[str, Any]
    ) -> Controller:
        from v2xplatoon.control.registry import make_controller

        return make_controller(name, params, vehicle, ssdp, context)

    return build


LONG_EPISODE_CONTROLLERS: dict[str, Any] = {
    "lqr": _lqr,
    "mpc": _registry("mpc"),
    "cacc": _registry("cacc"),
    "zero": _registry("zero"),
}
"""Reference controllers for long episodes: ``lqr`` with stationary gains, the rest from
:data:`~v2xplatoon.control.registry.CONTROLLERS` (``zero`` included as is)."""


def platoon_controllers(
    name: str,
    params: PlatoonParams,
    ssdp: str | SSDP = "P4",
    context: Mapping[str, Any] | None = None,
    skip: Sequence[int] = (),
) -> dict[int, Controller]:
    """Controller ``name`` of :data:`LONG_EPISODE_CONTROLLERS` for every follower not in ``skip``.

    ``ValueError`` lists the names when ``name`` is unknown.
    """
    if name not in LONG_EPISODE_CONTROLLERS:
        raise ValueError(
            f"controller: {name!r} has no long-episode form; available: "
            f"{sorted(LONG_EPISODE_CONTROLLERS)}"
        )
    s = get_ssdp(ssdp)
    build = LONG_EPISODE_CONTROLLERS[name]
    return {
        j: build(params, j, s, context or {}) for j in range(1, params.n_vehicles) if j not in skip
    }


def select_k_star(
    params: PlatoonParams,
    policies: Mapping[int, Any],
    leader: LeaderModel,
    candidates: Sequence[int],
    episodes: int = 20,
    horizon: int = 600,
    seed: int = 7,
    others: Mapping[int, Controller] | None = None,
) -> tuple[int, list[dict[str, float]]]:
    """Choose the actor index ``k*`` of :class:`RecedingActor` by measurement.

    Every follower in ``policies`` runs ``RecedingActor(policy, k)`` (the same ``k`` for
    all), the rest ``others``; ``episodes`` episodes of ``horizon`` steps with ``leader``
    inputs from ``seed`` (keep it apart from the test episodes). Returns the ``k`` with
    the highest mean return summed over the followers, and one row per candidate
    (``k``, ``platoon_return`` per 10 s, ``min_gap``).
    """
    if not candidates:
        raise ValueError("candidates: needs at least one actor index")
    p = params.replace(horizon=horizon)
    inputs = leader.sample(np.random.default_rng(seed), episodes, horizon)
    rows = []
    for k in candidates:
        ctrls: dict[int, Controller] = dict(others or {})
        ctrls.update({j: RecedingActor(pol, int(k)) for j, pol in policies.items()})
        traj = rollout(p, ctrls, inputs)
        ret = traj.rewards[:, :, 1:].sum(axis=(0, 2)).mean() * 100.0 / horizon
        ret = float(ret) if np.isfinite(ret) else -np.inf
        rows.append(
            {"k": int(k), "platoon_return_per_10s": ret, "min_gap": float(traj.min_gap.min())}
        )
    best = max(rows, key=lambda r: r["platoon_return_per_10s"])
    return int(best["k"]), rows

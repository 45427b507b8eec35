"""Finite-horizon LQR references (SPEC §6).

The follower's error dynamics are linear and the reward (eq13) quadratic, so
for the predecessor-follower information structure (P2, P3, and P4 in the
platoon) the unconstrained optimum is a finite-horizon LQR on the augmented
state ``z = [e_p, e_v, acc, acc_{i-1}, u_{i-1,k}]`` (backward Riccati
recursion). The predecessor's *next* input is treated as zero-mean noise:
exact for the two-vehicle scenario (i.i.d. leader input) and a strong
heuristic in a platoon, where the predecessor's input depends on its state.
Clipping the resulting input to the bounds gives the constrained baseline.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.rollout import Controller
from v2xplatoon.sim.ssdp import SSDP, get_ssdp

__all__ = [
    "default_controllers",
    "riccati",
    "follower_model",
    "LinearController",
    "lqr_gains",
    "lqr_controller",
    "FOLLOWER_COLUMNS",
]

Array = NDArray[np.float64]

FOLLOWER_COLUMNS = ("e_p@0", "e_v@0", "acc@0", "acc@-1", "u@-1")
"""Augmented-state layout: own errors/acc, then predecessor acc and input (offsets rel. to i)."""


def riccati(a: Array, b: Array, q: Array, r: Array, horizon: int) -> tuple[Array, Array]:
    """Backward Riccati recursion for ``min E sum_{k<K} z'Qz + u'Ru``, ``z' = Az + Bu + w``.

    Parameters
    ----------
    a : (n, n), b : (n, m), q : (n, n) PSD, r : (m, m) PD, horizon : K.

    Returns
    -------
    gains : (K, m, n) with the optimal ``u_k = -gains[k] @ z_k``;
    cost : (K+1, n, n) cost-to-go matrices, ``cost[K] = 0``.
    Additive zero-mean noise does not change the gains (certainty equivalence).
    """
    n, m = b.shape
    gains = np.zeros((horizon, m, n))
    cost = np.zeros((horizon + 1, n, n))
    p = np.zeros((n, n))
    for k in range(horizon - 1, -1, -1):
        bp = b.T @ p
        gain = np.linalg.solve(r + bp @ b, bp @ a)
        p = q + a.T @ p @ (a - b @ gain)
        p = 0.5 * (p + p.T)
        gains[k] = gain
        cost[k] = p
    return gains, cost


def follower_model(params: PlatoonParams, vehicle: int) -> tuple[Array, Array, Array, Array]:
    """Discrete augmented model of follower ``vehicle`` (layout :data:`FOLLOWER_COLUMNS`).

    Returns ``A (5,5), B (5,1), Q (5,5), R (1,1)`` of the *cost* (negated
    unscaled reward): ``Q = diag(1, alpha, 0, 0, 0)``, ``R = beta``.
    The predecessor's next input is the noise, so the last row of ``A`` is 0.
    """
    n = params.n_vehicles
    if not 1 <= vehicle < n:
        raise ValueError(f"vehicle: must be in 1..{n - 1}, got {vehicle}")
    t = params.dt
    tau = params.driveline_tau[vehicle]
    tau_p = params.driveline_tau[vehicle - 1]
    h = params.time_gap[vehicle]
    a = np.array(
        [
            [1.0, t, -t * h, 0.0, 0.0],  # eq30, row e_p
            [0.0, 1.0, -t, t, 0.0],  # eq30, row e_v
            [0.0, 0.0, 1.0 - t / tau, 0.0, 0.0],  # eq4, own acc
            [0.0, 0.0, 0.0, 1.0 - t / tau_p, t / tau_p],  # eq4, predecessor acc
            [0.0, 0.0, 0.0, 0.0, 0.0],  # u_{i-1,k+1}: zero-mean noise
        ]
    )
    b = np.array([[0.0], [0.0], [t / tau], [0.0], [0.0]])
    q = np.diag([1.0, params.alpha, 0.0, 0.0, 0.0])
    r = np.array([[params.beta]])
    return a, b, q, r


@dataclass(frozen=True)
class LinearController:
    """Time-varying linear feedback ``u_k = clip(-gains[k] @ obs + offset[k])`` on an SSDP.

    ``gains`` is ``(K, dim)`` in the SSDP's observation layout for ``vehicle``.
    """

    ssdp: SSDP
    vehicle: int
    gains: Array
    u_min: float = -2.6
    u_max: float = 2.6
    name: str = "linear"

    def act(self, obs: Array, k: int) -> Array:
        """``(B,)`` clipped inputs for ``(B, dim)`` observations at decision ``k``."""
        g = self.gains[min(k, len(self.gains) - 1)]
        return np.clip(-(obs @ g), self.u_min, self.u_max)


def lqr_gains(params: PlatoonParams, vehicle: int) -> Array:
    """``(K, 5)`` LQR gains of follower ``vehicle`` on :data:`FOLLOWER_COLUMNS`."""
    a, b, q, r = follower_model(params, vehicle)
    gains, _ = riccati(a, b, q, r, params.horizon)
    return gains[:, 0, :]


def embed_gains(gains: Array, layout: list[tuple[int, str]], vehicle: int) -> Array:
    """Map gains on :data:`FOLLOWER_COLUMNS` into an SSDP's column layout ``(K, dim)``.

    Columns of the layout that the gains do not cover get 0; gains on quantities
    the SSDP does not observe are dropped (e.g. LQR gains applied to P1's state).
    """
    out = np.zeros((gains.shape[0], len(layout)))
    for c, name in enumerate(FOLLOWER_COLUMNS):
        q, off = name.split("@")
        key = (vehicle + int(off), q)
        if key in layout:
            out[:, layout.index(key)] = gains[:, c]
    return out


def lqr_controller(
    params: PlatoonParams, vehicle: int, ssdp: str | SSDP = "P3"
) -> LinearController:
    """Clipped finite-horizon LQR of follower ``vehicle``, acting on ``ssdp``'s observation.

    Optimal before clipping for P2/P3 (two-vehicle); for any other SSDP the
    P3/P4 gains are applied to the columns it shares with P3 (own state,
    predecessor acc and u), which for P1 means "LQR gains on P1's state".
    """
    s = get_ssdp(ssdp)
    layout = s.columns(vehicle, params.n_vehicles)
    gains = embed_gains(lqr_gains(params, vehicle), layout, vehicle)
    return LinearController(s, vehicle, gains, params.u_min, params.u_max, name=f"lqr[{s.name}]")


def default_controllers(params: PlatoonParams, skip: int | None = None) -> dict[int, Controller]:
    """Clipped LQR on P4 information for every follower except ``skip``."""
    return {j: lqr_controller(params, j, "P4") for j in range(1, params.n_vehicles) if j != skip}

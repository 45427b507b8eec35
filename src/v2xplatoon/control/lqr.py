"""Finite-horizon LQR references (docs/references.md §1).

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
    "FOLLOWER_COLUMNS",
    "LinearController",
    "default_controllers",
    "embed_gains",
    "follower_model",
    "follower_positions",
    "lqr_controller",
    "lqr_gains",
    "riccati",
]

Array = NDArray[np.float64]

FOLLOWER_COLUMNS = ("e_p@0", "e_v@0", "acc@0", "acc@-1", "u@-1")
"""Augmented-state layout: own errors/acc, then predecessor acc and input (offsets rel. to i)."""


def riccati(
    a: Array, b: Array, q: Array, r: Array, horizon: int | None = None
) -> tuple[Array, Array]:
    r"""Backward Riccati recursion of the finite-horizon LQ problem.

    .. math::

        \min\ E \sum_{k<K} z_k' Q z_k + u_k' R u_k, \qquad
        z_{k+1} = A_k z_k + B_k u_k + w_k,

    with zero-mean noise ``w_k`` independent of the past. The one recursion of
    the package: the augmented predecessor-follower model (:func:`lqr_gains`,
    time-invariant) and the full-information model of
    :mod:`~v2xplatoon.control.lqr_full` (time-varying) both call it.

    Parameters
    ----------
    a : (K, n, n) time-varying ``A_k``, or (n, n) for a time-invariant model.
    b : (K, n, m) or (n, m), with the same number of dimensions as ``a``.
    q : (n, n) PSD state cost; r : (m, m) PD input cost.
    horizon : K; required for a time-invariant model, else ``a.shape[0]`` (may be given).

    Returns
    -------
    gains : (K, m, n) with the optimal ``u_k = -gains[k] @ z_k``;
    cost : (K+1, n, n) cost-to-go matrices, ``E[cost from k] = z_k' cost[k] z_k + const``,
    ``cost[K] = 0``. The noise does not change the gains (certainty equivalence).
    """
    if a.ndim != b.ndim or a.ndim not in (2, 3):
        raise ValueError(f"riccati: a and b must both be 2-D or 3-D, got {a.shape}, {b.shape}")
    if a.ndim == 2:
        if horizon is None:
            raise ValueError("riccati: horizon is required for a time-invariant (2-D) model")
        a = np.broadcast_to(a, (horizon, *a.shape))
        b = np.broadcast_to(b, (horizon, *b.shape))
    elif horizon is not None and horizon != a.shape[0]:
        raise ValueError(f"riccati: horizon {horizon} != a.shape[0] = {a.shape[0]}")
    horizon, n, _ = a.shape
    m = b.shape[2]
    gains = np.zeros((horizon, m, n))
    cost = np.zeros((horizon + 1, n, n))
    p = np.zeros((n, n))
    for k in range(horizon - 1, -1, -1):
        bp = b[k].T @ p
        gain = np.linalg.solve(r + bp @ b[k], bp @ a[k])
        p = q + a[k].T @ p @ (a[k] - b[k] @ gain)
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
    """Time-varying linear feedback ``u_k = clip(-gains[k] @ obs_k, u_min, u_max)`` on an SSDP.

    ``gains`` is ``(K, dim)`` in the SSDP's observation layout for ``vehicle``;
    past the last row the last gains are reused. Bounds in m/s^2.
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


def follower_positions(layout: list[tuple[int, str]], vehicle: int) -> list[tuple[int, int]]:
    """Pairs ``(c, p)``: model coordinate ``FOLLOWER_COLUMNS[c]`` is column ``p`` of ``layout``.

    ``layout`` is an SSDP's column layout (:meth:`~v2xplatoon.sim.ssdp.SSDP.columns`);
    model coordinates it does not observe are left out.
    """
    out = []
    for c, name in enumerate(FOLLOWER_COLUMNS):
        q, off = name.split("@")
        key = (vehicle + int(off), q)
        if key in layout:
            out.append((c, layout.index(key)))
    return out


def embed_gains(gains: Array, layout: list[tuple[int, str]], vehicle: int) -> Array:
    """Map gains ``(K, 5)`` on :data:`FOLLOWER_COLUMNS` into an SSDP's column layout ``(K, dim)``.

    Columns of the layout that the gains do not cover get 0; gains on quantities
    the SSDP does not observe are dropped (e.g. LQR gains applied to P1's state).
    """
    out = np.zeros((gains.shape[0], len(layout)))
    for c, pos in follower_positions(layout, vehicle):
        out[:, pos] = gains[:, c]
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

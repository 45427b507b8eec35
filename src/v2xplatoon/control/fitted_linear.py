"""The best time-varying linear feedback of one follower behind vehicles it cannot move.

Behind *trained* predecessors no closed form gives an SSDP's optimum: they are neural
networks, not linear gains (docs/references.md §12). But when follower ``i``'s SSDP
observes no vehicle behind it, nothing ``i`` does reaches what it observes of the
others: vehicles ``0..i-1`` drive ahead of it, whatever it does. Recorded episodes of
the platoon then fix, per episode, everything ``i`` sees of the others
(:class:`ExogenousEpisodes`), and ``i``'s own errors follow from its inputs alone
(eq30, eq4, eq43, eq44)::

    e_p[k+1] = e_p + T (e_v - h_i acc)
    e_v[k+1] = e_v + T (acc_{i-1}[k] - acc)
    acc[k+1] = clip(acc + (T / tau_i) (u - acc), acc_min, acc_max)
    u[k]     = clip(-G_k @ obs_k, u_min, u_max),   obs_k = [e_p, e_v, acc, others_k]

The mean return over the recorded episodes is then a deterministic function of the gains
``G (K, dim)``; :func:`cost_and_gradient` gives it with its exact gradient (the adjoint
of the clipped dynamics, zero through a saturated clip), and :func:`fit_linear_feedback`
hands both to L-BFGS. Fitted on one set of episodes and scored on another, the result is
an SSDP's best linear feedback where the table measures it: a lower bound on its optimum
that no learner is compared against unfairly (the learner's own policies may be
nonlinear).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize

from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.rollout import Trajectory
from v2xplatoon.sim.ssdp import SSDP, is_plan

__all__ = [
    "ExogenousEpisodes",
    "FitResult",
    "exogenous_episodes",
    "cost_and_gradient",
    "fit_linear_feedback",
]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ExogenousEpisodes:
    """Recorded episodes of follower ``vehicle``: what it observes of vehicles it cannot move."""

    vehicle: int
    """The follower whose feedback is fitted."""
    own0: Array
    """``(B, 3)``: its ``[e_p, e_v, acc]`` at step 0 [m, m/s, m/s^2]."""
    others: Array
    """``(K, B, m)``: its observation's columns after its own three, at every decision."""
    pred_acc: Array
    """``(K, B)``: the predecessor's acceleration acc_{i-1}[k] [m/s^2] (eq30)."""

    def __post_init__(self) -> None:
        k, b, _ = self.others.shape
        if self.own0.shape != (b, 3) or self.pred_acc.shape != (k, b):
            raise ValueError(
                f"ExogenousEpisodes: own0 {self.own0.shape} and pred_acc {self.pred_acc.shape} "
                f"do not match others {self.others.shape} (need (B, 3) and (K, B))"
            )

    @property
    def dim(self) -> int:
        """Observation dimension ``3 + m``."""
        return 3 + self.others.shape[2]


def _column(traj: Trajectory, inputs: Array, j: int, q: str, k: int) -> Array:
    """``(B,)`` the recorded quantity ``q`` of vehicle ``j`` at decision ``k`` (a leader's
    plan column ``planH`` from the inputs it broadcast)."""
    if is_plan(q):
        return inputs[:, k + int(q[4:])]
    if q == "u":
        return traj.inputs[k, :, j]
    field = {"e_p": traj.spacing_error, "e_v": traj.speed_error, "acc": traj.acc}[q]
    return field[k, :, j]


def exogenous_episodes(
    traj: Trajectory, leader_inputs: Array, ssdp: SSDP, vehicle: int
) -> ExogenousEpisodes:
    """What ``vehicle`` observes on ``ssdp`` of the others in the recorded ``traj`` (driven by
    ``leader_inputs (B, K + preview)``), and its own start. The caller checks that ``ssdp``
    sees no follower and no message age: those would not be fixed by the recording."""
    cols = ssdp.columns(vehicle, traj.acc.shape[2])
    horizon, batch = traj.inputs.shape[:2]
    others = np.empty((horizon, batch, len(cols) - 3))  # after the own [e_p, e_v, acc]
    for c, (j, q) in enumerate(cols[3:]):
        for k in range(horizon):
            others[k, :, c] = _column(traj, leader_inputs, j, q, k)
    own0 = np.stack(
        [
            traj.spacing_error[0, :, vehicle],
            traj.speed_error[0, :, vehicle],
            traj.acc[0, :, vehicle],
        ],
        axis=1,
    )
    return ExogenousEpisodes(vehicle, own0, others, traj.acc[:horizon, :, vehicle - 1])


@dataclass(frozen=True)
class FitResult:
    """A fitted feedback and how the fit went."""

    gains: Array
    """``(K, dim)`` gains of ``u_k = clip(-gains[k] @ obs_k)`` (the layout of
    :class:`~v2xplatoon.control.lqr.LinearController`)."""
    fit_return: float
    """Mean scaled return on the episodes fitted on (eq13 x reward_scale)."""
    start_return: float
    """The same for the starting gains."""
    iterations: int
    """L-BFGS iterations."""


def _forward(gains: Array, ep: ExogenousEpisodes, p: PlatoonParams):
    """Roll the follower through the recorded episodes: per-step observations, pre-clip
    inputs, applied inputs and the masks of the two clips (for the adjoint)."""
    i, dt = ep.vehicle, p.dt
    h, tau = p.time_gap[i], p.driveline_tau[i]
    horizon, batch, _ = ep.others.shape
    obs = np.empty((horizon, batch, ep.dim))
    u = np.empty((horizon, batch))
    u_free = np.empty((horizon, batch), dtype=bool)
    acc_free = np.empty((horizon, batch), dtype=bool)
    e_p, e_v, acc = ep.own0[:, 0].copy(), ep.own0[:, 1].copy(), ep.own0[:, 2].copy()
    for k in range(horizon):
        obs[k, :, 0], obs[k, :, 1], obs[k, :, 2] = e_p, e_v, acc
        obs[k, :, 3:] = ep.others[k]
        v = -(obs[k] @ gains[k])
        u[k] = np.clip(v, p.u_min, p.u_max)
        u_free[k] = (v > p.u_min) & (v < p.u_max)
        acc_raw = acc + (dt / tau) * (u[k] - acc)
        acc_free[k] = (acc_raw > p.acc_min) & (acc_raw < p.acc_max)
        e_p, e_v = e_p + dt * (e_v - h * acc), e_v + dt * (ep.pred_acc[k] - acc)
        acc = np.clip(acc_raw, p.acc_min, p.acc_max)
    return obs, u, u_free, acc_free


def cost_and_gradient(gains: Array, ep: ExogenousEpisodes, p: PlatoonParams) -> tuple[float, Array]:
    """Mean scaled cost per episode ``(1/B) sum_b sum_k c_k`` (minus the return, eq13) of
    the gains ``(K, dim)``, and its exact gradient ``(K, dim)``."""
    i, dt = ep.vehicle, p.dt
    h, tau = p.time_gap[i], p.driveline_tau[i]
    obs, u, u_free, acc_free = _forward(gains, ep, p)
    horizon, batch, _ = obs.shape
    s = p.reward_scale / batch
    cost = s * float((obs[:, :, 0] ** 2 + p.alpha * obs[:, :, 1] ** 2 + p.beta * u**2).sum())
    grad = np.empty_like(gains)
    lam = np.zeros((batch, 3))  # d cost / d [e_p, e_v, acc] at step k + 1
    for k in range(horizon - 1, -1, -1):
        a_gain = (dt / tau) * acc_free[k]  # d acc[k+1] / d u[k]
        g_u = s * 2.0 * p.beta * u[k] + lam[:, 2] * a_gain
        g_v = g_u * u_free[k]  # d cost / d (pre-clip input)
        grad[k] = -(g_v @ obs[k])
        nxt = np.empty_like(lam)
        nxt[:, 0] = s * 2.0 * obs[k, :, 0] + lam[:, 0]
        nxt[:, 1] = s * 2.0 * p.alpha * obs[k, :, 1] + dt * lam[:, 0] + lam[:, 1]
        nxt[:, 2] = (
            -dt * h * lam[:, 0] - dt * lam[:, 1] + lam[:, 2] * (1.0 - dt / tau) * acc_free[k]
        )
        lam = nxt - g_v[:, None] * gains[k, :3][None, :]
    return cost, grad


def fit_linear_feedback(
    ep: ExogenousEpisodes,
    p: PlatoonParams,
    start: Array,
    max_iter: int = 500,
    ridge: float = 0.0,
    unit: float = 1.0,
) -> FitResult:
    """L-BFGS from the gains ``start (K, dim)`` (e.g. LQR's, embedded in the SSDP's layout)
    to a local optimum of the recorded episodes' mean return.

    The objective is the mean scaled cost divided by ``unit`` plus
    ``ridge ||G - start||^2`` (the clipped fit of :mod:`.clipped_fit` minimises the
    unscaled cost, ``unit = reward_scale``, with a ridge)."""
    shape = start.shape
    if shape != (ep.others.shape[0], ep.dim):
        raise ValueError(f"start: gains must be {(ep.others.shape[0], ep.dim)}, got {shape}")
    g0 = start.ravel()

    def fun(x: Array) -> tuple[float, Array]:
        c, g = cost_and_gradient(x.reshape(shape), ep, p)
        d = x - g0
        return c / unit + ridge * float(d @ d), g.ravel() / unit + 2.0 * ridge * d

    c0, _ = cost_and_gradient(start, ep, p)
    res = minimize(fun, g0, jac=True, method="L-BFGS-B", options={"maxiter": max_iter})
    gains = res.x.reshape(shape)
    return FitResult(gains, -cost_and_gradient(gains, ep, p)[0], -c0, int(res.nit))

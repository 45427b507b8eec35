r"""Exact moments of a platoon whose followers all run linear feedback (docs/references.md §6).

When every follower applies ``u_j,k = -g_j,k . obs_j,k`` (a
:class:`~v2xplatoon.control.lqr.LinearController`, clipping ignored) the closed loop is
a linear system driven by the leader's i.i.d. input ``u_0,k``. This module
builds it *as data* and propagates its mean and covariance exactly.

Coordinates
-----------
The platoon state ``s_k`` (``n_s = 3N - 2``) is laid out by :func:`state_layout`::

    s = [acc_0, e_p,1, e_v,1, acc_1, ..., e_p,N-1, e_v,N-1, acc_N-1]

and the closed-loop state of step ``k`` is ``X_k = [s_k, u_0,k]`` (``n_x = n_s + 1``).
In the coordinated decision order (paper Sec. IV-B) follower ``j`` may observe
the step-``k`` inputs of its predecessors, so its input is built recursively:
``u_k = U_k X_k`` with ``U_k`` from :func:`input_map`, and the Euler step
(eq30, eq4, docs/model.md §4) is ``s_{k+1} = A s_k + B u_k = F_k X_k``.

Moments
-------
Only means and covariances are needed, so any i.i.d. leader law works::

    mean(s_{k+1}) = F_k mean(X_k),     cov(s_{k+1}) = F_k cov(X_k) F_k^T,

where ``u_0,k`` is independent of ``s_k`` with mean ``m`` and variance ``v``.
For the paper's clipped Gaussian leader, :func:`leader_moments` gives the exact
``m, v`` of the *clipped* input, so the expected returns of :func:`expected_returns`
are exact for the system whose leader is clipped and whose followers are not
(followers' clipping never binds when their inputs stay inside the bounds).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.ssdp import SSDP, get_ssdp, is_plan

__all__ = [
    "LinearPolicy",
    "ClosedLoop",
    "Moments",
    "state_layout",
    "state_index",
    "platoon_matrices",
    "as_linear_policy",
    "input_map",
    "observation_matrix",
    "closed_loop",
    "leader_moments",
    "initial_moments",
    "propagate",
    "expected_rewards",
    "expected_returns",
]

Array = NDArray[np.float64]


class LinearPolicy(NamedTuple):
    """A follower's linear feedback ``u_k = -gains[k] @ obs_k`` on ``ssdp``'s observation."""

    ssdp: SSDP
    gains: Array
    """``(K, dim)`` gains in the SSDP's column layout; ``K`` = the episode horizon."""


@cache
def state_layout(n_vehicles: int) -> tuple[tuple[int, str], ...]:
    """Layout of the platoon state ``s`` as ``(vehicle, quantity)`` pairs, length ``3N - 2``."""
    cols: list[tuple[int, str]] = [(0, "acc")]
    for j in range(1, n_vehicles):
        cols.extend([(j, "e_p"), (j, "e_v"), (j, "acc")])
    return tuple(cols)


@cache
def state_index(n_vehicles: int) -> dict[tuple[int, str], int]:
    """``(vehicle, quantity) -> position`` in :func:`state_layout`."""
    return {c: i for i, c in enumerate(state_layout(n_vehicles))}


def platoon_matrices(params: PlatoonParams) -> tuple[Array, Array]:
    """Forward-Euler platoon model ``s_{k+1} = A s_k + B u_k`` (eq30, eq4, docs/model.md §4).

    Returns
    -------
    a : (n_s, n_s) array
    b : (n_s, N) array, column ``j`` = the effect of ``u_j`` [m/s^2].

    The acceleration clip (eq43) is omitted: with ``tau > T`` and acceleration
    bounds equal to the input bounds it cannot bind once ``u`` is clipped.
    """
    n = params.n_vehicles
    t = params.dt
    tau = params.driveline_tau
    idx = state_index(n)
    ns = len(idx)
    a = np.zeros((ns, ns))
    b = np.zeros((ns, n))
    a[idx[0, "acc"], idx[0, "acc"]] = 1.0 - t / tau[0]
    b[idx[0, "acc"], 0] = t / tau[0]
    for j in range(1, n):
        p, v, c = idx[j, "e_p"], idx[j, "e_v"], idx[j, "acc"]
        pred_acc = idx[j - 1, "acc"]
        a[p, p], a[p, v], a[p, c] = 1.0, t, -t * params.time_gap[j]  # eq30, e_p row
        a[v, v], a[v, c] = 1.0, -t  # eq30, e_v row
        a[v, pred_acc] += t
        a[c, c] = 1.0 - t / tau[j]  # eq4
        b[c, j] = t / tau[j]
    return a, b


def as_linear_policy(controller: Any, horizon: int) -> LinearPolicy:
    """The :class:`LinearPolicy` of a controller exposing ``ssdp`` and ``gains (K', dim)``.

    Gains shorter than ``horizon`` are extended with their last row, as
    :meth:`~v2xplatoon.control.lqr.LinearController.act` does. ``ValueError`` for a
    controller that is not linear (e.g. MPC, a neural network).
    """
    if isinstance(controller, LinearPolicy):
        ssdp, gains = controller.ssdp, controller.gains
    else:
        gains_attr = getattr(controller, "gains", None)
        ssdp_attr = getattr(controller, "ssdp", None)
        if gains_attr is None or ssdp_attr is None:
            raise ValueError(
                f"controller {controller!r} is not linear: the exact analysis needs "
                "`ssdp` and `gains (K, dim)` attributes (a LinearController)"
            )
        ssdp, gains = ssdp_attr, gains_attr
    g = np.asarray(gains, dtype=np.float64)
    if g.ndim != 2 or g.shape[0] == 0:
        raise ValueError(f"gains: need shape (K, dim), got {g.shape}")
    if g.shape[0] < horizon:
        g = np.concatenate([g, np.repeat(g[-1:], horizon - g.shape[0], axis=0)])
    return LinearPolicy(get_ssdp(ssdp), g[:horizon])


def observation_matrix(
    ssdp: SSDP, vehicle: int, n_vehicles: int, input_rows: Array, plan_at: int | None = None
) -> Array:
    """Observation of ``vehicle`` as a linear map of the coordinates: ``(dim, n_coords)``.

    The coordinates are ``[s, extra...]`` with ``s`` in :func:`state_layout`
    order; ``input_rows (N, n_coords)`` expresses each vehicle's step-``k``
    input in them (only rows of observed inputs are read). ``plan_at``: the coordinate
    of the leader's plan one step ahead (``plan<h>`` is ``plan_at + h - 1``); ``None``
    when the coordinates hold no plan (``ValueError`` if the SSDP observes one).
    """
    idx = state_index(n_vehicles)
    cols = ssdp.columns(vehicle, n_vehicles)
    out = np.zeros((len(cols), input_rows.shape[1]))
    for c, (j, q) in enumerate(cols):
        if q == "u":
            out[c] = input_rows[j]
        elif is_plan(q):
            if plan_at is None:
                raise ValueError(
                    f"ssdp {ssdp.name}: observes the leader's plan; its exact analysis needs "
                    "the leader's model (v2xplatoon.control.leader_refs)"
                )
            out[c, plan_at + int(q[4:]) - 1] = 1.0
        else:
            out[c, idx[j, q]] = 1.0
    return out


def input_map(
    params: PlatoonParams,
    policies: Mapping[int, LinearPolicy],
    k: int,
    free: Sequence[int] = (),
    leader_dim: int = 1,
) -> Array:
    """Every vehicle's step-``k`` input as a linear map of ``[s_k, u_0,k, u_free...]``.

    Parameters
    ----------
    params : PlatoonParams
    policies : follower -> :class:`LinearPolicy` for every follower not in ``free``.
    k : decision step.
    free : followers whose inputs are coordinates (not computed from a policy),
        e.g. the vehicle being designed.
    leader_dim : ``1 + H`` when the coordinates hold the leader's state
        ``[u_0,k, u_0,k+1 .. u_0,k+H]`` (a leader broadcasting ``H`` planned inputs,
        :mod:`~v2xplatoon.control.leader_refs`) in place of ``u_0,k``.

    Returns
    -------
    (N, n_s + leader_dim + len(free)) array ``U`` with ``u_k = U @ [s_k, u_0,k, u_free,k]``,
    built in the coordinated order 0, 1, ..., N-1 (each follower's observed
    predecessor inputs are substituted by their own rows).
    """
    n = params.n_vehicles
    ns = 3 * n - 2
    rows = np.zeros((n, ns + leader_dim + len(free)))
    rows[0, ns] = 1.0
    plan_at = ns + 1 if leader_dim > 1 else None
    for c, j in enumerate(free):
        if not 1 <= j < n:
            raise ValueError(f"free: {j} is not a follower of an N = {n} platoon")
        rows[j, ns + leader_dim + c] = 1.0
    for j in range(1, n):
        if j in free:
            continue
        if j not in policies:
            raise ValueError(f"controllers: follower {j} has no (linear) controller")
        pol = policies[j]
        rows[j] = -pol.gains[k] @ observation_matrix(pol.ssdp, j, n, rows, plan_at)
    return rows


@dataclass(frozen=True)
class ClosedLoop:
    """The closed loop of a platoon of linear controllers, as per-step matrices.

    ``X_k = [s_k, u_0,k]`` (layout :func:`state_layout` plus the leader input).
    """

    params: PlatoonParams
    policies: Mapping[int, LinearPolicy]
    inputs: Array
    """``(K, N, n_x)``: ``u_k = inputs[k] @ X_k`` (before clipping)."""
    transition: Array
    """``(K, n_s, n_x)``: ``s_{k+1} = transition[k] @ X_k``."""

    @property
    def n_state(self) -> int:
        """``n_s = 3N - 2``."""
        return self.transition.shape[1]

    def observation(self, vehicle: int, ssdp: str | SSDP, k: int) -> Array:
        """``(dim, n_x)`` map from ``X_k`` to ``ssdp``'s observation of ``vehicle`` at ``k``."""
        return observation_matrix(get_ssdp(ssdp), vehicle, self.params.n_vehicles, self.inputs[k])


def closed_loop(params: PlatoonParams, controllers: Mapping[int, Any]) -> ClosedLoop:
    """Build the :class:`ClosedLoop` of linear ``controllers`` (one per follower 1..N-1)."""
    horizon = params.horizon
    policies = {j: as_linear_policy(c, horizon) for j, c in controllers.items()}
    for j, pol in policies.items():
        if pol.gains.shape[1] != pol.ssdp.dim(j, params.n_vehicles):
            raise ValueError(
                f"controllers[{j}]: gains have {pol.gains.shape[1]} columns, ssdp "
                f"{pol.ssdp.name} has {pol.ssdp.dim(j, params.n_vehicles)} for vehicle {j}"
            )
    a, b = platoon_matrices(params)
    ns = a.shape[0]
    inputs = np.stack([input_map(params, policies, k) for k in range(horizon)])
    sel = np.hstack([a, np.zeros((ns, 1))])
    transition = sel[None] + np.einsum("sn,knx->ksx", b, inputs)
    return ClosedLoop(params, policies, inputs, transition)


def leader_moments(
    params: PlatoonParams, leader_std: float, leader_mean: float = 0.0, clipped: bool = True
) -> tuple[float, float]:
    r"""Mean [m/s^2] and variance [m^2/s^4] of the leader input ``clip(m + sigma z)``.

    With ``clipped`` the exact moments of the Gaussian clipped to
    ``[u_min, u_max]`` (what :class:`~v2xplatoon.sim.leader.GaussianLeader` draws);
    otherwise ``(leader_mean, leader_std**2)``.
    """
    if not (math.isfinite(leader_std) and leader_std >= 0):
        raise ValueError(f"leader_std: must be >= 0 [m/s^2], got {leader_std}")
    mu, sd = float(leader_mean), float(leader_std)
    if not clipped:
        return mu, sd**2
    lo, hi = params.u_min, params.u_max
    if sd == 0.0:
        return float(np.clip(mu, lo, hi)), 0.0
    al, be = (lo - mu) / sd, (hi - mu) / sd
    cdf_a, cdf_b = stats.norm.cdf(al), stats.norm.cdf(be)
    pdf_a, pdf_b = stats.norm.pdf(al), stats.norm.pdf(be)
    mass = cdf_b - cdf_a
    m1 = lo * cdf_a + hi * (1 - cdf_b) + mu * mass + sd * (pdf_a - pdf_b)
    m2 = (
        lo**2 * cdf_a
        + hi**2 * (1 - cdf_b)
        + mu**2 * mass
        + 2 * mu * sd * (pdf_a - pdf_b)
        + sd**2 * (mass + al * pdf_a - be * pdf_b)
    )
    return float(m1), float(max(m2 - m1**2, 0.0))


def initial_moments(params: PlatoonParams) -> tuple[Array, Array]:
    """Mean ``(n_s,)`` and covariance ``(n_s, n_s)`` (zero) of the paper's initial state."""
    n = params.n_vehicles
    idx = state_index(n)
    mean = np.zeros(len(idx))
    mean[idx[0, "acc"]] = params.leader_acc0
    for j in range(1, n):
        for q, val in zip(("e_p", "e_v", "acc"), params.initial_error, strict=True):
            mean[idx[j, q]] = val
    return mean, np.zeros((len(idx), len(idx)))


@dataclass(frozen=True)
class Moments:
    """Exact first and second moments of a :class:`ClosedLoop` trajectory."""

    state_mean: Array
    """``(K+1, n_s)`` mean of ``s_k``."""
    state_cov: Array
    """``(K+1, n_s, n_s)`` covariance of ``s_k``."""
    leader_mean: float
    """Mean of ``u_0,k`` [m/s^2]."""
    leader_var: float
    """Variance of ``u_0,k`` [m^2/s^4]."""

    def x_mean(self, k: int) -> Array:
        """``(n_x,)`` mean of ``X_k = [s_k, u_0,k]``."""
        return np.append(self.state_mean[k], self.leader_mean)

    def x_cov(self, k: int) -> Array:
        """``(n_x, n_x)`` covariance of ``X_k`` (``u_0,k`` independent of ``s_k``)."""
        ns = self.state_mean.shape[1]
        out = np.zeros((ns + 1, ns + 1))
        out[:ns, :ns] = self.state_cov[k]
        out[ns, ns] = self.leader_var
        return out


def propagate(
    loop: ClosedLoop,
    leader_mean: float,
    leader_var: float,
    initial: tuple[Array, Array] | None = None,
) -> Moments:
    """Propagate mean and covariance of ``s_k`` for ``k = 0..K`` exactly (unclipped followers).

    Parameters
    ----------
    loop : ClosedLoop
    leader_mean, leader_var : moments of the i.i.d. leader input (see :func:`leader_moments`).
    initial : ``(mean (n_s,), cov (n_s, n_s))`` of ``s_0``; default the paper's fixed start.
    """
    if not leader_var >= 0:
        raise ValueError(f"leader_var: must be >= 0, got {leader_var}")
    mean0, cov0 = initial_moments(loop.params) if initial is None else initial
    horizon, ns, _ = loop.transition.shape
    mean = np.empty((horizon + 1, ns))
    cov = np.empty((horizon + 1, ns, ns))
    mean[0], cov[0] = mean0, cov0
    for k in range(horizon):
        f = loop.transition[k]
        fs, fu = f[:, :ns], f[:, ns]
        mean[k + 1] = fs @ mean[k] + fu * leader_mean
        c = fs @ cov[k] @ fs.T + leader_var * np.outer(fu, fu)
        cov[k + 1] = 0.5 * (c + c.T)
    return Moments(mean, cov, float(leader_mean), float(leader_var))


def expected_rewards(loop: ClosedLoop, moments: Moments, scaled: bool = True) -> Array:
    """Exact expected reward (eq13) of every vehicle at every step, ``(K, N)``.

    ``E[-(e_p^2 + alpha e_v^2 + beta u^2)]`` from the moments, times
    ``reward_scale`` when ``scaled``; the leader's column is ``-beta E[u_0^2]``.
    """
    p = loop.params
    n = p.n_vehicles
    idx = state_index(n)
    horizon = loop.inputs.shape[0]
    out = np.empty((horizon, n))
    for k in range(horizon):
        mx, cx = moments.x_mean(k), moments.x_cov(k)
        second = cx + np.outer(mx, mx)
        u_sq = np.einsum("nx,xy,ny->n", loop.inputs[k], second, loop.inputs[k])
        cost = p.beta * u_sq
        for j in range(1, n):
            ip, iv = idx[j, "e_p"], idx[j, "e_v"]
            cost[j] += second[ip, ip] + p.alpha * second[iv, iv]
        out[k] = -cost
    return out * p.reward_scale if scaled else out


def expected_returns(
    params: PlatoonParams,
    controllers: Mapping[int, Any],
    leader_std: float = 1.0,
    leader_mean: float = 0.0,
    clipped_leader: bool = True,
    scaled: bool = True,
) -> Array:
    """Exact expected return of every vehicle, ``(N,)`` (the paper's performance, eq13 summed).

    Exact for linear ``controllers`` whose inputs are not clipped; the leader's
    input moments are those of the clipped Gaussian when ``clipped_leader``.
    """
    loop = closed_loop(params, controllers)
    m, v = leader_moments(params, leader_std, leader_mean, clipped_leader)
    return expected_rewards(loop, propagate(loop, m, v), scaled).sum(axis=0)

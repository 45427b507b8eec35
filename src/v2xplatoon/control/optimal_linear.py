r"""Optimal linear time-varying feedback for partial-information SSDPs (docs/references.md §3).

For an SSDP that is not full-information (P1, P4 in a platoon, PF2, PLF, TPF,
TPLF, user topologies) the optimal policy is not an LQR. Within the class of
linear memoryless feedback ``u_i,k = -g_k . obs_k`` the expected cost is an
exact function of the gains ``g (K, dim)``
(:mod:`~v2xplatoon.control.linear_platoon`), and so is its gradient:

* forward: second moments ``Z_k = E[X^_k X^_k']`` of ``X^_k = [1, s_k, u_0,k]``
  (the constant carries the means), ``x^_{k+1} = F^_k(g_k) X^_k``;
* backward (adjoint): cost-to-go ``P_k`` with ``E[sum_{t>=k} c_t] = E[x^_k' P_k x^_k]``;
* ``dJ/dg_k = 2 (beta + b'P_{k+1}b) O Z_k O' g_k - 2 O Z_k F0' P_{k+1} b``
  where ``u_i = r X^``, ``r = -g' O``, ``F^ = F0 + b r``.

No sampling is involved. :func:`optimal_linear_gains` starts from the LQR gains
(:func:`~v2xplatoon.control.lqr.lqr_controller`'s embedding) and runs exact
block-coordinate sweeps (the cost is quadratic in each ``g_k`` given the
others, so each is minimised in closed form; monotone), optionally polished by
L-BFGS on the exact gradient. Results are cached in memory per
(params, vehicle, SSDP, leader moments, other followers' gains).

Under a leader with memory (:class:`~v2xplatoon.control.leader_process.LeaderProcess`,
docs/leaders.md §5) the leader's state ``l_k`` is part of the coordinates,
``X^_k = [1, s_k, l_k]``, and the fresh randomness is the process innovation:
``X^_{k+1} = F^_k X^_k + n w_k``; the same sweeps and adjoint apply.

Under a fixed V2X delay ``d`` (``delay=d``), or for an SSDP reading its own past inputs
(``act<h>`` columns), the coordinates are the delayed platoon's ``X^_k = [1, Z_k, u_0,k]``
(:mod:`~v2xplatoon.control.delayed_linear`): the optimum over linear feedback on what the
vehicle holds, ages (a deterministic offset) included.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import optimize

from v2xplatoon.control.delayed_linear import delayed_design
from v2xplatoon.control.leader_process import LeaderProcess
from v2xplatoon.control.linear_platoon import (
    as_linear_policy,
    initial_moments,
    input_map,
    leader_moments,
    observation_matrix,
    platoon_matrices,
    state_index,
)
from v2xplatoon.control.lqr import LinearController, lqr_controller
from v2xplatoon.control.lqr_full import linear_others
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.ssdp import SSDP, get_ssdp, history_depth

__all__ = [
    "LinearDesignProblem",
    "design_problem",
    "expected_cost",
    "cost_and_gradient",
    "OptimalLinearResult",
    "optimal_linear_gains",
    "optimal_linear_controller",
    "clear_cache",
]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class LinearDesignProblem:
    """Per-step matrices of follower ``vehicle``'s expected cost as a function of its gains.

    Coordinates ``X^ = [1, s, u_0]`` (``n = n_s + 2``), next state ``x^ = [1, s]``.
    """

    params: PlatoonParams
    vehicle: int
    ssdp: SSDP
    obs: Array
    """``(K, dim, n)``: ``obs_k = obs[k] @ X^_k``."""
    drift: Array
    """``(K, n - 1, n)``: ``F0``, the transition with ``u_i = 0``."""
    input_effect: Array
    """``(K, n - 1)``: ``b``, the effect of ``u_i`` (own and through followers reacting)."""
    q: Array
    """``(n, n)``: ``e_p,i^2 + alpha e_v,i^2`` (unscaled, negated reward)."""
    second0: Array
    """``(n - 1, n - 1)``: ``E[x^_0 x^_0']``."""
    leader_mean: float
    leader_var: float
    noise: Array | None = None
    """``(n,)`` the innovation's effect on ``X^_{k+1}`` under a leader with memory, whose
    state is then in ``X^ = x^ = [1, s, l]`` (``drift (K, n, n)``, ``second0 (n, n)``);
    ``None``: the i.i.d. leader input is appended to ``x^`` at every step."""


def design_problem(
    params: PlatoonParams,
    vehicle: int,
    ssdp: str | SSDP,
    others: Mapping[int, Any] | None = None,
    leader_std: float = 1.0,
    leader_mean: float = 0.0,
    clipped_leader: bool = True,
    initial: tuple[Array, Array] | None = None,
    process: LeaderProcess | None = None,
    delay: int = 0,
) -> LinearDesignProblem:
    """Build the :class:`LinearDesignProblem` of ``vehicle`` on ``ssdp``.

    ``others``: linear controllers of the other followers (default clipped
    LQR(P4), completed by :func:`~v2xplatoon.control.lqr_full.linear_others`).
    The leader input moments are those of the clipped Gaussian when ``clipped_leader``.
    ``initial``: mean ``(n_s,)`` and covariance ``(n_s, n_s)`` of ``s_0``; default the
    paper's fixed start. ``process``: a leader with memory (the leader arguments are then
    unused; module doc). ``delay``: every V2X field arrives ``delay`` steps late, nothing
    is lost (module doc).
    """
    s = get_ssdp(ssdp)
    n = params.n_vehicles
    i = vehicle
    s.columns(i, n)  # validates
    horizon = params.horizon
    pol = {j: as_linear_policy(c, horizon) for j, c in linear_others(params, i, others).items()}
    delayed = delay or any(history_depth(x.ssdp, j, n) for j, x in pol.items())
    if delayed or history_depth(s, i, n):
        if process is not None:
            raise ValueError("process: a leader with memory under a delay is not modelled")
        dd = delayed_design(params, i, s, pol, delay, initial)
        m, v = leader_moments(params, leader_std, leader_mean, clipped_leader)
        return LinearDesignProblem(
            params, i, s, dd.obs, dd.drift, dd.input_effect, dd.q, dd.second0, m, v
        )
    if process is not None:
        return _memory_problem(params, i, s, pol, process, initial)
    a_s, b_s = platoon_matrices(params)
    ns = a_s.shape[0]
    nx = ns + 1
    dim = s.dim(i, n)
    obs = np.zeros((horizon, dim, nx + 1))
    drift = np.zeros((horizon, nx, nx + 1))
    effect = np.zeros((horizon, nx))
    sel = np.hstack([a_s, np.zeros((ns, 1))])
    for k in range(horizon):
        w = input_map(params, pol, k, free=(i,))  # over [s, u_0, u_i]
        o = observation_matrix(s, i, n, w)
        obs[k, :, 1:] = o[:, :nx]
        drift[k, 0, 0] = 1.0
        drift[k, 1:, 1:] = sel + b_s @ w[:, :nx]
        effect[k, 1:] = b_s @ w[:, nx]
    idx = state_index(n)
    q = np.zeros((nx + 1, nx + 1))
    q[1 + idx[i, "e_p"], 1 + idx[i, "e_p"]] = 1.0
    q[1 + idx[i, "e_v"], 1 + idx[i, "e_v"]] = params.alpha
    mean0, cov0 = initial_moments(params) if initial is None else initial
    x0 = np.append(1.0, mean0)
    second0 = np.outer(x0, x0)
    second0[1:, 1:] += cov0
    m, v = leader_moments(params, leader_std, leader_mean, clipped_leader)
    return LinearDesignProblem(params, i, s, obs, drift, effect, q, second0, m, v)


def _memory_problem(
    params: PlatoonParams,
    vehicle: int,
    ssdp: SSDP,
    pol: Mapping[int, Any],
    process: LeaderProcess,
    initial: tuple[Array, Array] | None,
) -> LinearDesignProblem:
    """:func:`design_problem` under a leader with memory: ``X^ = [1, s, l]``."""
    i, n, horizon = vehicle, params.n_vehicles, params.horizon
    a_s, b_s = platoon_matrices(params)
    ns, nl = a_s.shape[0], process.dim
    nx = 1 + ns + nl
    obs = np.zeros((horizon, ssdp.dim(i, n), nx))
    drift = np.zeros((horizon, nx, nx))
    effect = np.zeros((horizon, nx))
    sel = np.hstack([a_s, np.zeros((ns, nl))])
    plan_at = ns + 1 if nl > 1 else None
    for k in range(horizon):
        w = input_map(params, pol, k, free=(i,), leader_dim=nl)  # over [s, l, u_i]
        obs[k, :, 1:] = observation_matrix(ssdp, i, n, w, plan_at)[:, : ns + nl]
        drift[k, 0, 0] = 1.0
        drift[k, 1 : 1 + ns, 1:] = sel + b_s @ w[:, : ns + nl]
        drift[k, 1 + ns :, 0] = process.offset
        drift[k, 1 + ns :, 1 + ns :] = process.transition
        effect[k, 1 : 1 + ns] = b_s @ w[:, ns + nl]
    idx = state_index(n)
    q = np.zeros((nx, nx))
    q[1 + idx[i, "e_p"], 1 + idx[i, "e_p"]] = 1.0
    q[1 + idx[i, "e_v"], 1 + idx[i, "e_v"]] = params.alpha
    mean0, cov0 = initial_moments(params) if initial is None else initial
    x0 = np.concatenate([[1.0], mean0, process.mean])
    second0 = np.outer(x0, x0)
    second0[1 : 1 + ns, 1 : 1 + ns] += cov0
    second0[1 + ns :, 1 + ns :] += process.cov
    noise = np.concatenate([np.zeros(1 + ns), process.noise])
    m, v = float(process.mean[0]), float(process.cov[0, 0])
    return LinearDesignProblem(params, i, ssdp, obs, drift, effect, q, second0, m, v, noise)


def _augment(second: Array, m: float, v: float) -> Array:
    """``E[X^ X^']`` from ``E[x^ x^']`` and the independent leader input's moments."""
    n = second.shape[0]
    z = np.empty((n + 1, n + 1))
    z[:n, :n] = second
    z[:n, n] = z[n, :n] = second[:, 0] * m
    z[n, n] = m * m + v
    return z


def _marginalise(h: Array, m: float, v: float) -> Array:
    """``P`` on ``x^`` with ``x^' P x^ = E_{u_0}[X^' H X^]`` (``x^[0] = 1``)."""
    n = h.shape[0] - 1
    p = h[:n, :n].copy()
    p[:, 0] += m * h[:n, n]
    p[0, :] += m * h[n, :n]
    p[0, 0] += (m * m + v) * h[n, n]
    return p


def _closed_loop(prob: LinearDesignProblem, k: int, gain: Array) -> tuple[Array, Array]:
    """``(r, F^_k)``: ``u_i,k = r @ X^_k`` and ``x^_{k+1} = F^_k X^_k`` under ``gain (dim,)``."""
    r = -gain @ prob.obs[k]
    return r, prob.drift[k] + np.outer(prob.input_effect[k], r)


def _cost_to_go(prob: LinearDesignProblem, k: int, gain: Array, p_next: Array) -> Array:
    """Adjoint step: ``P_k`` on ``x^_k`` from ``P_{k+1}`` when step ``k`` uses ``gain (dim,)``."""
    r, f = _closed_loop(prob, k, gain)
    h = prob.q + prob.params.beta * np.outer(r, r) + f.T @ p_next @ f
    if prob.noise is not None:  # the innovation's cost n' P n does not depend on the gains
        return 0.5 * (h + h.T)
    return _marginalise(0.5 * (h + h.T), prob.leader_mean, prob.leader_var)


def _forward(prob: LinearDesignProblem, gains: Array) -> tuple[Array, float]:
    """Second moments ``Z_k (K, n, n)`` and the cost ``J`` (unscaled) for ``gains (K, dim)``."""
    horizon = gains.shape[0]
    beta = prob.params.beta
    second = prob.second0
    zs = np.empty((horizon,) + prob.q.shape)
    total = 0.0
    noise = None if prob.noise is None else np.outer(prob.noise, prob.noise)
    for k in range(horizon):
        z = second if noise is not None else _augment(second, prob.leader_mean, prob.leader_var)
        zs[k] = z
        r, f = _closed_loop(prob, k, gains[k])
        total += float(np.sum(prob.q * z) + beta * r @ z @ r)
        second = f @ z @ f.T
        if noise is not None:
            second = second + noise
        second = 0.5 * (second + second.T)
    return zs, total


def expected_cost(prob: LinearDesignProblem, gains: Array) -> float:
    """Exact expected unscaled cost ``E[sum_k e_p^2 + alpha e_v^2 + beta u^2]`` of ``vehicle``."""
    return _forward(prob, np.asarray(gains, dtype=np.float64))[1]


def cost_and_gradient(prob: LinearDesignProblem, gains: Array) -> tuple[float, Array]:
    """Exact expected cost (as :func:`expected_cost`) and its gradient ``(K, dim)`` (adjoint)."""
    gains = np.asarray(gains, dtype=np.float64)
    zs, total = _forward(prob, gains)
    beta = prob.params.beta
    grad = np.zeros_like(gains)
    p = np.zeros(prob.second0.shape)
    for k in range(gains.shape[0] - 1, -1, -1):
        o, z, f0, b = prob.obs[k], zs[k], prob.drift[k], prob.input_effect[k]
        pb = p @ b
        ozo = o @ z @ o.T
        grad[k] = 2.0 * (beta + b @ pb) * ozo @ gains[k] - 2.0 * o @ z @ f0.T @ pb
        p = _cost_to_go(prob, k, gains[k], p)
    return total, grad


def _sweep(
    prob: LinearDesignProblem, gains: Array, ridge: float = 0.0, anchor: Array | None = None
) -> Array:
    """One backward block-coordinate sweep: each ``g_k`` set to its exact minimiser.

    ``ridge`` adds ``ridge * ||g_k - anchor_k||^2`` to the cost (see
    :func:`optimal_linear_gains`).
    """
    zs, _ = _forward(prob, gains)
    beta = prob.params.beta
    out = gains.copy()
    p = np.zeros(prob.second0.shape)
    for k in range(gains.shape[0] - 1, -1, -1):
        o, z, f0, b = prob.obs[k], zs[k], prob.drift[k], prob.input_effect[k]
        pb = p @ b
        lhs = (beta + b @ pb) * (o @ z @ o.T) + ridge * np.eye(o.shape[0])
        rhs = o @ z @ f0.T @ pb
        if ridge and anchor is not None:
            rhs = rhs + ridge * anchor[k]
        out[k] = np.linalg.lstsq(lhs, rhs, rcond=1e-12)[0]
        p = _cost_to_go(prob, k, out[k], p)
    return out


@dataclass(frozen=True)
class OptimalLinearResult:
    """Outcome of :func:`optimal_linear_gains`; returns are scaled (the paper's performance)."""

    gains: Array
    """``(K, dim)`` optimised gains, ``u = -gains[k] @ obs``."""
    expected_return: float
    """Exact expected return of ``vehicle`` under ``gains`` (unclipped)."""
    initial_return: float
    """Exact expected return under the initial (LQR) gains."""
    sweeps: int
    """Block-coordinate sweeps used."""
    iterations: int
    """L-BFGS iterations used (0 without ``polish``)."""
    gradient_norm: float
    """Max-norm of the final gradient of the (regularised) unscaled objective."""


_CACHE: dict[tuple[Any, ...], OptimalLinearResult] = {}


def clear_cache() -> None:
    """Forget every cached :func:`optimal_linear_gains` result."""
    _CACHE.clear()


def _digest(a: Array) -> str:
    return hashlib.sha1(np.ascontiguousarray(a, dtype=np.float64).tobytes()).hexdigest()


def _others_key(params: PlatoonParams, vehicle: int, others: Mapping[int, Any] | None) -> str:
    h = hashlib.sha1()
    for j, c in sorted(linear_others(params, vehicle, others).items()):
        pol = as_linear_policy(c, params.horizon)
        h.update(f"{j}:{pol.ssdp!r}".encode())
        h.update(np.ascontiguousarray(pol.gains).tobytes())
    return h.hexdigest()


def optimal_linear_gains(
    params: PlatoonParams,
    vehicle: int,
    ssdp: str | SSDP,
    others: Mapping[int, Any] | None = None,
    leader_std: float = 1.0,
    *,
    leader_mean: float = 0.0,
    clipped_leader: bool = True,
    initial: tuple[Array, Array] | None = None,
    ridge: float = 1e-3,
    max_sweeps: int = 300,
    rtol: float = 1e-12,
    polish: bool = True,
    max_iter: int = 500,
    init: Array | None = None,
    use_cache: bool = True,
    process: LeaderProcess | None = None,
    delay: int = 0,
) -> OptimalLinearResult:
    """Gains ``(K, dim)`` maximising ``vehicle``'s exact expected return on ``ssdp``.

    Minimises ``J(g) + ridge * sum_k ||g_k - g0_k||^2`` (``J`` the exact unscaled
    expected cost, ``g0`` the start): block-coordinate sweeps (each ``g_k`` set
    to its exact minimiser given the others, :func:`_sweep`) until a sweep
    gains less than ``rtol`` relative, then L-BFGS-B on the exact adjoint
    gradient (``polish``). Since the objective at ``g0`` is ``J(g0)``, the
    result never does worse than the start in exact expectation.

    Why the ridge: with the paper's deterministic start, some observation
    directions are (nearly) deterministic in the first steps, and the exact
    unregularised optimum puts gains of 10-300 on them to emulate open-loop
    offsets; such gains are worthless, even harmful, once inputs are clipped.
    ``ridge = 1e-3`` [cost / gain^2] removes them at a cost of ~1e-5 in
    expected return on the paper's tasks; ``ridge = 0`` gives the plain optimum.

    Parameters
    ----------
    params, vehicle, ssdp : the task.
    others : linear controllers of the other followers (default clipped LQR(P4)).
    leader_std, leader_mean, clipped_leader : leader input law (see
        :func:`~v2xplatoon.control.linear_platoon.leader_moments`).
    initial : mean and covariance of ``s_0`` (default the paper's fixed start).
    ridge : weight of the proximity penalty to the start gains (>= 0).
    max_sweeps, rtol : sweep limits.
    polish, max_iter : L-BFGS-B after the sweeps and its iteration limit.
    init : ``(K, dim)`` start ``g0``; default the LQR gains on ``ssdp``'s columns.
    use_cache : reuse a result computed with the same inputs in this process.
    process : a leader with memory (docs/leaders.md §5); the leader arguments are then unused.
    delay : every V2X field ``delay`` steps late, nothing lost (docs/channel.md §7).
    """
    if not ridge >= 0:
        raise ValueError(f"ridge: must be >= 0, got {ridge}")
    s = get_ssdp(ssdp)
    init_key = None if init is None else _digest(init)
    start_key = None if initial is None else tuple(_digest(a) for a in initial)
    key: tuple[Any, ...] = (
        params,
        vehicle,
        s,
        float(leader_std),
        float(leader_mean),
        clipped_leader,
        start_key,
        ridge,
        max_sweeps,
        rtol,
        polish,
        max_iter,
        _others_key(params, vehicle, others),
        init_key,
    )
    if process is not None:  # keys of the i.i.d. leader stay as they were
        key = (*key, process.spec, _digest(process.cov), _digest(process.noise))
    if delay:  # and so do the keys without a delay
        key = (*key, "delay", delay)
    if use_cache and key in _CACHE:
        return _CACHE[key]
    prob = design_problem(
        params, vehicle, s, others, leader_std, leader_mean, clipped_leader, initial, process, delay
    )
    g0 = lqr_controller(params, vehicle, s).gains if init is None else np.array(init, float)
    shape = g0.shape

    def objective(g: Array) -> float:
        return expected_cost(prob, g) + ridge * float(np.sum((g - g0) ** 2))

    j0 = expected_cost(prob, g0)
    g, j = g0, j0
    sweeps = 0
    while sweeps < max_sweeps:
        g_new = _sweep(prob, g, ridge, g0)
        j_new = objective(g_new)
        sweeps += 1
        if j_new > j:  # rounding at convergence; a sweep is monotone in exact arithmetic
            break
        g, improvement, j = g_new, j - j_new, j_new
        if improvement <= rtol * abs(j):
            break
    iterations = 0
    if polish:

        def fun(x: Array) -> tuple[float, Array]:
            c, gr = cost_and_gradient(prob, x.reshape(shape))
            d = x - g0.ravel()
            return c + ridge * float(d @ d), gr.ravel() + 2.0 * ridge * d

        res = optimize.minimize(
            fun,
            g.ravel(),
            jac=True,
            method="L-BFGS-B",
            options={"maxiter": max_iter, "gtol": 1e-10, "ftol": 1e-15},
        )
        iterations = int(res.nit)
        if float(res.fun) < j:
            g = res.x.reshape(shape)
    cost, grad = cost_and_gradient(prob, g)
    scale = prob.params.reward_scale
    out = OptimalLinearResult(
        g,
        -scale * cost,
        -scale * j0,
        sweeps,
        iterations,
        float(np.abs(grad + 2.0 * ridge * (g - g0)).max()),
    )
    if use_cache:
        _CACHE[key] = out
    return out


def optimal_linear_controller(
    params: PlatoonParams,
    vehicle: int,
    ssdp: str | SSDP,
    others: Mapping[int, Any] | None = None,
    leader_std: float = 1.0,
    **options: Any,
) -> LinearController:
    """Clipped optimal linear feedback of ``vehicle`` on ``ssdp`` (:func:`optimal_linear_gains`)."""
    s = get_ssdp(ssdp)
    res = optimal_linear_gains(params, vehicle, s, others, leader_std, **options)
    return LinearController(
        s, vehicle, res.gains, params.u_min, params.u_max, name=f"optimal-linear[{s.name}]"
    )

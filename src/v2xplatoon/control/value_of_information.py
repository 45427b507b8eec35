r"""Exact value of V2X information (eq38) for a platoon of linear controllers.

Eq38 for a richer information set ``I_n`` over ``I_m ⊂ I_n`` at step ``k`` is the
conditional mutual information (docs/ssdps.md §7, docs/references.md §8)

.. math::

    I\bigl(u_{i-1,k+1};\ I_n \setminus I_m \,\big|\, I_m\bigr).

When every follower runs linear feedback, ``u_{i-1,k+1}`` and the observation
columns at step ``k`` are jointly Gaussian for a Gaussian leader (unclipped),
linear in ``(X_k, u_0,k+1)``; their joint covariance follows from
:func:`~v2xplatoon.control.linear_platoon.propagate` and the CMI from
projections (:func:`exact_value_of_information`, in square-root form for accuracy;
:func:`joint_covariance` gives the covariance for
:func:`v2xplatoon.analysis.cmi.gaussian_cmi_from_covariance`).

The information sets are, by default, the V2X information ``I^(Pm)`` of paper
Table 4 only: vehicle ``i``'s own state ``S^P1_i`` is excluded, as in the
paper's eq38 and in the Monte-Carlo pipeline
(:func:`v2xplatoon.analysis.voi.value_of_information`, which uses
:func:`~v2xplatoon.analysis.voi.info_columns`). ``include_own_state=True`` gives
the variant that conditions on ``S^P1_i`` too (the full observations); its
values are different (e.g. vehicle 4 of the paper platoon on LQR(P4) at
``k = 50``: P4 vs P5 1.040 nats V2X-only, 0.644 with the own state).

Two facts worth knowing: the initial state is deterministic and the system
linear, so every covariance is proportional to the leader variance and the
value does **not** depend on ``leader_std > 0``; and when ``u_{i-1,k+1}`` is a
deterministic linear function of ``I_n`` (a predecessor that observes no
input, e.g. on P1) the value is infinite (``inf`` is returned).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.control.linear_platoon import (
    ClosedLoop,
    LinearPolicy,
    closed_loop,
    leader_moments,
    propagate,
)
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.ssdp import SSDP, get_ssdp

__all__ = ["eq38_columns", "joint_covariance", "exact_value_of_information"]

Array = NDArray[np.float64]


def _eq38_positions(
    ssdp: SSDP, vehicle: int, n_vehicles: int, include_own_state: bool
) -> list[int]:
    """Positions of ``ssdp``'s columns that enter eq38: all, or the V2X part (own state dropped)."""
    own = {(vehicle, q) for q in ("e_p", "e_v", "acc")}
    cols = ssdp.columns(vehicle, n_vehicles)
    return [c for c, col in enumerate(cols) if include_own_state or col not in own]


def eq38_columns(
    params: PlatoonParams,
    vehicle: int,
    ssdp_m: str | SSDP,
    ssdp_n: str | SSDP,
    include_own_state: bool = False,
) -> tuple[list[tuple[int, str]], list[int], list[int]]:
    """Columns of ``I_n`` and the positions in it of ``I_n \\ I_m`` (``y``) and ``I_m`` (``z``).

    By default only the V2X parts ``I^(Pm)`` of paper Table 4 (own state
    ``S^P1_i`` excluded, as in eq38 and
    :func:`v2xplatoon.analysis.voi.info_columns`); with ``include_own_state``
    the full observations (own ``S^P1_i`` included, conditioning on it in both).
    ``ValueError`` unless ``I_m ⊂ I_n``.
    """
    n = params.n_vehicles
    sm, sn = get_ssdp(ssdp_m), get_ssdp(ssdp_n)
    all_m, all_n = sm.columns(vehicle, n), sn.columns(vehicle, n)
    cols_m = [all_m[c] for c in _eq38_positions(sm, vehicle, n, include_own_state)]
    cols_n = [all_n[c] for c in _eq38_positions(sn, vehicle, n, include_own_state)]
    extra = sorted(set(cols_m) - set(cols_n))
    if extra:
        raise ValueError(
            f"eq38: {sm.name} is not contained in {sn.name} for vehicle {vehicle}; "
            f"{sn.name} lacks {[f'{q}[{j}]' for j, q in extra]}"
        )
    z = [cols_n.index(c) for c in cols_m]
    y = [p for p in range(len(cols_n)) if p not in z]
    return cols_n, y, z


def _complete(
    params: PlatoonParams, controllers: Mapping[int, Any], vehicle: int
) -> dict[int, Any]:
    """``controllers`` with zero-input controllers for missing followers after ``vehicle``."""
    n = params.n_vehicles
    if not 1 <= vehicle < n:
        raise ValueError(f"vehicle: must be in 1..{n - 1}, got {vehicle}")
    missing = [j for j in range(1, vehicle + 1) if j not in controllers]
    if missing:
        raise ValueError(f"controllers: followers {missing} need (linear) controllers")
    out = dict(controllers)
    p1 = get_ssdp("P1")
    for j in range(vehicle + 1, n):
        out.setdefault(j, LinearPolicy(p1, np.zeros((params.horizon, 3))))
    return out


def joint_covariance(
    params: PlatoonParams,
    controllers: Mapping[int, Any],
    vehicle: int,
    ssdp: str | SSDP,
    leader_std: float = 1.0,
    clipped_leader: bool = False,
    include_own_state: bool = False,
) -> Array:
    """``(K-1, 1 + d, 1 + d)`` covariance of ``(u_{i-1,k+1}, obs_k)`` for ``k = 0..K-2``.

    ``obs_k`` is ``ssdp``'s observation of ``vehicle`` (columns as
    :meth:`~v2xplatoon.sim.ssdp.SSDP.columns`, own state dropped unless
    ``include_own_state``; pass the same flag to :func:`eq38_columns`).
    Followers after ``vehicle`` missing from ``controllers`` get zero input
    (they affect nothing ``vehicle`` observes unless ``ssdp`` includes them).
    """
    n = params.n_vehicles
    i = vehicle
    s = get_ssdp(ssdp)
    loop = closed_loop(params, _complete(params, controllers, i))
    m, v = leader_moments(params, leader_std, 0.0, clipped_leader)
    mom = propagate(loop, m, v)
    keep = _eq38_positions(s, i, n, include_own_state)
    ns = loop.n_state
    horizon = params.horizon
    out = np.empty((horizon - 1, 1 + len(keep), 1 + len(keep)))
    for k in range(horizon - 1):
        # V = [X_k, u_0,k+1] with covariance blkdiag(cov X_k, v)
        cov_v = np.zeros((ns + 2, ns + 2))
        cov_v[: ns + 1, : ns + 1] = mom.x_cov(k)
        cov_v[ns + 1, ns + 1] = v
        row_next = loop.inputs[k + 1, i - 1]  # over X_{k+1} = [s_{k+1}, u_0,k+1]
        lin = np.zeros((1 + len(keep), ns + 2))
        lin[0, : ns + 1] = row_next[:ns] @ loop.transition[k]
        lin[0, ns + 1] = row_next[ns]
        lin[1:, : ns + 1] = loop.observation(i, s, k)[keep]
        c = lin @ cov_v @ lin.T
        out[k] = 0.5 * (c + c.T)
    return out


def _noise_factors(
    params: PlatoonParams, controllers: Mapping[int, Any], vehicle: int
) -> tuple[ClosedLoop, list[Array]]:
    """Closed loop and ``s_k`` as linear maps of the leader's noise ``(w_0..w_{k-1})``."""
    loop = closed_loop(params, _complete(params, controllers, vehicle))
    ns = loop.n_state
    factors = [np.zeros((ns, 0))]
    for k in range(params.horizon):
        x = np.zeros((ns + 1, k + 1))
        x[:ns, :k] = factors[-1]
        x[ns, k] = 1.0
        factors.append(loop.transition[k] @ x)
    return loop, factors


def _residual(a: Array, w: Array, rank_tol: float) -> float:
    """Squared norm of ``a`` minus its projection on the row space of ``w (r, d)``."""
    if w.shape[0] == 0:
        return float(a @ a)
    _, sv, vt = np.linalg.svd(w, full_matrices=False)
    if sv.size == 0 or sv[0] == 0:
        return float(a @ a)
    basis = vt[sv > rank_tol * sv[0]]
    r = a - basis.T @ (basis @ a)
    return float(r @ r)


def exact_value_of_information(
    params: PlatoonParams,
    controllers: Mapping[int, Any],
    vehicle: int,
    ssdp_m: str | SSDP,
    ssdp_n: str | SSDP,
    leader_std: float = 1.0,
    *,
    include_own_state: bool = False,
    tol: float = 1e-10,
    rank_tol: float = 1e-12,
) -> Array:
    """Exact eq38 ``I(u_{i-1,k+1}; I_n \\ I_m | I_m)`` [nats] for ``k = 0..K-2``, ``(K-1,)``.

    Computed in square-root form: ``u_{i-1,k+1}`` and the observation are
    linear in the leader's noise ``w_0..w_{k+1}`` (deterministic start), so
    ``Var(u | W) = sigma^2 ||(I - P_W) a||^2`` with ``P_W`` the projection on the
    row space of the conditioning variables. Forming covariances instead
    (:func:`joint_covariance` + :func:`v2xplatoon.analysis.cmi.gaussian_cmi_from_covariance`)
    squares the condition number; with the latter's rank-revealing (correlation
    scaled, pivoted Cholesky) Schur complements the two agree to ~1e-8 nats on the
    paper's platoon except in the last steps, where ``Var(u | I_n)`` falls to
    ~1e-15 of ``Var(u)`` (float64 resolution of a covariance) and the covariance
    route loses digits or reports ``inf``.

    Parameters
    ----------
    params : PlatoonParams
    controllers : linear controllers (``ssdp`` and ``gains``) of followers ``1..vehicle``
        (and of later followers when ``ssdp_n`` observes them).
    vehicle : the follower ``i`` receiving the information.
    ssdp_m, ssdp_n : the smaller and the larger information set (``I_m ⊂ I_n``).
    leader_std : std of the leader's Gaussian input (> 0); the value does not depend on it.
    include_own_state : condition on vehicle ``i``'s own state ``S^P1_i`` too (see
        :func:`eq38_columns`). Default ``False``: only the V2X information, as in the
        paper's eq38 and the Monte-Carlo estimate
        :func:`v2xplatoon.analysis.voi.value_of_information`.
    tol : relative residual std of ``u_{i-1,k+1}`` given ``I_n`` below which it
        counts as a deterministic function of ``I_n`` (value ``inf``).
    rank_tol : relative singular-value cut-off for the conditioning variables.

    Returns
    -------
    (K-1,) array; ``inf`` where ``u_{i-1,k+1}`` is a deterministic function of ``I_n``
    but not of ``I_m``; 0 where ``I_n \\ I_m`` tells nothing more (e.g. ``u_{0,k+1}``
    is i.i.d. for vehicle 1, or ``u_{i-1,k+1}`` is already determined by ``I_m``).
    """
    if not leader_std > 0:
        raise ValueError(
            f"leader_std: must be > 0 for eq38 (the system is random only "
            f"through the leader), got {leader_std}"
        )
    _, y, z = eq38_columns(params, vehicle, ssdp_m, ssdp_n, include_own_state)
    horizon = params.horizon
    out = np.zeros(horizon - 1)
    if not y:
        return out
    i = vehicle
    n = params.n_vehicles
    s = get_ssdp(ssdp_n)
    loop, factors = _noise_factors(params, controllers, i)
    ns = loop.n_state
    keep = _eq38_positions(s, i, n, include_own_state)
    for k in range(horizon - 1):
        x = np.zeros((ns + 1, k + 2))  # X_k over w_0..w_{k+1}
        x[:ns, :k] = factors[k]
        x[ns, k] = 1.0
        row = loop.inputs[k + 1, i - 1]
        a = np.zeros(k + 2)
        a[: k + 1] = row[:ns] @ factors[k + 1]
        a[k + 1] = row[ns]
        obs = (loop.observation(i, s, k) @ x)[keep]
        total = float(a @ a)
        r_z = _residual(a, obs[z], rank_tol)
        r_yz = _residual(a, obs[z + y], rank_tol)
        if r_z <= (tol**2) * total:  # determined by I_m already: nothing left to learn
            out[k] = 0.0
        elif r_yz <= (tol**2) * total:
            out[k] = np.inf
        else:
            out[k] = max(0.0, 0.5 * float(np.log(r_z / r_yz)))
    return out

r"""Exact finite-horizon LQR for full-information SSDPs (P5, P6) given linear predecessors.

See docs/references.md §2.

When the other followers run linear feedback, vehicle ``i``
faces a linear-quadratic problem on the augmented state

.. math::

    Z_k = [s_k,\; u_{0,k}, u_{1,k}, \dots, u_{i-1,k}],

the whole platoon state (layout :func:`~v2xplatoon.control.linear_platoon.state_layout`)
and the step-``k`` inputs of the leader and every predecessor, which ``i``
observes in the coordinated decision order (paper Sec. IV-B). Its transition

.. math::

    Z_{k+1} = \Phi_k Z_k + \psi_k u_{i,k} + \gamma_k u_{0,k+1}

is exact for the unclipped system: ``s_{k+1}`` uses the *observed* predecessor
inputs, the followers' inputs are their linear functions of ``(Z_k, u_i,k)``,
and ``u_{j,k+1}`` (``j < i``) are the predecessors' policies applied to
``s_{k+1}`` and the fresh i.i.d. leader input. The time-varying Riccati recursion
(:func:`~v2xplatoon.control.lqr.riccati`) gives the optimal ``u_i,k = -G_k Z_k`` for any SSDP that
observes every ``Z`` coordinate with a non-zero gain.

Under a leader with memory (docs/leaders.md §5) the fresh leader input is not
independent of the past: the leader's state ``l_k`` (its input, and the plan it
broadcasts) replaces the inputs in the augmented state, ``Z_k = [s_k, l_k]``, the
predecessors' step-``k`` inputs being linear in it, and the innovation ``w_k`` is the noise:
``Z_{k+1} = Phi_k Z_k + psi_k u_i,k + n w_k``.

Lemma 3 (P6 = P5) is visible in the structure: followers' states neither drive
``i``'s own state nor the predecessors' (unless a predecessor observes them)
nor enter ``i``'s reward, so the Riccati cost-to-go has exactly zero blocks on
them and the P6 controller's gains on follower columns are exactly 0.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.control.leader_process import LeaderProcess
from v2xplatoon.control.linear_platoon import (
    as_linear_policy,
    input_map,
    platoon_matrices,
    state_index,
    state_layout,
)
from v2xplatoon.control.lqr import LinearController, default_controllers, riccati
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.ssdp import SSDP, get_ssdp

__all__ = [
    "FullInformationModel",
    "full_information_model",
    "memory_information_model",
    "lqr_full_gains",
    "lqr_full_controller",
    "linear_others",
]

Array = NDArray[np.float64]

_ZERO_TOL = 1e-9
"""Relative size below which a gain on an unobserved coordinate counts as zero."""


@dataclass(frozen=True)
class FullInformationModel:
    """Augmented LQ model of follower ``vehicle`` with linear other followers (module doc)."""

    vehicle: int
    layout: tuple[tuple[int, str], ...]
    """``Z`` coordinates as ``(vehicle, quantity)``: :func:`state_layout` then ``u`` of 0..i-1."""
    a: Array
    """``(K, n_z, n_z)`` = Phi_k."""
    b: Array
    """``(K, n_z, 1)`` = psi_k."""
    noise: Array
    """``(K, n_z)`` = gamma_k, the effect of ``u_0,k+1``."""
    q: Array
    """``(n_z, n_z)`` state cost (unscaled, negated reward): ``e_p,i^2 + alpha e_v,i^2``."""
    r: Array
    """``(1, 1)`` input cost ``beta``."""


def full_information_model(
    params: PlatoonParams, vehicle: int, others: Mapping[int, Any]
) -> FullInformationModel:
    """Build the augmented model of :mod:`this module <v2xplatoon.control.lqr_full>`.

    ``others`` maps every follower other than ``vehicle`` to a linear controller
    (``ssdp`` and ``gains``); see :func:`linear_others` for the paper's default.
    """
    n = params.n_vehicles
    i = vehicle
    if not 1 <= i < n:
        raise ValueError(f"vehicle: must be in 1..{n - 1}, got {i}")
    horizon = params.horizon
    pol = {j: as_linear_policy(c, horizon) for j, c in others.items() if j != i}
    a_s, b_s = platoon_matrices(params)
    ns = a_s.shape[0]
    nz = ns + i  # s, u_0 .. u_{i-1}
    preds = list(range(1, i))
    a = np.zeros((horizon, nz, nz))
    b = np.zeros((horizon, nz, 1))
    noise = np.zeros((horizon, nz))
    sel = np.hstack([np.eye(ns), np.zeros((ns, i))])
    for k in range(horizon):
        # inputs at k over [Z, u_i]: predecessors' inputs are coordinates of Z
        w = input_map(params, pol, k, free=(*preds, i))
        fz = a_s @ sel + b_s @ w[:, :nz]
        fb = b_s @ w[:, nz]
        a[k, :ns], b[k, :ns, 0] = fz, fb
        noise[k, ns] = 1.0  # u_0,k+1
        if k + 1 < horizon:
            nxt = input_map(params, pol, k + 1, free=(i,))
            v = nxt[1:i, : ns + 1]  # predecessors' next inputs over [s_{k+1}, u_0,k+1]
            a[k, ns + 1 :] = v[:, :ns] @ fz
            b[k, ns + 1 :, 0] = v[:, :ns] @ fb
            noise[k, ns + 1 :] = v[:, ns]
    idx = state_index(n)
    q = np.zeros((nz, nz))
    q[idx[i, "e_p"], idx[i, "e_p"]] = 1.0
    q[idx[i, "e_v"], idx[i, "e_v"]] = params.alpha
    layout = state_layout(n) + tuple((j, "u") for j in range(i))
    return FullInformationModel(i, layout, a, b, noise, q, np.array([[params.beta]]))


def linear_others(
    params: PlatoonParams, vehicle: int, others: Mapping[int, Any] | None = None
) -> dict[int, Any]:
    """``others`` completed with the paper's default (clipped LQR on P4) for missing followers."""
    out: dict[int, Any] = dict(default_controllers(params, skip=vehicle))
    if others:
        out.update({j: c for j, c in others.items() if j != vehicle})
    return out


def memory_information_model(
    params: PlatoonParams, vehicle: int, others: Mapping[int, Any], process: LeaderProcess
) -> FullInformationModel:
    """The augmented model ``Z = [s, l]`` under a leader with memory (module doc).

    ``noise (K, n_z)`` is the effect of the standard normal innovation ``w_k``.
    """
    if np.abs(process.offset).max() > _ZERO_TOL * max(1.0, float(np.abs(process.noise).max())):
        raise ValueError(
            f"leader {process.spec}: the full-information LQR needs a zero-mean leader input"
        )
    n, i, horizon = params.n_vehicles, vehicle, params.horizon
    if not 1 <= i < n:
        raise ValueError(f"vehicle: must be in 1..{n - 1}, got {i}")
    pol = {j: as_linear_policy(c, horizon) for j, c in others.items() if j != i}
    a_s, b_s = platoon_matrices(params)
    ns, nl = a_s.shape[0], process.dim
    nz = ns + nl
    a = np.zeros((horizon, nz, nz))
    b = np.zeros((horizon, nz, 1))
    sel = np.hstack([a_s, np.zeros((ns, nl))])
    for k in range(horizon):
        w = input_map(params, pol, k, free=(i,), leader_dim=nl)  # over [s, l, u_i]
        a[k, :ns] = sel + b_s @ w[:, :nz]
        a[k, ns:, ns:] = process.transition
        b[k, :ns, 0] = b_s @ w[:, nz]
    noise = np.broadcast_to(np.concatenate([np.zeros(ns), process.noise]), (horizon, nz))
    idx = state_index(n)
    q = np.zeros((nz, nz))
    q[idx[i, "e_p"], idx[i, "e_p"]] = 1.0
    q[idx[i, "e_v"], idx[i, "e_v"]] = params.alpha
    plan = tuple((0, f"plan{h}") for h in range(1, nl))
    layout = state_layout(n) + ((0, "u"), *plan)
    return FullInformationModel(i, layout, a, b, noise.copy(), q, np.array([[params.beta]]))


def lqr_full_gains(
    params: PlatoonParams,
    vehicle: int,
    ssdp: str | SSDP = "P5",
    others: Mapping[int, Any] | None = None,
    process: LeaderProcess | None = None,
) -> Array:
    """``(K, dim)`` optimal (unclipped) gains of ``vehicle`` in ``ssdp``'s observation layout.

    ``others`` default: clipped LQR(P4) for every other follower (paper Sec. VI-C).
    ``process``: a leader with memory (:func:`memory_information_model`); default i.i.d.
    ``ValueError`` when ``ssdp`` misses a coordinate the optimal policy needs
    (it is not full-information: use the optimal linear feedback instead).
    """
    s = get_ssdp(ssdp)
    n = params.n_vehicles
    full = linear_others(params, vehicle, others)
    if process is None:
        model = full_information_model(params, vehicle, full)
    else:
        model = memory_information_model(params, vehicle, full, process)
    g, _ = riccati(model.a, model.b, model.q, model.r)
    g = g[:, 0, :]
    cols = s.columns(vehicle, n)
    pos = {c: p for p, c in enumerate(cols)}
    out = np.zeros((g.shape[0], len(cols)))
    scale = max(float(np.abs(g).max()), 1.0)
    missing = []
    for z, key in enumerate(model.layout):
        if key in pos:
            out[:, pos[key]] = g[:, z]
        elif np.abs(g[:, z]).max() > _ZERO_TOL * scale:
            missing.append(f"{key[1]}[{key[0]}]")
    if missing:
        raise ValueError(
            f"ssdp {s.name}: vehicle {vehicle}'s optimal LQR needs {missing}, which this SSDP "
            "does not observe (not full-information); use the 'optimal-linear' controller"
        )
    return out


def lqr_full_controller(
    params: PlatoonParams,
    vehicle: int,
    ssdp: str | SSDP = "P5",
    others: Mapping[int, Any] | None = None,
    process: LeaderProcess | None = None,
) -> LinearController:
    """Clipped exact LQR of ``vehicle`` on a full-information ``ssdp`` (P5, P6, P3, ...);
    ``process``: a leader with memory (docs/leaders.md §5)."""
    s = get_ssdp(ssdp)
    gains = lqr_full_gains(params, vehicle, s, others, process)
    return LinearController(
        s, vehicle, gains, params.u_min, params.u_max, name=f"lqr-full[{s.name}]"
    )

r"""Certainty-equivalent constrained MPC on the follower model (docs/references.md §4).

At decision ``k`` follower ``i`` solves, for every episode of the batch, the
condensed box-constrained QP over ``h = min(H, K - k)`` steps on the augmented
follower model of :func:`~v2xplatoon.control.lqr.follower_model`
(``z = [e_p, e_v, acc, acc_{i-1}, u_{i-1,k}]``, future predecessor inputs set
to their expectation 0):

.. math::

    \min_{U \in [u_{min}, u_{max}]^h}\ \sum_{t=0}^{h-1} z_t' Q z_t + \beta u_t^2,
    \qquad z_{t+1} = A z_t + B u_t,\ z_0 = z_k,

and applies ``u_0``. With ``h = K - k`` (horizon truncated at the episode end)
and no active bound this is exactly the finite-horizon LQR.

The QP ``min 1/2 U'HU + f'U`` is solved batched: the unconstrained minimiser
``-H^{-1} f`` is used where it is feasible (exact), and projected accelerated
gradient (FISTA with monotone restart) from its clipped value elsewhere.
The acceleration bound (eq43) is omitted: with ``tau > T`` and acceleration
bounds equal to the input bounds it cannot bind once ``u`` is clipped.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.control.lqr import FOLLOWER_COLUMNS, follower_model, follower_positions
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.ssdp import SSDP, get_ssdp

__all__ = ["CondensedQP", "condensed_qp", "solve_box_qp", "MPCController", "mpc_controller"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class CondensedQP:
    """``cost(U) = 1/2 U'HU + (z0' G) U + const`` of an ``h``-step horizon."""

    hessian: Array
    """``(h, h)`` = 2 (Gamma' Qbar Gamma + beta I)."""
    linear: Array
    """``(5, h)``: ``f = z0 @ linear``."""
    inverse: Array
    """``(h, h)`` = hessian^{-1}."""
    lipschitz: float
    """Largest eigenvalue of ``hessian`` (gradient step ``1 / lipschitz``)."""
    strong: float
    """Smallest eigenvalue of ``hessian``."""


def condensed_qp(a: Array, b: Array, q: Array, r: Array, h: int) -> CondensedQP:
    """Condense ``sum_{t<h} z_t'Qz_t + u_t'Ru_t`` with ``z_{t+1} = A z_t + B u_t`` over ``U (h,)``.

    ``a (n, n), b (n, 1), q (n, n), r (1, 1)``; ``h >= 1``.
    """
    n = a.shape[0]
    phi = np.zeros((h, n, n))  # z_t = phi[t] z0 + sum_s gam[t, s] u_s
    gam = np.zeros((h, n, h))
    phi[0] = np.eye(n)
    for t in range(1, h):
        phi[t] = a @ phi[t - 1]
        gam[t] = a @ gam[t - 1]
        gam[t, :, t - 1] = b[:, 0]
    hess = 2.0 * (np.einsum("tns,nm,tmr->sr", gam, q, gam) + float(r[0, 0]) * np.eye(h))
    lin = 2.0 * np.einsum("tnz,nm,tms->zs", phi, q, gam)
    hess = 0.5 * (hess + hess.T)
    eig = np.linalg.eigvalsh(hess)
    return CondensedQP(hess, lin, np.linalg.inv(hess), float(eig[-1]), float(eig[0]))


def solve_box_qp(
    qp: CondensedQP, f: Array, lo: float, hi: float, max_iter: int = 2000, tol: float = 1e-10
) -> Array:
    """Minimise ``1/2 U'HU + f_b'U`` over ``lo <= U <= hi`` for every row ``f_b`` of ``f (B, h)``.

    Returns ``(B, h)``. Feasible unconstrained minimisers are returned as they
    are; the other rows run FISTA with gradient restart until the largest
    step is below ``tol`` or ``max_iter`` iterations.
    """
    u = -f @ qp.inverse  # H symmetric
    bad = np.any((u < lo) | (u > hi), axis=1)
    if not np.any(bad):
        return u
    fb = f[bad]
    x = np.clip(u[bad], lo, hi)
    y = x.copy()
    t = np.ones(len(fb))
    step = 1.0 / qp.lipschitz
    for _ in range(max_iter):
        x_new = np.clip(y - step * (y @ qp.hessian + fb), lo, hi)
        dx = x_new - x
        # restart momentum where the step points uphill (O'Donoghue & Candes 2015)
        restart = np.einsum("bh,bh->b", y - x_new, dx) > 0
        t_new = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * t * t))
        mom = np.where(restart, 0.0, (t - 1.0) / t_new)
        t = np.where(restart, 1.0, t_new)
        y = x_new + mom[:, None] * dx
        x = x_new
        if float(np.abs(dx).max()) < tol:
            break
    u[bad] = x
    return u


@dataclass
class MPCController:
    """Receding-horizon constrained MPC of follower ``vehicle`` acting on ``ssdp``'s observation.

    Quantities of the model state the SSDP does not observe (P1: the
    predecessor's acc and input; P2: its input) are set to 0.
    """

    params: PlatoonParams
    vehicle: int
    ssdp: SSDP
    horizon: int = 20
    """Prediction horizon H (truncated at the episode end); >= 1."""
    max_iter: int = 2000
    """FISTA iterations per QP at most."""
    tol: float = 1e-10
    """FISTA stopping tolerance on the step [m/s^2]."""
    name: str = "mpc"
    _qps: dict[int, CondensedQP] = field(default_factory=dict, init=False, repr=False)
    _select: Array = field(init=False, repr=False)
    _model: tuple[Array, Array, Array, Array] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.ssdp = get_ssdp(self.ssdp)
        if not (isinstance(self.horizon, int | np.integer) and self.horizon >= 1):
            raise ValueError(f"horizon: must be an integer >= 1, got {self.horizon!r}")
        layout = self.ssdp.columns(self.vehicle, self.params.n_vehicles)
        sel = np.zeros((len(layout), len(FOLLOWER_COLUMNS)))
        for c, pos in follower_positions(layout, self.vehicle):
            sel[pos, c] = 1.0
        self._select = sel
        self._model = follower_model(self.params, self.vehicle)

    def qp(self, h: int) -> CondensedQP:
        """The (cached) condensed QP of an ``h``-step horizon."""
        if h not in self._qps:
            self._qps[h] = condensed_qp(*self._model, h)
        return self._qps[h]

    def plan(self, obs: Array, k: int) -> Array:
        """Optimal input sequences ``(B, h)`` for observations ``(B, dim)`` at decision ``k``."""
        h = max(1, min(self.horizon, self.params.horizon - k))
        qp = self.qp(h)
        z0 = np.asarray(obs, dtype=np.float64) @ self._select
        return solve_box_qp(
            qp, z0 @ qp.linear, self.params.u_min, self.params.u_max, self.max_iter, self.tol
        )

    def act(self, obs: Array, k: int) -> Array:
        """``(B,)`` first inputs of the plans."""
        return self.plan(obs, k)[:, 0]


def mpc_controller(
    params: PlatoonParams, vehicle: int, ssdp: str | SSDP = "P3", horizon: int = 20
) -> MPCController:
    """Constrained certainty-equivalent MPC of ``vehicle`` on ``ssdp`` with horizon ``horizon``."""
    return MPCController(
        params, vehicle, get_ssdp(ssdp), horizon, name=f"mpc[{get_ssdp(ssdp).name},H={horizon}]"
    )

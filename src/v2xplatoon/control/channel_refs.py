r"""References under a V2X channel (docs/channel.md §7).

* :class:`PredictorController`: a deployed controller that propagates each stale
  held message forward by its age with the vehicle model before applying a base
  controller (as deployed CACC compensates its communication delay);
* :func:`delayed_expected_returns`: exact expected returns of a platoon of linear
  controllers when every V2X field arrives a fixed ``d`` steps late without loss
  (the closed loop stays linear in the state augmented with ``d`` past states and
  inputs; its moments follow a Lyapunov recursion as in
  :mod:`~.linear_platoon`);
* :func:`delayed_string_stability_peak` and :func:`min_string_stable_headway`:
  classical PF CACC with its feed-forward ``u_{i-1}`` delayed ``d`` steps::

      Gamma_d(s) = (K(s) G_{i-1}(s) / s + k_ff e^{-s d T}) / (1 + K(s) H(s) G_i(s) / s),

  ``K = k_p + k_d s``, ``H = 1 + h s`` (docs/references.md §5 for ``d = 0``); the
  forward-Euler variant replaces ``1/s`` by ``T / (z - 1)`` and the delay by ``z^{-d}``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.control.cacc import PLOEG_2011, CACCGains
from v2xplatoon.control.delayed_linear import delayed_inputs, delayed_layout, delayed_transition
from v2xplatoon.control.linear_platoon import (
    as_linear_policy,
    initial_moments,
    leader_moments,
    state_index,
)
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.ssdp import DEFAULT_AGE_MAX, SSDP, with_age

__all__ = [
    "PredictorController",
    "predictor",
    "delayed_expected_returns",
    "delayed_string_stability_tf",
    "delayed_string_stability_peak",
    "min_string_stable_headway",
]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class PredictorController:
    """``base`` applied to the held messages propagated forward by their ages.

    For each other vehicle ``j`` of the observation whose newest message is ``a``
    steps old (the age column), its ``acc`` is propagated ``a`` steps with the
    driveline model (eq4) under the held input ``u_j`` (zero-order hold), its
    ``e_p`` / ``e_v`` with eq30 assuming its predecessor keeps ``j``'s acceleration
    (``e_v`` constant), and ``u_j`` is held. Ages of ``age_max`` (nothing received)
    are not propagated. ``ssdp`` is the age variant of ``base.ssdp``.
    """

    base: Any
    """A controller on the SSDP without ages (e.g. clipped LQR or CACC)."""
    params: PlatoonParams
    vehicle: int
    ssdp: SSDP
    name: str = "predictor"

    def act(self, obs: Array, k: int) -> Array:
        """``(B,)`` inputs for ``(B, dim)`` observations with age columns."""
        n = self.params.n_vehicles
        cols = self.ssdp.columns(self.vehicle, n)
        base_dim = self.base.ssdp.dim(self.vehicle, n)
        ages = {j: obs[:, c] for c, (j, q) in enumerate(cols) if q == "age"}
        x = obs[:, :base_dim].copy()
        t, tau, h = self.params.dt, self.params.driveline_tau, self.params.time_gap
        for j, age in ages.items():
            where = {q: c for c, (jj, q) in enumerate(cols[:base_dim]) if jj == j}
            steps = np.where(age >= self.ssdp.age_max, 0, age).astype(np.int64)
            if not steps.any():
                continue
            acc = x[:, where["acc"]] if "acc" in where else None
            u = x[:, where["u"]] if "u" in where else None
            ep = x[:, where["e_p"]] if "e_p" in where else None
            ev = x[:, where["e_v"]] if "e_v" in where else None
            for s in range(int(steps.max())):
                go = steps > s
                if acc is None:
                    break
                if ep is not None and ev is not None and j > 0:
                    ep = np.where(go, ep + t * (ev - h[j] * acc), ep)
                if u is not None:
                    acc = np.where(go, acc + (t / tau[j]) * (u - acc), acc)
            for q, val in (("acc", acc), ("e_p", ep)):
                if val is not None and q in where:
                    x[:, where[q]] = val
        return np.asarray(self.base.act(x, k), dtype=np.float64)


def predictor(
    base: Any, params: PlatoonParams, vehicle: int, age_max: int = DEFAULT_AGE_MAX
) -> PredictorController:
    """Wrap ``base`` (on an SSDP without ages) into a :class:`PredictorController`."""
    s = base.ssdp
    if s.age_max:
        raise ValueError(f"predictor: base controller's ssdp {s.name} already has age columns")
    name = f"{getattr(base, 'name', 'controller')}+predict"
    return PredictorController(base, params, vehicle, with_age(s, age_max), name)


def _delayed_loop(
    params: PlatoonParams, controllers: Mapping[int, Any], delay: int
) -> tuple[Array, Array, int]:
    """``(inputs (K, N, n_x), transition (K, n_z, n_x), n_z)`` of the augmented closed loop
    over ``X_k = [Z_k, u_0,k]`` (:mod:`~.delayed_linear`)."""
    n, horizon = params.n_vehicles, params.horizon
    policies = {j: as_linear_policy(c, horizon) for j, c in controllers.items()}
    if set(policies) != set(range(1, n)):
        raise ValueError(f"controllers: need a linear controller for every follower 1..{n - 1}")
    layout = delayed_layout(params, delay, {j: pol.ssdp for j, pol in policies.items()})
    inputs = np.stack([delayed_inputs(layout, policies, k) for k in range(horizon)])
    trans = np.stack([delayed_transition(params, layout, rows) for rows in inputs])
    return inputs, trans, layout.n_z


def delayed_expected_returns(
    params: PlatoonParams,
    controllers: Mapping[int, Any],
    delay: int,
    leader_std: float = 1.0,
    leader_mean: float = 0.0,
    scaled: bool = True,
) -> Array:
    """Exact expected return of every vehicle ``(N,)`` when every V2X field is delayed by a
    fixed ``delay`` steps without loss (``delay=0``: no channel); linear, unclipped followers,
    the leader's clipped-Gaussian input moments (:func:`~.linear_platoon.leader_moments`)."""
    if not (isinstance(delay, int) and delay >= 0):
        raise ValueError(f"delay: must be an integer >= 0 [steps], got {delay!r}")
    inputs, trans, nz = _delayed_loop(params, controllers, delay)
    lm, lv = leader_moments(params, leader_std, leader_mean, True)
    n = params.n_vehicles
    idx = state_index(n)
    ns = len(idx)
    mean0, _ = initial_moments(params)
    mean = np.zeros(nz)
    mean[:ns] = mean0
    cov = np.zeros((nz, nz))
    total = np.zeros(n)
    for k in range(params.horizon):
        mx = np.append(mean, lm)
        cx = np.zeros((nz + 1, nz + 1))
        cx[:nz, :nz] = cov
        cx[nz, nz] = lv
        second = cx + np.outer(mx, mx)
        cost = params.beta * np.einsum("nx,xy,ny->n", inputs[k], second, inputs[k])
        for j in range(1, n):
            ip, iv = idx[j, "e_p"], idx[j, "e_v"]
            cost[j] += second[ip, ip] + params.alpha * second[iv, iv]
        total -= cost
        f = trans[k]
        fz, fu = f[:, :nz], f[:, nz]
        mean = fz @ mean + fu * lm
        c = fz @ cov @ fz.T + lv * np.outer(fu, fu)
        cov = 0.5 * (c + c.T)
    return total * params.reward_scale if scaled else total


def delayed_string_stability_tf(
    params: PlatoonParams,
    vehicle: int,
    omega: Array,
    delay: int,
    gains: CACCGains = PLOEG_2011,
    time_gap: float | None = None,
    discrete: bool = False,
) -> NDArray[np.complex128]:
    """``U_i / U_{i-1}`` of PF CACC whose feed-forward ``u_{i-1}`` arrives ``delay`` steps late,
    at ``omega (n,)`` [rad/s]: continuous time with the delay ``e^{-s d T}`` (Ploeg et al.
    2011), or the simulator's forward-Euler model with ``z^{-d}`` when ``discrete``;
    ``time_gap`` overrides ``h_i`` [s]."""
    if not (isinstance(delay, int) and delay >= 0):
        raise ValueError(f"delay: must be an integer >= 0 [steps], got {delay!r}")
    t = params.dt
    w = np.asarray(omega, dtype=np.float64)
    tau_i, tau_p = params.driveline_tau[vehicle], params.driveline_tau[vehicle - 1]
    h = params.time_gap[vehicle] if time_gap is None else time_gap
    if discrete:
        z = np.exp(1j * w * t)
        integ = t / (z - 1.0)
        g_i = (t / tau_i) / (z - 1.0 + t / tau_i)
        g_p = (t / tau_p) / (z - 1.0 + t / tau_p)
        late = z ** (-delay)
    else:
        s = 1j * w
        integ = 1.0 / s
        g_i = 1.0 / (tau_i * s + 1.0)
        g_p = 1.0 / (tau_p * s + 1.0)
        late = np.exp(-s * delay * t)
    k = gains.k_p * integ + gains.k_d
    num = k * integ * g_p + gains.k_ff * late
    return np.asarray(num / (1.0 + k * (integ + h) * g_i))


def delayed_string_stability_peak(
    params: PlatoonParams,
    vehicle: int,
    delay: int,
    gains: CACCGains = PLOEG_2011,
    time_gap: float | None = None,
    discrete: bool = False,
    n_omega: int = 20000,
) -> float:
    """``sup_w |Gamma_d(jw)|`` on a log grid of ``(1e-4, w_max)`` rad/s (``w_max = 1e3``, or
    ``pi / T`` when ``discrete``); ``<= 1``: string stable (Ploeg et al. 2011)."""
    w_max = math.pi / params.dt * (1 - 1e-9) if discrete else 1e3
    w = np.geomspace(1e-4, w_max, n_omega)
    tf = delayed_string_stability_tf(params, vehicle, w, delay, gains, time_gap, discrete)
    return float(np.abs(tf).max())


def min_string_stable_headway(
    params: PlatoonParams,
    vehicle: int,
    delay: int,
    gains: CACCGains = PLOEG_2011,
    h_max: float = 5.0,
    tol: float = 1e-3,
    discrete: bool = False,
) -> float:
    """Smallest time headway ``h`` [s] in ``[0, h_max]`` with peak ``<= 1`` (bisection; the
    peak decreases with ``h``); ``inf`` if even ``h_max`` is not string stable."""

    def ok(h: float) -> bool:
        peak = delayed_string_stability_peak(params, vehicle, delay, gains, h, discrete)
        return peak <= 1.0 + 1e-6

    if not ok(h_max):
        return math.inf
    lo, hi = 0.0, h_max
    if ok(lo):
        return 0.0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if ok(mid) else (mid, hi)
    return hi

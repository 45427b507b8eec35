r"""Classical linear CACC (docs/references.md §5): PD on the spacing error plus feed-forward.

PF law of follower ``i`` (static version of the CACC of Ploeg et al. 2011,
"Design and experimental evaluation of cooperative adaptive cruise control",
IEEE ITSC, and Naus et al. 2010, "String-stable CACC design and experimental
validation: a frequency-domain approach", IEEE TVT 59(9))::

    u_i = k_p e_p,i + k_d de_p,i/dt + k_ff u_{i-1},     de_p,i/dt = e_v,i - h_i acc_i   (eq30)

i.e. ``K(s) = k_p + k_d s`` on the spacing error of the constant time-headway
policy plus feed-forward of the predecessor's input, which the coordinated
decision order delivers in the same step (so the feed-forward filter ``1/H(s)``
of Ploeg/Naus, needed there to compensate a communication delay, is omitted
and the law is memoryless). The PLF variant adds ``k_leader u_0``.
Default gains are Ploeg et al.'s ``k_p = 0.2 s^-2, k_d = 0.7 s^-1`` with
``k_ff = 1``.

String stability (PF): with ``G_j(s) = 1 / (tau_j s + 1)`` (eq4) the
input-to-input transfer ``Gamma(s) = U_i / U_{i-1}`` is

.. math::

    \Gamma(s) = \frac{K(s) G_{i-1}(s) + k_{ff} s^2}{s^2 + K(s) H(s) G_i(s)},
    \qquad H(s) = 1 + h_i s,

and :func:`string_stability_peak` returns ``sup_w |Gamma(jw)|`` (or of the
acceleration ratio ``A_i / A_{i-1} = Gamma G_i / G_{i-1}``), in continuous
time or for the simulator's forward-Euler model (``s -> (z - 1) / T``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.control.lqr import LinearController
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.ssdp import SSDP, get_ssdp

__all__ = [
    "CACCGains",
    "PLOEG_2011",
    "PLF_DEFAULT",
    "cacc_gain_vector",
    "cacc_controller",
    "string_stability_tf",
    "string_stability_peak",
    "closed_loop_poles",
]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class CACCGains:
    """Gains of the CACC law (module docstring)."""

    k_p: float = 0.2
    """Spacing-error gain [1/s^2]; > 0."""
    k_d: float = 0.7
    """Spacing-error-rate gain [1/s]; > 0."""
    k_ff: float = 1.0
    """Feed-forward gain on the predecessor's input u_{i-1} [-]."""
    k_leader: float = 0.0
    """Feed-forward gain on the leader's input u_0 [-] (PLF variant)."""

    def __post_init__(self) -> None:
        for name in ("k_p", "k_d"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be > 0, got {v}")
        for name in ("k_ff", "k_leader"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name}: must be finite")


PLOEG_2011 = CACCGains()
"""``k_p = 0.2, k_d = 0.7, k_ff = 1`` (Ploeg et al. 2011)."""

PLF_DEFAULT = CACCGains(k_ff=0.5, k_leader=0.5)
"""PLF variant: the feed-forward split equally between predecessor and leader (our choice)."""


def cacc_gain_vector(
    params: PlatoonParams, vehicle: int, ssdp: str | SSDP, gains: CACCGains = PLOEG_2011
) -> Array:
    """``(dim,)`` gains ``g`` with ``u = -g @ obs`` in ``ssdp``'s layout for ``vehicle``.

    Terms on quantities the SSDP does not observe are dropped (P1: no
    feed-forward; P4 has no leader input for ``vehicle > 1``).
    """
    s = get_ssdp(ssdp)
    i = vehicle
    layout = s.columns(i, params.n_vehicles)
    terms = {
        (i, "e_p"): gains.k_p,
        (i, "e_v"): gains.k_d,
        (i, "acc"): -gains.k_d * params.time_gap[i],
        (i - 1, "u"): gains.k_ff,
    }
    terms[(0, "u")] = terms.get((0, "u"), 0.0) + gains.k_leader
    out = np.zeros(len(layout))
    for key, val in terms.items():
        if key in layout:
            out[layout.index(key)] = -val
    return out


def cacc_controller(
    params: PlatoonParams,
    vehicle: int,
    ssdp: str | SSDP = "P4",
    gains: CACCGains = PLOEG_2011,
) -> LinearController:
    """The CACC law as a clipped, time-invariant :class:`~.lqr.LinearController`."""
    s = get_ssdp(ssdp)
    g = np.tile(cacc_gain_vector(params, vehicle, s, gains), (params.horizon, 1))
    return LinearController(s, vehicle, g, params.u_min, params.u_max, name=f"cacc[{s.name}]")


def string_stability_tf(
    params: PlatoonParams,
    vehicle: int,
    omega: Array,
    gains: CACCGains = PLOEG_2011,
    discrete: bool = False,
    quantity: str = "u",
) -> NDArray[np.complex128]:
    """PF string-stability transfer of follower ``vehicle`` at frequencies ``omega (n,)`` [rad/s].

    ``quantity="u"``: ``U_i / U_{i-1}``; ``"acc"``: ``A_i / A_{i-1}``. ``discrete``
    uses the forward-Euler model of the simulator (``omega`` up to ``pi / T``).
    """
    if quantity not in ("u", "acc"):
        raise ValueError(f"quantity: must be 'u' or 'acc', got {quantity!r}")
    n = params.n_vehicles
    if not 1 <= vehicle < n:
        raise ValueError(f"vehicle: must be in 1..{n - 1}, got {vehicle}")
    w = np.asarray(omega, dtype=np.float64)
    t = params.dt
    tau_i, tau_p = params.driveline_tau[vehicle], params.driveline_tau[vehicle - 1]
    h = params.time_gap[vehicle]
    if discrete:
        z = np.exp(1j * w * t)
        integ = t / (z - 1.0)  # 1/s -> T/(z-1)
        g_i = (t / tau_i) / (z - 1.0 + t / tau_i)
        g_p = (t / tau_p) / (z - 1.0 + t / tau_p)
    else:
        s = 1j * w
        integ = 1.0 / s
        g_i = 1.0 / (tau_i * s + 1.0)
        g_p = 1.0 / (tau_p * s + 1.0)
    k = gains.k_p * integ + gains.k_d  # K(s) / s
    gamma = (k * integ * g_p + gains.k_ff) / (1.0 + k * (integ + h) * g_i)
    return np.asarray(gamma * g_i / g_p if quantity == "acc" else gamma)


def string_stability_peak(
    params: PlatoonParams,
    vehicle: int,
    gains: CACCGains = PLOEG_2011,
    discrete: bool = False,
    quantity: str = "u",
    n_omega: int = 20000,
) -> tuple[float, float]:
    """``(sup_w |Gamma(jw)|, argmax w [rad/s])`` on a log grid (up to ``pi / T`` when ``discrete``).

    ``<= 1`` means the PF loop attenuates ``quantity`` along the platoon
    (string stable in the L2 sense, Ploeg et al. 2011).
    """
    w_max = math.pi / params.dt if discrete else 1e4
    w = np.geomspace(1e-4, w_max * (1 - 1e-9), n_omega)
    mag = np.abs(string_stability_tf(params, vehicle, w, gains, discrete, quantity))
    k = int(np.argmax(mag))
    return float(mag[k]), float(w[k])


def closed_loop_poles(
    params: PlatoonParams, vehicle: int, gains: CACCGains = PLOEG_2011
) -> NDArray[np.complex128]:
    """Eigenvalues ``(3,)`` of follower ``vehicle``'s discrete closed loop on ``[e_p, e_v, acc]``.

    The predecessor is an exogenous input; ``|pole| < 1`` for internal stability.
    """
    t = params.dt
    tau = params.driveline_tau[vehicle]
    h = params.time_gap[vehicle]
    a = np.array([[1.0, t, -t * h], [0.0, 1.0, -t], [0.0, 0.0, 1.0 - t / tau]])
    k = np.array([gains.k_p, gains.k_d, -gains.k_d * h])  # u = k @ [e_p, e_v, acc] + ff
    a_cl = a + np.outer([0.0, 0.0, t / tau], k)
    return np.linalg.eigvals(a_cl).astype(np.complex128)

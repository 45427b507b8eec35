r"""String stability of a platoon of linear controllers in the frequency domain
(docs/references.md §11).

When every follower applies linear feedback ``u_j = -g_j . obs_j``
(:class:`~v2xplatoon.control.lqr.LinearController`; clipping ignored) the platoon is a
discrete-time linear system driven by the leader's input ``u_0`` alone
(:func:`~v2xplatoon.control.linear_platoon.closed_loop`). With the gains of one step
``k`` held fixed (the *stationary* gains) it is time invariant,

.. math::

    s_{k+1} = F s_k + f u_{0,k}, \qquad H_j(z) = c_j (zI - F)^{-1} f + d_j,

where ``c_j, d_j`` read a quantity of vehicle ``j`` (its spacing error ``e_p,j``, its
acceleration or its input) off ``[s_k, u_0,k]``. The string-stability transfer of
follower ``i`` is the ratio of its response to its predecessor's,

.. math::

    \Gamma_i(z) = \frac{H_i(z)}{H_{i-1}(z)}
        = \frac{E_{p,i}(z)}{E_{p,i-1}(z)} \quad (\text{quantity } e_p),

the transfer from the predecessor's spacing error to the own one, evaluated on the unit
circle ``z = e^{j \omega T}``, ``0 < \omega \le \pi / T``. For a predecessor-follower
topology it is the product of the loops between them; for any other topology (PLF, TPF,
P5) it is still the map the leader's excitation takes from ``e_p,i-1`` to ``e_p,i``.
``||\Gamma_i||_\infty <= 1`` for every ``i`` means spacing errors do not grow along the
platoon at any frequency (string stability in the l2 sense; Ploeg et al. 2011). With
quantity ``u`` (``U_i / U_{i-1}``, the choice of the CACC literature, also defined for
``i = 1`` against the leader's input) and a homogeneous platoon the three ratios agree.

Stationary gains: the gains of one step ``k`` (``step``). The default ``k = 0`` is the
step farthest from the end of the horizon: there the finite-horizon LQR gains are the
infinite-horizon (discrete algebraic Riccati) gains, to 3e-12 for the paper's
``K = 100``; CACC's gains are constant. The optimal-linear gains vary along the whole
episode (they also answer the fixed start state and the end of the episode);
:func:`stationary_step` gives them ``K // 2`` instead, far from both ends, and the norm
depends on that choice (docs/references.md §11).

The norm is the maximum of ``|\Gamma_i|`` over a grid (log- and linearly spaced up to
``pi / T``) refined by a bounded scalar search around the grid's peak.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import optimize

from v2xplatoon.control.linear_platoon import closed_loop, state_index
from v2xplatoon.sim.params import PlatoonParams

__all__ = [
    "QUANTITIES",
    "frequency_grid",
    "hinf_norm",
    "platoon_response",
    "StringStability",
    "string_stability",
    "linear_hinf",
    "stationary_step",
]

Array = NDArray[np.float64]
Complex = NDArray[np.complex128]

QUANTITIES = ("e_p", "acc", "u")
"""Quantities whose ratio along the platoon :func:`string_stability` can take."""


def frequency_grid(dt: float, n: int = 2000) -> Array:
    """``(n,)`` increasing frequencies [rad/s] in ``(0, pi / dt]``: half log-spaced from
    ``1e-4 pi / dt``, half linearly spaced (resolves both a low-frequency peak and one near
    the Nyquist frequency)."""
    if n < 4:
        raise ValueError(f"n_omega: must be >= 4, got {n}")
    nyq = math.pi / dt
    grid = np.concatenate([np.geomspace(1e-4 * nyq, nyq, n // 2), np.linspace(0, nyq, n - n // 2)])
    return np.unique(grid[grid > 0])


def hinf_norm(
    magnitude: Any, omega: Array, refine: bool = True, xatol: float = 1e-10
) -> tuple[float, float]:
    """``(sup_w |G(e^{jwT})|, argmax w [rad/s])`` of ``magnitude``, a function mapping
    frequencies ``(n,)`` [rad/s] to ``|G| (n,)``: the grid's maximum over ``omega (n,)``,
    then (``refine``) a bounded search between the peak's grid neighbours."""
    w = np.asarray(omega, dtype=np.float64)
    mag = np.asarray(magnitude(w), dtype=np.float64)
    if not np.isfinite(mag).all():
        return math.inf, float(w[int(np.argmax(~np.isfinite(mag)))])
    k = int(np.argmax(mag))
    peak, w_peak = float(mag[k]), float(w[k])
    if not refine or w.size < 3:
        return peak, w_peak
    lo, hi = w[max(k - 1, 0)], w[min(k + 1, w.size - 1)]
    if hi <= lo:
        return peak, w_peak
    found = optimize.minimize_scalar(
        lambda x: -float(magnitude(np.array([x]))[0]),
        bounds=(lo, hi),
        method="bounded",
        options={"xatol": xatol},
    )
    if -found.fun > peak:
        return float(-found.fun), float(found.x)
    return peak, w_peak


@dataclass(frozen=True)
class _Stationary:
    """The stationary closed loop ``s' = F s + f u_0`` and the read-out ``q = read @ [s, u_0]``."""

    f_s: Array
    f_u: Array
    read: Array
    step: int

    def response(self, omega: Array, dt: float) -> Complex:
        """``(n, N)`` responses at ``omega (n,)`` [rad/s]."""
        ns = self.f_s.shape[0]
        z = np.exp(1j * np.asarray(omega, dtype=np.float64) * dt)
        lhs = z[:, None, None] * np.eye(ns)[None] - self.f_s[None]
        rhs = np.broadcast_to(self.f_u, (z.size, ns))[..., None]
        states = np.linalg.solve(lhs, rhs)[..., 0]
        return np.asarray(states @ self.read[:, :ns].T + self.read[:, ns][None])

    @property
    def spectral_radius(self) -> float:
        return float(np.abs(np.linalg.eigvals(self.f_s)).max())


def _stationary(
    params: PlatoonParams, controllers: Mapping[int, Any], quantity: str, step: int | None
) -> _Stationary:
    if quantity not in QUANTITIES:
        raise ValueError(f"quantity: must be one of {list(QUANTITIES)}, got {quantity!r}")
    loop = closed_loop(params, controllers)
    horizon = loop.transition.shape[0]
    k = 0 if step is None else step
    if not (isinstance(k, int) and 0 <= k < horizon):
        raise ValueError(f"step: must be an integer in 0..{horizon - 1}, got {step!r}")
    n = params.n_vehicles
    ns = loop.n_state
    idx = state_index(n)
    read = np.zeros((n, ns + 1))  # quantity of vehicle j = read[j] @ [s, u_0]
    for j in range(n):
        if quantity == "u":
            read[j] = loop.inputs[k][j]
        elif quantity == "acc":
            read[j, idx[j, "acc"]] = 1.0
        elif j > 0:
            read[j, idx[j, "e_p"]] = 1.0
    trans = loop.transition[k]
    return _Stationary(trans[:, :ns], trans[:, ns], read, k)


def platoon_response(
    params: PlatoonParams,
    controllers: Mapping[int, Any],
    omega: Array,
    quantity: str = "e_p",
    step: int | None = None,
) -> tuple[Complex, float]:
    """Responses ``H_j(e^{jwT})`` to the leader's input, ``(n, N)`` for ``omega (n,)`` [rad/s],
    and the spectral radius of the stationary closed loop ``F``.

    Column ``j`` is ``quantity`` of vehicle ``j`` (column 0: the leader's, zero for
    ``e_p``); ``controllers``: linear controllers of every follower, their gains taken at
    ``step`` (default 0).
    """
    loop = _stationary(params, controllers, quantity, step)
    return loop.response(omega, params.dt), loop.spectral_radius


@dataclass(frozen=True)
class StringStability:
    """``||Gamma_i||_inf`` of every analysed follower, with the responses on a grid."""

    quantity: str
    """``e_p``, ``acc`` or ``u``: the ratio ``Q_i / Q_{i-1}`` taken."""
    vehicles: tuple[int, ...]
    """Followers ``i`` analysed (``2..N-1`` for ``e_p``, ``1..N-1`` otherwise)."""
    peaks: tuple[float, ...]
    """``||Gamma_i||_inf`` per analysed follower (``inf``: the loop is unstable)."""
    peak_omega: tuple[float, ...]
    """Frequency of each peak [rad/s]."""
    spectral_radius: float
    """Largest ``|eigenvalue|`` of the stationary closed loop (``< 1``: stable)."""
    step: int
    """Step whose gains were used."""
    dt: float
    """Sampling time ``T`` [s]."""
    omega: Array
    """``(n,)`` grid frequencies [rad/s]."""
    magnitude: Array
    """``(n, len(vehicles))`` ``|Gamma_i(e^{jwT})|`` on the grid."""

    @property
    def string_stable(self) -> tuple[bool, ...]:
        """Per analysed follower: ``||Gamma_i||_inf <= 1`` (to ``1e-9``) and a stable loop."""
        ok = self.spectral_radius < 1.0
        return tuple(ok and p <= 1.0 + 1e-9 for p in self.peaks)

    def rows(self) -> list[dict[str, Any]]:
        """One dict per analysed follower (the CSV rows)."""
        return [
            {
                "vehicle": i,
                "quantity": self.quantity,
                "hinf": peak,
                "omega_peak": w,
                "freq_peak_hz": w / (2 * math.pi),
                "string_stable": stable,
            }
            for i, peak, w, stable in zip(
                self.vehicles, self.peaks, self.peak_omega, self.string_stable, strict=True
            )
        ]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (no grid)."""
        return {
            "quantity": self.quantity,
            "step": self.step,
            "dt": self.dt,
            "spectral_radius": self.spectral_radius,
            "vehicles": self.rows(),
        }

    def to_markdown(self, title: str = "") -> str:
        """A Markdown table, one row per follower."""
        q = self.quantity
        lines = [f"{title}\n" if title else ""]
        lines += [
            f"| vehicle i | H-inf norm of {q},i / {q},i-1 | at f [Hz] | string stable |",
            "|---|---|---|---|",
        ]
        for r in self.rows():
            lines.append(
                f"| {r['vehicle']} | {r['hinf']:.4f} | {r['freq_peak_hz']:.4g} | "
                f"{'yes' if r['string_stable'] else 'no'} |"
            )
        lines.append("")
        lines.append(
            f"Stationary gains of step {self.step}; spectral radius of the closed loop "
            f"{self.spectral_radius:.4f} (T = {self.dt:g} s)."
        )
        return "\n".join(lines).lstrip("\n") + "\n"

    def plot(self, path: str | Path, title: str = "") -> Path:
        """Write ``|Gamma_i(e^{jwT})|`` against frequency [Hz] (log axes) to ``path``."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.4, 4.0))
        freq = self.omega / (2 * math.pi)
        for c, i in enumerate(self.vehicles):
            ax.loglog(freq, self.magnitude[:, c], label=f"vehicle {i}")
        ax.axhline(1.0, color="k", lw=0.8, ls="--")
        ax.set_xlabel("frequency [Hz]")
        q = self.quantity
        ax.set_ylabel(f"|{q},i / {q},i-1|")
        ax.set_title(title or f"string stability ({q})")
        ax.legend(fontsize="small")
        ax.grid(True, which="both", lw=0.3)
        fig.tight_layout()
        out = Path(path)
        fig.savefig(out, dpi=120)
        plt.close(fig)
        return out


def string_stability(
    params: PlatoonParams,
    controllers: Mapping[int, Any],
    quantity: str = "e_p",
    step: int | None = None,
    vehicles: Sequence[int] | None = None,
    n_omega: int = 2000,
) -> StringStability:
    """``||Gamma_i||_inf`` of the linear platoon ``controllers`` (module docstring).

    Parameters
    ----------
    params : PlatoonParams
    controllers : follower -> linear controller (``ssdp`` and ``gains (K, dim)``), every
        follower 1..N-1; ``ValueError`` for one that is not linear (MPC, a network).
    quantity : ``e_p`` (default), ``acc`` or ``u``.
    step : step whose gains are used; default 0 (:func:`stationary_step`).
    vehicles : followers to analyse; default ``2..N-1`` for ``e_p``, ``1..N-1`` otherwise.
    n_omega : grid size before the refinement.
    """
    n = params.n_vehicles
    first = 2 if quantity == "e_p" else 1
    chosen = tuple(range(first, n)) if vehicles is None else tuple(vehicles)
    for i in chosen:
        if not first <= i < n:
            raise ValueError(
                f"vehicles: {i} has no predecessor {quantity} to compare with; allowed "
                f"{first}..{n - 1}"
            )
    omega = frequency_grid(params.dt, n_omega)
    loop = _stationary(params, controllers, quantity, step)
    radius = loop.spectral_radius

    def ratio(w: Array, i: int) -> Array:
        r = loop.response(w, params.dt)
        return np.asarray(np.abs(r[:, i] / r[:, i - 1]))

    with np.errstate(divide="ignore", invalid="ignore"):
        resp = loop.response(omega, params.dt)
        mag = np.abs(resp[:, list(chosen)] / resp[:, [i - 1 for i in chosen]])
        found = [
            (math.inf, math.nan) if radius >= 1.0 else hinf_norm(lambda w, i=i: ratio(w, i), omega)
            for i in chosen
        ]
    return StringStability(
        quantity,
        chosen,
        tuple(p for p, _ in found),
        tuple(w for _, w in found),
        radius,
        loop.step,
        params.dt,
        omega,
        mag,
    )


def stationary_step(controller: str, horizon: int) -> int:
    """The step whose gains :func:`string_stability` should use for reference ``controller``
    (a registry name): ``K // 2`` for ``optimal-linear`` (time-varying gains), else 0."""
    return horizon // 2 if controller == "optimal-linear" else 0


def linear_hinf(
    params: PlatoonParams, controllers: Mapping[int, Any], step: int = 0
) -> list[float] | None:
    """``||E_p,i / E_p,i-1||_inf`` for i = 2..N-1 (beside the time-domain l2 ratios of
    :meth:`~v2xplatoon.sim.rollout.Trajectory.spacing_amplification`), or ``None`` when
    some controller is not linear or the platoon has fewer than three vehicles."""
    if params.n_vehicles < 3:
        return None
    try:
        return list(string_stability(params, controllers, step=step).peaks)
    except ValueError:
        return None

"""Metrics of real driving computed from a recorded roll-out (docs/driving.md §5).

Every function takes a :class:`~v2xplatoon.sim.rollout.Trajectory` (time-major arrays
``(K+1, B, N)``) and returns batch-first arrays: ``(B, N-1)`` for per-follower
quantities (column ``j`` is follower ``j + 1``), ``(B, N)`` where the leader is included.
:func:`driving_metrics` collects them by name.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.rollout import Trajectory

__all__ = [
    "FOLLOWER_METRICS",
    "gap_series",
    "time_gap_min",
    "jerk",
    "amplification",
    "driving_metrics",
    "per_vehicle_rows",
    "leader_speed_check",
    "DIVERGENCE_BOUND",
    "diverged",
]

Array = NDArray[np.float64]

FOLLOWER_METRICS: dict[str, str] = {
    "return": "scaled return, sum of eq13 x 5e-3 over the episode",
    "return_per_10s": "the return per 100 steps (the paper's 10-s episode scale)",
    "spacing_mean": "mean spacing error e_p [m] (a steady offset from the desired gap)",
    "spacing_rms": "RMS spacing error e_p [m]",
    "spacing_max": "largest |e_p| [m]",
    "min_gap": "smallest bumper-to-bumper gap d_i [m] (eq5)",
    "min_time_gap": "smallest d_i / v_i over steps with v_i >= 1 m/s [s]",
    "collision": "1 if the gap ever reached <= 0 m",
    "jerk_rms": "RMS jerk (acc[k+1] - acc[k]) / T [m/s^3]",
    "jerk_max": "largest |jerk| [m/s^3]",
    "min_speed": "smallest speed [m/s]; < 0 means the vehicle rolled backwards",
    "error_amplification": "||e_p,i||_2 / ||e_p,i-1||_2 (follower 1: not defined)",
    "acc_amplification": "||acc_i||_2 / ||acc_i-1||_2, from the leader on",
    "acc_peak_amplification": "max|acc_i| / max|acc_i-1|, from the leader on",
}
"""Per-follower metric name -> meaning (columns of the experiment's tables)."""


def gap_series(traj: Trajectory, params: PlatoonParams) -> Array:
    """Bumper-to-bumper gaps ``(K+1, B, N-1)`` [m] (eq5)."""
    length = np.asarray(params.length, dtype=np.float64)
    return traj.position[:, :, :-1] - traj.position[:, :, 1:] - length[:-1]


def time_gap_min(traj: Trajectory, params: PlatoonParams, min_speed: float = 1.0) -> Array:
    """``(B, N-1)``: smallest ``d_i / v_i`` [s] over the steps where ``v_i >= min_speed``.

    The time gap is not defined at standstill; ``inf`` where the follower never reaches
    ``min_speed``.
    """
    gap = gap_series(traj, params)
    v = traj.velocity[:, :, 1:]
    ratio = np.where(v >= min_speed, gap / np.maximum(v, min_speed), np.inf)
    return ratio.min(axis=0)


def jerk(traj: Trajectory, dt: float) -> Array:
    """``(K, B, N)`` jerk [m/s^3], the difference of successive accelerations over ``T``."""
    return np.diff(traj.acc, axis=0) / dt


def amplification(x: Array, peak: bool = False) -> Array:
    """``(B, N-1)``: ``||x_i|| / ||x_{i-1}||`` over time for ``i = 1..N-1`` of ``x (K, B, N)``.

    The l2 norm over time, or the largest magnitude when ``peak``. Below 1 the quantity
    shrinks from vehicle to vehicle (string stability in that norm on this episode);
    ``nan`` where the predecessor's norm is 0.
    """
    norm = np.abs(x).max(axis=0) if peak else np.sqrt((x**2).sum(axis=0))
    prev = norm[:, :-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(prev > 1e-12, norm[:, 1:] / np.where(prev > 1e-12, prev, 1.0), np.nan)


def driving_metrics(traj: Trajectory, params: PlatoonParams) -> dict[str, Array]:
    """Every metric of :data:`FOLLOWER_METRICS` as a ``(B, N-1)`` array (column j = follower j+1).

    ``error_amplification`` is ``nan`` for follower 1 (its predecessor, the leader, has no
    spacing error).
    """
    horizon = traj.inputs.shape[0]
    ret = traj.rewards.sum(axis=0)[:, 1:]
    e_p = traj.spacing_error[:, :, 1:]
    j = jerk(traj, params.dt)[:, :, 1:]
    err_amp = amplification(traj.spacing_error)  # (B, N-1); column 0 divides by the leader's 0
    err_amp[:, 0] = np.nan
    return {
        "return": ret,
        "return_per_10s": ret * 100.0 / horizon,
        "spacing_mean": e_p.mean(axis=0),
        "spacing_rms": np.sqrt((e_p**2).mean(axis=0)),
        "spacing_max": np.abs(e_p).max(axis=0),
        "min_gap": traj.min_gap.copy(),
        "min_time_gap": time_gap_min(traj, params),
        "collision": (traj.min_gap <= 0.0).astype(np.float64),
        "jerk_rms": np.sqrt((j**2).mean(axis=0)),
        "jerk_max": np.abs(j).max(axis=0),
        "min_speed": traj.velocity[:, :, 1:].min(axis=0),
        "error_amplification": err_amp,
        "acc_amplification": amplification(traj.acc),
        "acc_peak_amplification": amplification(traj.acc, peak=True),
    }


def per_vehicle_rows(metrics: dict[str, Array], **labels: Any) -> list[dict[str, Any]]:
    """One row per follower (episode means of every metric) with ``labels`` prepended."""
    n_followers = next(iter(metrics.values())).shape[1]
    rows = []
    for col in range(n_followers):
        row: dict[str, Any] = {**labels, "vehicle": col + 1}
        for name, arr in metrics.items():
            vals = arr[:, col]
            row[name] = float(np.mean(vals)) if not np.all(np.isnan(vals)) else float("nan")
        rows.append(row)
    return rows


def leader_speed_check(traj: Trajectory, expected: Array) -> float:
    """Largest difference [m/s] between the simulated leader's speed and ``expected (K+1,)``."""
    return float(np.abs(traj.velocity[:, :, 0] - np.asarray(expected)[:, None]).max())


DIVERGENCE_BOUND = 100.0
"""[m] A follower whose spacing error exceeds this in magnitude, or whose gap falls below
its negative, has left any physical meaning (docs/driving.md §5): a gap of -100 m is a car
driven 100 m through the car ahead (the model has no contact), and 100 m is about ten
times the desired gap at 30 m/s."""


def diverged(metrics: Mapping[str, Any], bound: float = DIVERGENCE_BOUND) -> NDArray[np.bool_]:
    """``(B,)``: which episodes diverged, from per-follower metrics ``(B, F)`` by name.

    An episode is diverged when any follower has a non-finite ``return`` /
    ``return_per_10s`` / ``spacing_max`` / ``min_gap``, a ``spacing_max`` above ``bound``
    [m] or a ``min_gap`` below ``-bound`` [m]. Only the names present are checked (a
    table that keeps the gap but not the spacing error is judged on its gap); one diverged
    follower makes the whole platoon episode diverged, as every follower behind it is
    driven by it.
    """
    checked = [m for m in ("return", "return_per_10s", "spacing_max", "min_gap") if m in metrics]
    if not checked:
        raise ValueError(
            "diverged: needs at least one of return, return_per_10s, spacing_max, min_gap"
        )
    cols = {m: np.atleast_2d(np.asarray(metrics[m], dtype=np.float64)) for m in checked}
    bad = np.zeros(next(iter(cols.values())).shape[0], dtype=bool)
    for m, x in cols.items():
        bad |= ~np.isfinite(x).all(axis=1)
        with np.errstate(invalid="ignore"):
            if m == "spacing_max":
                bad |= (x > bound).any(axis=1)
            elif m == "min_gap":
                bad |= (x < -bound).any(axis=1)
    return bad

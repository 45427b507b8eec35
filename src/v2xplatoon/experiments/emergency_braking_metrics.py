"""Metrics of ``reproduce emergency-braking`` on batches of episodes of unequal length.

The campaign stacks scenarios of different lengths into one batched roll-out (each padded
with the leader standing or cruising on, docs/emergency-braking.md §4); every metric here
is taken over each episode's own steps only. Inputs are a
:class:`~v2xplatoon.sim.rollout.Trajectory` (time-major ``(K+1, B, N)``) and the episode
lengths ``(B,)`` [steps]; outputs are ``(B, F)`` per follower (column ``j`` is follower
``j + 1``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.sim.metrics import gap_series
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.rollout import Trajectory

__all__ = ["BRAKING_METRICS", "INTERVENTION_TOL", "braking_metrics", "interventions_of"]

Array = NDArray[np.float64]

INTERVENTION_TOL = 1e-9
"""[m/s^2] A step counts as an intervention of the filter when it lowered the input by more."""

BRAKING_METRICS: dict[str, str] = {
    "min_gap": "smallest bumper-to-bumper gap d_i [m] (eq5); <= 0 is a collision",
    "collision": "1 if the gap ever reached <= 0 m",
    "min_time_gap": "smallest d_i / v_i over steps with v_i >= 1 m/s [s] (inf: never that fast)",
    "strongest_decel": "most negative acceleration acc_i [m/s^2]",
    "jerk_max": "largest |acc_i[k+1] - acc_i[k]| / T [m/s^3]",
    "min_speed": "smallest speed v_i [m/s]; < 0 is rolling backwards",
    "spacing_max": "largest |e_p,i| [m] (the divergence rule, docs/driving.md §5)",
    "return": "scaled return, sum of eq13 x 5e-3 over the episode's own steps",
    "interventions": "steps at which the safety filter lowered the input",
    "intervention_max": "largest amount the filter took off the input [m/s^2]",
    "intervention_sum": "sum over steps of the amount taken off the input [m/s^2 x steps]",
}
"""Per-follower metric name -> meaning (the campaign's per-run columns are built on them)."""


def interventions_of(traj: Trajectory) -> Array:
    """``(K, B, N)`` requested minus applied input [m/s^2] of the safety filter; zeros for a
    trajectory recorded without one."""
    found = getattr(traj, "interventions", None)
    if found is None:
        return np.zeros_like(traj.inputs)
    return np.asarray(found, dtype=np.float64)


def braking_metrics(
    traj: Trajectory, params: PlatoonParams, lengths: Any = None
) -> dict[str, Array]:
    """Every metric of :data:`BRAKING_METRICS` as a ``(B, F)`` array over each episode's
    first ``lengths[b]`` steps (states ``0..lengths[b]``, inputs ``0..lengths[b] - 1``).

    ``lengths``: ``(B,)`` [steps], each in ``1..K``; ``None``: every episode lasts ``K``.
    """
    n_states, batch, n = traj.velocity.shape
    horizon = n_states - 1
    steps = np.full(batch, horizon) if lengths is None else np.asarray(lengths, dtype=np.int64)
    if steps.shape != (batch,) or steps.min() < 1 or steps.max() > horizon:
        raise ValueError(f"lengths: needs {batch} episode lengths in 1..{horizon}, got {steps}")
    state_ok = (np.arange(n_states)[:, None] <= steps[None, :])[:, :, None]  # (K+1, B, 1)
    input_ok = (np.arange(horizon)[:, None] < steps[None, :])[:, :, None]  # (K, B, 1)

    def lowest(x: Array, ok: NDArray[np.bool_]) -> Array:
        return np.where(ok, x, np.inf).min(axis=0)

    def highest(x: Array, ok: NDArray[np.bool_]) -> Array:
        return np.where(ok, x, -np.inf).max(axis=0)

    gap = gap_series(traj, params)
    v = traj.velocity[:, :, 1:]
    acc = traj.acc[:, :, 1:]
    fast = state_ok & (v >= 1.0)
    time_gap = lowest(gap / np.maximum(v, 1.0), fast)
    jerk = np.abs(np.diff(acc, axis=0)) / params.dt
    iv = interventions_of(traj)[:, :, 1:]
    iv_ok = np.where(input_ok, iv, 0.0)
    min_gap = lowest(gap, state_ok)
    return {
        "min_gap": min_gap,
        "collision": (min_gap <= 0.0).astype(np.float64),
        "min_time_gap": time_gap,
        "strongest_decel": lowest(acc, state_ok),
        "jerk_max": highest(jerk, input_ok),  # diffs 0..len-1
        "min_speed": lowest(v, state_ok),
        "spacing_max": highest(np.abs(traj.spacing_error[:, :, 1:]), state_ok),
        "return": np.where(input_ok, traj.rewards[:, :, 1:], 0.0).sum(axis=0),
        "interventions": (iv_ok > INTERVENTION_TOL).sum(axis=0).astype(np.float64),
        "intervention_max": iv_ok.max(axis=0),
        "intervention_sum": iv_ok.sum(axis=0),
    }

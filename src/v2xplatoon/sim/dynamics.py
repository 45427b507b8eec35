"""Pure, batched longitudinal platoon dynamics (paper Sec. II; docs/model.md).

All arrays are batch-first: ``(B, N)`` for ``B`` episodes of ``N`` vehicles,
vehicle 0 being the leader. The state is held as control errors (what the
controllers see) plus absolute position and speed (for plots and safety).

Discretisation is forward Euler with step ``T`` (docs/model.md §4 corrects eq12):

* follower (eq30/eq31)::

      e_p[k+1] = e_p + T (e_v - h_i acc_i)
      e_v[k+1] = e_v + T (acc_{i-1} - acc_i)
      acc[k+1] = clip(acc + (T / tau_i) (u_i - acc), acc_min, acc_max)   # eq4, eq43

* leader (eq15/eq16): only ``acc_0`` evolves, ``e_p = e_v = 0``.

Control inputs are clipped to ``[u_min, u_max]`` (eq44) before use. Under
``params.standstill_mode = "hold"`` no speed turns negative (:func:`_hold_step`,
docs/model.md §5); the default ``"none"`` is the paper's linear model.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.sim.params import PlatoonParams

__all__ = [
    "PlatoonState",
    "initial_state",
    "clip_input",
    "step",
    "cost",
    "reward",
    "reward_terms",
    "gaps",
    "as_arrays",
]

Array = NDArray[np.float64]


class PlatoonState(NamedTuple):
    """Batched platoon state; every field has shape ``(B, N)``."""

    spacing_error: Array
    """e_p,i = d_i - (r_i + h_i v_i) [m] (eq7); 0 for the leader."""
    speed_error: Array
    """e_v,i = v_{i-1} - v_i [m/s] (eq8); 0 for the leader."""
    acc: Array
    """Acceleration acc_i [m/s^2]."""
    position: Array
    """Front-bumper position p_i [m]."""
    velocity: Array
    """Speed v_i [m/s]."""


def as_arrays(params: PlatoonParams) -> tuple[Array, Array, Array, Array]:
    """Per-vehicle constants as ``(N,)`` arrays: ``tau, h, r, L``."""
    return (
        np.asarray(params.driveline_tau, dtype=np.float64),
        np.asarray(params.time_gap, dtype=np.float64),
        np.asarray(params.standstill, dtype=np.float64),
        np.asarray(params.length, dtype=np.float64),
    )


def initial_state(params: PlatoonParams, batch: int = 1) -> PlatoonState:
    """The paper's initial state, repeated over ``batch`` episodes.

    Every follower starts at ``params.initial_error``; the leader at
    ``params.leader_acc0``, speed ``params.initial_speed`` and position 0.
    Followers' speeds and positions follow from the errors (eq5-eq8).
    """
    n = params.n_vehicles
    e_p = np.full((batch, n), params.initial_error[0])  # the leader's errors are zeroed below
    e_v = np.full((batch, n), params.initial_error[1])
    acc = np.full((batch, n), params.initial_error[2])
    acc[:, 0] = params.leader_acc0
    return state_from_errors(e_p, e_v, acc, params)


def state_from_errors(e_p: Array, e_v: Array, acc: Array, params: PlatoonParams) -> PlatoonState:
    """Complete error-coordinates ``(B, N)`` with speeds and positions consistent with them.

    The leader drives at ``params.initial_speed`` from position 0.
    """
    _, h, r, length = as_arrays(params)
    batch, n = e_p.shape
    vel = np.empty((batch, n))
    pos = np.empty((batch, n))
    vel[:, 0] = params.initial_speed
    pos[:, 0] = 0.0
    for i in range(1, n):  # a chain of N-1 vectorised assignments, not a hot loop
        vel[:, i] = vel[:, i - 1] - e_v[:, i]
        pos[:, i] = pos[:, i - 1] - length[i - 1] - (r[i] + h[i] * vel[:, i]) - e_p[:, i]
    e_p = e_p.copy()
    e_v = e_v.copy()
    e_p[:, 0] = 0.0
    e_v[:, 0] = 0.0
    return PlatoonState(e_p, e_v, np.array(acc, dtype=np.float64), pos, vel)


def clip_input(u: Array, params: PlatoonParams) -> Array:
    """Clip control inputs to ``[u_min, u_max]`` (eq44)."""
    return np.clip(u, params.u_min, params.u_max)


def step(state: PlatoonState, u: Array, params: PlatoonParams) -> PlatoonState:
    """Advance every vehicle of every episode by one step ``T``.

    Parameters
    ----------
    state : PlatoonState
        Fields ``(B, N)``.
    u : (B, N) array [m/s^2]
        Control inputs of all vehicles at step ``k`` (leader in column 0);
        clipped to the input bounds (eq44).
    params : PlatoonParams

    Returns
    -------
    PlatoonState at step ``k + 1``.
    """
    tau, h, _, _ = as_arrays(params)
    dt = params.dt
    u = clip_input(np.asarray(u, dtype=np.float64), params)
    acc = state.acc
    acc_pred = np.concatenate([np.zeros_like(acc[:, :1]), acc[:, :-1]], axis=1)
    follower = np.ones(acc.shape[1])
    follower[0] = 0.0
    acc_next = np.clip(acc + (dt / tau) * (u - acc), params.acc_min, params.acc_max)  # eq4, eq43
    position = state.position + dt * state.velocity  # eq2
    velocity = state.velocity + dt * acc  # eq3
    if params.standstill_mode == "hold":
        return _hold_step(state, acc_next, position, velocity, h, follower, dt)
    e_p = state.spacing_error + dt * (state.speed_error - h * acc) * follower  # eq30
    e_v = state.speed_error + dt * (acc_pred - acc) * follower  # eq30
    return PlatoonState(e_p, e_v, acc_next, position, velocity)


def _hold_step(
    state: PlatoonState,
    acc_next: Array,
    position: Array,
    velocity: Array,
    h: Array,
    follower: Array,
    dt: float,
) -> PlatoonState:
    """The step under ``standstill_mode = "hold"`` (docs/model.md §5).

    A vehicle whose Euler speed would turn negative stops at 0 m/s within the step; its
    effective acceleration over the step is ``-v / T`` instead of ``acc``. At 0 m/s the
    acceleration cannot be negative (the brakes hold the car), so ``acc_next`` is floored
    at 0 there: a held car keeps ``acc = 0`` while its command is <= 0 and leaves the hold
    as soon as the command turns positive. The error coordinates move with the effective
    accelerations, so they stay consistent with the absolute positions and speeds (eq5-eq8).
    """
    acc = state.acc
    stopped = velocity <= 0.0
    velocity = np.where(stopped, 0.0, velocity)
    acc_eff = np.where(stopped, -state.velocity / dt, acc)  # the speed change over the step / T
    acc_next = np.where(stopped, np.maximum(acc_next, 0.0), acc_next)
    pred_eff = np.concatenate([np.zeros_like(acc_eff[:, :1]), acc_eff[:, :-1]], axis=1)
    e_p = state.spacing_error + dt * (state.speed_error - h * acc_eff) * follower  # eq30
    e_v = state.speed_error + dt * (pred_eff - acc_eff) * follower  # eq30
    return PlatoonState(e_p, e_v, acc_next, position, velocity)


def cost(spacing_error: Array, speed_error: Array, u: Array, alpha: float, beta: float) -> Array:
    """Unscaled stage cost of eq13, ``e_p^2 + alpha e_v^2 + beta u^2``, elementwise."""
    return spacing_error**2 + alpha * speed_error**2 + beta * u**2


def reward(state: PlatoonState, u: Array, params: PlatoonParams, scaled: bool = True) -> Array:
    """Per-vehicle reward (eq13), ``(B, N)``.

    ``r_i,k = -(e_p,i^2 + alpha e_v,i^2 + beta u_i^2)``, with ``u`` clipped as
    applied (eq44); multiplied by ``params.reward_scale`` when ``scaled``.
    """
    u = clip_input(np.asarray(u, dtype=np.float64), params)
    r = -cost(state.spacing_error, state.speed_error, u, params.alpha, params.beta)
    return r * params.reward_scale if scaled else r


def reward_terms(state: PlatoonState, u: Array, params: PlatoonParams) -> dict[str, Array]:
    """The three scaled terms of eq13 by name, each ``(B, N)``; they sum to :func:`reward`
    up to rounding."""
    u = clip_input(np.asarray(u, dtype=np.float64), params)
    s = params.reward_scale
    return {
        "spacing": -(state.spacing_error**2) * s,
        "speed": -params.alpha * state.speed_error**2 * s,
        "input": -params.beta * u**2 * s,
    }


def gaps(state: PlatoonState, params: PlatoonParams) -> Array:
    """Bumper-to-bumper distance d_i = p_{i-1} - p_i - L_{i-1} of each follower [m] (eq5).

    Returns ``(B, N - 1)``; column ``j`` is follower ``j + 1``. ``<= 0`` is a collision.
    """
    _, _, _, length = as_arrays(params)
    return state.position[:, :-1] - state.position[:, 1:] - length[:-1]

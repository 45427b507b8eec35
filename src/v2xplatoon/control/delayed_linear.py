r"""The linear platoon under a fixed V2X delay, as per-step matrices (docs/channel.md §7).

When every V2X field arrives a fixed ``d`` steps late and nothing is lost, a platoon of
linear followers stays linear in the augmented coordinates

    ``Z_k = [s_k, s_{k-1}, ..., s_{k-d}, u_{k-1}, ..., u_{k-H}]``

(``s`` in :func:`~.linear_platoon.state_layout` order, ``u`` all ``N`` inputs, the
leader's first, ``H = max(d, D)`` with ``D`` the deepest own-input history an SSDP
reads, ``act<h>`` columns). A receiver observes its own ``[e_p, e_v, acc]`` and its own
past inputs at once, the other vehicles' fields ``d`` steps late. Before the first
message arrives the receivers hold zeros, as in the simulator, so the history starts
at zero; a held message's age is then ``age_max`` (nothing received) until step ``d``
and ``d`` after it, a constant an SSDP with ages observes as an offset.

:func:`delayed_inputs` expresses every input of step ``k`` in ``[Z_k, u_0,k, u_free...]``,
:func:`delayed_transition` gives ``Z_{k+1}``; :func:`delayed_design` the matrices of one
follower's expected cost as a function of its gains, which
:func:`~.optimal_linear.design_problem` wraps (the exact optimal linear feedback under
the delay).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.control.linear_platoon import (
    LinearPolicy,
    initial_moments,
    platoon_matrices,
    state_index,
)
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.ssdp import SSDP, history_depth, is_history, is_plan

__all__ = [
    "DelayedLayout",
    "delayed_layout",
    "delayed_observation",
    "delayed_inputs",
    "delayed_transition",
    "DelayedDesign",
    "delayed_design",
]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class DelayedLayout:
    """Where each quantity sits in ``Z_k`` (module doc)."""

    n_vehicles: int
    delay: int
    """``d`` [steps]."""
    depth: int
    """``H``: the input lags kept (>= ``d``)."""
    age_max: int
    """The clip of an age column (the age of a message never received)."""

    @property
    def n_state(self) -> int:
        """``n_s = 3 N - 2``."""
        return 3 * self.n_vehicles - 2

    @property
    def n_z(self) -> int:
        """Length of ``Z_k``."""
        return self.n_state * (self.delay + 1) + self.n_vehicles * self.depth

    def s_col(self, lag: int, vehicle: int, quantity: str) -> int:
        """Position of ``quantity`` of ``vehicle`` ``lag`` steps back."""
        return lag * self.n_state + state_index(self.n_vehicles)[vehicle, quantity]

    def u_col(self, lag: int, vehicle: int) -> int:
        """Position of ``u_vehicle,k-lag`` (``1 <= lag <= H``)."""
        return self.n_state * (self.delay + 1) + (lag - 1) * self.n_vehicles + vehicle

    def age(self, k: int) -> float:
        """The age [steps] of every held message at step ``k``."""
        return float(min(self.delay, self.age_max) if k >= self.delay else self.age_max)


def delayed_layout(
    params: PlatoonParams, delay: int, ssdps: Mapping[int, SSDP], age_max: int = 0
) -> DelayedLayout:
    """The layout for followers ``vehicle -> ssdp`` (every follower that acts) under
    ``delay``; ``age_max``: the ages' clip (the largest of the SSDPs' when 0)."""
    if not (isinstance(delay, int) and delay >= 0):
        raise ValueError(f"delay: must be an integer >= 0 [steps], got {delay!r}")
    n = params.n_vehicles
    depth = max((history_depth(s, j, n) for j, s in ssdps.items()), default=0)
    clip = age_max or max((s.age_max for s in ssdps.values()), default=0)
    return DelayedLayout(n, delay, max(delay, depth), clip)


def delayed_observation(
    layout: DelayedLayout, ssdp: SSDP, vehicle: int, rows: Array, k: int
) -> tuple[Array, Array]:
    """``(obs (dim, n_coords), offset (dim,))``: ``vehicle``'s observation of step ``k`` is
    ``obs @ coords + offset`` for the coordinates ``[Z_k, ...]`` in which ``rows (N,
    n_coords)`` express the step's inputs (:func:`delayed_inputs`); ``offset`` holds the
    age columns."""
    d = layout.delay
    cols = ssdp.columns(vehicle, layout.n_vehicles)
    out = np.zeros((len(cols), rows.shape[1]))
    offset = np.zeros(len(cols))
    for c, (j, q) in enumerate(cols):
        if q == "age":
            offset[c] = layout.age(k)
        elif is_plan(q):
            raise ValueError(f"ssdp {ssdp.name}: the leader's plan is not carried by the channel")
        elif is_history(q):
            out[c, layout.u_col(int(q[3:]), j)] = 1.0
        elif q == "u":
            out[c] = rows[j] if d == 0 else np.eye(rows.shape[1])[layout.u_col(d, j)]
        else:
            out[c, layout.s_col(0 if j == vehicle else d, j, q)] = 1.0
    return out, offset


def delayed_inputs(
    layout: DelayedLayout,
    policies: Mapping[int, LinearPolicy],
    k: int,
    free: Sequence[int] = (),
) -> Array:
    """Every vehicle's step-``k`` input over ``[Z_k, u_0,k, u_free...]``: ``(N, n_z + 1 +
    len(free))``, built in the coordinated order (a predecessor's input of the same step
    is observed only without delay). Policies may not act on age columns (their offsets
    would need a constant coordinate)."""
    n, nz = layout.n_vehicles, layout.n_z
    rows = np.zeros((n, nz + 1 + len(free)))
    rows[0, nz] = 1.0
    for c, j in enumerate(free):
        rows[j, nz + 1 + c] = 1.0
    for j in range(1, n):
        if j in free:
            continue
        pol = policies[j]
        obs, offset = delayed_observation(layout, pol.ssdp, j, rows, k)
        if np.any(pol.gains[k] * offset != 0.0):
            raise ValueError(f"controllers[{j}]: non-zero gains on an age column")
        rows[j] = -pol.gains[k] @ obs
    return rows


def delayed_transition(params: PlatoonParams, layout: DelayedLayout, rows: Array) -> Array:
    """``(n_z, n_coords)``: ``Z_{k+1}`` over the coordinates of ``rows``
    (:func:`delayed_inputs`)."""
    a, b = platoon_matrices(params)
    ns, n, nz = layout.n_state, layout.n_vehicles, layout.n_z
    f = np.zeros((nz, rows.shape[1]))
    f[:ns, :ns] = a
    f[:ns] += b @ rows
    for lag in range(1, layout.delay + 1):  # s_{k+1-lag} <- s_{k-(lag-1)}
        f[lag * ns : (lag + 1) * ns, (lag - 1) * ns : lag * ns] = np.eye(ns)
    if layout.depth:
        first = layout.u_col(1, 0)
        f[first : first + n] = rows
        for lag in range(2, layout.depth + 1):
            to, at = layout.u_col(lag, 0), layout.u_col(lag - 1, 0)
            f[to : to + n, at : at + n] = np.eye(n)
    return f


@dataclass(frozen=True)
class DelayedDesign:
    """One follower's expected cost under a fixed delay: ``X^ = [1, Z, u_0]``, ``x^ = [1, Z]``
    (the fields of :class:`~.optimal_linear.LinearDesignProblem`)."""

    obs: Array
    """``(K, dim, n)``."""
    drift: Array
    """``(K, n - 1, n)``."""
    input_effect: Array
    """``(K, n - 1)``."""
    q: Array
    """``(n, n)``."""
    second0: Array
    """``(n - 1, n - 1)``."""


def delayed_design(
    params: PlatoonParams,
    vehicle: int,
    ssdp: SSDP,
    policies: Mapping[int, LinearPolicy],
    delay: int,
    initial: tuple[Array, Array] | None = None,
) -> DelayedDesign:
    """The :class:`DelayedDesign` of ``vehicle`` on ``ssdp`` behind and before the linear
    ``policies`` of the other followers, every V2X field ``delay`` steps late."""
    i, horizon = vehicle, params.horizon
    layout = delayed_layout(params, delay, {**{j: p.ssdp for j, p in policies.items()}, i: ssdp})
    nz = layout.n_z
    obs = np.zeros((horizon, ssdp.dim(i, params.n_vehicles), nz + 2))
    drift = np.zeros((horizon, nz + 1, nz + 2))
    effect = np.zeros((horizon, nz + 1))
    for k in range(horizon):
        rows = delayed_inputs(layout, policies, k, free=(i,))  # over [Z, u_0, u_i]
        o, offset = delayed_observation(layout, ssdp, i, rows, k)
        obs[k, :, 0], obs[k, :, 1:] = offset, o[:, : nz + 1]
        f = delayed_transition(params, layout, rows)
        drift[k, 0, 0] = 1.0
        drift[k, 1:, 1:] = f[:, : nz + 1]
        effect[k, 1:] = f[:, nz + 1]
    q = np.zeros((nz + 2, nz + 2))
    q[1 + layout.s_col(0, i, "e_p"), 1 + layout.s_col(0, i, "e_p")] = 1.0
    q[1 + layout.s_col(0, i, "e_v"), 1 + layout.s_col(0, i, "e_v")] = params.alpha
    mean0, cov0 = initial_moments(params) if initial is None else initial
    ns = layout.n_state
    x0 = np.zeros(nz + 1)
    x0[0], x0[1 : 1 + ns] = 1.0, mean0
    second0 = np.outer(x0, x0)
    second0[1 : 1 + ns, 1 : 1 + ns] += cov0
    return DelayedDesign(obs, drift, effect, q, second0)

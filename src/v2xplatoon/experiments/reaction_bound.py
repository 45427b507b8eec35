"""What the platoon can do in an emergency stop from formation: two bounds.

The campaign of ``reproduce emergency-braking`` starts every scenario with the platoon
in formation (every gap at the spacing policy's ``r + h v``, equal speeds, zero
accelerations). When the leader starts braking, the earliest and hardest reaction a
causal platoon has is full braking at once: in the paper's decision order
(docs/model.md §7) the leader's input of step ``k`` reaches every follower before it
decides at ``k``. :func:`reaction_bound` simulates every follower commanding ``u_min``
from the leader's first braking step on (the model's own Euler steps, lags and
``standstill_mode``) and returns two things per follower ``j``:

* ``gap``: its smallest gap under that reaction. All ``> 0``: the stop is survivable
  from formation (this reaction survives it), so a collision is the controller's doing.
* ``room``: the smallest, over time, of the sum of the gaps of followers ``1..j``, i.e.
  the distance between the leader's rear and follower ``j``'s front. Full braking from
  the onset puts every follower as far back as it can be at every step (eq2-eq4 are
  monotone in the input), so if ``room <= 0`` no reaction of followers ``1..j`` avoids a
  collision among them: the stop cannot be survived from formation, only from larger
  gaps.

Between the two (some ``gap <= 0``, every ``room > 0``) the stop needs a coordinated
reaction: a quick driveline braking less than fully, to leave room for the slower car
behind it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.sim import dynamics
from v2xplatoon.sim.dynamics import PlatoonState
from v2xplatoon.sim.params import PlatoonParams

__all__ = ["BRAKING_ONSET", "ReactionBound", "braking_onset", "reaction_bound"]

Array = NDArray[np.float64]

BRAKING_ONSET = -1e-6
"""[m/s^2] A leader input below this is braking (the onset of the stop)."""


class ReactionBound(NamedTuple):
    """Per follower (column j: follower j+1), ``(B, N-1)`` [m]."""

    gap: Array
    """Smallest gap when every follower brakes at ``u_min`` from the onset: all ``> 0``
    proves the stop survivable."""
    room: Array
    """Smallest sum of the gaps of followers ``1..j+1`` under the same reaction: ``<= 0``
    proves a collision unavoidable."""


def braking_onset(leader_inputs: Array) -> NDArray[np.int64]:
    """``(B,)`` first step at which each row's leader input is braking (``K``: never).

    ``leader_inputs``: ``(B, K)`` [m/s^2].
    """
    braking = np.asarray(leader_inputs) < BRAKING_ONSET
    first = braking.argmax(axis=1)
    return np.where(braking.any(axis=1), first, braking.shape[1]).astype(np.int64)


def reaction_bound(
    params: PlatoonParams,
    leader_inputs: Array,
    initial: PlatoonState,
    lengths: NDArray[np.int64] | None = None,
) -> ReactionBound:
    """Both bounds (module docstring) when every follower commands 0 until its row's
    braking onset and ``u_min`` from then on.

    ``leader_inputs``: ``(B, K)`` [m/s^2]; ``initial``: the start, fields ``(B, N)``;
    ``lengths``: ``(B,)`` steps each row's gaps count for (default ``K``). From formation
    at cruise (the campaign's start), input 0 keeps the formation exactly until the onset.
    """
    u0 = np.asarray(leader_inputs, dtype=np.float64)
    batch, horizon = u0.shape
    steps = np.full(batch, horizon) if lengths is None else np.asarray(lengths)
    onset = braking_onset(u0)
    state = initial
    gap = dynamics.gaps(state, params)
    room = np.cumsum(gap, axis=1)
    for k in range(horizon):
        u = np.zeros((batch, params.n_vehicles))
        u[:, 0] = u0[:, k]
        u[:, 1:] = np.where((k >= onset)[:, None], params.u_min, 0.0)
        state = dynamics.step(state, dynamics.clip_input(u, params), params)
        now = dynamics.gaps(state, params)
        counted = (k + 1 <= steps)[:, None]
        gap = np.where(counted, np.minimum(gap, now), gap)
        room = np.where(counted, np.minimum(room, np.cumsum(now, axis=1)), room)
    return ReactionBound(gap, room)

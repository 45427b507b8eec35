"""What no controller can beat in an emergency stop: the announced-braking bound.

The campaign of ``reproduce emergency-braking`` starts every scenario with the platoon
in formation (every gap at the spacing policy's ``r + h v``, equal speeds, zero
accelerations). When the leader starts braking, the best any follower can do is to brake
at ``u_min`` at once: in the paper's decision order (docs/model.md §7) the leader's input
of step ``k`` reaches every follower before it decides at ``k``, so full braking from the
leader's first braking step, all followers together, is the earliest and hardest reaction
a causal platoon has. :func:`reaction_bound` simulates exactly that reaction (the model's
own Euler steps, its lags, ``standstill_mode``) and returns each follower's smallest gap.

Where the bound is ``<= 0``, every controller that holds the spacing policy's gap until
the stop begins collides, whatever it does afterwards: the only way out is a larger gap
before the stop, which is what a filter guarding against full braking enforces
(docs/safety.md §2) and what costs return on the Gaussian episodes
(docs/emergency-braking.md §8). Where the bound is ``> 0``, the stop is survivable from
formation, and whether a controller survives it is the controller's doing.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.sim import dynamics
from v2xplatoon.sim.dynamics import PlatoonState
from v2xplatoon.sim.params import PlatoonParams

__all__ = ["BRAKING_ONSET", "braking_onset", "reaction_bound"]

Array = NDArray[np.float64]

BRAKING_ONSET = -1e-6
"""[m/s^2] A leader input below this is braking (the onset of the stop)."""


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
) -> Array:
    """``(B, N-1)`` smallest gap [m] of each follower (column j: follower j+1) when every
    follower commands 0 until its row's braking onset and ``u_min`` from then on.

    ``leader_inputs``: ``(B, K)`` [m/s^2]; ``initial``: the start, fields ``(B, N)``;
    ``lengths``: ``(B,)`` steps each row's gaps count for (default ``K``). From formation
    at cruise (the campaign's start), input 0 keeps the formation exactly until the onset.
    """
    u0 = np.asarray(leader_inputs, dtype=np.float64)
    batch, horizon = u0.shape
    steps = np.full(batch, horizon) if lengths is None else np.asarray(lengths)
    onset = braking_onset(u0)
    state = initial
    lowest = dynamics.gaps(state, params)
    for k in range(horizon):
        u = np.zeros((batch, params.n_vehicles))
        u[:, 0] = u0[:, k]
        u[:, 1:] = np.where((k >= onset)[:, None], params.u_min, 0.0)
        state = dynamics.step(state, dynamics.clip_input(u, params), params)
        counted = (k + 1 <= steps)[:, None]
        lowest = np.where(counted, np.minimum(lowest, dynamics.gaps(state, params)), lowest)
    return lowest

"""The simulator state: one composite, batch-first object carried from step to step.

:class:`SimState` holds the physical platoon state and is the single place where
state beyond physics is added (e.g. the messages a V2X channel holds): a new
component is one more field, and every consumer that moves rows around
(the trainer's batching, the envs, the roll-outs) goes through
:func:`map_arrays`, which maps over every array leaf whatever the fields are.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.sim.channel import ChannelState
from v2xplatoon.sim.dynamics import PlatoonState

__all__ = ["SimState", "map_arrays", "as_sim_state"]

Array = NDArray[np.float64]


class SimState(NamedTuple):
    """Batched simulator state; every array leaf has the batch ``B`` as its first axis."""

    vehicles: PlatoonState
    """Physical state of every vehicle, fields ``(B, N)`` (docs/model.md §2)."""
    channel: ChannelState | None = None
    """Messages held and in flight on the V2X channel (docs/channel.md); ``None``: every
    vehicle observes the others' current values directly (no channel)."""
    leader_plan: Array | None = None
    """``(B, H)`` the leader's next ``H`` planned inputs ``u_0,k+1..k+H`` [m/s^2], which it
    broadcasts (``plan<h>`` SSDP columns, docs/leaders.md §4); ``None``: no preview."""
    safety_memory: Array | None = None
    """``(B, N-1)`` bool: what an input filter with memory keeps from step to step, here
    the followers whose full-braking certificate a latched safety filter has seen hold at
    some step of this episode (docs/safety.md §2.4; column j: follower j+1); ``None``:
    nothing kept yet (every episode starts so)."""

    @property
    def batch(self) -> int:
        """Number of episodes ``B``."""
        return int(self.vehicles.acc.shape[0])


def map_arrays(fn: Callable[..., Array], *states: Any) -> Any:
    """Apply ``fn`` leaf-wise to one or more states of the same structure.

    Leaves are numpy arrays; NamedTuples (``SimState``, ``PlatoonState``) are
    rebuilt with the mapped leaves and ``None`` stays ``None``. With several
    states, ``fn`` receives the corresponding leaves of all of them (e.g. to
    concatenate batches).
    """
    first = states[0]
    if first is None:
        return None
    if isinstance(first, tuple) and hasattr(first, "_fields"):
        return type(first)(*(map_arrays(fn, *parts) for parts in zip(*states, strict=True)))
    return fn(*states)


def as_sim_state(state: SimState | PlatoonState) -> SimState:
    """``state`` itself, or a physical :class:`PlatoonState` wrapped into a :class:`SimState`."""
    return state if isinstance(state, SimState) else SimState(state)

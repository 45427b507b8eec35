"""Step the vehicle tasks of many ensemble members with few simulator calls.

Members whose tasks observe and move alike (same platoon parameters, vehicle,
SSDP and other followers' controllers; seeds differ) form a *group*: their
batches are concatenated and :meth:`VehicleTask.observe` /
:meth:`VehicleTask.advance` run once per group. Rows of a group batch are
ordered ``(chunk index, member in group, sample)`` so that one update's rows are
contiguous. Observations are zero-padded to the widest member.
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.dynamics import PlatoonState
from v2xplatoon.task import VehicleTask

__all__ = ["Group", "group_members", "concat_states", "slice_state", "tile_state", "pad_obs"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Group:
    """Members ``members`` share ``task``'s observe/advance (they differ only in seeds)."""

    task: VehicleTask
    members: tuple[int, ...]


def _key(task: VehicleTask) -> Hashable:
    controllers = tuple(sorted((j, id(c)) for j, c in task.controllers.items()))
    return (task.params, task.vehicle, task.ssdp, controllers)


def group_members(tasks: Sequence[VehicleTask]) -> list[Group]:
    """Partition member indices into groups of interchangeable tasks (first-seen order)."""
    groups: dict[Hashable, list[int]] = {}
    first: dict[Hashable, VehicleTask] = {}
    for m, task in enumerate(tasks):
        key = _key(task)
        groups.setdefault(key, []).append(m)
        first.setdefault(key, task)
    return [Group(first[key], tuple(ms)) for key, ms in groups.items()]


def concat_states(states: Sequence[PlatoonState]) -> PlatoonState:
    """Concatenate states along the batch axis."""
    return PlatoonState(*(np.concatenate(parts, axis=0) for parts in zip(*states, strict=True)))


def slice_state(state: PlatoonState, rows: slice) -> PlatoonState:
    """Rows ``rows`` of every field (a view)."""
    return PlatoonState(*(f[rows] for f in state))


def tile_state(state: PlatoonState, reps: int) -> PlatoonState:
    """The batch repeated ``reps`` times (rows ``(rep, original row)``)."""
    if reps == 1:
        return state
    return PlatoonState(*(np.tile(f, (reps, 1)) for f in state))


def pad_obs(obs: Array, width: int) -> Array:
    """Zero-pad the last axis of ``obs (..., d)`` to ``width``."""
    d = obs.shape[-1]
    if d == width:
        return obs
    out = np.zeros((*obs.shape[:-1], width))
    out[..., :d] = obs
    return out

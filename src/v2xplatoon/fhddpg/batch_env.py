"""Group ensemble members whose tasks can be simulated in one call.

Members whose tasks observe and move alike (same platoon parameters, vehicle,
SSDP and other followers' controllers; seeds differ) form a *group*: the
trainer concatenates their batches and runs :meth:`VehicleTask.observe` /
:meth:`VehicleTask.advance` once per group instead of once per member.
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence
from dataclasses import dataclass

from v2xplatoon.sim.task import VehicleTask

__all__ = ["Group", "group_members"]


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

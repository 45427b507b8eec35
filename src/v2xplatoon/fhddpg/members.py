"""The members of an ensemble, and the seeds of their random streams (docs/fhddpg.md §9-10).

A member is one independent run: a :class:`~v2xplatoon.sim.task.VehicleTask`
and a seed. ``R`` members that share the horizon train as one ensemble
(stacked networks, observations zero-padded to the widest); :class:`Ensemble`
holds what the trainers need to know about them, and groups the members whose
tasks can be simulated in one call.

Every random stream of a member comes from its seed alone, so a member trains
the same alone or in any ensemble, and a resumed run equals an uninterrupted one:

=================  ==============================================
``spawn_key``      stream
=================  ==============================================
``(0,)``           initial weights (FH-DDPG and the DDPG baseline)
``(1, k)``         step ``k`` of FH-DDPG
``(2,)``           the DDPG baseline's episodes
``(3, k, p)``      step ``k``'s target statistics in pass ``p``
                   (``target_norm``, docs/fhddpg.md §14)
``(4, k)``         step ``k`` of pass 2 (``start_states="rollout"``)
``(5,)``           the roll-outs recorded between the passes
``(8, k, p)``      step ``k``'s held-out batch in pass ``p``
                   (``budget="adaptive"``, docs/fhddpg.md §16)
=================  ==============================================
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from v2xplatoon.sim.ssdp import is_input
from v2xplatoon.sim.task import StartBox, VehicleTask

__all__ = [
    "Member",
    "Group",
    "Ensemble",
    "group_members",
    "input_scale",
    "init_generator",
    "step_rng",
    "ddpg_rng",
    "norm_rng",
    "rollout_rng",
    "prepass_rng",
    "prepass_action_rng",
    "budget_rng",
]

Array = NDArray[np.float64]
# spawn_key tags, one per stream
_INIT, _STEP, _DDPG, _NORM, _PASS2, _ROLLOUT, _PREPASS, _PREPASS_ACTIONS, _BUDGET = range(9)


@dataclass(frozen=True)
class Member:
    """One independent run inside an ensemble: a task and its seed."""

    task: VehicleTask
    seed: int


@dataclass(frozen=True)
class Group:
    """Members ``members`` share ``task``'s observe/advance (they differ only in seeds)."""

    task: VehicleTask
    members: tuple[int, ...]


def group_members(tasks: Sequence[VehicleTask]) -> list[Group]:
    """Partition member indices into groups of interchangeable tasks (first-seen order).

    Tasks are interchangeable when they observe and move alike: same platoon
    parameters, vehicle, SSDP, controllers of the other followers and V2X channel.
    """
    groups: dict[Hashable, list[int]] = {}
    first: dict[Hashable, VehicleTask] = {}
    for m, task in enumerate(tasks):
        controllers = tuple(sorted((j, id(c)) for j, c in task.controllers.items()))
        key = (task.params, task.vehicle, task.ssdp, controllers, task.channel)
        groups.setdefault(key, []).append(m)
        first.setdefault(key, task)
    return [Group(first[key], tuple(ms)) for key, ms in groups.items()]


@dataclass(frozen=True, eq=False)
class Ensemble:
    """``R`` validated members and the shapes they share; build with :meth:`of`."""

    members: tuple[Member, ...]
    horizon: int
    """K, common to every member."""
    obs_dims: tuple[int, ...]
    """Observation dimension of each member."""
    width: int
    """Padded observation width ``max(obs_dims)``."""
    bounds: Array
    """``(R, 2)`` input bounds ``[u_min, u_max]`` [m/s^2] of each member."""
    groups: tuple[Group, ...]

    @classmethod
    def of(cls, members: Sequence[Member | tuple[VehicleTask, int]]) -> Ensemble:
        """Validate ``(task, seed)`` pairs: at least one, seeds >= 0, one horizon."""
        mem = tuple(m if isinstance(m, Member) else Member(*m) for m in members)
        if not mem:
            raise ValueError("members: needs at least one (task, seed) pair")
        for i, m in enumerate(mem):
            if not isinstance(m.seed, int | np.integer) or isinstance(m.seed, bool) or m.seed < 0:
                raise ValueError(f"members[{i}].seed: must be an integer >= 0, got {m.seed!r}")
        horizons = {m.task.params.horizon for m in mem}
        if len(horizons) != 1:
            raise ValueError(f"members: all tasks must share the horizon K, got {sorted(horizons)}")
        dims = tuple(m.task.obs_dim for m in mem)
        bounds = np.array([[m.task.params.u_min, m.task.params.u_max] for m in mem])
        groups = tuple(group_members([m.task for m in mem]))
        return cls(mem, horizons.pop(), dims, max(dims), bounds, groups)

    def __len__(self) -> int:
        return len(self.members)

    @property
    def tasks(self) -> list[VehicleTask]:
        """The members' tasks, in member order."""
        return [m.task for m in self.members]

    def subset(self, rows: Sequence[int]) -> Ensemble:
        """The members ``rows`` (ascending indices) as an ensemble of their own that keeps this
        one's padded ``width``, so their observations keep their layout (an adaptive budget's
        members still training, docs/fhddpg.md §16)."""
        mem = tuple(self.members[i] for i in rows)
        if not mem:
            raise ValueError("rows: needs at least one member")
        groups = tuple(group_members([m.task for m in mem]))
        dims = tuple(self.obs_dims[i] for i in rows)
        return Ensemble(mem, self.horizon, dims, self.width, self.bounds[list(rows)], groups)

    def init_generators(self) -> list[torch.Generator]:
        """One :func:`init_generator` per member."""
        return [init_generator(int(m.seed)) for m in self.members]


def input_scale(task: VehicleTask, box: StartBox) -> Array:
    """``(dim,)`` factors mapping each observation column to about [-1, 1] (box half-widths)."""
    p = task.params
    half = {
        "e_p": box.spacing_error,
        "e_v": box.speed_error,
        "acc": box.own_acc(p),
        "u": (p.u_min, p.u_max),
        "age": (0.0, float(max(task.ssdp.age_max, 1))),  # ages of held messages [steps]
    }
    cols = task.ssdp.columns(task.vehicle, p.n_vehicles)
    ranges = [half["u"] if is_input(q) else half[q] for _, q in cols]
    return np.array([1.0 / max(abs(lo), abs(hi), 1e-12) for lo, hi in ranges])


def init_generator(seed: int) -> torch.Generator:
    """The torch generator of a member's initial weights (``spawn_key=(0,)``)."""
    state = np.random.SeedSequence(seed, spawn_key=(_INIT,)).generate_state(1, np.uint64)
    return torch.Generator().manual_seed(int(state[0]) & (2**63 - 1))


def step_rng(seed: int, k: int, second_pass: bool = False) -> np.random.Generator:
    """The generator of all randomness of FH-DDPG step ``k`` (``spawn_key=(1, k)``; of
    pass 2 of ``start_states="rollout"``, ``(4, k)``, when ``second_pass``)."""
    key = (_PASS2 if second_pass else _STEP, k)
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def norm_rng(seed: int, k: int, second_pass: bool = False) -> np.random.Generator:
    """The generator of step ``k``'s target-statistics batch (``spawn_key=(3, k, pass)``)."""
    key = (_NORM, k, int(second_pass))
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def rollout_rng(seed: int) -> np.random.Generator:
    """The generator of the leader inputs of the recorded roll-outs (``spawn_key=(5,)``)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_ROLLOUT,)))


def prepass_rng(seed: int) -> np.random.Generator:
    """The generator of the roll-outs recorded before pass 1 (``rollout_others="joint"``,
    ``spawn_key=(6,)``)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_PREPASS,)))


def prepass_action_rng(seed: int) -> np.random.Generator:
    """The generator of the controlled vehicle's uniform inputs in the roll-outs recorded
    before pass 1 (``rollout_prepass="uniform"``, ``spawn_key=(7,)``)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_PREPASS_ACTIONS,)))


def budget_rng(seed: int, k: int, second_pass: bool = False) -> np.random.Generator:
    """The generator of step ``k``'s held-out batch (``budget="adaptive"``,
    ``spawn_key=(8, k, pass)``)."""
    key = (_BUDGET, k, int(second_pass))
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def ddpg_rng(seed: int) -> np.random.Generator:
    """The generator of the DDPG baseline's episodes (``spawn_key=(2,)``)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_DDPG,)))

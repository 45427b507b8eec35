"""``rollout_leader="joint"``: behind a leader with memory, a start state's leader inputs
are those of the roll-out its other vehicles are copied from (docs/fhddpg.md §14)."""

import numpy as np
import pytest
import torch

from v2xplatoon.fhddpg import starts
from v2xplatoon.fhddpg.config import preset
from v2xplatoon.fhddpg.trainer import FHDDPGTrainer
from v2xplatoon.scenarios import make_task
from v2xplatoon.sim import params as params_mod
from v2xplatoon.sim.leader import parse_leader
from v2xplatoon.sim.task import StartBox

TINY = {
    "episodes_per_step": 4,
    "actor_hidden": [8, 8],
    "critic_hidden": [8, 8],
    "batch_size": 8,
    "start_states": "rollout",
    "rollout_others": "joint",
    "rollout_episodes": 8,
}


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def _task(leader: str, ssdp: str = "P4"):
    p = params_mod.paper_platoon(horizon=6)
    return make_task("platoon", ssdp=ssdp, vehicle=3, params=p, leader=parse_leader(leader, p))


def test_start_states_take_the_leader_inputs_of_their_roll_out():
    task = _task("gauss-markov:rho=0.9,std=1")
    rec = starts.record_rollouts(task, starts.ZeroPolicy(task.ssdp), np.random.default_rng(0), 12)
    assert rec.leader.shape == (task.params.horizon, 12)
    box = starts.RolloutBox.of_ranges(
        starts.box_ranges(task, StartBox()), rec.states, 1.0, None, rec.leader
    )
    k, n = 3, 200
    state, now, after = box.sample_with_leader(task, np.random.default_rng(1), n, StartBox(), k)
    v = state.vehicles
    got = np.stack([v.spacing_error, v.speed_error, v.acc])  # (3, n, N)
    rest = np.arange(task.params.n_vehicles) != task.vehicle
    for row in range(n):
        same = np.isclose(rec.states[:, k][..., rest], got[:, row, None][..., rest])
        (m,) = np.flatnonzero(np.all(same, axis=(0, 2)))  # the row's roll-out
        assert now[row] == rec.leader[k, m] and after[row] == rec.leader[k + 1, m]
    with pytest.raises(ValueError, match="no recorded leader inputs"):
        starts.RolloutBox.of_ranges(
            starts.box_ranges(task, StartBox()), rec.states
        ).sample_with_leader(task, np.random.default_rng(1), n, StartBox(), k)


def _weights(task, **levers):
    trainer = FHDDPGTrainer([(task, 0)], preset("smoke", **{**TINY, **levers}))
    trainer.train()
    return [t for pair in trainer.policies()[0].actor for t in pair]


def test_joint_leader_changes_nothing_behind_an_iid_leader_and_trains_behind_memory():
    iid = _task("iid:std=1")
    a, b = _weights(iid), _weights(iid, rollout_leader="joint")
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    memory = _task("gauss-markov:rho=0.98,std=1")
    c, d = _weights(memory), _weights(memory, rollout_leader="joint")
    assert not all(torch.equal(x, y) for x, y in zip(c, d, strict=True))
    with pytest.raises(ValueError, match="broadcasting a plan"):
        FHDDPGTrainer(
            [(_task("iid:std=1/preview:2", "P4+plan2"), 0)],
            preset("smoke", **{**TINY, "rollout_leader": "joint"}),
        )

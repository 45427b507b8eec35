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
    state, window = box.sample_with_leader(task, np.random.default_rng(1), n, StartBox(), k)
    now, after = window.T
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
    iid_plan = _task("iid:std=1/preview:2", "P4+plan2")  # independent inputs: no effect
    e, f = _weights(iid_plan), _weights(iid_plan, rollout_leader="joint")
    assert all(torch.equal(x, y) for x, y in zip(e, f, strict=True))


def test_behind_a_plan_the_window_is_the_roll_outs_inputs_and_plans():
    task = _task("gauss-markov:rho=0.9,std=1/preview:2", "P4+plan2")
    h, horizon = task.preview, task.params.horizon
    rec = starts.record_rollouts(task, starts.ZeroPolicy(task.ssdp), np.random.default_rng(0), 12)
    assert rec.leader.shape == (horizon + h, 12)
    # the recorded inputs are the applied ones; the last H, what it planned past step K - 1
    again = task.leader.sample(np.random.default_rng(0), 12, horizon)
    np.testing.assert_array_equal(rec.leader, again.T)
    box = starts.RolloutBox.of_ranges(
        starts.box_ranges(task, StartBox()), rec.states, 1.0, None, rec.leader
    )
    k, n = horizon - 2, 50  # the last swept step reads the plan past the horizon
    state, window = box.sample_with_leader(task, np.random.default_rng(1), n, StartBox(), k, h + 2)
    windows = rec.leader[k : k + h + 2].T  # (M, H + 2): each roll-out's window at step k
    rows = [int(np.flatnonzero(np.all(windows == w, axis=1))[0]) for w in window]
    v = state.vehicles
    np.testing.assert_array_equal(v.acc[:, 0], rec.states[2, k, rows, 0])  # the leader's acc
    with pytest.raises(ValueError, match="needs leader inputs to"):
        box.sample_with_leader(task, np.random.default_rng(1), n, StartBox(), k + 1, h + 2)
    trained = _weights(task, rollout_leader="joint")
    assert not all(torch.equal(x, y) for x, y in zip(trained, _weights(task), strict=True))

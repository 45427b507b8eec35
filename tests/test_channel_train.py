"""Training under a V2X channel: FH-DDPG (fixed and randomised channels, age variants) and
DDPG run through the channel, and a perfect channel trains the same weights as none."""

import dataclasses

import numpy as np
import pytest
import torch

from v2xplatoon.fhddpg import DDPGConfig, train_ddpg
from v2xplatoon.fhddpg.config import preset
from v2xplatoon.fhddpg.trainer import FHDDPGTrainer
from v2xplatoon.scenarios import make_task
from v2xplatoon.sim import params as params_mod
from v2xplatoon.sim.channel import parse_channel
from v2xplatoon.sim.evaluation import evaluate_task

TINY = {
    "episodes_per_step": 4,
    "actor_hidden": [8, 8],
    "critic_hidden": [8, 8],
    "batch_size": 8,
}


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def _train(task, **extra):
    cfg = preset("smoke", **{**TINY, **extra})
    trainer = FHDDPGTrainer([(task, 0)], cfg)
    trainer.train()
    return trainer.policies()[0]


def _weights(policy):
    return [t for pair in policy.actor for t in pair]


def _platoon():
    return params_mod.paper_platoon(horizon=5)


JOINT = {
    "start_states": "rollout",
    "rollout_episodes": 8,
    "rollout_others": "joint",
    "rollout_others_widen": 1.5,
    "target_norm": "std",
    "target_norm_samples": 16,
}


@pytest.mark.parametrize("levers", [{}, JOINT], ids=["box", "joint"])
def test_perfect_channel_trains_the_same_weights_as_none(levers):
    p = _platoon()
    a = _train(make_task("platoon", ssdp="P4", params=p), **levers)
    b = _train(
        make_task("platoon", ssdp="P4", params=p, channel=parse_channel("perfect")), **levers
    )
    assert all(torch.equal(x, y) for x, y in zip(_weights(a), _weights(b), strict=True))


def test_joint_start_states_resume_the_channel_of_their_roll_out():
    """rollout_others="joint" under a lossy, delayed channel: a start state's held and
    in-flight messages are its roll-out's at the steps they were sent."""
    from v2xplatoon.fhddpg import starts
    from v2xplatoon.sim.task import StartBox

    p = params_mod.paper_platoon(horizon=6)
    task = make_task(
        "platoon", ssdp="PLF", vehicle=2, params=p, channel=parse_channel("delay=1..2,loss=0.4")
    )
    box, k, n = StartBox(), 4, 300
    recorded, channels, _ = starts.record_rollouts(
        task, starts.ZeroPolicy(task.ssdp), np.random.default_rng(0), 16
    )
    assert channels is not None and channels.states.held.shape[:2] == (p.horizon, 16)
    rb = starts.RolloutBox.of_ranges(starts.box_ranges(task, box), recorded, 1.0, channels)
    state = rb.sample(task, np.random.default_rng(1), n, box, k)
    v, ch = state.vehicles, state.channel
    got = np.stack([v.spacing_error, v.speed_error, v.acc])  # (3, n, N)
    rest = np.arange(p.n_vehicles) != task.vehicle
    senders = ch.link[0] // p.n_vehicles
    checked = 0
    for row in range(n):
        same = np.isclose(recorded[:, k][..., rest], got[:, row, None][..., rest])
        (m,) = np.flatnonzero(np.all(same, axis=(0, 2)))  # the row's roll-out
        assert np.array_equal(ch.stamp[row], channels.states.stamp[k, m])
        assert np.array_equal(ch.delays[row], channels.states.delays[k, m])
        assert np.array_equal(ch.held[row, :, 3], channels.states.held[k, m, :, 3])  # recorded u
        for link, (s, j) in enumerate(zip(ch.stamp[row], senders, strict=True)):
            if s < 0:
                assert np.all(ch.held[row, link, :3] == 0.0)  # nothing received yet
            elif s < k:  # an older message: the roll-out's state when it was sent
                assert np.allclose(ch.held[row, link, :3], recorded[:, s, m, j])
                checked += 1
            else:  # arrived now: the start state itself
                assert np.allclose(ch.held[row, link, :3], got[:, row, j])
        assert np.allclose(ch.sent[row, 0, :, :3].T, got[:, row])  # this step's messages
        assert np.allclose(ch.sent[row, 1, :, :3].T, recorded[:, k - 1, m])
        assert np.allclose(ch.sent[row, 1, :, 3], channels.inputs[k - 1, m])  # committed u
    assert checked > n // 2  # older held messages were exercised
    assert not np.isin(ch.key, channels.states.key[k]).any()  # fresh episode keys
    cfg = preset("smoke", **{**TINY, **JOINT})
    trainer = FHDDPGTrainer([(task, 0)], cfg)
    (first,) = trainer.start_boxes
    assert first.channels is not None and first.channels.states.stamp.shape[:2] == (p.horizon, 8)


@pytest.mark.parametrize(
    "channel", ["delay=2,loss=0.3,burst=3", "loss=0.5,delay=2,randomize=on", "delay=1..2,loss=0.2"]
)
def test_fhddpg_trains_under_a_channel_deterministically(channel):
    p = _platoon()
    task = make_task("platoon", ssdp="PLF", params=p, channel=parse_channel(channel))
    a, b = _train(task), _train(task)
    assert all(torch.equal(x, y) for x, y in zip(_weights(a), _weights(b), strict=True))
    nominal = dataclasses.replace(task.channel, randomize=False)  # evaluation: no draws
    res = evaluate_task(dataclasses.replace(task, channel=nominal), a, 5, 0)
    assert np.isfinite(res.returns).all()


def test_age_variant_trains_without_input_scaling():
    p = _platoon()
    task = make_task("platoon", ssdp="TPF", params=p, channel=parse_channel("loss=0.4,age=on"))
    policy = _train(task, normalize_inputs=False)
    assert policy.ssdp.name == "TPF+age"
    assert np.isfinite(evaluate_task(task, policy, 4, 0).returns).all()


def test_ddpg_trains_under_a_channel():
    p = _platoon()
    task = make_task("platoon", ssdp="P4", params=p, channel=parse_channel("delay=1,loss=0.2"))
    cfg = DDPGConfig(
        episodes=3, actor_hidden=(8, 8), critic_hidden=(8, 8), batch_size=4, learning_starts=4
    )
    (policy,) = train_ddpg([(task, 0)], cfg)
    assert np.isfinite(evaluate_task(task, policy, 4, 0).returns).all()


def test_pass_two_start_states_and_roll_outs_carry_the_channel(monkeypatch):
    """start_states="rollout" under a channel: roll-outs and pass-2 starts hold messages."""
    from v2xplatoon.fhddpg import starts

    seen = []
    sample = starts.RolloutBox.sample

    def spy(self, task, rng, batch, box, k=0):
        state = sample(self, task, rng, batch, box, k)
        seen.append(state)
        return state

    monkeypatch.setattr(starts.RolloutBox, "sample", spy)
    task = make_task(
        "platoon", ssdp="P4", params=_platoon(), channel=parse_channel("delay=1,loss=0.3")
    )
    levers = {"start_states": "rollout", "rollout_episodes": 8, "target_norm": "std"}
    policy = _train(task, **levers, target_norm_samples=16)
    assert seen and all(s.channel is not None for s in seen)
    assert np.isfinite(evaluate_task(task, policy, 5, 0).returns).all()


def test_message_history_reads_each_message_from_its_step_or_the_start_state():
    from v2xplatoon.fhddpg.starts import MessageHistory

    rng = np.random.default_rng(3)
    steps, runs, n, batch, k = 6, 4, 3, 5, 4
    states, inputs = rng.normal(size=(3, steps, runs, n)), rng.normal(size=(steps, runs, n))
    rows, current = rng.integers(runs, size=batch), rng.normal(size=(3, batch, n))
    past = MessageHistory(MessageHistory.table_of(states, inputs, (-0.5, 0.5)), rows, current)

    def want(b: int, s: int, v: int) -> list[float]:
        if s == k:  # the start state's own message: its u is not decided yet
            return [*current[:, b, v], 0.0]
        e_p, e_v, acc = states[:, s, rows[b], v]
        return [e_p, e_v, float(np.clip(acc, -0.5, 0.5)), inputs[s, rows[b], v]]

    vehicle = rng.integers(n, size=(batch, 7))
    mixed = rng.integers(0, k + 1, size=(batch, 7))
    assert (mixed == k).any() and (mixed < k).any()
    for step in (mixed, np.full((batch, 7), k), np.minimum(mixed, k - 1)):  # all three paths
        got = past.message(step, vehicle, k)
        assert got.shape == (batch, 7, 4)
        for b in range(batch):
            for j in range(7):
                assert got[b, j].tolist() == want(b, step[b, j], vehicle[b, j])

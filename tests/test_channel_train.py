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


def test_perfect_channel_trains_the_same_weights_as_none():
    p = _platoon()
    a = _train(make_task("platoon", ssdp="P4", params=p))
    b = _train(make_task("platoon", ssdp="P4", params=p, channel="perfect"))
    assert all(torch.equal(x, y) for x, y in zip(_weights(a), _weights(b), strict=True))


@pytest.mark.parametrize(
    "channel", ["delay=2,loss=0.3,burst=3", "loss=0.5,delay=2,randomize=on", "delay=1..2,loss=0.2"]
)
def test_fhddpg_trains_under_a_channel_deterministically(channel):
    p = _platoon()
    task = make_task("platoon", ssdp="PLF", params=p, channel=channel)
    a, b = _train(task), _train(task)
    assert all(torch.equal(x, y) for x, y in zip(_weights(a), _weights(b), strict=True))
    nominal = dataclasses.replace(task.channel, randomize=False)  # evaluation: no draws
    res = evaluate_task(dataclasses.replace(task, channel=nominal), a, 5, 0)
    assert np.isfinite(res.returns).all()


def test_age_variant_trains_without_input_scaling():
    p = _platoon()
    task = make_task("platoon", ssdp="TPF", params=p, channel="loss=0.4,age=on")
    policy = _train(task, normalize_inputs=False)
    assert policy.ssdp.name == "TPF+age"
    assert np.isfinite(evaluate_task(task, policy, 4, 0).returns).all()


def test_ddpg_trains_under_a_channel():
    p = _platoon()
    task = make_task("platoon", ssdp="P4", params=p, channel="delay=1,loss=0.2")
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
    task = make_task("platoon", ssdp="P4", params=_platoon(), channel="delay=1,loss=0.3")
    levers = {"start_states": "rollout", "rollout_episodes": 8, "target_norm": "std"}
    policy = _train(task, **levers, target_norm_samples=16)
    assert seen and all(s.channel is not None for s in seen)
    assert np.isfinite(evaluate_task(task, policy, 5, 0).returns).all()

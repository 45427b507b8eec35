"""DDPG baseline: config validation, determinism, ensemble equivalence, learning on a tiny task."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from v2xplatoon.control.registry import make_controller
from v2xplatoon.fhddpg import DDPGConfig, DDPGPolicy, train_ddpg
from v2xplatoon.fhddpg.ddpg import _sim_groups
from v2xplatoon.fhddpg.members import Ensemble
from v2xplatoon.sim import params as params_mod
from v2xplatoon.sim.channel import ChannelConfig
from v2xplatoon.sim.leader import make_leader
from v2xplatoon.sim.rollout import Controller, rollout
from v2xplatoon.sim.task import VehicleTask

SMALL = DDPGConfig(
    episodes=100,
    actor_hidden=(32, 32),
    critic_hidden=(32, 32),
    lr_actor=1e-3,
    lr_critic=1e-3,
    batch_size=64,
    learning_starts=64,
    tau=0.01,
)


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def _weights(policy: DDPGPolicy) -> list[torch.Tensor]:
    return [t for pair in policy.actor + policy.critic for t in pair]


@pytest.mark.parametrize(
    "key, value",
    [
        ("episodes", 0),
        ("gamma", 0.0),
        ("gamma", 1.5),
        ("tau", 0.0),
        ("lr_actor", -1.0),
        ("ou_theta", 2.0),
        ("actor_hidden", ()),
        ("device", "tpu"),
    ],
)
def test_config_errors_name_the_field(key: str, value: object) -> None:
    with pytest.raises(ValueError, match=f"DDPGConfig.{key}"):
        DDPGConfig.from_dict({key: value})
    with pytest.raises(ValueError, match="unknown key"):
        DDPGConfig.from_dict({"taus": 0.1})
    assert DDPGConfig.from_dict(SMALL.to_dict()) == SMALL
    assert DDPGConfig().tau == 0.001


def test_ddpg_learns_and_is_deterministic() -> None:
    p = params_mod.two_vehicle(horizon=10)
    task = VehicleTask(p, 1, "P3")
    policies = train_ddpg([(task, 0)], SMALL)
    again = train_ddpg([(task, 0)], SMALL)
    assert all(
        torch.equal(a, b) for a, b in zip(_weights(policies[0]), _weights(again[0]), strict=True)
    )
    policy = policies[0]
    assert isinstance(policy, Controller)
    lead = make_leader(p).sample(np.random.default_rng(0), 200, p.horizon)
    got = rollout(p, {1: policy}, lead).returns(1).mean()
    zero = rollout(p, {1: make_controller("zero", p, 1, task.ssdp)}, lead).returns(1).mean()
    assert got > zero + 0.03, (got, zero)
    assert policy.critic_value(np.zeros((3, 5)), np.zeros(3)).shape == (3,)


def test_ddpg_ensemble_member_equals_alone() -> None:
    p = params_mod.two_vehicle(horizon=5)
    cfg = DDPGConfig.from_dict({**SMALL.to_dict(), "episodes": 30})
    p1, p3 = VehicleTask(p, 1, "P1"), VehicleTask(p, 1, "P3")
    ensemble = train_ddpg([(p3, 1), (p1, 2)], cfg)
    alone = train_ddpg([(p1, 2)], cfg)
    for a, b in zip(_weights(ensemble[1]), _weights(alone[0]), strict=True):
        assert a.shape == b.shape and float((a - b).abs().max()) < 1e-5


def test_ddpg_members_that_simulate_alike_share_one_batch() -> None:
    p = params_mod.two_vehicle(horizon=5)
    cfg = DDPGConfig.from_dict({**SMALL.to_dict(), "episodes": 30})
    a, b, p1 = VehicleTask(p, 1, "P3"), VehicleTask(p, 1, "P3"), VehicleTask(p, 1, "P1")
    lossy = [VehicleTask(p, 1, "P3", channel=ChannelConfig(loss=0.3)) for _ in range(2)]
    groups = _sim_groups(Ensemble.of([(a, 0), (p1, 1), (b, 2), (lossy[0], 3), (lossy[1], 4)]))
    assert [list(g.members) for g in groups] == [[0, 2], [1], [3], [4]]  # a channel's members alone
    together = train_ddpg([(a, 0), (b, 1)], cfg)
    alone = train_ddpg([(b, 1)], cfg)
    for x, y in zip(_weights(together[1]), _weights(alone[0]), strict=True):
        assert float((x - y).abs().max()) < 1e-5

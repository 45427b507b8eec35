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


def test_batched_members_equal_each_alone_and_repeat() -> None:
    """Every member of a mixed ensemble trains as it does alone (float rounding of the
    stacked matmuls at most), and the batched run repeats bit for bit."""
    p = params_mod.two_vehicle(horizon=6)
    cfg = DDPGConfig.from_dict({**SMALL.to_dict(), "episodes": 25, "buffer_size": 100})
    members = [
        (VehicleTask(p, 1, "P3"), 0),
        (VehicleTask(p, 1, "P1"), 1),
        (VehicleTask(p, 1, "P3"), 2),
    ]
    together = train_ddpg(members, cfg)
    again = train_ddpg(members, cfg)
    for i, member in enumerate(members):
        (alone,) = train_ddpg([member], cfg)
        for x, y, z in zip(_weights(together[i]), _weights(alone), _weights(again[i]), strict=True):
            assert torch.equal(x, z)
            assert float((x - y).abs().max()) < 1e-5
    # the seeds matter: two members of one task train apart
    assert not torch.equal(_weights(together[0])[0], _weights(together[2])[0])


def test_whole_row_writes_and_precomputed_rows_match_the_field_api() -> None:
    """``add_row`` stores what ``add`` stores, and ``flat_rows`` + ``gather`` give the
    minibatches ``sample`` gives at each fill level, past the ring's capacity too."""
    from v2xplatoon.fhddpg.buffer import ReplayBuffer

    widths = {"obs": 3, "action": 1, "reward": 1}
    by_field, by_row = ReplayBuffer(2, 5, widths), ReplayBuffer(2, 5, widths)
    rng = np.random.default_rng(0)
    steps, batch = 9, 4
    uniforms = rng.random((2, steps, batch))
    rows = by_row.flat_rows(uniforms, 1 + np.arange(steps))  # (steps, R, B)
    assert rows.shape == (steps, 2, batch)
    for t in range(steps):
        obs, action, reward = rng.normal(size=(2, 3)), rng.normal(size=(2, 1)), rng.random((2, 1))
        by_field.add(obs=obs, action=action, reward=reward)
        by_row.add_row(np.concatenate([obs, action, reward], axis=1))
        assert torch.equal(by_field.storage, by_row.storage)
        want, got = by_field.sample(uniforms[:, t]), by_row.gather(rows[t])
        assert all(torch.equal(want[name], got[name]) for name in widths)


def test_drive_cycle_agents_are_cached_and_stale_ones_refused(tmp_path, monkeypatch) -> None:
    """The drive cycles train their DDPG agents once into ``out/ddpg/``, load them the next
    time without training, and refuse a cache written with other settings."""
    from v2xplatoon.experiments import drive_cycles
    from v2xplatoon.fhddpg import ddpg

    p = params_mod.paper_platoon(horizon=5)
    tiny = {"episodes": 2, "actor_hidden": [8], "critic_hidden": [8], "batch_size": 4}
    tiny["learning_starts"] = 4
    calls = []

    def counted(*args, **kwargs):
        calls.append(1)
        return train_ddpg(*args, **kwargs)

    monkeypatch.setattr(ddpg, "train_ddpg", counted)
    first = drive_cycles._ddpg_policies(tmp_path, p, 1.0, tiny)
    again = drive_cycles._ddpg_policies(tmp_path, p, 1.0, tiny)
    assert len(calls) == 1 and sorted(first) == [1, 2, 3, 4, 5]
    for j in first:
        pairs = zip(_weights(first[j]), _weights(again[j]), strict=True)
        assert all(torch.equal(a, b) for a, b in pairs)
    with pytest.raises(ValueError, match="other DDPG settings"):
        drive_cycles._ddpg_policies(tmp_path, p, 1.0, {**tiny, "episodes": 3})

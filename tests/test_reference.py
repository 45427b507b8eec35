"""The engine (stacked ensembles, hand-written gradients) equals the plain reference learner
(v2xplatoon.fhddpg.reference) up to float rounding: the same initial weights, the same
minibatches, the same weights after training."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from v2xplatoon.fhddpg import FHDDPGConfig, FHDDPGTrainer
from v2xplatoon.fhddpg import reference as ref
from v2xplatoon.fhddpg.buffer import ReplayBuffer
from v2xplatoon.fhddpg.members import init_generator
from v2xplatoon.fhddpg.networks import EnsembleActor, EnsembleCritic, draw_initial
from v2xplatoon.fhddpg.update import EnsembleUpdate
from v2xplatoon.sim import params as params_mod
from v2xplatoon.sim.task import VehicleTask

TINY = {
    "episodes_per_step": 30,
    "actor_hidden": [16, 16],
    "critic_hidden": [16, 16],
    "lr_actor": 1e-3,
    "lr_critic": 1e-3,
    "batch_size": 16,
}
"""The paper's protocol (replay, OU noise, constant rates, no weight transfer) at toy size."""


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def _pairs(actor: EnsembleActor, critic: EnsembleCritic, pair: ref.Pair):
    """``(engine (in, out) weight, reference nn.Linear)`` of every layer of member 0."""
    mine = [*actor.member_layers(0), *critic.member_layers(0)]
    return list(zip(mine, [*pair[0].layers, *pair[1].layers], strict=True))


def _assert_close(engine_layers, reference: ref.Pair, rtol: float) -> None:
    linears = [*reference[0].layers, *reference[1].layers]
    for (w, b), layer in zip(engine_layers, linears, strict=True):
        theirs_w, theirs_b = layer.weight.detach().T, layer.bias.detach().view(1, -1)
        assert w.shape == theirs_w.shape
        scale = float(w.abs().max())
        assert float((w - theirs_w).abs().max()) <= rtol * scale
        assert float((b - theirs_b).abs().max()) <= rtol * scale


@pytest.mark.parametrize("hidden", [(16, 12), (20, 16, 8)])
def test_initial_weights_are_the_engines_bit_for_bit(hidden):
    task = VehicleTask(params_mod.two_vehicle(horizon=3), 1, "P3")
    cfg = FHDDPGConfig.from_dict({**TINY, "actor_hidden": hidden, "critic_hidden": hidden})
    actor = EnsembleActor([task.obs_dim], hidden, [task.params.u_max])
    critic = EnsembleCritic([task.obs_dim], hidden)
    draw_initial(actor, critic, [init_generator(5)])
    pair = ref.initial_networks(task, cfg, 5)
    for (w, b), layer in _pairs(actor, critic, pair):
        assert torch.equal(w, layer.weight.detach().T) and torch.equal(b[0], layer.bias.detach())
    obs = torch.randn(7, task.obs_dim)
    assert torch.allclose(actor(obs[None])[0], pair[0](obs), rtol=1e-5, atol=1e-6)
    action = torch.rand(7, 1) * 5 - 2.5
    assert torch.allclose(critic(obs[None], action[None])[0], pair[1](obs, action), atol=1e-6)


def test_replay_minibatches_are_the_engines_rows():
    ours, theirs = ref.ReplayBuffer(5, 3), ReplayBuffer(1, 5, {"obs": 3, "action": 1, "target": 1})
    rng = np.random.default_rng(0)
    for _ in range(8):  # past the capacity: the ring overwrites the oldest
        obs, a, y = torch.randn(3), float(rng.uniform(-2, 2)), torch.randn(1)
        ours.add(obs, a, y)
        theirs.add(obs=obs[None], action=np.array([[a]]), target=y[None])
        uniforms = rng.random(6)
        mb = theirs.sample(uniforms[None])
        for mine, name in zip(ours.sample(uniforms), ("obs", "action", "target"), strict=True):
            assert torch.equal(mine, mb[name][0])


@pytest.mark.parametrize("hidden", [(16, 12), (20, 16, 8)])
def test_engine_update_equals_the_reference_update_after_many_steps(hidden):
    dim, updates = 5, 100
    actor, critic = EnsembleActor([dim], hidden, [2.6]), EnsembleCritic([dim], hidden)
    draw_initial(actor, critic, [torch.Generator().manual_seed(11)])
    start = actor.member_layers(0)[0][0]
    engine = EnsembleUpdate(actor, critic, 1e-3, 1e-3)
    assert engine.hand_written  # the Table 2 path: written-out gradients, fused Adam
    pair = (ref.Actor(dim, hidden, 2.6), ref.Critic(dim, hidden))
    generator = torch.Generator().manual_seed(11)
    for net in pair:
        ref.init_table2(net, generator)
    actor_opt = torch.optim.Adam(pair[0].parameters(), lr=1e-3)
    critic_opt = torch.optim.Adam(pair[1].parameters(), lr=1e-3)
    g = torch.Generator().manual_seed(0)
    for _ in range(updates):
        obs = torch.randn(32, dim, generator=g)
        action = torch.rand(32, 1, generator=g) * 5.2 - 2.6
        target = -torch.rand(32, 1, generator=g)
        loss, objective, _ = engine.update(obs[None], action[None], target[None])[:, 0].tolist()
        ref_loss, ref_objective = ref.ddpg_ft_update(
            *pair, actor_opt, critic_opt, obs, action, target
        )
        assert loss == pytest.approx(ref_loss, rel=1e-4)
        assert objective == pytest.approx(ref_objective, rel=1e-4, abs=1e-6)
    moved = (actor.member_layers(0)[0][0] - start).abs().max()
    assert float(moved) > 1e-3  # trained away from the initial weights: not a trivial match
    _assert_close([*actor.member_layers(0), *critic.member_layers(0)], pair, rtol=1e-5)


@pytest.mark.parametrize("ssdp", ["P1", "P3"])
def test_whole_training_equals_the_reference(ssdp):
    """K = 3: step 1 bootstraps from the myopic last step, step 0 from the trained step 1;
    every start state, leader input, OU draw and minibatch row comes from the seed."""
    task = VehicleTask(params_mod.two_vehicle(horizon=3), 1, ssdp)
    cfg = FHDDPGConfig.from_dict(TINY)
    engine = FHDDPGTrainer([(task, 3)], cfg)
    engine.train()
    reference = ref.train(task, 3, cfg)
    assert sorted(reference) == [0, 1]
    initial = ref.initial_networks(task, cfg, 3)
    for k in (0, 1):
        state = engine.get_step_state(k, member=0)
        layers = [
            (state[f"{kind}.{i}.weight"], state[f"{kind}.{i}.bias"])
            for kind, n in (("actor", 3), ("critic", 3))
            for i in range(n)
        ]
        _assert_close(layers, reference[k], rtol=1e-5)
        trained, start = reference[k][1].layers[0].weight, initial[1].layers[0].weight
        assert float((trained - start).detach().abs().max()) > 1e-3  # moved: not trivial
    obs = np.random.default_rng(1).normal(size=(4, task.obs_dim))
    with torch.no_grad():
        mine = reference[0][0](torch.as_tensor(obs, dtype=torch.float32))[:, 0].numpy()
    assert np.allclose(engine.policy(0).act(obs, 0), mine, atol=1e-5)


@pytest.mark.parametrize(
    "field, value",
    [("weight_transfer", True), ("sampling", "fresh"), ("target_norm", "std")],
)
def test_reference_refuses_options_beyond_the_paper(field, value):
    task = VehicleTask(params_mod.two_vehicle(horizon=3), 1, "P3")
    with pytest.raises(ValueError, match=f"^{field}: the reference implements"):
        ref.train(task, 0, FHDDPGConfig.from_dict({**TINY, field: value}))

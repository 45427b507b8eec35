"""The hand-written update (fhddpg.grads) equals the autograd one up to float rounding."""

from __future__ import annotations

import copy
import warnings

import pytest
import torch

from v2xplatoon.fhddpg import update
from v2xplatoon.fhddpg.grads import (
    actor_grads,
    adam_step,
    critic_grads,
    pair_loss,
    paired_critic_grads,
)
from v2xplatoon.fhddpg.networks import EnsembleActor, EnsembleCritic, draw_initial
from v2xplatoon.fhddpg.update import EnsembleUpdate


def _nets(hidden, obs_dims=(5, 3, 5), quadratic=False, activation="relu"):
    r, width = len(obs_dims), max(obs_dims)
    g = torch.Generator().manual_seed(7)
    in_scale = torch.rand(r, 1, width, generator=g) + 0.5
    for i, d in enumerate(obs_dims):
        in_scale[i, 0, d:] = 0.0
    actor = EnsembleActor(obs_dims, hidden, [2.6, 1.0, 3.0], in_scale)
    critic = EnsembleCritic(
        obs_dims,
        hidden,
        in_scale,
        torch.full((r, 1, 1), 0.4),
        quadratic=quadratic,
        activation=activation,
    )
    draw_initial(actor, critic, [torch.Generator().manual_seed(i) for i in range(r)])
    with torch.no_grad():  # larger output weights than Table 2's, so every path matters
        for net in (actor, critic):
            net.layers[-1].weight.mul_(100.0)
    return actor, critic


def _batch(r, width, b=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(r, b, width, generator=g)
    return obs, torch.randn(r, b, 1, generator=g), torch.randn(r, b, 1, generator=g)


@pytest.mark.parametrize("activation", ["relu", "elu", "tanh"])
@pytest.mark.parametrize("hidden", [(16, 12), (20, 16, 8)])
def test_gradients_equal_autograd(hidden, activation):
    actor, critic = _nets(hidden, activation=activation)
    obs, action, target = _batch(3, 5)
    c = critic.stacked(), critic.input_scale, critic.action_input_scale
    grads, loss, q_mean = critic_grads(*c, obs, action, target, activation)
    q = critic(obs, action)
    ref_loss = (q - target).square().mean(dim=(1, 2))
    ref = torch.autograd.grad(ref_loss.sum(), list(critic.parameters()))
    torch.testing.assert_close(loss, ref_loss.detach())
    torch.testing.assert_close(q_mean, q.detach().mean(dim=(1, 2)))
    for mine, theirs in zip(grads, ref, strict=True):
        torch.testing.assert_close(mine, theirs, rtol=1e-5, atol=1e-6)
    assert any(g.abs().max() > 1e-3 for g in grads)

    grads, objective = actor_grads(
        actor.stacked(),
        critic.stacked(),
        actor.input_scale,
        actor.action_scale,
        critic.input_scale,
        critic.action_input_scale,
        obs,
        activation,
    )
    q = critic(obs, actor(obs)).mean(dim=(1, 2))
    ref = torch.autograd.grad(-q.sum(), list(actor.parameters()))
    torch.testing.assert_close(objective, q.detach())
    for mine, theirs in zip(grads, ref, strict=True):
        torch.testing.assert_close(mine, theirs, rtol=1e-5, atol=1e-6)
    assert any(g.abs().max() > 1e-3 for g in grads)


def test_pair_weight_adds_the_pairs_difference_loss():
    """critic_grads with pair_weight w is the gradient of mean (Q - y)^2 + w pair_loss."""
    _, critic = _nets((16, 12))
    obs, action, target = _batch(3, 5)
    obs[:, 32:] = obs[:, :32]  # pairs (j, j + 32) share the state, not the action
    c = critic.stacked(), critic.input_scale, critic.action_input_scale
    grads, loss, _ = critic_grads(*c, obs, action, target, "relu", 0.7)
    err = critic(obs, action) - target
    plain = err.square().mean(dim=(1, 2))
    ref = torch.autograd.grad((plain + 0.7 * pair_loss(err)).sum(), list(critic.parameters()))
    torch.testing.assert_close(loss, plain.detach())  # the reported loss is the plain one
    for mine, theirs in zip(grads, ref, strict=True):
        torch.testing.assert_close(mine, theirs, rtol=1e-5, atol=1e-6)
    plain_grads, _, _ = critic_grads(*c, obs, action, target, "relu")
    assert any(not torch.allclose(a, b) for a, b in zip(grads, plain_grads, strict=True))
    half = err[:, :32] - err[:, 32:]
    torch.testing.assert_close(pair_loss(err), half.square().mean(dim=(1, 2)))


@pytest.mark.parametrize("pair_weight", [0.0, 0.7])
@pytest.mark.parametrize("activation", ["relu", "elu", "tanh"])
@pytest.mark.parametrize("hidden", [(16, 12), (20, 16, 8)])
def test_paired_critic_grads_equal_autograd_on_every_row(hidden, activation, pair_weight):
    """The state-only layers once per pair: autograd's loss and gradients on all rows."""
    _, critic = _nets(hidden, activation=activation)
    obs, action, target = _batch(3, 5)
    obs[:, 32:] = obs[:, :32]  # pairs (j, j + 32) share the state, not the action
    c = critic.stacked(), critic.input_scale, critic.action_input_scale
    grads, loss, q_mean = paired_critic_grads(*c, obs, action, target, activation, pair_weight)
    q = critic(obs, action)
    err = q - target
    plain = err.square().mean(dim=(1, 2))
    ref = torch.autograd.grad(
        (plain + pair_weight * pair_loss(err)).sum(), list(critic.parameters())
    )
    torch.testing.assert_close(loss, plain.detach())
    torch.testing.assert_close(q_mean, q.detach().mean(dim=(1, 2)))
    for mine, theirs in zip(grads, ref, strict=True):
        torch.testing.assert_close(mine, theirs, rtol=1e-5, atol=1e-6)
    assert all(g.abs().max() > 1e-4 for g in grads[:4])  # the pair-shared layers move


@pytest.mark.parametrize("autograd", [False, True])
def test_distinct_states_step_on_the_paired_rows_alike(autograd):
    """With paired rows (j + 32 repeats state j) the actor step on rows < 32 and the critic
    step with its state-only layers once per pair move the weights as the steps on all 64
    rows do, up to float rounding (autograd computes the critic on every row)."""
    actor, critic = _nets((16, 12))
    engines = [
        EnsembleUpdate(
            copy.deepcopy(actor),
            copy.deepcopy(critic),
            1e-3,
            1e-2,
            autograd=autograd,
            pair_weight=0.5,
            actor_half=half,
            critic_half=critic_half,
        )
        for half, critic_half in ((False, False), (True, False), (True, True))
    ]
    assert (engines[2]._critic_grads is paired_critic_grads) is not autograd
    for step in range(5):
        obs, action, target = _batch(3, 5, seed=step)
        obs[:, 32:] = obs[:, :32]
        stats = [e.update(obs, action, target) for e in engines]
        for other in stats[1:]:
            torch.testing.assert_close(other, stats[0], rtol=1e-5, atol=1e-6)
    full = engines[0]
    for half in engines[1:]:
        for a, b in zip(
            [*full.actor.parameters(), *full.critic.parameters()],
            [*half.actor.parameters(), *half.critic.parameters()],
            strict=True,
        ):
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
        moved = zip(actor.parameters(), half.actor.parameters(), strict=True)
        assert any(not torch.equal(p, q) for p, q in moved)


def test_padded_columns_stay_zero_and_updates_match():
    actor, critic = _nets((16, 12))
    fast = EnsembleUpdate(copy.deepcopy(actor), copy.deepcopy(critic), 1e-3, 1e-2, pair_weight=0.5)
    ref = EnsembleUpdate(
        copy.deepcopy(actor), copy.deepcopy(critic), 1e-3, 1e-2, autograd=True, pair_weight=0.5
    )
    assert fast.hand_written and not ref.hand_written
    for step in range(20):
        obs, action, target = _batch(3, 5, seed=step)
        obs[1, :, 3:] = 0.0  # member 1 observes 3 columns
        for engine in (fast, ref):
            engine.set_lr_factor(1.0 - step / 40)
            stats_fast = engine.update(obs, action, target)
        if step == 10:
            fast.reset_optimizers()
            ref.reset_optimizers()
    stats_ref = ref.update(obs, action, target)
    stats_fast = fast.update(obs, action, target)
    torch.testing.assert_close(stats_fast, stats_ref, rtol=1e-4, atol=1e-6)
    for a, b in zip(
        [*fast.actor.parameters(), *fast.critic.parameters()],
        [*ref.actor.parameters(), *ref.critic.parameters()],
        strict=True,
    ):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    assert torch.count_nonzero(fast.actor.layers[0].weight[1, 3:]) == 0
    moved = fast.actor.layers[0].weight - actor.layers[0].weight
    assert moved.abs().max() > 1e-3


def test_autograd_path_where_hand_written_does_not_apply():
    actor, critic = _nets((16, 12), quadratic=True)
    assert not EnsembleUpdate(actor, critic, 1e-3, 1e-2).hand_written
    actor, critic = _nets((16, 12))
    assert not EnsembleUpdate(actor, critic, 1e-3, 1e-2, autograd=True).hand_written


@pytest.mark.parametrize("fast", [False, True])
def test_bf16_warns_only_on_cpus_without_native_bf16(monkeypatch, fast):
    monkeypatch.setattr(update, "cpu_bf16_fast", lambda: fast)
    actor, critic = _nets((8, 8))
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        EnsembleUpdate(actor, critic, 1e-3, 1e-2, bf16=True)
        EnsembleUpdate(actor, critic, 1e-3, 1e-2)  # float32 never warns
    messages = [str(w.message) for w in seen if issubclass(w.category, RuntimeWarning)]
    assert len(messages) == (0 if fast else 1)
    assert all("no native bf16 kernels" in m and "float32" in m for m in messages)


@pytest.mark.filterwarnings("ignore:dtype bfloat16")
def test_bf16_working_copies_follow_float32_training():
    """bf16 hand-written updates: float32 master weights, bf16 copies refreshed after
    every Adam step, results close to float32 (bf16 keeps about 3 significant digits)."""
    actor, critic = _nets((32, 24))
    low = EnsembleUpdate(copy.deepcopy(actor), copy.deepcopy(critic), 1e-3, 1e-2, bf16=True)
    auto = EnsembleUpdate(
        copy.deepcopy(actor), copy.deepcopy(critic), 1e-3, 1e-2, bf16=True, autograd=True
    )
    full = EnsembleUpdate(copy.deepcopy(actor), copy.deepcopy(critic), 1e-3, 1e-2)
    assert low.hand_written and low.actor.layers[0].weight.dtype == torch.float32
    for step in range(30):
        obs, action, target = _batch(3, 5, b=128, seed=step)
        stats = [e.update(obs, action, target) for e in (low, auto, full)]
    torch.testing.assert_close(stats[0], stats[2], rtol=0.05, atol=0.05)
    torch.testing.assert_close(stats[1], stats[2], rtol=0.05, atol=0.05)
    copies = low._low
    assert copies is not None
    for w16, w in zip(
        [t for pair in copies["critic"].layers for t in pair], low.critic_params, strict=True
    ):
        assert w16.dtype == torch.bfloat16
        assert torch.equal(w16, w.detach().to(torch.bfloat16))  # refreshed after the last step

    def drift(engine):  # largest weight difference to the float32 run
        pairs = zip(
            engine.critic_params + engine.actor_params,
            full.critic_params + full.actor_params,
            strict=True,
        )
        return max(float((a - b).detach().abs().max()) for a, b in pairs)

    assert drift(low) < 2.0 * drift(auto) + 1e-3  # about as close as bf16 autocast
    pairs = zip(low.critic_params, critic.parameters(), strict=True)
    moved = max(float((a - b).detach().abs().max()) for a, b in pairs)
    assert moved > 1e-2


@pytest.mark.slow
def test_compiled_update_equals_eager():
    """torch.compile of the hand-written gradients (about a minute of compiling)."""
    actor, critic = _nets((16, 12))
    eager = EnsembleUpdate(copy.deepcopy(actor), copy.deepcopy(critic), 1e-3, 1e-2)
    compiled = EnsembleUpdate(copy.deepcopy(actor), copy.deepcopy(critic), 1e-3, 1e-2, compile=True)
    for step in range(3):
        obs, action, target = _batch(3, 5, seed=step)
        torch.testing.assert_close(
            compiled.update(obs, action, target),
            eager.update(obs, action, target),
            rtol=1e-4,
            atol=1e-6,
        )
    for a, b in zip(compiled.critic.parameters(), eager.critic.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_target_blocks_shrink_with_the_ensemble_and_leave_values_unchanged(monkeypatch):
    from v2xplatoon.fhddpg import update as update_module

    assert [update_module.block_rows(r) for r in (1, 5, 10, 35, 100)] == [512, 512, 256, 128, 64]
    r = 3
    actor, critic = EnsembleActor([4] * r, [8, 8], [2.0] * r), EnsembleCritic([4] * r, [8, 8])
    draw_initial(actor, critic, [torch.Generator().manual_seed(i) for i in range(r)])
    engine = EnsembleUpdate(actor, critic, 1e-4, 1e-3)
    x = torch.randn(r, 1000, 4, generator=torch.Generator().manual_seed(0))
    whole = engine.target_value(x)  # 1000 rows: two blocks of 512
    monkeypatch.setattr(update_module, "block_rows", lambda _members: 7)  # 143 blocks
    torch.testing.assert_close(engine.target_value(x), whole, rtol=1e-6, atol=1e-8)
    split = torch.cat([engine.act(x[:, :600]), engine.act(x[:, 600:])], 1)
    torch.testing.assert_close(engine.act(x), split, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("fused", [True, False])
def test_adam_step_is_pytorchs_adam_bit_for_bit(fused):
    """adam_step (the fused path advances one shared step counter) against torch.optim.Adam."""
    g = torch.Generator().manual_seed(3)
    params = [torch.randn(3, 5, 4, generator=g), torch.randn(3, 1, 4, generator=g)]
    ours = [p.clone() for p in params]
    theirs = [p.clone().requires_grad_(True) for p in params]
    opt = torch.optim.Adam(theirs, lr=1e-2, fused=True) if fused else None
    opt = opt or torch.optim.Adam(theirs, lr=1e-2, foreach=True)
    state = update._adam_state(ours, fused)
    for _ in range(6):
        grads = [torch.randn(p.shape, generator=g) for p in params]
        adam_step(ours, grads, state, 1e-2, fused)
        for p, grad in zip(theirs, grads, strict=True):
            p.grad = grad.clone()
        opt.step()
    for mine, ref in zip(ours, theirs, strict=True):
        assert torch.equal(mine, ref.detach())
    assert float(state["step"][-1]) == 6.0

"""FH-DDPG: config validation, ensemble networks, trainer determinism/equivalence, policy files."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from v2xplatoon.control import lqr as lqr_mod
from v2xplatoon.control.lqr import default_controllers, lqr_controller
from v2xplatoon.control.registry import make_controller
from v2xplatoon.fhddpg import FHDDPGConfig, FHDDPGPolicy, FHDDPGTrainer, Member, grads, preset
from v2xplatoon.fhddpg.members import Ensemble, prepass_rng, rollout_rng
from v2xplatoon.fhddpg.networks import (
    FINAL_INIT,
    EnsembleActor,
    EnsembleCritic,
    draw_initial,
    draw_mlp,
)
from v2xplatoon.fhddpg.noise import OUNoise
from v2xplatoon.fhddpg.sampling import Sampler
from v2xplatoon.fhddpg.starts import (
    RolloutBox,
    ZeroPolicy,
    record_states,
    widen_about_step_mean,
)
from v2xplatoon.fhddpg.store import named_layers
from v2xplatoon.sim import params as params_mod
from v2xplatoon.sim.channel import ChannelConfig
from v2xplatoon.sim.leader import make_leader
from v2xplatoon.sim.rollout import Controller, rollout
from v2xplatoon.sim.task import StartBox, VehicleTask

TINY = {
    "episodes_per_step": 40,
    "actor_hidden": [16, 16],
    "critic_hidden": [16, 16],
    "lr_actor": 1e-3,
    "lr_critic": 1e-3,
    "batch_size": 16,
}


LEVERS = {
    "target_norm": "std",
    "target_norm_samples": 256,
    "start_states": "rollout",
    "rollout_episodes": 32,
    "rollout_pass_episodes": 20,
}
"""Both training levers of docs/fhddpg.md §14 at smoke size."""


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def _params(horizon: int = 4) -> params_mod.PlatoonParams:
    return params_mod.two_vehicle(horizon=horizon)


def _task(ssdp: str, horizon: int = 4) -> VehicleTask:
    return VehicleTask(_params(horizon), 1, ssdp)


def _max_diff(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> float:
    return max(float((a[n] - b[n]).abs().max()) for n in a)


# --- config ------------------------------------------------------------------------------


@pytest.mark.parametrize("cfg", [preset("paper"), FHDDPGConfig()], ids=["preset", "defaults"])
def test_paper_preset_and_defaults_are_table2(cfg: FHDDPGConfig) -> None:
    assert cfg.actor_hidden == (400, 300, 100) and cfg.critic_hidden == (400, 300, 100)
    assert cfg.lr_actor == 1e-5 and cfg.lr_critic == 1e-4
    assert cfg.batch_size == 128 and cfg.buffer_size == 20000
    assert cfg.ou_theta == 0.15 and cfg.ou_sigma == 0.5
    assert cfg.episodes_per_step == 5000
    assert cfg.sampling == "replay" and cfg.exploration == "ou"
    assert cfg.weight_transfer is False and cfg.normalize_inputs is False
    assert cfg.lr_schedule == "constant" and cfg.dtype == "float32"


def test_networks_are_relu_mlps_with_the_action_at_the_second_layer() -> None:
    """Table 2: relu hidden layers, tanh actor output scaled by u_max, linear critic output."""
    hidden = preset("paper").actor_hidden
    actor, critic = EnsembleActor([5], hidden, [2.6]), EnsembleCritic([5], hidden)
    draw_initial(actor, critic, [torch.Generator().manual_seed(0)])
    obs, action = torch.randn(1, 7, 5), torch.rand(1, 7, 1) * 5.2 - 2.6

    def mlp(layers: list[tuple[torch.Tensor, torch.Tensor]], h: torch.Tensor) -> torch.Tensor:
        for i, (w, b) in enumerate(layers):
            h = h @ w + b
            h = torch.relu(h) if i < len(layers) - 1 else h
        return h

    a_layers = actor.member_layers(0)
    assert [w.shape[1] for w, _ in a_layers] == [400, 300, 100, 1]
    want_mu = torch.tanh(mlp(a_layers, obs[0])) * 2.6
    assert torch.allclose(actor(obs)[0], want_mu, atol=1e-6)
    (w0, b0), *rest = critic.member_layers(0)
    assert rest[0][0].shape == (401, 300)  # the action joins the second hidden layer
    h = torch.cat([torch.relu(obs[0] @ w0 + b0), action[0]], dim=-1)
    assert torch.allclose(critic(obs, action)[0], mlp(rest, h), atol=1e-6)


@pytest.mark.parametrize(
    "key, value",
    [
        ("episodes_per_step", 0),
        ("episodes_per_step", 2.5),
        ("actor_hidden", []),
        ("critic_hidden", [64, 0]),
        ("lr_actor", 0.0),
        ("lr_critic", float("nan")),
        ("batch_size", -1),
        ("buffer_size", 0),
        ("ou_theta", 1.5),
        ("ou_sigma", -0.1),
        ("sampling", "online"),
        ("exploration", "gauss"),
        ("lr_schedule", "linear"),
        ("device", "tpu"),
        ("dtype", "float16"),
        ("weight_transfer", "yes"),
        ("eval_every", 0),
    ],
)
def test_config_errors_name_the_field(key: str, value: object) -> None:
    with pytest.raises(ValueError, match=f"FHDDPGConfig.{key}"):
        FHDDPGConfig.from_dict({key: value})


def test_config_rejects_unknown_keys_and_bad_box() -> None:
    with pytest.raises(ValueError, match="unknown key.*lr_acter"):
        FHDDPGConfig.from_dict({"lr_acter": 1e-3})
    with pytest.raises(ValueError, match="box.*unknown key.*e_p"):
        FHDDPGConfig.from_dict({"box": {"e_p": [-1, 1]}})
    with pytest.raises(ValueError, match="box.spacing_error"):
        FHDDPGConfig.from_dict({"box": {"spacing_error": [1, -1]}})


def test_config_dict_round_trip_is_json() -> None:
    cfg = FHDDPGConfig.from_dict(
        {**TINY, "box": {"spacing_error": [-2, 3], "acc": None}, "sampling": "fresh"}
    )
    data = json.loads(json.dumps(cfg.to_dict()))
    assert FHDDPGConfig.from_dict(data) == cfg
    assert cfg.box == StartBox(spacing_error=(-2.0, 3.0))
    assert cfg.replace(batch_size=8).batch_size == 8


# --- networks ----------------------------------------------------------------------------


def test_padded_inputs_get_zero_gradient_and_init_uses_true_fan_in() -> None:
    dims = [3, 5]
    actor, critic = EnsembleActor(dims, (8, 8), [2.6, 2.6]), EnsembleCritic(dims, (8, 8))
    gen = torch.Generator().manual_seed(0)
    for r in range(2):
        actor.load_member(r, draw_mlp(gen, actor.true_fan_ins(r), actor.widths()))
        critic.load_member(r, draw_mlp(gen, critic.true_fan_ins(r), critic.widths()))
    w0 = actor.layers[0].weight.detach()
    assert float(w0[0, :3].abs().max()) <= 1 / np.sqrt(3) and float(w0[0, 3:].abs().max()) == 0
    assert float(w0[0, :3].abs().max()) > 1 / np.sqrt(5)  # not the padded width's bound
    assert float(actor.layers[-1].weight.detach().abs().max()) <= FINAL_INIT
    assert critic.layers[1].weight.shape == (2, 9, 8)  # the action joins the 2nd layer
    obs = torch.randn(2, 32, 5)
    obs[0, :, 3:] = 0.0
    q = critic(obs, actor(obs))
    q.sum().backward()
    for net in (actor, critic):
        grad = net.layers[0].weight.grad
        assert grad is not None and float(grad[0, 3:].abs().max()) == 0.0
        assert float(grad[1].abs().max()) > 0.0


def test_member_layers_round_trip() -> None:
    actor = EnsembleActor([3, 5], (8,), [2.6, 2.6])
    layers = draw_mlp(torch.Generator().manual_seed(1), actor.true_fan_ins(0), actor.widths())
    actor.load_member(0, layers)
    for (w, b), (w2, b2) in zip(layers, actor.member_layers(0), strict=True):
        assert torch.equal(w, w2) and torch.equal(b, b2)


# --- trainer -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "extra",
    [
        {},
        {
            "sampling": "fresh",
            "exploration": "uniform",
            "weight_transfer": True,
            "normalize_inputs": True,
            "lr_schedule": "cosine",
            "batch_size": 8,
        },
        {"weight_transfer": True, **LEVERS},
        {"weight_transfer": True, "critic_form": "quadratic", **LEVERS},
    ],
    ids=["spec", "options", "levers", "quadratic"],
)
def test_ensemble_member_equals_run_alone(extra: dict[str, object]) -> None:
    cfg = FHDDPGConfig.from_dict({**TINY, **extra})
    p1, p3 = _task("P1"), _task("P3")
    ensemble = FHDDPGTrainer([(p3, 7), (p1, 3), (p3, 4)], cfg)  # dims 5, 3, 5: P1 padded
    ensemble.train()
    for member, (task, seed) in ((1, (p1, 3)), (0, (p3, 7))):
        alone = FHDDPGTrainer([(task, seed)], cfg)
        alone.train()
        mine, ref = ensemble.policy(member), alone.policy(0)
        for (w, b), (w2, b2) in zip(mine.actor + mine.critic, ref.actor + ref.critic, strict=True):
            assert w.shape == w2.shape
            assert float((w - w2).abs().max()) < 1e-5 and float((b - b2).abs().max()) < 1e-5
        if mine.value_affine is not None:
            assert ref.value_affine is not None
            assert torch.allclose(mine.value_affine, ref.value_affine, rtol=1e-5, atol=1e-7)
    padded = ensemble.get_step_state(0)["actor.0.weight"][1]  # P1 member, rows 3..4 padded
    assert float(padded[3:].abs().max()) == 0.0
    # a member's own checkpoint is unpadded and loads into a trainer of another shape
    solo = FHDDPGTrainer([(p1, 3)], cfg)
    for k in range(3):
        state = ensemble.get_step_state(k, member=1)
        assert state["critic.0.weight"].shape == (3, 16)
        solo.set_step_state(k, state, member=0)
    assert solo.pending_steps == []
    obs = np.random.default_rng(0).normal(size=(5, 3))
    assert np.array_equal(solo.policy(0).act(obs, 1), ensemble.policy(1).act(obs, 1))


def test_same_seed_same_weights_and_resume_equals_uninterrupted() -> None:
    cfg = FHDDPGConfig.from_dict({**TINY, "weight_transfer": True})
    members = [Member(_task("P2", horizon=5), 11), Member(_task("P1", horizon=5), 12)]
    full = FHDDPGTrainer(members, cfg)
    full.train()
    twice = FHDDPGTrainer(members, cfg)
    twice.train()
    for k in range(4):
        assert _max_diff(full.get_step_state(k), twice.get_step_state(k)) == 0.0
    first = FHDDPGTrainer(members, cfg)  # "interrupted" after steps 3 and 2
    first.train_step(3)
    first.train_step(2)
    saved = {k: first.get_step_state(k) for k in first.trained_steps}
    resumed = FHDDPGTrainer(members, cfg)
    for k, state in saved.items():
        resumed.set_step_state(k, state)
    assert resumed.pending_steps == [1, 0]
    resumed.train()
    for k in range(4):
        assert _max_diff(full.get_step_state(k), resumed.get_step_state(k)) == 0.0
    other_seed = FHDDPGTrainer([Member(members[0].task, 99), members[1]], cfg)
    other_seed.train_step(3)
    assert _max_diff(full.get_step_state(3), other_seed.get_step_state(3)) > 0.0


def test_levers_off_by_default_and_validated() -> None:
    cfg = FHDDPGConfig()
    assert (cfg.target_norm, cfg.start_states) == ("none", "box")
    trainer = FHDDPGTrainer([(_task("P3"), 0)], FHDDPGConfig.from_dict(TINY))
    trainer.train_step(2)
    assert "critic.value_affine" not in trainer.get_step_state(2)
    assert trainer.passes == 1 and trainer.start_boxes is None
    with pytest.raises(ValueError, match="start_states='rollout'"):
        trainer.begin_second_pass()
    assert cfg.critic_form == "mlp"
    bad = (
        ("target_norm", "rms"),
        ("rollout_widen", -1.0),
        ("rollout_episodes", 1),
        ("critic_form", "cubic"),
    )
    for key, value in bad:
        with pytest.raises(ValueError, match=f"FHDDPGConfig.{key}"):
            FHDDPGConfig.from_dict({key: value})


def test_quadratic_critic_is_concave_in_the_action_and_round_trips(tmp_path) -> None:
    """Q = v + g a - softplus(c) a^2 / 2 from a state-only MLP; policy files keep the form."""
    critic = EnsembleCritic([3, 5], [8, 8], quadratic=True)
    draw_initial(
        EnsembleActor([3, 5], [8, 8], [2.6, 2.6]),
        critic,
        [torch.Generator().manual_seed(i) for i in (0, 1)],
    )
    (w1, _), (w_out, _) = critic.stacked()[1], critic.stacked()[-1]
    assert w1.shape == (2, 8, 8) and w_out.shape == (2, 8, 3)  # no action input at layer 1
    obs = torch.randn(2, 6, 5)
    a = torch.linspace(-2.0, 2.0, 6).view(1, 6, 1).expand(2, 6, 1)
    q = critic(obs, a)
    x = obs
    for i, (w, b) in enumerate(critic.stacked()):
        x = torch.baddbmm(b, x, w)
        x = torch.relu(x) if i < 2 else x
    v, g, c = x.unbind(-1)
    want = v + g * a[..., 0] - 0.5 * torch.nn.functional.softplus(c) * a[..., 0] ** 2
    assert torch.allclose(q[..., 0], want, atol=1e-6)
    second = q[:, 2:, 0] - 2 * q[:, 1:-1, 0] + q[:, :-2, 0]  # equal steps in a: concave
    assert bool((second < 0).all())
    cfg = FHDDPGConfig.from_dict({**TINY, "critic_form": "quadratic"})
    trainer = FHDDPGTrainer([(_task("P3"), 0)], cfg)
    trainer.train()
    policy = trainer.policy(0)
    policy.save(tmp_path / "p.pt")
    back = FHDDPGPolicy.load(tmp_path / "p.pt")
    o = np.random.default_rng(1).normal(size=(4, policy.obs_dim))
    u = np.array([-1.0, 0.0, 0.5, 2.0])
    assert np.array_equal(back.critic_value(1, o, u), policy.critic_value(1, o, u))


@pytest.mark.parametrize("activation", ["elu", "tanh"])
def test_smooth_critic_activation_is_used_everywhere_and_round_trips(tmp_path, activation) -> None:
    """A critic of another activation computes that MLP; training, targets and policy
    files (header ``critic_activation``) keep it; the actors stay relu."""
    act = {"elu": torch.nn.functional.elu, "tanh": torch.tanh}[activation]
    critic = EnsembleCritic([3, 5], [8, 8], activation=activation)
    draw_initial(
        EnsembleActor([3, 5], [8, 8], [2.6, 2.6]),
        critic,
        [torch.Generator().manual_seed(i) for i in (0, 1)],
    )
    obs, a = torch.randn(2, 6, 5), torch.randn(2, 6, 1)
    layers = critic.stacked()
    x = act(torch.baddbmm(layers[0][1], obs, layers[0][0]))
    x = act(torch.baddbmm(layers[1][1], torch.cat([x, a], -1), layers[1][0]))
    want = torch.baddbmm(layers[2][1], x, layers[2][0])
    relu = EnsembleCritic([3, 5], [8, 8])
    relu.load_state_dict(critic.state_dict())
    assert torch.allclose(critic(obs, a), want, atol=1e-6)
    assert not torch.allclose(relu(obs, a), want, atol=1e-4)
    with pytest.raises(ValueError, match="activation"):
        EnsembleCritic([3], [8], activation="sigmoid")

    cfg = FHDDPGConfig.from_dict({**TINY, "critic_activation": activation})
    trainer = FHDDPGTrainer([(_task("P3"), 0)], cfg)
    assert trainer._engine.critic.activation == activation
    assert trainer._engine.target_critic.activation == activation
    trainer.train()
    policy = trainer.policy(0)
    assert policy.critic_activation == activation
    policy.save(tmp_path / "p.pt")
    back = FHDDPGPolicy.load(tmp_path / "p.pt")
    assert back.header["critic_activation"] == activation
    o = np.random.default_rng(1).normal(size=(4, policy.obs_dim))
    u = np.array([-1.0, 0.0, 0.5, 2.0])
    assert np.array_equal(back.critic_value(1, o, u), policy.critic_value(1, o, u))
    relu_policy = FHDDPGTrainer([(_task("P3"), 0)], FHDDPGConfig.from_dict(TINY)).policy(
        0, copy=False
    )
    assert "critic_activation" not in relu_policy.header  # relu files are as before
    with pytest.raises(ValueError, match="critic_activation"):
        FHDDPGConfig.from_dict({**TINY, "critic_activation": "sigmoid"})


def test_last_step_episodes_trains_step_k_minus_2_longer_in_every_pass() -> None:
    cfg = FHDDPGConfig.from_dict({**TINY, **LEVERS, "last_step_episodes": 7})
    trainer = FHDDPGTrainer([(_task("P3"), 0)], cfg)
    episodes: dict[tuple[int, bool], int] = {}
    trainer.train(on_step=lambda m: episodes.update({(m.k, trainer.second_pass): m.episodes}))
    assert episodes == {
        (2, False): 7,
        (1, False): 40,
        (0, False): 40,
        (2, True): 7,
        (1, True): 20,
        (0, True): 20,
    }
    with pytest.raises(ValueError, match="last_step_episodes"):
        FHDDPGConfig.from_dict({**TINY, "last_step_episodes": -1})


def test_target_norm_scale_is_the_targets_std_and_values_are_true(tmp_path) -> None:
    """scale_k = std(y), shift_k = mean(y) of step k's targets; Q_k's value is in true units."""
    task = _task("P3")
    cfg = FHDDPGConfig.from_dict(
        {
            **TINY,
            "episodes_per_step": 150,
            "batch_size": 32,
            "sampling": "fresh",
            "exploration": "uniform",
            "weight_transfer": True,
            "target_norm": "std",
        }
    )
    trainer = FHDDPGTrainer([(task, 2)], cfg)
    trainer.train()
    policy = trainer.policy(0)
    assert policy.value_affine is not None
    rng, n, p = np.random.default_rng(123), 20000, task.params
    for k in range(p.horizon - 1):
        start = task.sample_start(rng, n, cfg.box)  # a fresh batch, drawn here
        action = rng.uniform(p.u_min, p.u_max, size=n)
        u, obs = task.observe(start, task.sample_leader(rng, n), k)
        nxt, reward, _ = task.advance(start, u, action, k)
        _, obs_next = task.observe(nxt, task.sample_leader(rng, n), k + 1)
        y = reward + policy.critic_value(k + 1, obs_next, policy.act(obs_next, k + 1))
        scale, shift = trainer.get_step_state(k, member=0)["critic.value_affine"].tolist()
        assert abs(scale - y.std()) < 0.05 * y.std(), (k, scale, y.std())
        assert abs(shift - y.mean()) < 0.05 * y.std(), (k, shift, y.mean())
        q = policy.critic_value(k, obs, action)
        assert abs(q.mean() - y.mean()) < 0.25 * y.std(), (k, q.mean(), y.mean())
    policy.save(tmp_path / "p.pt")
    loaded = FHDDPGPolicy.load(tmp_path / "p.pt")
    obs = np.random.default_rng(0).normal(size=(4, policy.obs_dim))
    a = np.zeros(4)
    assert np.array_equal(loaded.critic_value(0, obs, a), policy.critic_value(0, obs, a))


def test_target_clamp_shows_step_k_plus_1_only_the_range_of_its_start_states() -> None:
    task = _task("P3")  # columns e_p, e_v, acc (own), acc, u (predecessor)
    box = StartBox(spacing_error=(-0.5, 0.5), speed_error=(-0.2, 0.2), other_acc=(-1.0, 1.0))
    seen: list[torch.Tensor] = []

    def target_value(s2: torch.Tensor) -> torch.Tensor:
        seen.append(s2)
        return torch.zeros(*s2.shape[:2], 1)

    for clamp in (False, True):
        cfg = FHDDPGConfig.from_dict({**TINY, "box": box, "target_clamp": clamp})
        sampler = Sampler(Ensemble.of([(task, 0)]), cfg, torch.device("cpu"))
        chunk = sampler.draw([np.random.default_rng(1)], 4, 0)
        actions = np.full((4, 1, sampler.per_episode), 2.6)  # full throttle: s' leaves the box
        sampler.targets(chunk, slice(0, 4), actions, 0, target_value)
    raw, clamped = (s.reshape(-1, 5) for s in seen)
    p = task.params
    lo = torch.tensor([-0.5, -0.2, p.acc_min, -1.0, p.u_min])
    hi = torch.tensor([0.5, 0.2, p.acc_max, 1.0, p.u_max])
    assert (raw[:, 1] > 0.2 + 1e-6).any() or (raw[:, 1] < -0.2 - 1e-6).any()
    assert torch.all(clamped >= lo - 1e-6) and torch.all(clamped <= hi + 1e-6)
    inside = ((raw >= lo) & (raw <= hi)).all(dim=1)
    assert torch.equal(raw[inside], clamped[inside])  # states in the range are untouched


@pytest.mark.parametrize("init", ["transfer", "pass1"])
def test_pass_two_starts_each_step_where_rollout_init_says(init: str) -> None:
    task = _task("P3")
    cfg = FHDDPGConfig.from_dict({**TINY, **LEVERS, "weight_transfer": True, "rollout_init": init})
    trainer = FHDDPGTrainer([(task, 3)], cfg)
    for k in trainer.pending_steps:
        trainer.train_step(k)
    pass1 = {k: trainer.get_step_state(k) for k in trainer.trained_steps}
    trainer.begin_second_pass()
    store, engine = trainer._store, trainer._engine
    for k in trainer.pending_steps:  # K-2 first: no step k+1 of pass 2 exists yet
        store.load_start(k)
        online = dict(named_layers(engine.actor, engine.critic))
        if init == "pass1":
            expected = pass1[k]
        elif k + 1 in trainer.trained_steps:
            expected = trainer.get_step_state(k + 1)
        else:
            expected = {n: store._initial[n] for n in online}
        assert all(torch.equal(online[n].detach(), expected[n]) for n in online), (init, k)
        trainer.train_step(k)
    assert trainer.trained_steps == [0, 1, 2]


def test_rollout_mix_draws_that_fraction_of_start_states_from_pass_ones_box() -> None:
    task = _task("P3")
    box = StartBox(spacing_error=(-2.0, 2.0), speed_error=(-1.5, 1.5))
    centre = np.zeros((3, 2))
    half = np.full((3, 2), 0.1)
    n = 4000

    def draw(mix: float) -> np.ndarray:
        rb = RolloutBox(centre, half, mix)
        return rb.sample(task, np.random.default_rng(7), n, box).vehicles.spacing_error[:, 1]

    narrow = draw(0.0)
    assert np.abs(narrow).max() <= 0.1
    wide = np.abs(draw(1.0))
    assert wide.max() > 1.9 and wide.max() <= 2.0
    mixed = np.abs(draw(0.25))
    outside = float((mixed > 0.1).mean())  # box rows fall outside the narrow box w.p. 0.95
    assert abs(outside - 0.25 * 0.95) < 0.03, outside
    p = task.params
    narrow_r = RolloutBox(centre, half, 0.0).ranges(task, box, 0)
    assert np.allclose(narrow_r[0, 1], [-0.1, 0.1])  # e_p of the controlled vehicle
    assert np.allclose(narrow_r[2, 1], [p.acc_min, p.acc_max])  # own acc: the full range
    assert np.allclose(RolloutBox(centre, half, 0.25).ranges(task, box, 0)[0, 1], [-2.0, 2.0])
    with pytest.raises(ValueError, match="rollout_mix"):
        FHDDPGConfig.from_dict({**TINY, "rollout_mix": 1.5})


def test_rollout_others_joint_copies_the_other_vehicles_from_one_roll_out_per_row() -> None:
    params = params_mod.paper_platoon(horizon=4)
    others = {j: c for j, c in default_controllers(params).items() if j != 2}
    task = VehicleTask(params, 2, "TPF", controllers=others)
    box = StartBox(spacing_error=(-2.0, 2.0), speed_error=(-1.5, 1.5))
    n, m, k = 500, 6, 2
    recorded = np.random.default_rng(0).uniform(-1.0, 1.0, size=(3, 4, m, params.n_vehicles))
    rb = RolloutBox.of(recorded, 1.0, others="joint")
    assert RolloutBox.of(recorded, 1.0).others is None  # the default draws every column
    v = rb.sample(task, np.random.default_rng(1), n, box, k).vehicles
    got = np.stack([v.spacing_error, v.speed_error, v.acc])  # (3, n, N)
    rest = np.arange(params.n_vehicles) != task.vehicle
    rest[0] = False  # the leader's errors are zero by definition (its acc is copied too)
    for row in range(n):  # every row's others equal one recorded roll-out at step k, jointly
        same = np.isclose(recorded[:, k][..., rest], got[:, row, None][..., rest])
        match = np.flatnonzero(np.all(same, axis=(0, 2)))
        assert match.size == 1, row
        assert got[2, row, 0] == recorded[2, k, match[0], 0]
    assert len({tuple(np.round(got[0, r, rest], 9)) for r in range(n)}) == m  # all roll-outs used
    centre, half = rb.at(k)  # the controlled vehicle's e_p, e_v: still the box
    own = got[:2, :, task.vehicle]
    assert np.all(np.abs(own - centre[:2, task.vehicle, None]) <= half[:2, task.vehicle, None])
    assert len(np.unique(own[0])) == n
    ranges = rb.ranges(task, box, k)
    assert np.allclose(ranges[..., 0][:, rest], recorded[:, k].min(axis=1)[:, rest])
    assert np.allclose(ranges[..., 1][:, rest], recorded[:, k].max(axis=1)[:, rest])
    with pytest.raises(ValueError, match="rollout_others"):
        FHDDPGConfig.from_dict({**TINY, "rollout_others": "pairs"})


def test_rollout_others_widen_scales_each_roll_out_about_its_steps_mean() -> None:
    rng = np.random.default_rng(2)
    base = rng.normal(size=(1, 5, 64, 1))
    recorded = np.concatenate([base, 2.0 * base + 1.0, 0.5 * base], axis=3)  # (1, K, M, 3)
    wide = widen_about_step_mean(recorded, 2.0)
    assert widen_about_step_mean(recorded, 1.0) is recorded
    np.testing.assert_allclose(wide.mean(axis=2), recorded.mean(axis=2))
    np.testing.assert_allclose(wide.std(axis=2), 2.0 * recorded.std(axis=2))
    # the columns keep their exact linear relation: column 1 = 2 column 0 + 1
    np.testing.assert_allclose(wide[..., 1], 2.0 * wide[..., 0] + 1.0)
    rb = RolloutBox.of(np.repeat(recorded, 3, axis=0), 1.0, others="joint", others_widen=2.0)
    assert rb.others is not None
    np.testing.assert_allclose(rb.others[0], wide[0])
    rb1 = RolloutBox.of(np.repeat(recorded, 3, axis=0), 1.0)
    np.testing.assert_allclose(rb.centre, rb1.centre)  # the controlled vehicle's box: unchanged
    with pytest.raises(ValueError, match="rollout_others_widen"):
        FHDDPGConfig.from_dict({**TINY, "rollout_others_widen": 0.0})


def test_rollout_others_joint_records_roll_outs_at_u_zero_for_pass_one() -> None:
    params = params_mod.paper_platoon(horizon=4)
    others = {j: c for j, c in default_controllers(params).items() if j != 2}
    task, seed = VehicleTask(params, 2, "PF2", controllers=others), 3
    cfg = FHDDPGConfig.from_dict({**TINY, **LEVERS, "rollout_others": "joint"})
    trainer = FHDDPGTrainer([(task, seed)], cfg)
    boxes = trainer.start_boxes
    assert boxes is not None and boxes[0].others is not None  # before pass 1 trains
    zero = record_states(task, ZeroPolicy(task.ssdp), prepass_rng(seed), cfg.rollout_episodes)
    assert np.array_equal(boxes[0].others, zero)
    ahead = record_states(task, lqr_controller(params, 2, "PF2"), prepass_rng(seed), 32)
    assert np.array_equal(ahead[:, :, :, :2], zero[:, :, :, :2])  # ahead: any own policy
    assert not np.allclose(ahead[:, 1:, :, 3], zero[:, 1:, :, 3])  # behind: sees vehicle 2
    centre, half = boxes[0].at(0)  # the controlled vehicle still sweeps section 4's box
    assert np.allclose(
        centre[:2, 2] - half[:2, 2], [cfg.box.spacing_error[0], cfg.box.speed_error[0]]
    )
    for k in trainer.pending_steps:
        trainer.train_step(k)
    trainer.begin_second_pass()
    pass2 = trainer.start_boxes
    assert pass2 is not None and pass2[0].others is not None
    assert not np.array_equal(pass2[0].others, zero)  # now the pass-1 policy's roll-outs
    for k in trainer.pending_steps:
        trainer.train_step(k)
    assert trainer.trained_steps == [0, 1, 2]
    default = FHDDPGTrainer([(task, seed)], FHDDPGConfig.from_dict({**TINY, **LEVERS}))
    assert default.start_boxes is None


def test_rollout_prepass_uniform_moves_only_the_followers_behind() -> None:
    """With uniform inputs before pass 1 the vehicles ahead are recorded as with u = 0 and
    the followers behind vary from roll-out to roll-out (u = 0: alike in every one); an
    SSDP that does not observe them trains exactly as before, P6 does not."""
    params = params_mod.paper_platoon(horizon=4)
    others = {j: c for j, c in default_controllers(params).items() if j != 2}
    seed = 3
    zero_cfg = FHDDPGConfig.from_dict({**TINY, **LEVERS, "rollout_others": "joint"})
    cfg = zero_cfg.replace(rollout_prepass="uniform")
    task = VehicleTask(params, 2, "PF2", controllers=others)
    zero_box, box = (
        FHDDPGTrainer([(task, seed)], c).start_boxes[0].others  # type: ignore[index]
        for c in (zero_cfg, cfg)
    )
    assert np.array_equal(box[:, :, :, :2], zero_box[:, :, :, :2])  # leader, vehicle 1
    assert np.allclose(zero_box[:, 2:, :, 3:].std(axis=2), 0.0)  # u = 0: behind move alike
    assert (box[:, 3, :, 3].std(axis=1) > 1e-3).all()  # uniform inputs: they vary
    with pytest.raises(ValueError, match="rollout_prepass"):
        zero_cfg.replace(rollout_prepass="ou")

    def trained(ssdp: str, c: FHDDPGConfig, channel: object = None) -> dict[str, torch.Tensor]:
        member = VehicleTask(params, 2, ssdp, controllers=others, channel=channel)
        trainer = FHDDPGTrainer([(member, seed)], c)
        trainer.train()
        return trainer.get_step_state(0)

    lossy = ChannelConfig(loss=0.3)
    for ssdp, channel in (("PF2", None), ("PF2", lossy), ("P6", None)):
        a, b = trained(ssdp, zero_cfg, channel), trained(ssdp, cfg, channel)
        same = all(torch.equal(a[n], b[n]) for n in a)
        assert same == (ssdp != "P6"), (ssdp, channel)


def test_pass_two_starts_from_the_box_of_the_members_own_roll_outs(monkeypatch) -> None:
    task, seed = _task("P3"), 4
    cfg = FHDDPGConfig.from_dict({**TINY, **LEVERS, "rollout_widen": 1.5})

    def no_reference(*args: object, **kwargs: object) -> None:
        raise AssertionError("a reference controller was used in training")

    monkeypatch.setattr(lqr_mod, "lqr_controller", no_reference)
    trainer = FHDDPGTrainer([(task, seed)], cfg)
    for k in trainer.pending_steps:
        trainer.train_step(k)
    pass1 = trainer.policy(0, critics=False)
    calls: list[tuple[int, int]] = []
    act = FHDDPGPolicy.act

    def spy(self: FHDDPGPolicy, obs: np.ndarray, k: int) -> np.ndarray:
        calls.append((self.vehicle, k))
        return act(self, obs, k)

    monkeypatch.setattr(FHDDPGPolicy, "act", spy)
    trainer.begin_second_pass()
    monkeypatch.setattr(FHDDPGPolicy, "act", act)
    horizon = task.params.horizon
    assert calls == [(1, k) for k in range(horizon)]  # the member's policy drove every step
    assert trainer.pending_steps == [2, 1, 0] and trainer.steps_done == 3
    recorded = record_states(task, pass1, rollout_rng(seed), cfg.rollout_episodes)
    assert recorded.shape == (3, horizon, cfg.rollout_episodes, 2)
    boxes = trainer.start_boxes
    assert boxes is not None
    box = boxes[0]
    assert np.allclose(box.centre, recorded.mean(axis=(1, 2)))
    assert np.allclose(box.half_width, 1.5 * np.sqrt(3.0) * recorded.std(axis=(1, 2)))
    assert box.half_width[0, 1] > 0.0
    sampler = Sampler(Ensemble.of([(task, seed)]), cfg, torch.device("cpu"))
    sampler.start_boxes = boxes
    state = sampler.draw([np.random.default_rng(0)], 64, 1).states[0].vehicles
    for row, got in enumerate((state.spacing_error, state.speed_error)):
        lo, hi = (
            box.centre[row, 1] - box.half_width[row, 1],
            box.centre[row, 1] + box.half_width[row, 1],
        )
        assert lo <= got[:, 1].min() and got[:, 1].max() <= hi
        assert got[:, 1].max() - got[:, 1].min() > 0.5 * (hi - lo)  # spans the box
    acc = state.acc[:, 1]  # the controlled vehicle's acc still sweeps the training range
    assert acc.min() < 0.8 * task.params.acc_min and acc.max() > 0.8 * task.params.acc_max
    trainer.train()  # pass 2, from the recorded box
    assert trainer.trained_steps == [0, 1, 2] and trainer.steps_done == 6
    pass2 = trainer.policy(0, critics=False)
    assert all(
        float((w - w1).abs().max()) > 0.0
        for (w, _), (w1, _) in zip(pass2.actor, pass1.actor, strict=True)
    )


def test_tiny_budget_beats_zero_policy() -> None:
    p = _params(horizon=10)
    cfg = FHDDPGConfig.from_dict(
        {
            **TINY,
            "episodes_per_step": 300,
            "actor_hidden": [32, 32],
            "critic_hidden": [32, 32],
            "batch_size": 64,
        }
    )
    trainer = FHDDPGTrainer([(VehicleTask(p, 1, "P3"), 1)], cfg)
    trainer.train()
    lead = make_leader(p).sample(np.random.default_rng(0), 200, p.horizon)
    policy = trainer.policy(0)
    assert isinstance(policy, Controller)
    got = rollout(p, {1: policy}, lead).returns(1).mean()
    zero = rollout(p, {1: make_controller("zero", p, 1, policy.ssdp)}, lead).returns(1).mean()
    best = rollout(p, {1: lqr_controller(p, 1, "P3")}, lead).returns(1).mean()
    assert got - zero > 0.6 * (best - zero), (got, zero, best)


def test_myopic_last_step_and_hooks() -> None:
    cfg = FHDDPGConfig.from_dict({**TINY, "episodes_per_step": 30, "eval_every": 10})
    trainer = FHDDPGTrainer([(_task("P3", horizon=3), 0), (_task("P1", horizon=3), 1)], cfg)
    calls: list[tuple[int, int]] = []
    evals: list[tuple[int, int, float]] = []

    def hook(episode: int, policies: list[FHDDPGPolicy]) -> None:
        obs = np.zeros((4, policies[0].obs_dim))
        evals.append((episode, len(policies), float(policies[0].act(obs, 0)[0])))

    metrics = trainer.train(progress=lambda k, e: calls.append((k, e)), eval_hook=hook)
    assert [m.k for m in metrics] == [1, 0] and len(metrics[0].rows()) == 2
    assert all(np.isfinite(m.critic_loss).all() for m in metrics)
    assert calls[:2] == [(1, 1), (1, 2)] and calls[-1] == (0, 30) and len(calls) == 60
    assert [e[:2] for e in evals] == [(10, 2), (20, 2), (30, 2)]
    assert len({e[2] for e in evals}) == 3  # the hook sees the step-0 actor as it trains
    policy = trainer.policy(0)
    obs = np.random.default_rng(0).normal(size=(6, 5))
    assert np.array_equal(policy.act(obs, 2), np.zeros(6))
    assert evals[-1][2] == pytest.approx(float(policy.act(np.zeros((4, 5)), 0)[0]))  # same shape
    a = np.linspace(-3, 3, 6)
    want = -(obs[:, 0] ** 2 + 0.1 * obs[:, 1] ** 2 + 0.1 * np.clip(a, -2.6, 2.6) ** 2) * 5e-3
    assert np.allclose(policy.critic_value(2, obs, a), want)
    assert policy.critic_value(0, obs, a).shape == (6,)
    with pytest.raises(ValueError, match="k: decision step"):
        policy.act(obs, 3)


def test_trainer_rejects_out_of_order_and_bad_state() -> None:
    cfg = FHDDPGConfig.from_dict(TINY)
    trainer = FHDDPGTrainer([(_task("P3"), 0)], cfg)
    with pytest.raises(ValueError, match="backward induction"):
        trainer.train_step(0)
    with pytest.raises(ValueError, match="not trained"):
        trainer.get_step_state(2)
    with pytest.raises(ValueError, match="not trained yet"):
        trainer.policy(0)
    trainer.train_step(2)
    state = trainer.get_step_state(2)
    state["actor.0.weight"] = state["actor.0.weight"][:, :2]
    with pytest.raises(ValueError, match="actor.0.weight has shape"):
        trainer.set_step_state(2, state)
    with pytest.raises(ValueError, match="horizon"):
        FHDDPGTrainer([(_task("P3"), 0), (_task("P3", horizon=5), 1)], cfg)
    with pytest.raises(ValueError, match="seed"):
        FHDDPGTrainer([(_task("P3"), -1)], cfg)


@pytest.mark.filterwarnings("ignore:dtype bfloat16")
def test_bfloat16_mode_trains() -> None:
    cfg = FHDDPGConfig.from_dict({**TINY, "dtype": "bfloat16", "sampling": "fresh"})
    trainer = FHDDPGTrainer([(_task("P3", horizon=3), 0)], cfg)
    metrics = trainer.train()
    assert all(np.isfinite(m.critic_loss).all() for m in metrics)
    assert np.isfinite(trainer.policy(0).act(np.zeros((2, 5)), 0)).all()


# --- transitions and exploration noise ---------------------------------------------------


def test_paired_actions_share_start_states_and_leader_inputs() -> None:
    """Rows t and t + T/2 of an episode share the start state and the leader's inputs (the
    draws are those of an unpaired run), so equal actions give equal targets."""
    task, n, half = _task("P3"), 3, TINY["batch_size"] // 2
    plain = {**TINY, "sampling": "fresh", "exploration": "uniform"}
    samplers = [
        Sampler(Ensemble.of([(task, 0)]), FHDDPGConfig.from_dict(c), torch.device("cpu"))
        for c in (plain, {**plain, "paired_actions": True})
    ]
    unpaired, paired = (s.draw([np.random.default_rng(5)], n, 1) for s in samplers)
    obs = paired.obs[:, 0]  # (n, T, D); P3 observes the leader's input u_0,k
    assert torch.equal(obs[:, half:], obs[:, :half])
    assert torch.equal(obs[:, :half], unpaired.obs[:, 0, :half])
    assert not torch.equal(obs, unpaired.obs[:, 0])
    nxt = paired.leader_next[:, 0]
    np.testing.assert_array_equal(nxt[:, half:], nxt[:, :half])
    np.testing.assert_array_equal(nxt[:, :half], unpaired.leader_next[:, 0, :half])
    np.testing.assert_array_equal(paired.noise, unpaired.noise)  # the actions are not paired
    assert not np.array_equal(paired.noise[..., half:], paired.noise[..., :half])

    def next_value(next_obs: torch.Tensor) -> torch.Tensor:  # reads u_0,k+1 (last column)
        return next_obs.sum(dim=-1, keepdim=True)

    same = np.concatenate([paired.noise[..., :half]] * 2, axis=-1)
    y = samplers[1].targets(paired, slice(0, n), same, 1, next_value)
    torch.testing.assert_close(y[..., half:], y[..., :half], rtol=0, atol=0)
    y = samplers[1].targets(paired, slice(0, n), paired.noise, 1, next_value)
    assert not torch.equal(y[..., half:], y[..., :half])


def test_paired_actions_need_fresh_even_batches() -> None:
    for bad, match in (
        ({"paired_actions": True}, "sampling"),  # TINY replays
        ({"paired_actions": True, "sampling": "fresh", "batch_size": 15}, "batch_size"),
        (
            {"paired_actions": True, "sampling": "fresh", "target_norm_samples": 255},
            "target_norm_samples",
        ),
        ({"pair_weight": -1.0}, "pair_weight"),
        ({"paired_actions": 1}, "paired_actions"),
        ({"actor_distinct_states": True, "sampling": "fresh"}, "actor_distinct_states"),
        (
            {"paired_actions": True, "sampling": "fresh", "actor_distinct_states": 1},
            "actor_distinct_states",
        ),
        ({"critic_distinct_states": True, "sampling": "fresh"}, "critic_distinct_states"),
    ):
        with pytest.raises(ValueError, match=match):
            FHDDPGConfig.from_dict({**TINY, **bad})


def test_paired_training_passes_its_weight_to_the_critic_loss() -> None:
    cfg = {**TINY, **LEVERS, "sampling": "fresh", "exploration": "uniform", "weight_transfer": True}
    runs = {}
    for name, extra in (
        ("plain", {}),
        ("paired", {"paired_actions": True, "pair_weight": 2.0}),
        ("unweighted", {"paired_actions": True, "pair_weight": 0.0}),
    ):
        trainer = FHDDPGTrainer([(_task("P3"), 0)], FHDDPGConfig.from_dict({**cfg, **extra}))
        assert trainer._engine.pair_weight == extra.get("pair_weight", 0.0)
        trainer.train()
        runs[name] = trainer.get_step_state(0)["actor.0.weight"]
    assert not torch.equal(runs["paired"], runs["plain"])
    assert not torch.equal(runs["paired"], runs["unweighted"])


@pytest.mark.parametrize("option", ["actor_distinct_states", "critic_distinct_states"])
def test_distinct_states_train_the_paired_run_up_to_rounding(option: str) -> None:
    """actor_/critic_distinct_states halve a step's state-only rows, not the run: a short
    paired run ends where the run on all rows ends, up to float rounding."""
    cfg = {**TINY, **LEVERS, "sampling": "fresh", "exploration": "uniform", "paired_actions": True}
    runs = []
    for distinct in (False, True):
        run = FHDDPGConfig.from_dict({**cfg, option: distinct})
        trainer = FHDDPGTrainer([(_task("P3"), 0)], run)
        if option == "actor_distinct_states":
            assert trainer._engine.actor_half is distinct
        else:
            paired = trainer._engine._critic_grads is grads.paired_critic_grads
            assert paired is distinct
        trainer.train()
        runs.append(trainer.get_step_state(0))
    for name in ("actor.0.weight", "critic.0.weight"):
        torch.testing.assert_close(runs[1][name], runs[0][name], rtol=1e-3, atol=1e-4)
    if option == "critic_distinct_states":  # another summation order, not the same floats
        assert not torch.equal(runs[1]["critic.0.weight"], runs[0]["critic.0.weight"])


@pytest.mark.parametrize("k", [1, 2], ids=["bootstrap", "myopic"])
def test_transitions_are_the_simulators_step(k: int) -> None:
    """Start states, transitions and targets are VehicleTask.observe/advance on the draws."""
    task, n = _task("P3"), 6  # K = 4: step 2's targets use the myopic step 3
    cfg = FHDDPGConfig.from_dict(TINY)
    sampler = Sampler(Ensemble.of([(task, 0)]), cfg, torch.device("cpu"))
    chunk = sampler.draw([np.random.default_rng(5)], n, k)
    actions = np.linspace(-2.0, 2.0, n).reshape(n, 1, 1)

    def next_value(next_obs: torch.Tensor) -> torch.Tensor:  # stands in for Q_k+1(s', mu_k+1)
        return next_obs[..., :1] - 2.0 * next_obs[..., 1:2]

    y = sampler.targets(chunk, slice(0, n), actions, k, next_value)[:, 0, 0].double().numpy()
    rng = np.random.default_rng(5)  # the same draws, in the documented order
    start = task.sample_start(rng, n, cfg.box)
    lead, lead_next = task.sample_leader(rng, n), task.sample_leader(rng, n)
    u, obs = task.observe(start, lead, k)
    nxt, reward, _ = task.advance(start, u, actions.reshape(-1), k)
    u_next, obs_next = task.observe(nxt, lead_next, k + 1)
    if k + 1 == task.params.horizon - 1:  # Q_K-1(s', a') = r(s', a'), mu_K-1 = 0
        want = reward + task.advance(nxt, u_next, np.zeros(n), k + 1)[1]
    else:
        want = reward + obs_next[:, 0] - 2.0 * obs_next[:, 1]
    assert np.allclose(chunk.obs[:, 0, 0].double().numpy(), obs, rtol=1e-6, atol=1e-6)
    assert np.allclose(y, want, rtol=1e-5, atol=1e-5)


def test_ou_noise_recursion_and_reset() -> None:
    eps = np.random.default_rng(0).standard_normal((6, 2, 3))
    ou = OUNoise(0.15, 0.5, (2, 3))
    path = ou.path(eps)
    x, want = np.zeros((2, 3)), []
    for e in eps:  # x_t+1 = (1 - theta) x_t + sigma eps_t from x_0 = 0
        x = 0.85 * x + 0.5 * e
        want.append(x)
    assert np.allclose(path, want) and np.array_equal(ou.state, path[-1])
    ou.reset()
    assert np.array_equal(ou.state, np.zeros((2, 3)))
    first, rest = ou.path(eps[:2]), ou.path(eps[2:])  # consecutive calls continue one path
    assert np.array_equal(np.concatenate([first, rest]), path)
    ou.reset()
    assert np.array_equal(ou.path(eps[:1])[0], 0.5 * eps[0])


# --- policy files ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def trained_policy() -> FHDDPGPolicy:
    torch.set_num_threads(1)
    cfg = FHDDPGConfig.from_dict({**TINY, "normalize_inputs": True})
    trainer = FHDDPGTrainer([(_task("P2"), 5)], cfg)
    trainer.train()
    return trainer.policy(0)


def test_policy_save_load_round_trip(trained_policy: FHDDPGPolicy, tmp_path) -> None:
    path = tmp_path / "policy.pt"
    trained_policy.save(path)
    loaded = FHDDPGPolicy.load(path, ssdp="P2", horizon=4, config=trained_policy.config)
    obs = np.random.default_rng(1).normal(size=(7, 4))
    for k in range(4):
        assert np.array_equal(loaded.act(obs, k), trained_policy.act(obs, k))
        assert np.array_equal(
            loaded.critic_value(k, obs, obs[:, 0]), trained_policy.critic_value(k, obs, obs[:, 0])
        )
    assert loaded.header == trained_policy.header
    header = json.loads(json.dumps(loaded.header))
    p = _params()
    assert header == {
        "ssdp": "P2",
        "vehicle": 1,
        "n_vehicles": 2,
        "horizon": 4,
        "obs_dim": 4,
        "actor_hidden": [16, 16],
        "critic_hidden": [16, 16],
        "u_bounds": [p.u_min, p.u_max],
        "reward": [p.alpha, p.beta, p.reward_scale],
        # P2 columns e_p, e_v, acc, predecessor acc over the default box [m, m/s, m/s^2]
        "input_scale": pytest.approx([1 / 5, 1 / 3, 1 / 2.6, 1 / 2.6]),
        "action_input_scale": pytest.approx(1 / 2.6),
        "config": FHDDPGConfig.from_dict({**TINY, "normalize_inputs": True}).to_dict(),
    }


def test_policy_load_mismatch_and_corruption(trained_policy: FHDDPGPolicy, tmp_path) -> None:
    path = tmp_path / "policy.pt"
    trained_policy.save(path)
    with pytest.raises(ValueError, match="expected P3"):
        FHDDPGPolicy.load(path, ssdp="P3")
    with pytest.raises(ValueError, match="horizon 4, expected 100"):
        FHDDPGPolicy.load(path, horizon=100)
    with pytest.raises(ValueError, match=r"config differs.*batch_size"):
        FHDDPGPolicy.load(path, config={**(trained_policy.config or {}), "batch_size": 1})
    bad = tmp_path / "bad.pt"
    bad.write_bytes(path.read_bytes()[:200])
    with pytest.raises(ValueError, match="unreadable or corrupt"):
        FHDDPGPolicy.load(bad)
    blob = torch.load(path, weights_only=True)
    blob["tensors"]["actor.1.weight"] = blob["tensors"]["actor.1.weight"][:, :3]
    torch.save(blob, bad)
    with pytest.raises(ValueError, match="actor layer 1: weight shape"):
        FHDDPGPolicy.load(bad)
    blob = torch.load(path, weights_only=True)
    blob["header"]["ssdp"] = "P3"  # a 5-d SSDP with 4-d weights
    torch.save(blob, bad)
    with pytest.raises(ValueError, match="layer 0"):
        FHDDPGPolicy.load(bad)


def test_presets_are_valid() -> None:
    assert preset("quick").episodes_per_step == 500
    assert preset("smoke", episodes_per_step=3).episodes_per_step == 3
    with pytest.raises(ValueError, match="unknown preset"):
        preset("fast")


@pytest.mark.slow
def test_quick_preset_within_three_percent_of_lqr_on_p3() -> None:
    """About 1-2 minutes: the quick preset on P3 x 3 seeds, K = 100."""
    p = params_mod.two_vehicle()
    trainer = FHDDPGTrainer([(VehicleTask(p, 1, "P3"), s) for s in range(3)], preset("quick"))
    trainer.train()
    lead = make_leader(p).sample(np.random.default_rng(0), 200, p.horizon)
    ref = rollout(p, {1: lqr_controller(p, 1, "P3")}, lead).returns(1).mean()
    got = np.mean([rollout(p, {1: pol}, lead).returns(1).mean() for pol in trainer.policies()])
    assert (ref - got) / abs(ref) < 0.03, (got, ref)

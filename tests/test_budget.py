"""The adaptive per-step budget of FH-DDPG (docs/fhddpg.md §16): the stopping rule, its
bounds, members that stop independently and leave the batched work, determinism, resume."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from v2xplatoon.fhddpg import FHDDPGConfig, FHDDPGTrainer, preset
from v2xplatoon.fhddpg import update as update_mod
from v2xplatoon.fhddpg.budget import StepBudget, action_change, td_falling
from v2xplatoon.fhddpg.sampling import Sampler
from v2xplatoon.runs.backends import run_jobs
from v2xplatoon.runs.spec import TrainSpec
from v2xplatoon.runs.train import train_job, train_run
from v2xplatoon.sim import params as params_mod
from v2xplatoon.sim.task import VehicleTask

SMALL = {
    "episodes_per_step": 60,
    "actor_hidden": [16, 16],
    "critic_hidden": [16, 16],
    "lr_actor": 1e-3,
    "lr_critic": 3e-3,
    "batch_size": 16,
    "sampling": "fresh",
    "exploration": "uniform",
    "normalize_inputs": True,
    "weight_transfer": True,
    "budget": "adaptive",
    "budget_min_updates": 10,
    "budget_check_every": 5,
    "budget_probe_size": 64,
}
LOOSE = {"budget_td_tol": 0.5, "budget_action_tol": 0.05}
"""Tolerances a toy step of SMALL meets well before its E = 60 updates."""


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def _task(ssdp: str, horizon: int = 4) -> VehicleTask:
    return VehicleTask(params_mod.two_vehicle(horizon=horizon), 1, ssdp)


def _cfg(**changes: object) -> FHDDPGConfig:
    return FHDDPGConfig.from_dict({**SMALL, **changes})


# --- the rule ------------------------------------------------------------------------------


def test_off_in_the_defaults_and_every_preset_and_validated() -> None:
    assert FHDDPGConfig().budget == "fixed"
    assert {preset(name).budget for name in ("paper", "quick", "smoke")} == {"fixed"}
    for bad, match in [
        ({"budget": "auto"}, r"budget: must be one of \['fixed', 'adaptive'\]"),
        ({"budget_min_updates": 0}, "budget_min_updates: must be an integer >= 1"),
        ({"budget_td_tol": 1.0}, r"budget_td_tol: must be in \[0, 1\)"),
        ({"budget_action_tol": -0.1}, "budget_action_tol: must be >= 0"),
        ({"budget_criterion": "loss"}, "budget_criterion: must be one of"),
        ({"budget_probe_size": 1}, "budget_probe_size: must be an integer >= 2"),
        ({"budget_tail": -1}, "budget_tail: must be an integer >= 0"),
    ]:
        with pytest.raises(ValueError, match=match):
            FHDDPGConfig.from_dict(bad)
    with pytest.raises(ValueError, match="budget_probe_size: must be even"):
        FHDDPGConfig.from_dict({**SMALL, "paired_actions": True, "budget_probe_size": 63})


def test_td_falling_and_action_change() -> None:
    assert td_falling(np.array([0.9, 0.99]), np.array([1.0, 1.0]), 0.05).tolist() == [True, False]
    assert td_falling(np.array([5.0]), np.array([np.inf]), 0.5).tolist() == [True]
    before = np.zeros((2, 4))
    after = np.array([[0.1, -0.1, 0.1, -0.1], [0.0, 0.0, 0.0, 0.2]])
    assert np.allclose(action_change(after, before), [0.1, 0.1])


def _feed(budget: StepBudget, td: list[float], moves: list[float]) -> list[list[int]]:
    """Check ``budget`` at its due updates with the same ``td``/``moves`` per check for
    every active member (member m's probe actions advance by ``moves[check] * (m + 1)``)."""
    stopped, actions, done = [], np.zeros((3, 4)), 0
    for t, move in zip(td, moves, strict=True):
        assert budget.due(done)
        rows = budget.active
        actions = actions + move * (np.arange(3)[:, None] + 1)
        stopped.append(budget.check(done, np.full(len(rows), t), actions[rows]))
        done += budget.config.budget_check_every
    return stopped


def test_a_converged_member_stops_at_the_first_check_past_min_and_patience() -> None:
    cfg = _cfg(budget_min_updates=12, budget_patience=2, budget_action_tol=0.15)
    budget = StepBudget(cfg, 3, max_updates=60)
    # the TD error falls until 10 updates and then no more; member m's actions move by
    # 0.1 (m + 1) per check: member 0 is steady, member 1 and 2 never are (tolerance 0.15)
    td = [1.0, 0.5, 0.2, 0.2, 0.2, 0.2, 0.2]
    stops = _feed(budget, td, [0.1] * len(td))
    # checks at 0, 5, 10, 15, 20: TD stalled at 15 and 20, actions steady since 5 (patience
    # 2 at 10, but min 12): member 0 stops at 20, the others keep training up to E
    assert stops[:4] == [[], [], [], []] and stops[4] == [0]
    assert budget.active == [1, 2] and budget.updates.tolist() == [20, 60, 60]


def test_min_and_max_are_kept() -> None:
    never = StepBudget(_cfg(budget_td_tol=0.0, budget_action_tol=0.0), 3, max_updates=60)
    stops = _feed(never, [1.0] * 12, [0.0] * 12)
    assert all(s == [] for s in stops) and never.updates.tolist() == [60, 60, 60]
    assert not never.due(60)  # no check at E: every member stops there anyway
    early = StepBudget(_cfg(budget_min_updates=30, **LOOSE), 3, max_updates=60)
    stops = _feed(early, [1.0] * 7, [0.0] * 7)
    assert stops[6] == [0, 1, 2] and early.updates.tolist() == [30, 30, 30]
    capped = StepBudget(_cfg(budget_min_updates=500), 1, max_updates=20)
    assert capped.min_updates == 20  # min capped by the step's E


def test_a_member_meeting_the_criterion_trains_its_tail_on_a_decaying_rate() -> None:
    cfg = _cfg(budget_min_updates=10, budget_tail=8, **LOOSE)
    budget = StepBudget(cfg, 3, max_updates=60)
    assert budget.lr_weights(0) is None
    assert _feed(budget, [1.0, 1.0, 1.0], [0.0] * 3) == [[], [], []]
    assert budget.tail_start.tolist() == [10, 10, 10] and budget.active == [0, 1, 2]
    weights = [budget.lr_weights(e) for e in range(10, 18)]
    assert np.allclose([w[0] for w in weights], 0.5 * (1 + np.cos(np.pi * np.arange(8) / 8)))
    assert budget.finish(17) == [] and budget.finish(18) == [0, 1, 2]
    assert budget.updates.tolist() == [18, 18, 18] and budget.active == []
    budget = StepBudget(_cfg(budget_tail=8, **LOOSE), 1, max_updates=60)
    _feed(budget, [1.0] * 3, [0.0] * 3)
    budget.check(15, np.ones(1), np.zeros((1, 4)))  # met again within its tail: no restart
    assert budget.tail_start.tolist() == [10]


@pytest.mark.parametrize("autograd", [False, True], ids=["hand-written", "autograd"])
def test_per_member_rates_scale_each_members_step(autograd: bool) -> None:
    trainer = FHDDPGTrainer([(_task("P3"), s) for s in range(3)], _cfg(budget="fixed"))
    eng = trainer._engine
    obs = torch.randn(3, 16, eng.actor_params[0].shape[1])
    batch = obs, torch.rand(3, 16, 1) * 2 - 1, torch.randn(3, 16, 1)
    before = [p.detach().clone() for p in eng.actor_params + eng.critic_params]
    plain = update_mod.EnsembleUpdate(eng.actor, eng.critic, 1e-3, 3e-3, autograd=autograd)
    plain.set_lr_factor(0.5)
    plain.update(*batch)
    full = [p.detach().clone() for p in plain.actor_params + plain.critic_params]
    with torch.no_grad():
        for p, b in zip(plain.actor_params + plain.critic_params, before, strict=True):
            p.copy_(b)
    scaled = update_mod.EnsembleUpdate(eng.actor, eng.critic, 1e-3, 3e-3, autograd=autograd)
    scaled.set_lr_factor(0.5, torch.tensor([1.0, 0.25, 0.0]))
    scaled.update(*batch)
    n_actor = len(scaled.actor_params)
    for i, (p, b, f) in enumerate(
        zip(scaled.actor_params + scaled.critic_params, before, full, strict=True)
    ):
        assert torch.allclose(p[0], f[0], atol=1e-7)  # factor 1: the common step
        assert torch.equal(p[2], b[2])  # factor 0: no change
        if i >= n_actor:  # the critic steps first, on the same gradients: a quarter of it
            assert torch.allclose(p[1] - b[1], 0.25 * (f[1] - b[1]), atol=1e-7)


def test_a_toy_run_with_a_tail_stops_past_its_tail_and_is_deterministic() -> None:
    def run() -> tuple[np.ndarray, FHDDPGTrainer]:
        t = FHDDPGTrainer([(_task("P3"), 0), (_task("P1"), 1)], _cfg(budget_tail=12, **LOOSE))
        return np.array([m.updates for m in t.train()]), t

    used, a = run()
    assert used.min() >= 10 + 12 and used.max() <= 60 and (used < 60).any()
    assert ((used % 5 == 2) | (used == 60)).all()  # a check (every 5) plus the tail of 12
    again, b = run()
    assert np.array_equal(used, again) and _policies_close(a, 1, b, 1)


# --- the trainer ---------------------------------------------------------------------------


def _policies_close(a: FHDDPGTrainer, i: int, b: FHDDPGTrainer, j: int) -> bool:
    pa, pb = a.policy(i), b.policy(j)
    pairs = zip(pa.actor + pa.critic, pb.actor + pb.critic, strict=True)
    return all(float((w - w2).abs().max()) < 1e-5 for (w, _), (w2, _) in pairs)


def test_a_converged_toy_step_stops_early_within_min_and_max() -> None:
    trainer = FHDDPGTrainer([(_task("P3"), 0), (_task("P1"), 1)], _cfg(**LOOSE))
    metrics = trainer.train()
    used = np.array([m.updates for m in metrics])  # (steps, members)
    assert used.min() >= 10 and used.max() <= 60
    assert (used < 60).any()  # stopped before E
    assert (used % 5 == 0).all()  # at a check
    assert [trainer.updates_used(m.k) for m in metrics] == used.tolist()
    assert metrics[0].rows()[1]["updates"] == used[0, 1]
    fixed = FHDDPGTrainer([(_task("P3"), 0)], _cfg(budget="fixed"))
    assert fixed.train()[0].rows()[0]["updates"] == 60 and fixed.updates_used(0) is None


def test_members_stop_independently_and_a_stopped_member_costs_nothing(monkeypatch) -> None:
    sizes: list[int] = []
    drawn: list[int] = []
    update, draw = update_mod.EnsembleUpdate.update, Sampler.draw

    def counting_update(self, obs, action, target):  # type: ignore[no-untyped-def]
        sizes.append(obs.shape[0])
        return update(self, obs, action, target)

    def counting_draw(self, rngs, n, k, per_episode=None):  # type: ignore[no-untyped-def]
        drawn.append(len(rngs))
        return draw(self, rngs, n, k, per_episode)

    monkeypatch.setattr(update_mod.EnsembleUpdate, "update", counting_update)
    monkeypatch.setattr(Sampler, "draw", counting_draw)
    # tolerances at which these members stop at different updates, one after the first
    # chunk of 256 episodes (measured: 185, 80 and 400 updates)
    cfg = _cfg(budget_td_tol=0.2, budget_action_tol=0.005, episodes_per_step=400)
    members = [(_task("P3", 2), 0), (_task("P1", 2), 1), (_task("P2", 2), 2)]  # step 0 only
    ensemble = FHDDPGTrainer(members, cfg)
    (step,) = ensemble.train()
    assert step.updates is not None and len(set(step.updates)) > 1  # at different updates
    # each update batches exactly the members still training: the batch shrinks
    expected = [sum(u > e for u in step.updates) for e in range(max(step.updates))]
    assert sizes == expected and sizes[0] == 3 and sizes[-1] < 3
    # the held-out batch and the first chunk for all three; later chunks for fewer
    assert drawn[:2] == [3, 3] and min(drawn) < 3
    # a member's stop and weights do not depend on the others: alone it trains the same
    for i, member in enumerate(members):
        alone = FHDDPGTrainer([member], cfg)
        (solo,) = alone.train()
        assert solo.updates == (step.updates[i],)
        assert _policies_close(ensemble, i, alone, 0)


def test_same_seed_same_weights_and_resume_equals_uninterrupted() -> None:
    cfg = _cfg(**LOOSE, target_norm="std", target_norm_samples=64)
    members = [(_task("P2", 5), 11), (_task("P1", 5), 12)]
    full = FHDDPGTrainer(members, cfg)
    full.train()
    first = FHDDPGTrainer(members, cfg)  # "interrupted" after steps 3 and 2
    first.train_step(3)
    first.train_step(2)
    resumed = FHDDPGTrainer(members, cfg)
    for k in first.trained_steps:
        state = first.get_step_state(k)
        assert "budget.updates" in state  # the checkpoint carries the updates used
        resumed.set_step_state(k, state)
    resumed.train()
    for k in range(4):
        a, b = full.get_step_state(k), resumed.get_step_state(k)
        assert all(torch.equal(a[n], b[n]) for n in a)
        assert full.updates_used(k) == resumed.updates_used(k)


SPEC = {
    "scenario": "two-vehicle",
    "ssdps": ["P1", "P3"],
    "seeds": [0, 1],
    "eval_episodes": 4,
    "convergence_episodes": 2,
    "params": {"horizon": 4},
    "fhddpg": {**SMALL, **LOOSE, "eval_every": 5},
}


def _files(root) -> dict[str, bytes]:  # type: ignore[no-untyped-def]
    names = ("metrics.csv", "eval.json", "eval_returns.csv", "convergence.csv")
    return {str(p.relative_to(root)): p.read_bytes() for n in names for p in root.rglob(n)}


def _without_seconds(metrics: bytes) -> list[list[str]]:
    rows = [line.split(",") for line in metrics.decode().splitlines()]
    col = rows[0].index("seconds")
    return [r[:col] + r[col + 1 :] for r in rows]


def test_serial_and_process_backends_write_the_same_run(tmp_path) -> None:
    jobs = {
        b: [train_job("tv", TrainSpec.from_dict(SPEC), tmp_path / b)] for b in ("serial", "process")
    }
    run_jobs(jobs["serial"], backend="serial")
    run_jobs(jobs["process"], backend="process", workers=2)
    a, b = _files(tmp_path / "serial"), _files(tmp_path / "process")
    assert set(a) == set(b) and len(a) == 4
    for name in a:
        if name.endswith("metrics.csv"):  # wall times differ
            assert _without_seconds(a[name]) == _without_seconds(b[name])
        else:
            assert a[name] == b[name], name


def test_run_folder_records_updates_and_resumes(tmp_path) -> None:
    from test_experiments import _Stop, _stop_after

    full, cut = tmp_path / "full", tmp_path / "cut"
    summary = train_run(SPEC, full)
    assert set(summary) == {"P1_seed0", "P1_seed1", "P3_seed0", "P3_seed1"}
    header, *rows = (full / "metrics.csv").read_text().splitlines()
    cols = header.split(",")
    assert "updates" in cols and len(rows) == 3 * 4
    used = [int(r.split(",")[cols.index("updates")]) for r in rows]
    evals = json.loads((full / "eval.json").read_text())
    totals = {name: e["updates"] for name, e in evals.items()}
    assert sum(totals.values()) == sum(used) and min(used) >= 10 and max(used) <= 60
    with pytest.raises(_Stop):
        train_run(SPEC, cut, progress=_stop_after(2))
    train_run(SPEC, cut)
    for name in ("eval.json", "eval_returns.csv", "convergence.csv"):
        assert (cut / name).read_bytes() == (full / name).read_bytes(), name
    assert _without_seconds((cut / "metrics.csv").read_bytes()) == _without_seconds(
        (full / "metrics.csv").read_bytes()
    )

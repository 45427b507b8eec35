"""The safety filter in the loop (docs/safety.md §8): a task with a filter steps as a
filtered roll-out does, FH-DDPG trains and evaluates through it, and a run's config
carries it."""

import json

import numpy as np
import pytest
import torch

from test_safety import Floor  # a follower that always asks for the same input
from v2xplatoon.api import train
from v2xplatoon.control.safety import parse_safety
from v2xplatoon.fhddpg.config import preset
from v2xplatoon.fhddpg.trainer import FHDDPGTrainer
from v2xplatoon.runs.spec import TrainSpec
from v2xplatoon.scenarios import make_task
from v2xplatoon.sim import dynamics, params
from v2xplatoon.sim.evaluation import evaluate_task
from v2xplatoon.sim.rollout import rollout
from v2xplatoon.sim.state import SimState
from v2xplatoon.sim.task import StartBox


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def _tight_start(p, batch, rng):
    """Start states with every gap between 1 and 4 m and the followers closing in."""
    e_p = rng.uniform(-7.0, -4.0, (batch, p.n_vehicles))
    e_v = rng.uniform(-2.0, 0.0, (batch, p.n_vehicles))
    acc = rng.uniform(-1.0, 1.0, (batch, p.n_vehicles))
    return SimState(dynamics.state_from_errors(e_p, e_v, acc, p))


def test_a_filtered_task_steps_as_a_filtered_rollout():
    # observe/advance (the trainers' core) and the roll-out loop apply the same caps and
    # refinements: a pushy vehicle 2 behind LQR predecessors, every follower filtered
    p = params.paper_platoon(horizon=6)
    f = parse_safety("cbf")
    rng = np.random.default_rng(3)
    start = _tight_start(p, 64, rng)
    task = make_task("platoon", ssdp="P4", vehicle=2, params=p, safety=f)
    pushy = Floor(2.6)  # asks for u_max at every step: the filter must hold it
    leader = rng.normal(-1.0, 1.5, (64, p.horizon))
    ref = rollout(p, {**task.controllers, 2: pushy}, leader, start, safety=f)
    state, rewards = start, []
    for k in range(p.horizon):
        u, obs = task.observe(state, leader[:, k], k)
        state, r, applied = task.advance(state, u, pushy.act(obs, k), k)
        np.testing.assert_allclose(applied, ref.inputs[k], rtol=0, atol=1e-12)
        rewards.append(r)
    np.testing.assert_allclose(np.stack(rewards), ref.rewards[:, :, 2], rtol=0, atol=1e-12)
    assert (ref.interventions[:, :, 2] > 0).any()  # the filter did hold vehicle 2 back
    unfiltered = make_task("platoon", ssdp="P4", vehicle=2, params=p)
    u, obs = unfiltered.observe(start, leader[:, 0], 0)
    _, _, asked = unfiltered.advance(start, u, pushy.act(obs, 0), 0)
    assert (asked[:, 2] == 2.6).all()  # without a filter the request goes through


def test_evaluation_defaults_to_the_tasks_filter():
    p = params.paper_platoon(horizon=20, standstill_mode="hold")
    f = parse_safety("cbf:brake=full")
    task = make_task("platoon", ssdp="P4", params=p, safety=f)
    pushy = Floor(2.6)  # asks for u_max at every step: the filter must hold it
    own = evaluate_task(task, pushy, 20, seed=1)
    explicit = evaluate_task(make_task("platoon", ssdp="P4", params=p), pushy, 20, 1, f)
    np.testing.assert_array_equal(own.returns, explicit.returns)
    bare = evaluate_task(make_task("platoon", ssdp="P4", params=p), pushy, 20, seed=1)
    assert not np.array_equal(own.returns, bare.returns)


def test_fhddpg_trains_through_the_filter():
    # the learner sees only observations and rewards of the filtered environment: its
    # weights differ from an unfiltered run's, and evaluated in it the policy is filtered
    p = params.paper_platoon(horizon=5)
    tiny = {"episodes_per_step": 6, "actor_hidden": [8, 8], "critic_hidden": [8, 8]}
    box = StartBox(spacing_error=(-7.0, -3.0), speed_error=(-3.0, 0.0))  # tight gaps
    cfg = preset("smoke", batch_size=8, box=box, **tiny)
    weights = []
    for safety in (None, parse_safety("cbf")):
        task = make_task("platoon", ssdp="P4", params=p, safety=safety)
        trainer = FHDDPGTrainer([(task, 0)], cfg)
        trainer.train()
        pol = trainer.policies()[0]
        weights.append(torch.cat([t.flatten() for pair in pol.actor for t in pair]))
    assert not torch.equal(weights[0], weights[1])


def test_a_run_records_and_evaluates_its_filter(tmp_path):
    config = {
        "preset": "smoke",
        "scenario": "platoon",
        "ssdps": ["P4"],
        "seeds": [0],
        "eval_episodes": 8,
        "convergence_episodes": 2,
        "params": {"horizon": 5},
        "safety": "cbf:margin=1",
    }
    run = train(config, tmp_path / "run", quiet=True)
    recorded = json.loads((tmp_path / "run" / "config.json").read_text())
    assert "cbf:margin=1" in json.dumps(recorded)
    member = run.summary()["P4_seed0"]
    assert "interventions" in member  # the run's evaluation went through its filter
    again = run.evaluate()["P4_seed0"]
    assert again["mean"] == pytest.approx(member["mean"], abs=1e-12)
    plain = TrainSpec.from_dict({k: v for k, v in config.items() if k != "safety"})
    assert "safety" not in plain.to_dict()  # records without a filter keep their bytes
    with pytest.raises(ValueError, match="safety: unknown parameter 'foo'"):
        TrainSpec.from_dict({**config, "safety": "cbf:foo=1"})

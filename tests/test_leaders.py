"""Leader models with memory (docs/leaders.md): their laws, the plan they broadcast, the
spec texts, and the exact references under them."""

import json

import numpy as np
import pytest

from v2xplatoon.cli import main
from v2xplatoon.control.clipped_fit import (
    clipped_cost,
    clipped_problem,
    fit_clipped_gains,
)
from v2xplatoon.control.leader_process import leader_process
from v2xplatoon.control.lqr import LinearController, default_controllers, lqr_controller
from v2xplatoon.control.lqr_full import lqr_full_controller, lqr_full_gains
from v2xplatoon.control.optimal_linear import (
    design_problem,
    expected_cost,
    optimal_linear_gains,
)
from v2xplatoon.envs import PlatoonEnv
from v2xplatoon.runs.spec import TrainSpec
from v2xplatoon.scenarios import make_task
from v2xplatoon.sim import evaluation, params
from v2xplatoon.sim.leader import (
    TEST_CYCLES,
    TRAIN_CYCLES,
    GaussianLeader,
    GaussMarkovLeader,
    LeaderConfig,
    PreviewLeader,
    SegmentsLeader,
    gauss_markov_path,
    leader_spec,
    parse_leader,
)
from v2xplatoon.sim.rollout import rollout
from v2xplatoon.sim.ssdp import get_ssdp, ssdp_from_dict

WIDE = {"u_min": -1e3, "u_max": 1e3, "acc_min": -1e3, "acc_max": 1e3}
"""Bounds that never bind: the exact references are exact for the unclipped system."""


# --- the models ------------------------------------------------------------------------


def test_gauss_markov_has_its_stationary_std_and_lag_one_correlation():
    model = GaussMarkovLeader(rho=0.8, std=1.5, u_min=-1e3, u_max=1e3)
    u = model.sample(np.random.default_rng(2022), 4000, 60)
    for k in (0, 30, 59):  # the start is stationary: every step has the same law
        assert u[:, k].std() == pytest.approx(1.5, rel=0.04)
        assert abs(u[:, k].mean()) < 0.08
    lag1 = np.corrcoef(u[:, 1:].ravel(), u[:, :-1].ravel())[0, 1]
    assert lag1 == pytest.approx(0.8, abs=0.01)
    lag2 = np.corrcoef(u[:, 2:].ravel(), u[:, :-2].ravel())[0, 1]
    assert lag2 == pytest.approx(0.64, abs=0.015)


def test_gauss_markov_is_clipped_and_its_path_is_the_recursion():
    z = np.array([[3.0, 0.5, -9.0]])
    u = gauss_markov_path(z[:, 0], z[:, 1:], 0.5, 1.0, -2.6, 2.6)
    scale = np.sqrt(1 - 0.25)
    assert u[0, 0] == 2.6  # clipped start
    assert u[0, 1] == pytest.approx(0.5 * 2.6 + scale * 0.5)
    assert u[0, 2] == -2.6


def test_iid_spec_draws_the_bytes_of_the_default_leader():
    p = params.two_vehicle()
    default = make_task("two-vehicle").leader
    parsed = parse_leader("iid:std=1", p)
    assert parsed == default
    a = evaluation.test_leader_inputs(default, 7, p.horizon, 3)
    b = np.clip(np.random.default_rng(3).standard_normal((7, p.horizon)), -2.6, 2.6)
    assert a.tobytes() == b.tobytes()
    assert parse_leader("iid:std=0.5,mean=0.2", p) == GaussianLeader(0.2, 0.5, -2.6, 2.6)


def test_cli_leader_iid_gives_the_numbers_of_the_default(capsys):
    base = ["evaluate", "--episodes", "5", "--json"]
    assert main(base) == 0
    plain = json.loads(capsys.readouterr().out)
    assert main([*base, "--leader", "iid:std=1"]) == 0
    given = json.loads(capsys.readouterr().out)
    assert given.pop("leader") == "iid:std=1"
    assert given == plain


def test_segment_windows_come_only_from_their_cycles():
    # labelled inputs: every value names its cycle and position
    cycles = (np.arange(90) + 1000.0, np.arange(40) + 2000.0, np.arange(70) + 3000.0)
    model = SegmentsLeader(("a", "b"), cycles[:2], steps=25)  # "c" is held out
    u = model.sample(np.random.default_rng(2022), 300, 60)
    assert u.shape == (300, 60)
    windows = np.concatenate([u, np.full((300, 15), np.nan)], axis=1).reshape(300 * 3, 25)
    seen = set()
    for w in windows:
        w = w[~np.isnan(w)]
        label = int(w[0] // 1000)
        assert label in (1, 2)  # never the third, held-out cycle
        np.testing.assert_array_equal(np.diff(w), 1.0)  # one contiguous window
        assert w[-1] - label * 1000 < cycles[label - 1].size
        seen.add(label)
    assert seen == {1, 2}


def test_segments_default_to_the_training_cycles_disjoint_from_the_test_cycles():
    p = params.two_vehicle()
    model = parse_leader("segments", p)
    assert isinstance(model, SegmentsLeader)
    assert model.cycles == TRAIN_CYCLES and not set(TRAIN_CYCLES) & set(TEST_CYCLES)
    held_out = parse_leader("segments:cycles=us06+wltc3b,steps=50", p)
    u = held_out.sample(np.random.default_rng(0), 4, p.horizon)
    assert u.shape == (4, p.horizon) and np.abs(u).max() <= p.u_max


def test_preview_fields_are_the_leaders_next_inputs():
    p = params.two_vehicle()
    lead = parse_leader("gauss-markov:rho=0.9,std=1/preview:3", p)
    assert isinstance(lead, PreviewLeader) and lead.preview == 3
    inputs = lead.sample(np.random.default_rng(5), 6, p.horizon)
    assert inputs.shape == (6, p.horizon + 3)

    class Recorder:
        ssdp = get_ssdp("P3+plan3")

        def __init__(self):
            self.seen = []

        def act(self, obs, k):
            self.seen.append(obs.copy())
            return np.zeros(obs.shape[0])

    rec = Recorder()
    traj = rollout(p, {1: rec}, inputs, preview=3)
    assert traj.inputs.shape[0] == p.horizon
    np.testing.assert_array_equal(traj.inputs[:, :, 0].T, inputs[:, : p.horizon])
    for k, obs in enumerate(rec.seen):
        np.testing.assert_array_equal(obs[:, -3:], inputs[:, k + 1 : k + 4])
        np.testing.assert_array_equal(obs[:, 4], inputs[:, k])  # u[0] stays the current input


def test_env_observes_the_broadcast_plan():
    env = PlatoonEnv(leader="iid:std=1/preview:2", ssdp="P3+plan2")
    obs, _ = env.reset(seed=4)
    assert env.observation_space.shape == (7,)
    for k in range(3):
        np.testing.assert_array_equal(obs[-2:], env._leader_u[0, k + 1 : k + 3])
        obs, *_ = env.step(np.zeros(1))


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("gauss-markov:rho=1,std=1", "rho"),
        ("gauss-markov:rho=-1.5", "rho"),
        ("gauss-markov:rho=0.5,std=-1", "std"),
        ("iid:std=-0.1", "std"),
        ("segments:cycles=udds+nyc", "cycles"),
        ("segments:steps=0", "steps"),
        ("iid:std=1/preview:0", "preview"),
        ("preview:-2", "preview"),
        ("gauss-markov:sigma=1", "sigma"),
        ("brownian:std=1", "unknown model"),
    ],
)
def test_bad_leader_parameters_name_the_field(text, field):
    with pytest.raises(ValueError, match=field) as err:
        parse_leader(text, params.two_vehicle())
    assert "\n" not in str(err.value)


def test_cli_bad_leader_is_one_line_naming_the_field(capsys):
    assert main(["evaluate", "--leader", "gauss-markov:rho=1.2"]) == 2
    err = capsys.readouterr().err
    assert "--leader: leader rho" in err and "Traceback" not in err
    assert main(["evaluate", "--leader", "iid:std=1", "--leader-std", "2"]) == 2
    assert "--leader-std" in capsys.readouterr().err


def test_an_ssdp_observing_a_plan_needs_a_leader_broadcasting_it():
    with pytest.raises(ValueError, match="broadcasts 0"):
        make_task("two-vehicle", ssdp="P3+plan2")
    with pytest.raises(ValueError, match="broadcasts 1"):
        make_task("two-vehicle", ssdp="P3+plan2", leader="preview:1")
    assert make_task("two-vehicle", ssdp="P3+plan2", leader="preview:4").obs_dim == 7


def test_plan_ssdps_by_name_and_as_data():
    s = get_ssdp("P3+plan2")
    assert s.labels(1, 2)[-2:] == ["plan1[0]", "plan2[0]"]
    aged = get_ssdp("P3+plan2+age")
    assert aged.age_max and aged.columns(1, 2)[-1] == (0, "age")
    declared = ssdp_from_dict(
        "LEADPLAN", {"fields": [{"vehicles": "leader", "quantities": ["acc", "plan1"]}]}
    )
    assert declared.columns(2, 6)[-1] == (0, "plan1")
    with pytest.raises(ValueError, match="only the 'leader' selector"):
        ssdp_from_dict(
            "BADPLAN", {"fields": [{"vehicles": "pred", "quantities": ["plan1"]}]}
        ).columns(2, 6)


def test_leader_specs_read_back():
    p = params.paper_platoon()
    for text in (
        "iid:std=1",
        "gauss-markov:rho=0.5,std=2",
        "segments:cycles=udds+hwfet,steps=40",
        "gauss-markov:rho=0.9,std=1/preview:3",
    ):
        assert leader_spec(parse_leader(text, p)) == text
        table = LeaderConfig.of(parse_leader(text, p))  # --leader text -> [leader] table
        assert leader_spec(table.build(p)) == text


# --- train configs ---------------------------------------------------------------------


def test_train_config_leader_table_round_trips_and_is_absent_by_default():
    plain = TrainSpec.from_dict({"preset": "smoke"})
    assert "leader" not in plain.to_dict()
    spec = TrainSpec.from_dict(
        {"preset": "smoke", "leader": {"model": "gauss-markov", "rho": 0.5, "preview": 2}}
    )
    assert TrainSpec.from_dict(spec.to_dict()) == spec
    task = spec.task("P3", 0)
    assert task.leader == PreviewLeader(GaussMarkovLeader(0.5, 1.0, -2.6, 2.6), 2)
    with pytest.raises(ValueError, match="leader.rho"):
        TrainSpec.from_dict({"preset": "smoke", "leader": {"model": "iid", "rho": 0.5}})
    with pytest.raises(ValueError, match="leader_std"):
        TrainSpec.from_dict({"preset": "smoke", "leader_std": 2.0, "leader": {}})


def test_one_step_draws_are_refused_for_a_leader_with_memory():
    task = make_task("two-vehicle", leader="gauss-markov:rho=0.9,std=1")
    with pytest.raises(ValueError, match="has memory"):
        task.sample_leader(np.random.default_rng(0), 4)


# --- exact references ------------------------------------------------------------------


def _whitened(rng, episodes, dim):
    """``(episodes, dim)`` normal draws whose sample mean is 0 and covariance the identity:
    the batch mean of a quadratic cost of them is its exact expectation."""
    z = rng.standard_normal((episodes, dim))
    z -= z.mean(axis=0)
    chol = np.linalg.cholesky(z.T @ z / episodes)
    return np.linalg.solve(chol, z.T).T


def _gauss_markov_inputs(model, horizon, episodes, seed=2022):
    z = _whitened(np.random.default_rng(seed), episodes, horizon)
    return gauss_markov_path(
        model.std * z[:, 0], z[:, 1:], model.rho, model.std, model.u_min, model.u_max
    )


def test_gauss_markov_with_rho_zero_is_the_iid_reference():
    p = params.two_vehicle()
    gains = lqr_controller(p, 1, "P3").gains
    process = leader_process(parse_leader("gauss-markov:rho=0,std=1", p), p)
    memory = expected_cost(design_problem(p, 1, "P3", process=process), gains)
    iid = expected_cost(design_problem(p, 1, "P3", clipped_leader=False), gains)
    assert memory == pytest.approx(iid, rel=1e-12)


@pytest.mark.parametrize(
    ("scenario", "vehicle", "ssdp", "text"),
    [
        ("two-vehicle", 1, "P3", "gauss-markov:rho=0.9,std=1"),
        ("two-vehicle", 1, "P3+plan2", "gauss-markov:rho=0.7,std=1/preview:2"),
        ("platoon", 2, "P5", "gauss-markov:rho=0.8,std=1"),
    ],
)
def test_lqr_full_expected_cost_equals_simulation_without_clipping(scenario, vehicle, ssdp, text):
    base = params.two_vehicle if scenario == "two-vehicle" else params.paper_platoon
    p = base(**WIDE)
    lead = parse_leader(text, p)
    process = leader_process(lead, p)
    others = default_controllers(p, vehicle)
    ctrl = lqr_full_controller(p, vehicle, ssdp, others, process)
    exact = -p.reward_scale * expected_cost(
        design_problem(p, vehicle, ssdp, others, process=process), ctrl.gains
    )
    preview = process.preview
    gm = lead.base if isinstance(lead, PreviewLeader) else lead
    inputs = _gauss_markov_inputs(gm, p.horizon + preview, 2 * (p.horizon + preview) + 20)
    traj = rollout(p, {**others, vehicle: ctrl}, inputs, preview=preview)
    assert traj.returns(vehicle).mean() == pytest.approx(exact, rel=1e-9)


def test_optimal_linear_expected_cost_equals_simulation_and_lqr_full_is_its_optimum():
    p = params.two_vehicle(**WIDE)
    lead = parse_leader("gauss-markov:rho=0.9,std=1", p)
    process = leader_process(lead, p)
    res = optimal_linear_gains(p, 1, "P1", process=process, max_sweeps=30, max_iter=50)
    inputs = _gauss_markov_inputs(lead, p.horizon, 2 * p.horizon + 20)
    ctrl = LinearController(get_ssdp("P1"), 1, res.gains, p.u_min, p.u_max)
    traj = rollout(p, {1: ctrl}, inputs)
    assert traj.returns(1).mean() == pytest.approx(res.expected_return, rel=1e-9)
    full = optimal_linear_gains(p, 1, "P3", process=process)
    lqr = -p.reward_scale * expected_cost(
        design_problem(p, 1, "P3", process=process), lqr_full_gains(p, 1, "P3", process=process)
    )
    assert lqr >= full.expected_return - 1e-12
    assert lqr == pytest.approx(full.expected_return, abs=1e-4)
    assert res.expected_return < lqr


def test_a_predictable_leader_makes_v2x_information_worth_more():
    p = params.two_vehicle()

    def gain(text):
        process = leader_process(parse_leader(text, p), p)
        p1, p2 = (optimal_linear_gains(p, 1, s, process=process) for s in ("P1", "P2"))
        return p2.expected_return - p1.expected_return

    iid, markov = gain("iid:std=1"), gain("gauss-markov:rho=0.9,std=1")
    assert 0 < iid and markov > 4 * iid


def test_references_refuse_a_leader_without_a_linear_gaussian_law():
    p = params.two_vehicle()
    with pytest.raises(ValueError, match="no exact reference"):
        leader_process(parse_leader("segments", p), p)


def test_clipped_fit_cost_is_the_simulated_return_and_its_gradient_exact():
    p = params.two_vehicle()
    lead = parse_leader("gauss-markov:rho=0.9,std=1", p)
    prob = clipped_problem(p, 1, "P3", lead, episodes=64, seed=7)
    gains = lqr_controller(p, 1, "P3").gains
    ctrl = LinearController(prob.ssdp, 1, gains, p.u_min, p.u_max)
    traj = rollout(p, {1: ctrl}, lead.sample(np.random.default_rng(7), 64, p.horizon))
    assert np.abs(traj.inputs[:, :, 1]).max() == p.u_max  # clipping binds
    assert -p.reward_scale * clipped_cost(prob, gains) == pytest.approx(
        traj.returns(1).mean(), rel=1e-9
    )
    fit = fit_clipped_gains(p, 1, "P3", lead, episodes=64, seed=7, max_iter=15)
    assert fit.fit_return > fit.start_return


def test_cli_references_accept_a_leader_with_memory(capsys):
    argv = ["evaluate", "--episodes", "20", "--json", "--leader", "gauss-markov:rho=0.9,std=1"]
    assert main([*argv, "--controller", "lqr-full", "--ssdp", "P3"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["leader"] == "gauss-markov:rho=0.9,std=1" and out["ssdp"] == "P3"
    assert main([*argv, "--controller", "lqr-full", "--ssdp", "P1"]) == 2
    assert "not full-information" in capsys.readouterr().err


# --- FH-DDPG under these leaders -------------------------------------------------------


def test_swept_steps_draw_the_next_leader_input_from_the_current_one():
    iid = make_task("two-vehicle")
    now, after = iid.sample_leader_pair(np.random.default_rng(9), 5)
    rng = np.random.default_rng(9)  # an i.i.d. leader draws as it always has
    np.testing.assert_array_equal(now, iid.sample_leader(rng, 5))
    np.testing.assert_array_equal(after, iid.sample_leader(rng, 5))
    task = make_task("two-vehicle", leader="gauss-markov:rho=0.8,std=1")
    now, after = task.sample_leader_pair(np.random.default_rng(2022), 20000)
    assert np.corrcoef(now, after)[0, 1] == pytest.approx(0.8, abs=0.01)
    assert now.std() == pytest.approx(1.0, rel=0.03)
    with pytest.raises(ValueError, match="plan"):
        make_task("two-vehicle", leader="preview:2").sample_leader_pair(np.random.default_rng(0), 3)


TINY_RUN = {
    "scenario": "two-vehicle",
    "ssdps": ["P3"],
    "seeds": [0],
    "eval_episodes": 4,
    "convergence_episodes": 2,
    "params": {"horizon": 4},
    "preset": "smoke",
    "fhddpg": {"episodes_per_step": 4, "actor_hidden": [8], "critic_hidden": [8]},
}
"""A two-vehicle train config of seconds (add its ``leader``)."""


def test_fhddpg_trains_and_evaluates_under_a_leader_with_memory(tmp_path):
    from v2xplatoon import api

    config = {**TINY_RUN, "leader": {"model": "gauss-markov", "rho": 0.9}}
    run = api.train(config, tmp_path / "run")
    assert run.spec.leader is not None and run.spec.leader.rho == 0.9
    task = run.spec.task("P3", 0)
    assert isinstance(task.leader, GaussMarkovLeader)
    (name, first), *_ = run.summary().items()
    again = run.evaluate()[name]
    assert np.isfinite(first["mean"]) and again["mean"] == first["mean"]
    # its test set is the Gauss-Markov leader's: a run under the i.i.d. leader scores otherwise
    iid = api.train({k: v for k, v in config.items() if k != "leader"}, tmp_path / "iid")
    assert next(iter(iid.summary().values()))["mean"] != first["mean"]


def test_swept_steps_under_a_preview_carry_the_plans_of_both_steps():
    task = make_task("two-vehicle", ssdp="P3+plan2", leader="gauss-markov:rho=0.8/preview:2")
    window = task.sample_leader_window(np.random.default_rng(4), 20000)
    assert window.shape == (20000, 4)  # u_k, u_k+1 .. u_k+3: both steps' plans
    assert np.corrcoef(window[:, 0], window[:, 2])[0, 1] == pytest.approx(0.64, abs=0.02)
    with pytest.raises(ValueError, match="no plan"):
        make_task("two-vehicle").sample_leader_window(np.random.default_rng(0), 3)
    # the sampler's start and next states hold them: the observation's plan columns are the
    # window's, and the next state's plan follows it by one step (checked through targets)
    import torch

    from v2xplatoon.fhddpg.config import preset
    from v2xplatoon.fhddpg.members import Ensemble
    from v2xplatoon.fhddpg.sampling import Sampler

    cfg = preset("smoke", batch_size=8, paired_actions=True)
    ens = Ensemble.of([(task, 0)])
    sampler = Sampler(ens, cfg, torch.device("cpu"))
    chunk = sampler.draw([np.random.default_rng(1)], 2, 1)
    plan_cols = chunk.obs[..., -2:].numpy().reshape(-1, 2)
    assert chunk.plan_next is not None and chunk.plan_next.shape == (2, 1, 8, 2)
    np.testing.assert_allclose(plan_cols[:, 1], chunk.plan_next.reshape(-1, 2)[:, 0], atol=1e-6)
    np.testing.assert_allclose(plan_cols[:, 0], chunk.leader_next.reshape(-1), atol=1e-6)


def test_fhddpg_trains_under_a_leader_broadcasting_its_plan(tmp_path):
    from v2xplatoon import api

    config = {
        **TINY_RUN,
        "ssdps": ["P3", "P3+plan2"],
        "leader": {"model": "gauss-markov", "rho": 0.9, "preview": 2},
    }
    run = api.train(config, tmp_path / "run")
    summary = run.summary()
    assert set(summary) == {"P3_seed0", "P3+plan2_seed0"}
    assert all(np.isfinite(m["mean"]) for m in summary.values())
    again = run.evaluate()
    assert again["P3+plan2_seed0"]["mean"] == summary["P3+plan2_seed0"]["mean"]

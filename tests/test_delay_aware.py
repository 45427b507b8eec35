"""The delay-aware state: the own past inputs (``+act<d>``) in the simulator, training and
start states, the exact optimal linear feedback under a fixed delay, and the rows of
``reproduce channel`` (docs/channel.md §4, §7, §8)."""

import csv
import dataclasses

import numpy as np
import pytest
import torch

from markdown_tables import table_problems
from v2xplatoon.cli import main
from v2xplatoon.control.lqr import LinearController, default_controllers, lqr_controller
from v2xplatoon.control.optimal_linear import design_problem, expected_cost, optimal_linear_gains
from v2xplatoon.experiments import channel_exp
from v2xplatoon.experiments.channel_exp import ChannelPoint
from v2xplatoon.scenarios import make_task
from v2xplatoon.sim import params as params_mod
from v2xplatoon.sim.channel import parse_channel
from v2xplatoon.sim.evaluation import evaluate_task
from v2xplatoon.sim.params import paper_platoon
from v2xplatoon.sim.ssdp import SSDP, Field, get_ssdp, history_depth, with_age, with_history
from v2xplatoon.sim.task import StartBox


def test_history_variant_names_columns_and_errors():
    s = get_ssdp("P4+act3")
    assert s == with_history("P4", 3) and history_depth(s, 4, 6) == 3
    assert s.labels(4, 6)[-3:] == ["act1[4]", "act2[4]", "act3[4]"]
    assert get_ssdp("P4+act3+age").labels(4, 6)[-1] == "age[3]"  # ages after, own inputs free
    with pytest.raises(ValueError, match="before the ages"):
        with_history(with_age("P4"), 2)
    with pytest.raises(ValueError, match="already observes"):
        with_history("P4+act2", 1)
    with pytest.raises(ValueError, match="D must be"):
        with_history("P4", 0)
    with pytest.raises(ValueError, match="only the 'self' selector"):
        SSDP("bad", "x", (Field("pred", ("act1",)),)).columns(4, 6)
    p = paper_platoon()
    with pytest.raises(ValueError, match="give the task a channel"):
        make_task("platoon", ssdp="P4+act2", params=p)


def test_own_past_inputs_are_the_inputs_applied_and_zero_before_the_start():
    p = paper_platoon(horizon=12)
    d = 3
    ctrls = default_controllers(p)
    gains = lqr_controller(p, 4, "P4+act3").gains.copy()
    gains[:, -3:] = [0.05, -0.04, 0.03]  # act on the history, so a wrong column would show
    ctrls[4] = LinearController(get_ssdp("P4+act3"), 4, gains, p.u_min, p.u_max)
    task = make_task("platoon", ssdp="P4+act3", params=p, channel=parse_channel(f"delay={d}"))
    seen = []

    class Spy:
        ssdp = ctrls[4].ssdp

        def act(self, obs, k):
            seen.append(obs[:, -3:].copy())
            return ctrls[4].act(obs, k)

    res = evaluate_task(task, Spy(), 4, 0)
    inputs = res.trajectory.inputs[:, :, 4]  # (K, B)
    for k, obs in enumerate(seen):
        want = [inputs[k - h] if k - h >= 0 else np.zeros(4) for h in (1, 2, 3)]
        np.testing.assert_array_equal(obs, np.stack(want, axis=1))
    assert np.abs(inputs).max() > 0


def test_start_states_sweep_the_own_past_inputs():
    p = paper_platoon()
    for text in ("perfect", "delay=2"):
        task = make_task("platoon", ssdp="P4+act2", params=p, channel=parse_channel(text))
        state = task.sample_start(np.random.default_rng(0), 2000, StartBox())
        log = state.channel.sent[:, 1:3, 4, 3]  # the own inputs 1 and 2 steps back
        assert p.u_min <= log.min() < p.u_min + 0.1 and p.u_max - 0.1 < log.max() <= p.u_max
        assert abs(np.corrcoef(log[:, 0], log[:, 1])[0, 1]) < 0.1
    # a perfect channel without own inputs still draws nothing (byte identity)
    plain = make_task("platoon", ssdp="P4", params=p, channel=parse_channel("perfect"))
    rng = np.random.default_rng(0)
    plain.sample_start(rng, 5, StartBox())
    assert rng.bit_generator.state == _after_box(p, 5)


def _after_box(p, batch):
    rng = np.random.default_rng(0)
    make_task("platoon", ssdp="P4", params=p).sample_start(rng, batch, StartBox())
    return rng.bit_generator.state


def test_fhddpg_trains_on_the_own_past_inputs():
    from v2xplatoon.fhddpg.config import preset
    from v2xplatoon.fhddpg.trainer import FHDDPGTrainer

    torch.set_num_threads(1)
    p = params_mod.paper_platoon(horizon=6)
    task = make_task("platoon", ssdp="PLF+act2", params=p, channel=parse_channel("delay=2"))
    cfg = preset(
        "smoke", episodes_per_step=4, actor_hidden=[8, 8], critic_hidden=[8, 8], batch_size=8
    )
    trainer = FHDDPGTrainer([(task, 0)], cfg)
    trainer.train()
    policy = trainer.policies()[0]
    assert policy.ssdp.name == "PLF+act2"
    assert np.isfinite(evaluate_task(task, policy, 4, 0).returns).all()


@pytest.mark.parametrize("ssdp", ["P4+act2", "P4+age", "TPF+act2"])
def test_delayed_design_cost_equals_a_deterministic_simulation(ssdp):
    """Leader input 0 and small start errors: one episode is the expectation."""
    p = dataclasses.replace(paper_platoon(), initial_error=(0.3, -0.2, 0.1))
    d = 2
    res = optimal_linear_gains(p, 4, ssdp, leader_std=0.0, delay=d, use_cache=False)
    exact = -p.reward_scale * expected_cost(
        design_problem(p, 4, ssdp, leader_std=0.0, delay=d), res.gains
    )
    task = make_task(
        "platoon", params=p, ssdp=ssdp, channel=parse_channel(f"delay={d}"), leader_std=0.0
    )
    ctrl = LinearController(task.ssdp, 4, res.gains, p.u_min, p.u_max)
    traj = evaluate_task(task, ctrl, 1, 0).trajectory
    assert np.abs(traj.inputs).max() < p.u_max  # nothing clips
    np.testing.assert_allclose(traj.rewards.sum(axis=0)[0, 4], exact, rtol=1e-9)
    assert exact == pytest.approx(res.expected_return, rel=1e-12)


def test_delayed_design_without_delay_is_the_channel_free_problem():
    p = paper_platoon()
    g = lqr_controller(p, 4, "P4").gains
    plain = expected_cost(design_problem(p, 4, "P4"), g)
    padded = np.hstack([g, np.zeros((g.shape[0], 2))])  # zero gains on the own inputs
    assert expected_cost(design_problem(p, 4, "P4+act2"), padded) == pytest.approx(plain, 1e-12)
    with pytest.raises(ValueError, match="delay: must be"):
        design_problem(p, 4, "P4", delay=-1)


def test_the_optimum_values_information_under_a_delay():
    p = paper_platoon()
    ret = {
        s: optimal_linear_gains(p, 4, s, delay=3).expected_return for s in ("P1", "P4", "P4+act3")
    }
    assert ret["P4"] > ret["P1"] + 1e-3  # the predecessor's information pays at delay 3
    assert ret["P4+act3"] > ret["P4"] + 1e-5  # and so do the own past inputs, a little
    assert ret["P4"] < optimal_linear_gains(p, 4, "P4").expected_return  # the delay costs


def test_history_ensembles_only_on_a_fixed_delay_without_loss(tmp_path):
    assert channel_exp.history_ssdps(ChannelPoint(1.0, 3)) == [
        "P4+act3",
        "PLF+act3",
        "TPF+act3",
        "P5+act3",
    ]
    assert channel_exp.history_ssdps(ChannelPoint(1.0)) == []
    assert channel_exp.history_ssdps(ChannelPoint(0.7, 1)) == []
    names = [j.name for j in channel_exp.channel_jobs(tmp_path, "quick")]
    assert names[-2:] == ["channel_q1_d1_b1_act", "channel_q1_d3_b1_act"]


@pytest.fixture(scope="module")
def delayed_grid(tmp_path_factory):
    out = tmp_path_factory.mktemp("delay-aware")
    saved = channel_exp.CHANNEL_PRESETS["smoke"]
    channel_exp.CHANNEL_PRESETS["smoke"] = {
        **saved,
        "seeds": [0, 1],
        "channels": [ChannelPoint(1.0, 2)],
        "ss_delays": [0],
    }
    try:
        argv = ["reproduce", "channel", "--preset", "smoke", "--out", str(out)]
        assert main([*argv, "--backend", "serial", "--quiet"]) == 0
    finally:
        channel_exp.CHANNEL_PRESETS["smoke"] = saved
    return out


def test_channel_grid_writes_the_delay_aware_rows(delayed_grid):
    rows = list(csv.DictReader(open(delayed_grid / "channel.csv")))
    trained = {r["ssdp"] for r in rows if r["controller"].startswith("FH-DDPG")}
    assert {"P4+act2", "PLF+act2", "TPF+act2", "P5+act2", "P4"} <= trained
    refs = {r["controller"]: r for r in rows if r["controller"].startswith("delay-optimal")}
    assert set(refs) == {
        f"delay-optimal linear ({s})" for s in channel_exp.delay_reference_ssdps(2)
    }
    assert refs["delay-optimal linear (P4+age)"]["age"] == "on"
    assert all(r["exact"] != "" and r["runs"] == "1" for r in refs.values())
    history = list(csv.DictReader(open(delayed_grid / "history.csv")))
    assert [r["ssdp"] for r in history] == list(channel_exp.HISTORY_SSDPS)
    for r in history:
        assert int(r["runs"]) == 2 and len(r["per_seed"].split()) == 2
        assert float(r["learned_low"]) <= float(r["learned"]) <= float(r["learned_high"])
        mine, base = (
            f"delay-optimal linear ({r['ssdp']}+act2)",
            f"delay-optimal linear ({r['ssdp']})",
        )
        assert float(r["exact"]) == pytest.approx(
            float(refs[mine]["exact"]) - float(refs[base]["exact"]), abs=1e-15
        )
    text = (delayed_grid / "channel.md").read_text()
    assert "## Own past inputs under a fixed delay" in text and "**P4+act2**" not in text
    assert table_problems(text) == []

"""The channel through the public API: ``--channel`` on evaluate, ``[channel]`` in train
configs, ``channel=`` of the Gymnasium envs (docs/channel.md)."""

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import v2xplatoon  # noqa: F401  (registers the ids)
from v2xplatoon.cli import main
from v2xplatoon.control import lqr
from v2xplatoon.control.registry import make_task_controller
from v2xplatoon.envs import PlatoonEnv
from v2xplatoon.runs.spec import TrainSpec
from v2xplatoon.scenarios import make_task
from v2xplatoon.sim.channel import ChannelConfig, observed_ssdp, parse_channel
from v2xplatoon.sim.evaluation import evaluate_task
from v2xplatoon.sim.ssdp import get_ssdp, without_age


def _evaluate(capsys, *extra):
    argv = ["evaluate", "--scenario", "platoon", "--episodes", "12", "--json", *extra]
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_cli_perfect_channel_prints_the_same_numbers(capsys):
    plain = _evaluate(capsys)
    perfect = _evaluate(capsys, "--channel", "perfect")
    assert perfect.pop("channel") == "perfect"
    assert plain == perfect
    lossy = _evaluate(capsys, "--channel", "delay=2,loss=0.1,burst=3,age=on")
    # a reference ignores ages: it runs on the base SSDP
    assert lossy["ssdp"] == "P4" and lossy["channel"] == "delay=2,loss=0.1,burst=3,age=on"
    assert lossy["mean"] < plain["mean"] and "min_gap" in lossy and "collisions" in lossy


@pytest.mark.parametrize("controller", ["optimal-linear", "lqr-full", "mpc"])
def test_cli_every_reference_runs_under_a_channel_with_ages(controller, capsys):
    ssdp = "P5" if controller == "lqr-full" else "TPF"
    out = _evaluate(
        capsys, "--ssdp", ssdp, "--controller", controller, "--channel", "loss=0.3,age=on"
    )
    assert out["ssdp"] == ssdp and np.isfinite(out["mean"])


@pytest.mark.parametrize(
    "text,needle",
    [("loss=1.5", "channel.loss"), ("delay=1.5", "channel.delay"), ("burst=x", "channel.burst")],
)
def test_cli_bad_channel_exits_2(text, needle, capsys):
    assert main(["evaluate", "--scenario", "platoon", "--channel", text]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_train_spec_channel_table():
    spec = TrainSpec.from_dict(
        {"scenario": "platoon", "ssdps": ["P4"], "channel": {"loss": 0.2, "age": True}}
    )
    task = spec.task("P4", 0)
    assert task.channel.loss == 0.2 and task.ssdp.name == "P4+age"
    assert spec.member_ssdp("P4") == "P4+age"
    assert TrainSpec.from_dict(spec.to_dict()) == spec
    assert "channel" not in TrainSpec.from_dict({"scenario": "platoon", "ssdps": ["P4"]}).to_dict()
    with pytest.raises(ValueError, match="channel: unknown key"):
        TrainSpec.from_dict({"scenario": "platoon", "ssdps": ["P4"], "channel": {"los": 0.2}})
    with pytest.raises(ValueError, match="channel.loss"):
        TrainSpec.from_dict({"scenario": "platoon", "ssdps": ["P4"], "channel": {"loss": 2}})


def test_env_with_channel_matches_the_batched_evaluation():
    env = gym.make("v2xplatoon/Platoon-v0", ssdp="P4", channel="delay=1,loss=0.3,age=on")
    check_env(env.unwrapped, skip_render_check=True)
    assert env.observation_space.shape == (6,)  # P4 + age of vehicle 3's message
    task = make_task("platoon", ssdp="P4", channel=parse_channel("delay=1,loss=0.3,age=on"))
    ctrl = lqr.lqr_controller(task.params, 4, task.ssdp)
    obs, _ = env.reset(seed=7)
    total = 0.0
    for k in range(task.params.horizon):
        obs, r, _, trunc, _ = env.step(ctrl.act(obs[None], k))
        total += r
    assert trunc
    res = evaluate_task(task, make_task_controller("lqr", task, 1.0), 3, seed=7)
    assert total == pytest.approx(res.returns[0], rel=1e-12)


def test_vector_env_channel_episodes_differ_without_a_seed():
    from v2xplatoon.envs import PlatoonVectorEnv

    venv = PlatoonVectorEnv(4, "platoon", channel="loss=0.5")
    venv.reset(seed=1)
    keys = venv._state.channel.key.copy()
    assert len(set(keys.tolist())) == 4
    venv.reset()
    assert not np.array_equal(keys, venv._state.channel.key)
    with pytest.raises(ValueError, match="channel.burst"):
        PlatoonEnv("platoon", channel="burst=0")


def test_train_spec_keeps_the_channel_table_as_read():
    table = {"delay": "1..2", "loss": 0, "age": True}
    spec = TrainSpec.from_dict({"scenario": "platoon", "ssdps": ["P4"], "channel": table})
    assert spec.channel == ChannelConfig(delay=2, delay_min=1, loss=0.0, age=True)
    assert spec.to_dict()["channel"] == table  # the config.json record keeps its bytes
    moved = spec.with_channel(ChannelConfig(loss=0.1))
    assert moved.to_dict()["channel"] == ChannelConfig(loss=0.1).to_dict()
    assert moved.member_ssdp("P4") == "P4" and spec.member_ssdp("P4") == "P4+age"
    with pytest.raises(TypeError, match="channel: needs a ChannelConfig"):
        TrainSpec(scenario="platoon", ssdps=("P4",), channel={"loss": 0.1})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="channel_table"):
        TrainSpec.from_dict({"scenario": "platoon", "ssdps": ["P4"], "channel_table": {}})


def test_observed_ssdp_is_the_one_age_decision():
    aged = ChannelConfig(age=True, age_max=5)
    assert observed_ssdp("TPF", aged).name == "TPF+age5"
    assert observed_ssdp("TPF", ChannelConfig(loss=0.3)).name == "TPF"
    assert observed_ssdp("P4+age", aged).name == "P4+age"  # already has age columns
    assert observed_ssdp("P4", None) == get_ssdp("P4")
    assert make_task("platoon", ssdp="TPF", channel=aged).ssdp.name == "TPF+age5"
    for s in ("P4+age", "TPF+age5", "P5"):
        assert without_age(s) == get_ssdp(s.partition("+")[0])
    with pytest.raises(TypeError, match="parse_channel"):
        make_task("platoon", channel="loss=0.1")  # type: ignore[arg-type]


def test_evaluate_run_dir_under_another_channel(tmp_path, capsys):
    from v2xplatoon.runs.train import train_run

    spec = {
        "scenario": "two-vehicle",
        "ssdps": ["P3"],
        "eval_episodes": 4,
        "convergence_episodes": 2,
        "params": {"horizon": 6},
        "fhddpg": {"episodes_per_step": 8, "actor_hidden": [8], "critic_hidden": [8]},
        "channel": {"loss": 0.2, "age": True},
    }
    train_run(spec, tmp_path)
    argv = ["evaluate", str(tmp_path), "--episodes", "4", "--json"]
    assert main([*argv, "--channel", "delay=1,age=on"]) == 0
    (member,) = json.loads(capsys.readouterr().out)["members"].values()
    assert np.isfinite(member["mean"]) and member["episodes"] == 4
    assert main([*argv, "--channel", "delay=1"]) == 2  # the policies observe ages
    err = capsys.readouterr().err
    assert "error: channel: policies trained on ['P3+age'] would observe ['P3']" in err

"""Fallback to on-board control under message loss (docs/channel.md §10): the hysteresis on
hand-made ages, the wrapper in a roll-out, its config and the CLI."""

import json

import numpy as np
import pytest

from v2xplatoon.cli import main
from v2xplatoon.control.cacc import cacc_gain_vector
from v2xplatoon.control.fallback import (
    FallbackConfig,
    FallbackController,
    acc_controller,
    fallback_modes,
    parse_fallback,
    with_fallback,
)
from v2xplatoon.control.lqr import lqr_controller
from v2xplatoon.scenarios import make_task
from v2xplatoon.sim.channel import parse_channel
from v2xplatoon.sim.evaluation import evaluate_task
from v2xplatoon.sim.params import paper_platoon
from v2xplatoon.sim.ssdp import get_ssdp, with_age


def test_modes_switch_on_stale_and_back_after_m_fresh_steps():
    ages = np.array([0, 1, 2, 3, 4, 2, 1, 0, 3, 1, 1, 1, 1])[:, None]
    # N = 2: stale at steps 3, 4 and 8; M = 3 fresh steps bring it back at 7 and 11
    expected = [0, 0, 0, 1, 1, 1, 1, 0, 1, 1, 1, 0, 0]
    assert fallback_modes(ages, age=2, back=3)[:, 0].astype(int).tolist() == expected
    # M = 1: back at the first fresh step (no hysteresis)
    no_hysteresis = [0, 0, 0, 1, 1, 0, 0, 0, 1, 0, 0, 0, 0]
    assert fallback_modes(ages, age=2, back=1)[:, 0].astype(int).tolist() == no_hysteresis
    # per episode of the batch: a second column that never goes stale stays in V2X mode
    both = fallback_modes(np.stack([ages[:, 0], np.zeros(13, int)], axis=1), 2, 3)
    assert both[:, 0].astype(int).tolist() == expected and not both[:, 1].any()


@pytest.mark.parametrize(
    "text,needle",
    [
        ("age=0", "fallback.age: must be an integer >= 1"),
        ("age=-2", "fallback.age: must be an integer >= 1"),
        ("age=x", "fallback.age: must be an integer >= 1 [steps], got 'x'"),
        ("age=3,back=0", "fallback.back: must be an integer >= 1"),
        ("ag=3", "fallback: unknown key 'ag'; allowed: ['age', 'back', 'onboard']"),
        ("back=2", "fallback.age: missing"),
        ("age=3,onboard=cacc", "fallback.onboard: must be one of ['auto', 'acc', 'p1']"),
        ("age=3,age=4", "fallback.age: given twice"),
    ],
)
def test_bad_fallback_text_names_the_field(text, needle):
    with pytest.raises(ValueError) as err:
        parse_fallback(text)
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_fallback_text_round_trips():
    cfg = parse_fallback("age=4, back=2 ,onboard=p1")
    assert cfg == FallbackConfig(4, 2, "p1") and parse_fallback(cfg.spec()) == cfg
    assert parse_fallback("age=4").back == 1 and parse_fallback(None) is None


def test_acc_is_cacc_without_feed_forward_on_own_sensors():
    p = paper_platoon()
    acc = acc_controller(p, 4)
    assert acc.ssdp.name == "P1" and acc.name == "acc"
    np.testing.assert_array_equal(acc.gains[0], cacc_gain_vector(p, 4, "P1"))
    h = p.time_gap[4]
    obs = np.array([[1.0, -0.5, 0.2]])  # e_p, e_v, acc
    assert acc.act(obs, 0)[0] == pytest.approx(0.2 * 1.0 + 0.7 * (-0.5 - h * 0.2))


class _Constant:
    """u = value on ``ssdp``; records the observations it gets."""

    def __init__(self, ssdp, value):
        self.ssdp = get_ssdp(ssdp)
        self.value = value
        self.seen = []

    def act(self, obs, k):
        self.seen.append(obs.copy())
        return np.full(obs.shape[0], self.value)


def test_wrapper_follows_the_ages_the_channel_delivers():
    """Channel draws depend on the episode keys only, so a recorder of the ages and the
    wrapper see the same ages; the wrapper applies the on-board input exactly where the
    hysteresis on those ages says."""
    channel = parse_channel("loss=0.4,burst=4")
    task = make_task("platoon", ssdp="P4", vehicle=4, channel=channel)
    cfg = FallbackConfig(age=2, back=3)
    recorder = _Constant(with_age("P4", 3), 0.5)
    evaluate_task(task, recorder, 16, 2022)
    ages = np.stack([obs[:, -1] for obs in recorder.seen])  # (K, B): age of vehicle 3
    modes = fallback_modes(ages, cfg.age, cfg.back)
    assert 0 < modes.mean() < 1
    primary, onboard = _Constant("P4", 0.5), _Constant("P1", -0.5)
    wrapped = FallbackController(primary, onboard, cfg, 4, task.params.n_vehicles)
    res = evaluate_task(task, wrapped, 16, 2022)
    u4 = res.trajectory.inputs[:, :, 4]
    np.testing.assert_array_equal(u4, np.where(modes, -0.5, 0.5))
    assert wrapped.stats()["onboard_fraction"] == pytest.approx(modes.mean())
    assert wrapped.stats()["switches"] == pytest.approx(
        (modes & ~np.vstack([np.zeros((1, 16), bool), modes[:-1]])).sum(axis=0).mean()
    )
    assert primary.seen[0].shape[1] == get_ssdp("P4").dim(4, 6)  # no age columns handed on
    assert onboard.seen[0].shape[1] == 3


def test_without_a_channel_the_wrapper_is_the_primary():
    task = make_task("platoon", ssdp="P4", vehicle=4)
    p = task.params
    lqr = lqr_controller(p, 4, "P4")
    plain = evaluate_task(task, lqr, 20, 3)
    wrapped = with_fallback(lqr, acc_controller(p, 4), FallbackConfig(1), task)
    res = evaluate_task(task, wrapped, 20, 3)
    # the same inputs up to the rounding of the matrix product on a copied observation
    np.testing.assert_allclose(res.returns, plain.returns, rtol=1e-13, atol=0)
    assert wrapped.stats()["onboard_fraction"] == 0.0


def test_an_age_variant_primary_gets_its_own_clipped_ages():
    channel = parse_channel("loss=0.5,burst=6")
    task = make_task("platoon", ssdp="P4+age3", vehicle=4, channel=channel)
    primary = _Constant("P4+age3", 0.0)
    wrapped = FallbackController(primary, _Constant("P1", 0.0), FallbackConfig(5), 4, 6)
    assert wrapped.ssdp.age_max == 6
    evaluate_task(task, wrapped, 8, 2022)
    ages = np.concatenate([obs[:, -1] for obs in primary.seen])
    assert ages.max() == 3 and ages.min() == 0  # clipped as the primary was trained


def test_a_controller_without_v2x_or_a_non_onboard_law_is_refused():
    with pytest.raises(ValueError, match="reads no V2X field"):
        FallbackController(_Constant("P1", 0), _Constant("P1", 0), FallbackConfig(2), 4, 6)
    with pytest.raises(ValueError, match="not on-board fields"):
        FallbackController(_Constant("P4", 0), _Constant("P4", 0), FallbackConfig(2), 4, 6)


def _evaluate(capsys, *extra):
    argv = ["evaluate", "--scenario", "platoon", "--episodes", "12", "--json", *extra]
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_cli_fallback_reports_its_decisions(capsys):
    channel = ("--channel", "loss=0.3,burst=5")
    hold = _evaluate(capsys, *channel)
    out = _evaluate(capsys, *channel, "--fallback", "age=2,back=2")
    fb = out["fallback"]
    assert fb["age"] == 2 and fb["back"] == 2 and fb["onboard_law"] == "acc"
    assert 0 < fb["onboard_fraction"] < 1 and fb["switches"] > 0
    assert out["mean"] != hold["mean"] and "fallback" not in hold
    p1 = _evaluate(capsys, *channel, "--fallback", "age=2,back=2,onboard=p1")
    assert p1["fallback"]["onboard_law"] == "lqr[P1]"
    assert p1["fallback"]["onboard_fraction"] == fb["onboard_fraction"]


@pytest.mark.parametrize(
    "extra,needle",
    [
        (["--channel", "loss=0.1", "--fallback", "age=0"], "--fallback: fallback.age"),
        (["--channel", "loss=0.1", "--fallback", "wait=1"], "unknown key 'wait'"),
        (["--fallback", "age=2"], "--fallback: needs a channel"),
        (["--channel", "loss=0.1", "--ssdp", "P1", "--fallback", "age=2"], "reads no V2X"),
    ],
)
def test_cli_bad_fallback_exits_2(extra, needle, capsys):
    assert main(["evaluate", "--scenario", "platoon", "--episodes", "2", *extra]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err and err.count("\n") == 1


def test_evaluate_run_dir_falls_back_to_the_runs_p1_member(tmp_path, capsys):
    from v2xplatoon.runs.train import train_run

    spec = {
        "scenario": "two-vehicle",
        "ssdps": ["P3", "P1"],
        "eval_episodes": 6,
        "convergence_episodes": 2,
        "params": {"horizon": 8},
        "fhddpg": {"episodes_per_step": 8, "actor_hidden": [8], "critic_hidden": [8]},
        "channel": {"loss": 0.4, "burst": 3},
    }
    train_run(spec, tmp_path)
    argv = ["evaluate", str(tmp_path), "--json", "--fallback"]
    assert main([*argv, "age=1"]) == 0
    members = json.loads(capsys.readouterr().out)["members"]
    assert "fallback" not in members["P1_seed0"]
    fb = members["P3_seed0"]["fallback"]
    assert fb["onboard_law"] == "FH-DDPG (P1) seed 0" and 0 < fb["onboard_fraction"] < 1
    from v2xplatoon.api import load_run

    run = load_run(tmp_path)
    assert run.evaluate(fallback="age=1")["P3_seed0"] == members["P3_seed0"]  # the same numbers
    assert main([*argv, "age=1,onboard=acc"]) == 0
    members = json.loads(capsys.readouterr().out)["members"]
    assert members["P3_seed0"]["fallback"]["onboard_law"] == "acc"
    ref = run.reference("lqr", fallback=FallbackConfig(1, onboard="p1"))
    assert ref["fallback"]["onboard_law"] == "lqr[P1]" and ref["fallback"]["onboard_fraction"] > 0
    with pytest.raises(ValueError, match="fallback.age"):
        run.evaluate(fallback="age=0")

"""Parameter validation and the CLI (clear errors, no tracebacks, JSON output)."""

import json

import numpy as np
import pytest

from v2xplatoon.cli import main
from v2xplatoon.control.lqr import lqr_controller
from v2xplatoon.sim import params
from v2xplatoon.sim.leader import make_leader
from v2xplatoon.sim.rollout import rollout
from v2xplatoon.sim.ssdp import get_ssdp


@pytest.mark.parametrize(
    "changes,field",
    [
        ({"driveline_tau": (0.45, 0.0)}, "driveline_tau"),
        ({"dt": 0.0}, "dt"),
        ({"dt": -0.1}, "dt"),
        (
            {"driveline_tau": (0.45,), "time_gap": (0.3,), "standstill": (2.0,), "length": (4.0,)},
            "N >= 2",
        ),
        ({"horizon": 0}, "horizon"),
        ({"u_min": 3.0}, "u_min"),
        ({"alpha": -1.0}, "alpha"),
        ({"time_gap": (0.3,)}, "time_gap"),
    ],
)
def test_invalid_params_name_the_field(changes, field):
    with pytest.raises(ValueError, match=field):
        params.two_vehicle(**changes)


def test_unknown_param_key_is_rejected():
    with pytest.raises(ValueError, match="unknown key"):
        params.from_dict({"dt": 0.1, "horizn": 100})


def test_cli_evaluate_json(capsys):
    assert (
        main(
            [
                "evaluate",
                "--controller",
                "lqr",
                "--scenario",
                "two-vehicle",
                "--ssdp",
                "P3",
                "--episodes",
                "20",
                "--json",
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["episodes"] == 20 and -2.5 < out["mean"] < -1.5 and out["std"] > 0


class _Zero:
    """u = 0 at every step: the follower's returns depend on the leader's inputs alone."""

    ssdp = get_ssdp("P3")

    def act(self, obs, k):
        return np.zeros(obs.shape[0])


def test_cli_evaluate_is_paired_across_controllers(capsys):
    """Every controller evaluated with one --seed sees that seed's leader inputs: each
    CLI result equals a direct roll-out on the inputs drawn from that seed."""
    p = params.two_vehicle()

    def cli(controller, seed):
        argv = ["evaluate", "--controller", controller, "--episodes", "5", "--seed", str(seed)]
        assert main([*argv, "--json"]) == 0
        return json.loads(capsys.readouterr().out)

    def direct(controller, seed):
        inputs = make_leader(p, 1.0).sample(np.random.default_rng(seed), 5, p.horizon)
        ret = rollout(p, {1: controller}, inputs).returns(1)
        return ret.mean(), ret.std(ddof=1)

    for name, controller in (("zero", _Zero()), ("lqr", lqr_controller(p, 1, "P3"))):
        got, (mean, std) = cli(name, 3), direct(controller, 3)
        assert got["mean"] == pytest.approx(mean, rel=1e-12), name
        assert got["std"] == pytest.approx(std, rel=1e-12), name
    other = cli("zero", 4)  # another seed: other episodes
    assert other["mean"] == pytest.approx(direct(_Zero(), 4)[0], rel=1e-12)
    assert abs(other["mean"] - direct(_Zero(), 3)[0]) > 1e-3


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["evaluate", "--ssdp", "P9"], "unknown SSDP"),
        (["evaluate", "--scenario", "platoon", "--vehicle", "9"], "vehicle"),
        (["evaluate", "--scenario", "platoon", "--vehicle", "1", "--ssdp", "TPF"], "vehicle >= 2"),
        (["evaluate", "--controller", "nope"], "unknown controller"),
        (["evaluate", "--episodes", "0"], "episodes"),
    ],
)
def test_cli_bad_input_exits_nonzero_without_traceback(argv, needle, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_cli_ssdp_list(capsys):
    assert main(["ssdp", "list"]) == 0
    out = capsys.readouterr().out
    assert "TPLF" in out and " 20 " in out


# --- physics and input checks ---------------------------------------------------------------


def test_dt_above_a_driveline_tau_is_refused_and_dt_equal_to_tau_is_allowed():
    """The Euler step of eq4 overshoots for T > tau; T = tau is the paper's tau_4 = 0.1 s."""
    assert params.paper_platoon().dt == params.paper_platoon().driveline_tau[4]
    assert params.two_vehicle(dt=0.45).dt == 0.45  # = tau_0
    with pytest.raises(ValueError, match=r"dt: .*driveline_tau\[0\] = 0.45"):
        params.two_vehicle(dt=0.46)
    with pytest.raises(ValueError, match=r"driveline_tau\[4\] = 0.1"):
        params.paper_platoon(dt=0.11)


@pytest.mark.parametrize("name", ["", "A,B", "P4+x", "1st", "a-b"])
def test_ssdp_names_must_be_identifiers(name):
    from v2xplatoon.sim.ssdp import SSDP, SSDP_REGISTRY, Field, register_ssdp

    with pytest.raises(ValueError, match="identifier"):
        register_ssdp(SSDP(name, "PF", (Field("pred", ("acc",)),), "x"))
    assert name not in SSDP_REGISTRY


def test_check_memory_names_both_sizes():
    from v2xplatoon.memory import GIB, available_bytes, check_memory, evaluation_bytes

    check_memory("small", 1024)
    with pytest.raises(ValueError, match=r"^big: needs ~\d+\.\d GiB, this machine has [\d.]+ GiB"):
        check_memory("big", available_bytes() + GIB)
    # the two-vehicle test set of 1e9 episodes: the leader inputs alone are 745 GiB
    assert evaluation_bytes(10**9, 100, 2) > 745 * GIB


@pytest.mark.parametrize(
    "argv,needles",
    [
        (["evaluate", "--seed", "-1"], ["--seed", ">= 0"]),
        (["evaluate", "--seed-run", "3"], ["--seed-run", "only with RUN_DIR"]),
        (["evaluate", "--episodes", "1000000000"], ["episodes = 1000000000", "GiB available"]),
        (["evaluate", "--channel", "delay=1000000"], ["channel.delay", "<= 127"]),
        (["theorems", "--seed", "-1", "--episodes", "2"], ["seed", ">= 0"]),
        (["ssdp", "list", "--vehicle", "99"], ["--vehicle", "1..5"]),
        (["ssdp", "list", "--vehicle", "0"], ["--vehicle", "1..5"]),
        (["train", "--config", "x.toml", "--out", ""], ["config"]),
    ],
)
def test_cli_bad_input_is_one_line_naming_the_field(argv, needles, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, (needle, err)


@pytest.mark.parametrize(
    "content,needle",
    [
        (bytes(range(128, 256)) * 3, "not a UTF-8 text CSV file"),
        (b"foo,bar\n0,1\n1,2\n", "got 'foo,bar'"),
    ],
)
def test_cli_profile_csv_needs_the_documented_header(tmp_path, content, needle, capsys):
    f = tmp_path / "trace.csv"
    f.write_bytes(content)
    argv = ["evaluate", "--scenario", "platoon", "--leader-profile", str(f)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert str(f) in err and needle in err and "time_s,speed_mps" in err
    assert len(err.strip().splitlines()) == 1


def test_cli_empty_out_is_refused(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('scenario = "two-vehicle"\npreset = "smoke"\n[params]\nhorizon = 4\n')
    for argv in (
        ["train", "--config", str(cfg), "--out", ""],
        ["reproduce", "two-vehicle", "--preset", "smoke", "--out", ""],
    ):
        assert main(argv) == 2
        assert "--out: needs a folder name" in capsys.readouterr().err


# --- evaluate RUN_DIR -------------------------------------------------------------------------

RUN = {
    "scenario": "two-vehicle",
    "ssdps": ["P3"],
    "seeds": [0],
    "eval_episodes": 4,
    "convergence_episodes": 2,
    "params": {"horizon": 5},
    "fhddpg": {
        "episodes_per_step": 6,
        "actor_hidden": [8, 8],
        "critic_hidden": [8, 8],
        "batch_size": 4,
        "eval_every": 3,
    },
}


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    import torch

    from v2xplatoon.runs.train import train_run

    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("run")
    train_run(RUN, out)
    return out


@pytest.mark.parametrize(
    "flag,value,needle",
    [
        ("--controller", "lqr", "FH-DDPG members"),
        ("--ssdp", "P3", "SSDPs P3"),
        ("--scenario", "two-vehicle", "(two-vehicle)"),
        ("--vehicle", "1", "trained vehicle 1"),
        ("--leader-std", "1.0", "leader_std 1.0"),
        ("--seed", "0", "--seed-run"),
        ("--leader-profile", "brake", "drive-cycles"),
    ],
)
def test_cli_evaluate_run_dir_refuses_flags_the_run_fixes(trained_run, flag, value, needle, capsys):
    assert main(["evaluate", str(trained_run), flag, value]) == 2
    err = capsys.readouterr().err
    assert f"error: {flag}: not with RUN_DIR" in err and needle in err
    assert len(err.strip().splitlines()) == 1


def test_cli_evaluate_run_dir_applies_episodes_seed_run_and_shows_the_channel(trained_run, capsys):
    base = ["evaluate", str(trained_run), "--episodes", "3"]
    assert main([*base, "--json"]) == 0
    plain = json.loads(capsys.readouterr().out)
    assert plain["scenario"] == "two-vehicle" and "channel" not in plain
    assert plain["members"]["P3_seed0"]["episodes"] == 3
    assert plain["members"]["P3_seed0"]["seed"] == 2022  # the run's eval_seed
    assert main([*base, "--seed-run", "5", "--json"]) == 0
    other = json.loads(capsys.readouterr().out)["members"]["P3_seed0"]
    assert other["seed"] == 5 and other["mean"] != plain["members"]["P3_seed0"]["mean"]
    assert main([*base, "--channel", "delay=2,loss=0.5", "--json"]) == 0
    lossy = json.loads(capsys.readouterr().out)
    assert lossy["channel"] == "delay=2,loss=0.5" or "delay=2" in lossy["channel"]
    assert lossy["members"]["P3_seed0"]["mean"] != plain["members"]["P3_seed0"]["mean"]
    assert main([*base, "--channel", "delay=2,loss=0.5"]) == 0
    text = capsys.readouterr().out
    assert f"FH-DDPG on P3_seed0 [channel {lossy['channel']}] (two-vehicle, vehicle 1)" in text
    assert main(base) == 0
    assert "FH-DDPG on P3_seed0 (two-vehicle, vehicle 1): performance" in capsys.readouterr().out


# --- [others] -------------------------------------------------------------------------------


def _fake_run(root, **spec):
    """A run folder holding only the config.json of ``spec`` (enough for the checks)."""
    from v2xplatoon.io import atomic_write_json
    from v2xplatoon.runs.spec import TrainSpec, spec_record

    atomic_write_json(root / "config.json", spec_record(TrainSpec.from_dict(spec)))
    return root


@pytest.mark.parametrize(
    "theirs,needle",
    [
        ({"scenario": "two-vehicle", "vehicle": 1, "ssdps": ["P3"]}, "scenario 'two-vehicle'"),
        ({"scenario": "platoon", "vehicle": 1, "params": {"horizon": 50}}, "horizon 50"),
        ({"scenario": "platoon", "vehicle": 2}, "trained vehicle 2, not 1"),
    ],
)
def test_others_must_come_from_the_same_scenario_and_horizon(tmp_path, theirs, needle):
    from v2xplatoon.runs.spec import TrainSpec

    other = _fake_run(tmp_path, **{"ssdps": ["P4"], **theirs})
    spec = TrainSpec.from_dict({"scenario": "platoon", "vehicle": 4, "others": {"1": str(other)}})
    with pytest.raises(ValueError, match=needle) as err:
        spec.task("P4", 0)
    assert f"others: {other}" in str(err.value)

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

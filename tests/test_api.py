"""The Python API (docs/python-api.md): train, load_run, Run; `v2xplatoon --import`; presets
in train configs and the refusal of configs that name no learner."""

import json
import sys

import numpy as np
import pytest

from v2xplatoon import api
from v2xplatoon.cli import COMMANDS, PARSER_BUILDERS, main
from v2xplatoon.control.registry import CONTROLLERS
from v2xplatoon.fhddpg.config import FHDDPGConfig, preset
from v2xplatoon.runs.spec import TrainSpec, load_spec, spec_from_config
from v2xplatoon.sim.ssdp import SSDP, SSDP_REGISTRY, Field, register_ssdp

TINY = {
    "scenario": "two-vehicle",
    "ssdps": ["P1", "APIPF"],
    "seeds": [0, 1],
    "eval_episodes": 6,
    "convergence_episodes": 2,
    "params": {"horizon": 5},
    "preset": "smoke",
    "fhddpg": {"episodes_per_step": 6, "actor_hidden": [8], "critic_hidden": [8], "batch_size": 8},
}


@pytest.fixture
def registries():
    """Removes what a test registers (SSDPs, controllers, commands, imported modules)."""
    ssdps, ctrls = dict(SSDP_REGISTRY), dict(CONTROLLERS)
    commands, builders, modules = dict(COMMANDS), list(PARSER_BUILDERS), set(sys.modules)
    yield
    SSDP_REGISTRY.clear()
    SSDP_REGISTRY.update(ssdps)
    CONTROLLERS.clear()
    CONTROLLERS.update(ctrls)
    COMMANDS.clear()
    COMMANDS.update(commands)
    PARSER_BUILDERS[:] = builders
    for name in set(sys.modules) - modules:
        del sys.modules[name]


@pytest.fixture
def trained(tmp_path_factory):
    """A finished tiny run of a built-in and a Python-registered SSDP."""
    before = dict(SSDP_REGISTRY)
    register_ssdp(SSDP("APIPF", "PF", (Field("pred", ("u",)),), "api test"))
    out = tmp_path_factory.mktemp("api") / "run"
    run = api.train(TINY, out)
    yield run
    SSDP_REGISTRY.clear()
    SSDP_REGISTRY.update(before)


def test_train_returns_a_run_whose_evaluation_is_the_clis(trained, capsys):
    run = trained
    assert run.spec.members == [("P1", 0), ("P1", 1), ("APIPF", 0), ("APIPF", 1)]
    # the Python-registered SSDP is recorded, so the folder is self-contained
    assert run.spec.ssdp == {
        "APIPF": {
            "topology": "PF",
            "description": "api test",
            "fields": [{"vehicles": "pred", "quantities": ["u"]}],
        }
    }
    own = run.evaluate()
    assert list(own) == ["P1_seed0", "P1_seed1", "APIPF_seed0", "APIPF_seed1"]
    for name, s in run.summary().items():  # the run's own test set, as written at the end
        assert own[name]["mean"] == s["mean"] and own[name]["episodes"] == 6
    other = run.evaluate(episodes=9, seed=3)
    assert main(["evaluate", str(run.path), "--episodes", "9", "--seed-run", "3", "--json"]) == 0
    cli = json.loads(capsys.readouterr().out)["members"]
    assert cli == json.loads(json.dumps(other))
    assert other["P1_seed0"]["mean"] != own["P1_seed0"]["mean"]
    # without flags the CLI, like run.evaluate(), uses the run's own test set (6 episodes)
    assert main(["evaluate", str(run.path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["members"] == json.loads(json.dumps(own))


def test_run_policies_and_a_reference_on_the_same_test_episodes(trained):
    run = api.load_run(trained.path)
    policies = run.policies()
    assert set(policies) == set(run.spec.members)
    pol = run.policy("APIPF", 1)
    assert pol.act(np.zeros((3, 4)), 0).shape == (3,)  # own [e_p, e_v, acc] + u of vehicle 0
    with pytest.raises(ValueError, match="no member"):
        run.policy("P3", 0)
    lqr = run.reference("lqr")
    assert lqr["ssdp"] == "P3" and lqr["episodes"] == 6 and lqr["seed"] == run.spec.eval_seed
    zero = run.reference("zero", ssdp="P1", episodes=4, seed=5)
    assert zero["episodes"] == 4 and zero["mean"] < lqr["mean"]  # u = 0 is worse than LQR


def test_load_run_refuses_a_folder_that_is_no_run(tmp_path):
    with pytest.raises(ValueError, match="not a run folder"):
        api.load_run(tmp_path)


def test_as_spec_reads_files_dicts_and_specs(tmp_path):
    spec = TrainSpec.from_dict({"ssdps": ["P2"], "preset": "quick"})
    assert api.as_spec(spec) is spec
    assert api.as_spec({"ssdps": ["P2"], "preset": "quick"}) == spec
    path = tmp_path / "c.toml"
    path.write_text('ssdps = ["P2"]\npreset = "quick"\n')
    assert api.as_spec(path) == spec
    with pytest.raises(ValueError, match="names no learner"):
        api.as_spec({"ssdps": ["P2"]})


# --- presets ------------------------------------------------------------------------------


def test_preset_is_the_base_the_fhddpg_table_overrides():
    spec = TrainSpec.from_dict({"preset": "smoke", "fhddpg": {"episodes_per_step": 7}})
    assert spec.fhddpg_config() == preset("smoke", episodes_per_step=7)
    assert spec.fhddpg_config().actor_hidden == (16, 16)  # from the preset
    assert TrainSpec.from_dict({"preset": "paper"}).fhddpg_config() == FHDDPGConfig()
    # without a preset the table is over Table 2, as before
    plain = TrainSpec.from_dict({"fhddpg": {"episodes_per_step": 7}})
    assert plain.fhddpg_config() == FHDDPGConfig(episodes_per_step=7)
    with pytest.raises(ValueError, match=r"preset: unknown preset 'fast'; available"):
        TrainSpec.from_dict({"preset": "fast"})


def test_a_config_naming_no_learner_is_refused_in_one_line(tmp_path, capsys):
    empty = tmp_path / "empty.toml"
    empty.write_text("")
    assert main(["train", "--config", str(empty), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "names no learner" in err
    assert 'preset = "paper"' in err and "[fhddpg]" in err
    assert not (tmp_path / "r").exists()
    empty.write_text('preset = "paper"\n')
    assert load_spec(empty).fhddpg_config() == FHDDPGConfig()
    empty.write_text("[fhddpg]\nepisodes_per_step = 9\n")
    assert load_spec(empty).fhddpg_config().episodes_per_step == 9
    # records in config.json of `reproduce --preset paper` runs name no learner: still read
    assert TrainSpec.from_dict({"fhddpg": {}}).fhddpg == {}
    with pytest.raises(ValueError, match="names no learner"):
        spec_from_config({"fhddpg": {}})


# --- --import -----------------------------------------------------------------------------

PLUGIN = '''
"""A user module: one SSDP and one controller, registered at import."""
from v2xplatoon.control.lqr import lqr_controller
from v2xplatoon.control.registry import register_controller
from v2xplatoon.sim.ssdp import SSDP, Field, register_ssdp

register_ssdp(SSDP("PLUGPF", "PF", (Field("pred", ("acc", "u")),), "from a plugin"))


def half_lqr(params, vehicle, ssdp, context):
    """Clipped LQR on P3, its input halved."""
    inner = lqr_controller(params, vehicle, "P3")

    class Half:
        ssdp = inner.ssdp

        def act(self, obs, k):
            return 0.5 * inner.act(obs, k)

    return Half()


register_controller("half-lqr", "clipped LQR, input halved", half_lqr)
'''


def test_import_registers_a_users_ssdp_and_controller(tmp_path, capsys, registries):
    plugin = tmp_path / "my_plugin.py"
    plugin.write_text(PLUGIN)
    assert main(["--import", str(plugin), "ssdp", "list"]) == 0
    listing = capsys.readouterr().out
    assert "PLUGPF" in listing and "pred[acc,u]" in listing
    assert main(["--import", str(plugin), "controllers", "list"]) == 0
    assert "half-lqr" in capsys.readouterr().out
    argv = ["evaluate", "--controller", "half-lqr", "--episodes", "20", "--json"]
    assert main(["--import", str(plugin), *argv]) == 0
    half = json.loads(capsys.readouterr().out)
    assert main(["evaluate", "--episodes", "20", "--json"]) == 0
    full = json.loads(capsys.readouterr().out)
    assert half["controller"] == "half-lqr" and half["mean"] < full["mean"]  # LQR is optimal


def test_import_takes_dotted_names_repeated(tmp_path, capsys, registries, monkeypatch):
    (tmp_path / "plug_a.py").write_text(PLUGIN)
    (tmp_path / "plug_b.py").write_text(
        "from v2xplatoon.cli import PARSER_BUILDERS, command\n"
        "def add(sub):\n    sub.add_parser('hello')\n"
        "PARSER_BUILDERS.append(add)\n"
        "@command('hello')\ndef hello(args):\n    print('hello from plug_b')\n    return 0\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    assert main(["--import", "plug_a", "--import", "plug_b", "hello"]) == 0
    assert capsys.readouterr().out == "hello from plug_b\n"  # a module may add a command
    assert "PLUGPF" in SSDP_REGISTRY


@pytest.mark.parametrize(
    ("module", "message"),
    [
        ("no_such_module_xyz", "cannot import no_such_module_xyz: ModuleNotFoundError"),
        ("missing_file.py", "cannot import missing_file.py: FileNotFoundError"),
        ("BROKEN", "cannot import .*broken.py: ZeroDivisionError: division by zero"),
    ],
)
def test_an_import_failure_is_one_line_naming_the_module(
    module, message, tmp_path, capsys, registries, monkeypatch
):
    broken = tmp_path / "broken.py"
    broken.write_text("x = 1 / 0\n")
    monkeypatch.chdir(tmp_path)
    name = str(broken) if module == "BROKEN" else module
    assert main(["--import", name, "ssdp", "list"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("\n") == 1
    assert captured.err.startswith("v2xplatoon --import: error: ")
    import re

    assert re.search(message, captured.err)

"""SSDPs declared as data in a train config (docs/ssdps.md §5): they train, the run folder
records them, a fresh process evaluates the folder; clashes and bad fields are one line."""

import json
import subprocess
import sys

import pytest

from v2xplatoon.cli import main
from v2xplatoon.runs.folder import RunFolder
from v2xplatoon.runs.spec import TrainSpec, load_spec, spec_record
from v2xplatoon.sim.ssdp import (
    BUILTIN_SSDPS,
    SSDP,
    SSDP_REGISTRY,
    Field,
    declare_ssdp,
    get_ssdp,
    ssdp_from_dict,
    ssdp_to_dict,
)

DECLARED = """scenario = "two-vehicle"
ssdps = ["TOMLPLF"]
seeds = [0]
eval_episodes = 6
convergence_episodes = 2
[params]
horizon = 5
[fhddpg]
episodes_per_step = 6
actor_hidden = [8]
critic_hidden = [8]
batch_size = 8
eval_every = 3
[ssdp.TOMLPLF]
topology = "PLF"
fields = [
    { vehicles = "pred", quantities = ["acc", "u"] },
    { vehicles = "leader", quantities = ["acc"] },
]
"""

# the keys of config.json's "spec" before `preset` and `[ssdp]` existed: runs without them
# must write the same record, so their folders keep resuming
OLD_SPEC_KEYS = [
    "scenario",
    "vehicle",
    "ssdps",
    "seeds",
    "leader_std",
    "params",
    "fhddpg",
    "others",
    "eval_episodes",
    "eval_seed",
    "convergence_episodes",
    "threads",
]


@pytest.fixture
def registry():
    """Removes the SSDPs a test registers, so tests stay independent."""
    before = dict(SSDP_REGISTRY)
    yield
    SSDP_REGISTRY.clear()
    SSDP_REGISTRY.update(before)


def test_a_declared_ssdp_trains_and_a_fresh_process_evaluates_the_folder(
    tmp_path, capsys, registry
):
    cfg, out = tmp_path / "declared.toml", tmp_path / "run"
    cfg.write_text(DECLARED)
    argv = ["train", "--config", str(cfg), "--out", str(out), "--backend", "serial", "--quiet"]
    assert main(argv) == 0
    assert "TOMLPLF_seed0: performance" in capsys.readouterr().out
    record = RunFolder(out).read_config()
    assert record["spec"]["ssdp"] == {
        "TOMLPLF": {
            "topology": "PLF",
            "description": "",
            "fields": [
                {"vehicles": "pred", "quantities": ["acc", "u"]},
                {"vehicles": "leader", "quantities": ["acc"]},
            ],
        }
    }
    assert get_ssdp("TOMLPLF").dim(1, 2) == 6  # own 3 + acc, u of 0 + acc of 0
    # a fresh interpreter has never heard of TOMLPLF: the folder's record declares it
    code = (
        "import sys; from v2xplatoon.cli import main; "
        f"sys.exit(main(['evaluate', {str(out)!r}, '--episodes', '6', '--json']))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    fresh = json.loads(done.stdout)["members"]["TOMLPLF_seed0"]
    written = json.loads(RunFolder(out).eval_summary.read_text())["TOMLPLF_seed0"]
    assert fresh["mean"] == written["mean"]  # the run's own test set: 6 episodes of eval_seed
    assert main(argv) == 0  # resumes (finished) with the same record


def test_runs_without_preset_or_declarations_record_the_same_spec_as_before():
    spec = TrainSpec.from_dict({"scenario": "platoon", "ssdps": ["P4"], "fhddpg": {}})
    assert list(spec.to_dict()) == OLD_SPEC_KEYS
    assert list(spec_record(spec)) == ["version", "spec", "fhddpg_resolved", "params_resolved"]
    declared = TrainSpec.from_dict(
        {"ssdps": ["P3"], "preset": "smoke", "ssdp": {"P3": ssdp_to_dict(get_ssdp("P3"))}}
    )
    assert list(declared.to_dict()) == [*OLD_SPEC_KEYS, "preset", "ssdp"]


def test_a_declaration_that_clashes_with_a_builtin_is_refused_in_one_line(tmp_path, capsys):
    cfg = tmp_path / "clash.toml"
    cfg.write_text(
        'preset = "smoke"\nssdps = ["P3"]\n'
        '[ssdp.P3]\nfields = [{ vehicles = "pred", quantities = ["acc"] }]\n'
    )
    assert main(["train", "--config", str(cfg), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "ssdp.P3: clashes with the built-in SSDP 'P3'" in err and "pred[acc,u]" in err
    assert get_ssdp("P3").fields == (Field("pred", ("acc", "u")),)  # unchanged
    # the same fields as the built-in: accepted, the built-in kept
    same = ssdp_from_dict("P3", {"fields": [{"vehicles": "pred", "quantities": ["acc", "u"]}]})
    assert declare_ssdp(same) is SSDP_REGISTRY["P3"]
    assert "P3" in BUILTIN_SSDPS


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({}, "ssdp.BAD.fields: missing"),
        ({"fields": [], "topo": "PF"}, r"ssdp.BAD: unknown key\(s\) \['topo'\]"),
        ({"fields": "pred"}, "ssdp.BAD.fields: must be a list of tables"),
        ({"fields": [{"vehicles": "pred"}]}, r"ssdp.BAD.fields\[0\]: needs exactly the keys"),
        (
            {
                "fields": [
                    {"vehicles": "pred", "quantities": ["acc"]},
                    {"vehicles": "leder", "quantities": ["acc"]},
                ]
            },
            r"ssdp.BAD.fields\[1\].vehicles: unknown selector 'leder'; allowed: \['self'",
        ),
        (
            {"fields": [{"vehicles": "pred", "quantities": ["jerk"]}]},
            r"ssdp.BAD.fields\[0\].quantities: needs a non-empty list of \['e_p'",
        ),
        ({"fields": [{"vehicles": "pred", "quantities": []}]}, "quantities: needs a non-empty"),
        ({"fields": [], "topology": 3}, "ssdp.BAD.topology: must be a string"),
    ],
)
def test_invalid_declarations_give_one_line_errors_naming_the_field(table, message, registry):
    with pytest.raises(ValueError, match=message) as info:
        TrainSpec.from_dict({"ssdps": ["P3"], "ssdp": {"BAD": table}})
    assert "\n" not in str(info.value)
    assert "BAD" not in SSDP_REGISTRY


def test_a_declaration_the_observer_cannot_have_names_the_ssdp(tmp_path, registry):
    cfg = tmp_path / "follower_u.toml"
    cfg.write_text(
        'preset = "smoke"\nscenario = "platoon"\nssdps = ["FOLU"]\n'
        '[ssdp.FOLU]\nfields = [{ vehicles = "followers", quantities = ["u"] }]\n'
    )
    with pytest.raises(ValueError, match=r"config .*follower_u.toml: ssdp FOLU: u of vehicle 5"):
        load_spec(cfg)


def test_declarations_round_trip_and_equal_the_python_form(registry):
    mine = SSDP("RT", "PF", (Field("pred", ("acc", "u", "e_p")),), "round trip")
    assert ssdp_from_dict("RT", ssdp_to_dict(mine)) == mine
    assert ssdp_from_dict("RT", {"fields": []}).topology == "custom"
    with pytest.raises(ValueError, match=r"ssdp: needs tables \[ssdp.NAME\]"):
        TrainSpec.from_dict({"ssdps": ["P3"], "ssdp": ["RT"]})

"""``reproduce leader-memory``: the plan, the tables, the figure and the CLI."""

import csv
import json

import pytest

from markdown_tables import table_problems
from v2xplatoon.cli import main
from v2xplatoon.experiments import leader_memory as lm
from v2xplatoon.runs.spec import TrainSpec
from v2xplatoon.seeds import TEST_SEED


def test_plan_trains_every_rho_under_its_gauss_markov_leader(tmp_path):
    jobs = lm.plan(tmp_path, lm.PRESETS["quick"])
    assert list(jobs) == [0.0, 0.5, 0.9, 0.98]
    for rho, js in jobs.items():
        (job,) = js
        spec = TrainSpec.from_dict(job.spec)
        assert (spec.leader.model, spec.leader.rho, spec.leader.std) == ("gauss-markov", rho, 1.0)
        assert spec.ssdps == ("P1", "P2", "P3") and spec.eval_seed == TEST_SEED
        assert job.name.startswith(f"rho{rho:g}_")
    # the two-vehicle table's learner with the platoon learner's start states
    quick = TrainSpec.from_dict(jobs[0.9][0].spec).fhddpg_config()
    assert quick.episodes_per_step == 250 and quick.weight_transfer
    assert (quick.start_states, quick.rollout_others, quick.rollout_leader) == (
        "rollout",
        "joint",
        "joint",
    )
    plain = TrainSpec.from_dict(lm.segments_plan(tmp_path, lm.PRESETS["quick"])[0].spec)
    assert plain.fhddpg_config().start_states == "box"  # the segments runs keep the box
    with_plan = TrainSpec.from_dict(lm.preview_plan(tmp_path, lm.PRESETS["quick"])[0.9][0].spec)
    assert with_plan.fhddpg_config() == quick
    # vehicle 4 behind the Gauss-Markov leaders: the platoon preset, with PLATOON_STARTS
    # nothing widened
    platoon = lm.platoon_plan(tmp_path, lm.PRESETS["quick"])[0.98][0]
    cfg = TrainSpec.from_dict(platoon.spec).fhddpg_config()
    assert (cfg.rollout_widen, cfg.rollout_others_widen, cfg.episodes_per_step) == (1, 1, 300)
    seg = lm.platoon_segments_plan(tmp_path, lm.PRESETS["quick"])[0]
    assert TrainSpec.from_dict(seg.spec).fhddpg_config().rollout_widen == 1.5


def test_smoke_writes_tables_gains_and_figure(tmp_path, monkeypatch):
    settings = {
        "learner": "smoke",
        "learner_fhddpg": lm.PRESETS["smoke"]["learner_fhddpg"],
        "platoon_fhddpg": lm.PLATOON_STARTS,
        "rhos": [0.9],
        "fit_episodes": 20,
        "platoon_ssdps": ["P4", "P5"],
        "platoon_horizon": 10,
        "platoon_learned": [{"rhos": [0.9], "ssdps": ["P4"]}, {"rhos": [0.9], "ssdps": ["P5"]}],
        "segments": True,
        "platoon_segments": [["P4"], ["P5"]],  # two ensembles: the P4 baseline merged across
        "preview": {"horizon": 2, "rhos": [0.9]},
        "platoon_trained": [0.9],  # leader-memory-trained's: not trained here
    }
    monkeypatch.setitem(lm.PRESETS, "tiny", settings)
    out = tmp_path / "lm"
    rows = lm.reproduce_leader_memory(out, "tiny", backend="serial", quiet=True)
    assert [(r["rho"], r["ssdp"]) for r in rows] == [(0.9, "P1"), (0.9, "P2"), (0.9, "P3")]
    for r in rows:
        runs = [r[f"run{i}"] for i in range(1, 6)]
        assert r["learned"] == pytest.approx(sum(runs) / 5)
        assert r["gap_percent"] == pytest.approx(
            100 * (r["best_linear"] - r["learned"]) / abs(r["best_linear"])
        )
    with open(out / "leader_memory_gains.csv") as f:
        gains = list(csv.DictReader(f))
    assert [g["ssdp"] for g in gains] == ["P2", "P3"]
    for g in gains:
        assert float(g["learned_low"]) <= float(g["learned_gain"]) <= float(g["learned_high"])
    md = (out / "leader_memory.md").read_text()
    assert table_problems(md) == [] and "each SSDP minus P1" in md
    assert (out / "fig_value_vs_rho.png").stat().st_size > 0
    with open(out / "platoon_reference.csv") as f:
        platoon = list(csv.DictReader(f))
    assert [(p["rho"], p["ssdp"]) for p in platoon] == [("0.9", "P4"), ("0.9", "P5")]
    assert platoon[0]["gain"] == "" and float(platoon[1]["gain_low"]) <= float(platoon[1]["gain"])
    assert platoon[0]["seeds"] == "2" and platoon[0]["learned_gain"] == ""  # smoke: 2 seeds
    low, gain, high = (
        float(platoon[1][k]) for k in ("learned_gain_low", "learned_gain", "learned_gain_high")
    )
    assert low <= gain <= high and "FH-DDPG in the platoon under these leaders" in md
    assert "vehicle 4 behind clipped-LQR(P4) predecessors" in md
    with open(out / "segments.csv") as f:
        seg = list(csv.DictReader(f))
    assert [r["ssdp"] for r in seg] == ["P1", "P2", "P3"] and seg[0]["seeds"] == "5"
    assert float(seg[1]["learned_low"]) <= float(seg[1]["learned_gain"])
    assert "scored on US06 and WLTC" in md
    with open(out / "platoon_segments.csv") as f:
        pseg = list(csv.DictReader(f))
    assert [r["ssdp"] for r in pseg] == ["P4", "P5"] and pseg[0]["seeds"] == "2"
    assert pseg[0]["learned_gain"] == "" and float(pseg[1]["best_linear_low"]) <= float(
        pseg[1]["best_linear_gain"]
    )
    assert float(pseg[1]["learned_low"]) <= float(pseg[1]["learned_gain"])
    assert "## The platoon, vehicle 4: trained on UDDS and HWFET segments" in md
    with open(out / "preview.csv") as f:
        prev = list(csv.DictReader(f))
    assert [(r["rho"], r["ssdp"]) for r in prev] == [
        ("0.9", "P1+plan2"),
        ("0.9", "P2+plan2"),
        ("0.9", "P3+plan2"),
    ]
    for r in prev:
        assert float(r["best_linear_low"]) <= float(r["best_linear_gain"])
        assert float(r["learned_low"]) <= float(r["learned_gain"]) <= float(r["learned_high"])
    assert "## The leader's plan" in md and table_problems(md) == []
    assert (
        not (out / "platoon_trained.csv").exists()
        and not (out / "runs" / "trained_rho0.9").exists()
    )


def test_trained_chains_write_table_6_under_the_leader(tmp_path, monkeypatch):
    from v2xplatoon.experiments.leader_memory_trained import reproduce_leader_memory_trained

    settings = {
        "learner": "smoke",
        "platoon_fhddpg": lm.PLATOON_STARTS,
        "fit_episodes": 20,
        "platoon_trained": [0.9],
    }
    monkeypatch.setitem(lm.PRESETS, "smoke", settings)
    out = tmp_path / "trained"
    code = main(
        ["reproduce", "leader-memory-trained", "--preset", "smoke", "--out", str(out)]
        + ["--backend", "serial", "--quiet"]
    )
    assert code == 0
    with open(out / "platoon_trained.csv") as f:
        trained = list(csv.DictReader(f))
    assert [r["ssdp"] for r in trained] == ["P4", "PF2", "PLF", "TPF", "TPLF", "P5"]
    assert trained[0]["learned_gain"] == "" and trained[0]["seeds"] == "2"
    for r in trained[1:]:
        assert float(r["best_linear_low"]) <= float(r["best_linear_gain"])
        assert float(r["learned_low"]) <= float(r["learned_gain"]) <= float(r["learned_high"])
    md = (out / "leader_memory_trained.md").read_text()
    assert md.startswith("# The platoon behind trained predecessors") and table_problems(md) == []
    chain = out / "runs" / "trained_rho0.9" / "runs"
    behind = TrainSpec.from_dict(
        json.loads((chain / "vehicle3_P4" / "config.json").read_text())["spec"]
    )
    assert sorted(behind.others) == ["1", "2"] and behind.leader.rho == 0.9
    timings = json.loads((out / "timings.json").read_text())
    assert timings["training_s"] > 0 and timings["references_s"] > 0
    sessions = json.loads((out / "provenance.json").read_text())
    assert sessions["sessions"][-1]["status"] == "finished"
    # a preset without chains is refused by name
    monkeypatch.setitem(lm.PRESETS, "none", {**settings, "platoon_trained": []})
    with pytest.raises(ValueError, match="names no platoon_trained leaders"):
        reproduce_leader_memory_trained(tmp_path / "none", "none")


def test_preview_runs_train_behind_the_broadcasting_leader(tmp_path):
    jobs = lm.preview_plan(tmp_path, lm.PRESETS["quick"])
    assert list(jobs) == [0.0, 0.5, 0.9, 0.98]
    spec = TrainSpec.from_dict(jobs[0.9][0].spec)
    assert spec.ssdps == ("P1+plan3", "P2+plan3", "P3+plan3")
    assert (spec.leader.model, spec.leader.rho, spec.leader.preview) == ("gauss-markov", 0.9, 3)
    bad = {**lm.PRESETS["quick"], "preview": {"horizon": 3, "rhos": [0.7]}}
    with pytest.raises(ValueError, match="preview.rhos"):
        lm.preview_plan(tmp_path, bad)


def test_segments_runs_train_on_the_training_cycles_only(tmp_path):
    (job,) = lm.segments_plan(tmp_path, lm.PRESETS["quick"])
    platoon = lm.platoon_segments_plan(tmp_path, lm.PRESETS["quick"])
    assert [TrainSpec.from_dict(j.spec).ssdps for j in platoon] == [
        ("P4", "P5"),
        ("PF2", "PLF", "TPF", "TPLF"),
    ]
    for j in (job, *platoon):
        spec = TrainSpec.from_dict(j.spec)
        assert spec.leader.model == "segments" and spec.leader.cycles == ("udds", "hwfet")
        assert set(lm.SEGMENTS_TEST["cycles"]).isdisjoint(spec.leader.cycles)
    assert TrainSpec.from_dict(platoon[0].spec).controlled == 4


def test_cli_rejects_an_unknown_preset(tmp_path, capsys):
    code = main(["reproduce", "leader-memory", "--preset", "paper", "--out", str(tmp_path)])
    assert code != 0
    assert "preset: unknown preset 'paper'" in capsys.readouterr().err


def test_trained_chains_follow_table_6s_protocol_behind_each_leader(tmp_path):
    from v2xplatoon.experiments.leader_memory_trained import trained_plan

    plans = trained_plan(tmp_path, lm.PRESETS["quick"])
    assert list(plans) == [0.0, 0.5, 0.9, 0.98]
    jobs = plans[0.9]
    names = [j.name for j in jobs]
    assert names == [
        "trained_rho0.9_vehicle1_P4",
        "trained_rho0.9_vehicle2_P4",
        "trained_rho0.9_vehicle3_P4",
        "trained_rho0.9_vehicle4_P4",
        "trained_rho0.9_vehicle4_PF2-PLF-TPF",
        "trained_rho0.9_vehicle4_TPLF-P5",
    ]
    assert jobs[3].after == tuple(names[:3]) and jobs[5].after == tuple(names[:3])
    specs = [TrainSpec.from_dict(j.spec) for j in jobs]
    assert all(s.leader.rho == 0.9 and s.fhddpg_config().rollout_widen == 1 for s in specs)
    assert [sorted(s.others) for s in specs[:4]] == [[], ["1"], ["1", "2"], ["1", "2", "3"]]
    assert all(j.out_dir.startswith(str(tmp_path / "runs" / "trained_rho0.9")) for j in jobs)
    # every rho's chain has names of its own (dependencies are resolved by name)
    every = [j.name for js in plans.values() for j in js]
    assert len(every) == len(set(every)) == 24

"""End-to-end: resumable runs, the smoke reproductions, analysis and report from their files."""

import csv
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from markdown_tables import table_problems
from v2xplatoon.cli import main
from v2xplatoon.experiments.common import steps_total
from v2xplatoon.fhddpg.config import FHDDPGConfig
from v2xplatoon.fhddpg.trainer import FHDDPGTrainer
from v2xplatoon.io import read_rows
from v2xplatoon.runs import backends
from v2xplatoon.runs.folder import RunFolder
from v2xplatoon.runs.progress import StepProgress
from v2xplatoon.runs.spec import TrainSpec, load_policies, load_spec
from v2xplatoon.runs.train import train_run

TINY = {
    "scenario": "two-vehicle",
    "ssdps": ["P1", "P3"],
    "seeds": [0, 1],
    "eval_episodes": 8,
    "convergence_episodes": 2,
    "params": {"horizon": 8},
    "fhddpg": {
        "episodes_per_step": 12,
        "actor_hidden": [8, 8],
        "critic_hidden": [8, 8],
        "batch_size": 8,
        "eval_every": 6,
    },
}


class _Stop(Exception):
    pass


def _stop_after(n):
    def progress(done, total):
        if done >= n:
            raise _Stop

    return progress


TINY_TOML = """scenario = "two-vehicle"
ssdps = ["P1", "P3"]
seeds = [0, 1]
eval_episodes = 8
convergence_episodes = 2
[params]
horizon = 8
[fhddpg]
episodes_per_step = 12
actor_hidden = [8, 8]
critic_hidden = [8, 8]
batch_size = 8
eval_every = 6
"""

RUN_FILES = {
    "config.json",
    "checkpoints",
    "metrics.csv",
    "progress.json",
    "convergence.csv",
    "policies",
    "eval_returns.csv",
    "eval.json",
}
"""What a training run writes (no figure data beyond Fig 4's)."""


def _forbid_training(monkeypatch):
    """Make any job or FH-DDPG step that would run now fail the test."""

    def boom(*args, **kwargs):
        raise AssertionError("something was trained")

    monkeypatch.setattr(backends, "execute", boom)
    monkeypatch.setattr(FHDDPGTrainer, "train_step", boom)


def test_interrupted_run_resumes_to_identical_results(tmp_path):
    full, cut = tmp_path / "full", tmp_path / "cut"
    train_run(TINY, full)
    assert {p.name for p in full.iterdir()} == RUN_FILES
    with pytest.raises(_Stop):
        train_run(TINY, cut, progress=_stop_after(3))
    assert len(list((cut / "checkpoints").glob("step_*.pt"))) == 3
    assert not RunFolder(cut).eval_summary.exists()
    train_run(TINY, cut)
    for name in ("eval_returns.csv", "eval.json", "convergence.csv", "progress.json"):
        assert (full / name).read_bytes() == (cut / name).read_bytes(), name
    steps = RunFolder(full).read_metrics()
    assert sorted({int(r["k"]) for r in steps}) == list(range(7))  # K - 1 trained steps
    assert len(steps) == 7 * 4  # one row per step and member
    a, b = load_policies(full), load_policies(cut)
    for key in a:
        for (wa, _), (wb, _) in zip(a[key].actor, b[key].actor, strict=True):
            assert (wa == wb).all()


def test_two_pass_run_resumes_to_identical_results_from_either_pass(tmp_path):
    """start_states="rollout" with target_norm: interrupted in pass 1, then in pass 2."""
    levers = {
        "target_norm": "std",
        "target_norm_samples": 64,
        "start_states": "rollout",
        "rollout_episodes": 16,
        "rollout_pass_episodes": 6,
    }
    spec = {**TINY, "seeds": [0], "fhddpg": {**TINY["fhddpg"], **levers}}
    full, cut = tmp_path / "full", tmp_path / "cut"
    train_run(spec, full)
    with pytest.raises(_Stop):
        train_run(spec, cut, progress=_stop_after(3))  # pass 1: steps 6, 5, 4
    with pytest.raises(_Stop):
        train_run(spec, cut, progress=_stop_after(10))  # pass 2: steps 6, 5, 4
    assert len(list((cut / "checkpoints").glob("step_*.pt"))) == 7
    assert len(list((cut / "checkpoints").glob("pass2_step_*.pt"))) == 3
    train_run(spec, cut)
    for name in ("eval_returns.csv", "eval.json", "convergence.csv", "progress.json"):
        assert (full / name).read_bytes() == (cut / name).read_bytes(), name
    assert json.loads((full / "progress.json").read_text())["steps_total"] == 14
    bar = StepProgress([full, cut], [steps_total(TrainSpec.from_dict(spec))] * 2, 2, "t", True)
    assert bar.total == 28 and bar._done() == 28  # the bar counts both passes
    rows = RunFolder(full).read_metrics()
    assert sorted((int(r["pass"]), int(r["k"])) for r in rows) == sorted(
        (p, k) for p in (1, 2) for k in range(7) for _ in range(2)
    )
    assert {int(r["episodes"]) for r in rows if r["pass"] == "2"} == {6}
    a, b = load_policies(full), load_policies(cut)
    for key in a:
        assert a[key].value_affine is not None and b[key].value_affine is not None
        assert torch.equal(a[key].value_affine, b[key].value_affine)
        for (wa, _), (wb, _) in zip(a[key].critic, b[key].critic, strict=True):
            assert (wa == wb).all()


def test_mismatched_settings_and_corrupt_checkpoint_are_errors(tmp_path):
    with pytest.raises(_Stop):
        train_run(TINY, tmp_path, progress=_stop_after(2))
    other = {**TINY, "seeds": [0, 2]}
    with pytest.raises(ValueError, match="different settings.*seeds"):
        train_run(other, tmp_path)
    ckpt = sorted((tmp_path / "checkpoints").glob("step_*.pt"))[-1]
    ckpt.write_bytes(b"garbage")
    with pytest.raises(ValueError, match="corrupt"):
        train_run(TINY, tmp_path)


def test_cli_train_runs_one_job_through_the_backends_and_resumes(tmp_path, capsys, monkeypatch):
    cfg, out = tmp_path / "tiny.toml", tmp_path / "run"
    cfg.write_text(TINY_TOML)
    argv = ["train", "--config", str(cfg), "--out", str(out), "--backend", "serial", "--quiet"]
    assert main(argv) == 0
    first = capsys.readouterr().out
    assert "P1_seed0: performance" in first and "P3_seed1: performance" in first
    marker = json.loads(RunFolder(out).job_marker.read_text())
    assert marker["fn"] == "v2xplatoon.runs.train:train_run"
    assert marker["spec"] == TrainSpec.from_dict(TINY).to_dict()
    assert len(RunFolder(out).read_eval_returns()) == 4  # 2 SSDPs x 2 seeds
    _forbid_training(monkeypatch)
    assert main(argv) == 0  # finished: the cached summary, nothing trained
    assert capsys.readouterr().out == first


def test_train_config_validation(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('scenario = "two-vehicle"\nssdps = ["P3"]\n[fhddpg]\nepisodes_per_stp = 5\n')
    with pytest.raises(ValueError, match="episodes_per_stp"):
        load_spec(bad)
    bad.write_text('scenario = "two-vehicle"\nssdps = ["TPF"]\n')
    with pytest.raises(ValueError, match="vehicle >= 2"):
        load_spec(bad)
    bad.write_text('scenario = "two-vehicle"\nseeds = [-1]\n')
    with pytest.raises(ValueError, match="seeds"):
        load_spec(bad)
    bad.write_text('scenario = "two-vehicle"\n[fhddpg]\nlr_actor = -1.0\n')
    assert main(["train", "--config", str(bad), "--out", str(tmp_path / "r")]) == 2
    with pytest.raises(ValueError, match="unknown key"):
        TrainSpec.from_dict({"scenaro": "platoon"})


@pytest.fixture(scope="module")
def two_vehicle_smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("two_vehicle")
    assert (
        main(["reproduce", "two-vehicle", "--preset", "smoke", "--out", str(out), "--quiet"]) == 0
    )
    return out


@pytest.fixture(scope="module")
def platoon_smoke(tmp_path_factory):
    """A smoke platoon reproduction followed by the value-of-information analysis."""
    out = tmp_path_factory.mktemp("platoon")
    assert main(["reproduce", "platoon", "--preset", "smoke", "--out", str(out), "--quiet"]) == 0
    voi = ["analyze", "value-of-information", str(out), "--episodes", "30", "--shuffles", "1"]
    assert main([*voi, "--methods", "gaussian,histogram"]) == 0
    return out


def test_two_vehicle_smoke_writes_table_and_figures(two_vehicle_smoke):
    out = two_vehicle_smoke
    for name in (
        "table3.md",
        "table3.csv",
        "fig4_convergence.png",
        "fig5_q_scatter.png",
        "fig6_trajectory.png",
    ):
        assert (out / name).stat().st_size > 0, name
    with (out / "table3.csv").open() as fh:
        rows = {r["name"]: r for r in csv.DictReader(fh)}
    assert {"P1", "P2", "P3", "LQR"} <= set(rows)
    assert rows["P3"]["paper_average"] == "-1.8842"
    assert all(rows[s]["run5"] != "" for s in ("P1", "P2", "P3"))
    md = (out / "table3.md").read_text()
    assert "P3 - P2" in md and "P2 - P1" in md


def test_figure_data_comes_from_the_finished_runs_on_the_common_test_set(two_vehicle_smoke):
    out = two_vehicle_smoke
    (run,) = (p for p in (out / "runs").iterdir() if p.name != "ddpg")
    assert {p.name for p in run.iterdir()} == RUN_FILES | {"job.json", "step_curves.csv"}
    returns = RunFolder(run).read_eval_returns()
    assert len(returns) == 15  # P1-P3 x 5 seeds; horizon 20, 20 test episodes
    with (out / "fig5_q_scatter.csv").open() as fh:
        q = list(csv.DictReader(fh))
    assert len(q) == 15 * 20 * 10  # members x steps x the first 10 test episodes
    # the return-to-go from k = 0 is the whole test episode's return
    start = {(r["ssdp"], int(r["run"]), int(r["episode"])): r for r in q if r["k"] == "0"}
    for (ssdp, seed), ret in returns.items():
        for b in range(10):
            to_go = float(start[(ssdp, seed + 1, b)]["return_to_go"])
            assert to_go == pytest.approx(ret[b], rel=1e-9, abs=1e-12)
    with (out / "fig6_trajectory.csv").open() as fh:
        traj = list(csv.DictReader(fh))
    assert len(traj) == 3 * 20 and {r["run"] for r in traj} == {"1"}
    first = [r for r in traj if r["k"] == "0"]
    np.testing.assert_allclose([[float(r["e_p"]), float(r["e_v"])] for r in first], 2.5)
    with (out / "fig6_trajectory_all.csv").open() as fh:
        assert sum(1 for _ in fh) == 1 + 15 * 20


def test_rerun_of_finished_reproduction_trains_nothing(two_vehicle_smoke, monkeypatch):
    before = (two_vehicle_smoke / "table3.csv").read_bytes()
    markers = {p: p.stat().st_mtime_ns for p in two_vehicle_smoke.rglob("job.json")}
    assert len(markers) == 2  # the FH-DDPG ensemble and the DDPG baseline
    _forbid_training(monkeypatch)
    argv = ["reproduce", "two-vehicle", "--preset", "smoke", "--out", str(two_vehicle_smoke)]
    assert main([*argv, "--quiet", "--backend", "serial"]) == 0
    assert (two_vehicle_smoke / "table3.csv").read_bytes() == before
    assert {p: p.stat().st_mtime_ns for p in two_vehicle_smoke.rglob("job.json")} == markers


def test_report_and_theorems_on_results(two_vehicle_smoke, capsys):
    assert main(["report", str(two_vehicle_smoke)]) == 0
    report = (two_vehicle_smoke / "report.md").read_text()
    assert "fig4_convergence.png" in report and "| P3_seed4 |" in report
    assert "Safety and string stability" in report
    assert (
        main(["theorems", "--episodes", "20", "--results", str(two_vehicle_smoke), "--json"]) == 0
    )
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert len(out["gaps"]) == 15 and all(g["gap"]["mean"] < 0.05 for g in out["gaps"])
    assert out["theorems"]["passed"] and all(
        c["holds_exact"] for c in out["theorems"]["comparisons"]
    )


def test_platoon_smoke_end_to_end_and_value_of_information(platoon_smoke):
    with (platoon_smoke / "table6.csv").open() as fh:
        names = [r["name"] for r in csv.DictReader(fh)]
    assert names[:7] == ["P4", "PF2", "PLF", "TPF", "TPLF", "P5", "P6"]
    assert "LQR (P4), trained predecessors" in names
    runs = {p.name for p in (platoon_smoke / "runs").iterdir()}
    others = {"vehicle4_PF2-PLF-TPF", "vehicle4_TPLF-P5", "vehicle4_P6"}
    assert runs == {f"vehicle{j}_P4" for j in range(1, 6)} | others | {"vehicle4_linear"}
    with (platoon_smoke / "followers.csv").open() as fh:
        assert [int(r["vehicle"]) for r in csv.DictReader(fh)] == [1, 2, 3, 4, 5]
    with (platoon_smoke / "linear.csv").open() as fh:
        linear = {r["ssdp"]: r for r in csv.DictReader(fh)}
    assert set(linear) == {"P4", "PF2", "PLF", "TPF", "TPLF", "P5", "P6", "P5-P4"}
    assert float(linear["P4"]["worst_ratio"]) >= 1.0 - 1e-9  # nothing beats the optimum
    for stage in runs:  # a platoon run writes no two-vehicle figure data
        files = {p.name for p in (platoon_smoke / "runs" / stage).iterdir()}
        assert files == RUN_FILES | {"job.json"}, stage
    with (platoon_smoke / "fig7_kl.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert {r["pm"] for r in rows} == {"P4", "PF2", "PLF", "TPF", "TPLF"}
    assert {r["method"] for r in rows} == {"gaussian", "histogram"}
    assert (platoon_smoke / "fig7_kl.png").exists()


def test_every_markdown_table_written_is_well_formed(two_vehicle_smoke, platoon_smoke, capsys):
    for results in (two_vehicle_smoke, platoon_smoke):
        assert main(["report", str(results)]) == 0
    capsys.readouterr()
    assert main(["theorems", "--episodes", "20", "--results", str(two_vehicle_smoke)]) == 0
    documents = {"theorems output": capsys.readouterr().out}
    for results in (two_vehicle_smoke, platoon_smoke):
        documents.update({str(p): p.read_text() for p in results.rglob("*.md")})
    names = {name.rsplit("/", 1)[-1] for name in documents}
    assert {"table3.md", "table6.md", "followers.md", "linear.md", "fig7_readings.md"} <= names
    assert "report.md" in names
    for name, text in documents.items():
        assert "|---" in text, name  # every one of them has a table
        assert table_problems(text) == [], name


def test_publish_copies_the_small_top_level_results(two_vehicle_smoke, tmp_path, capsys):
    dest = tmp_path / "docs" / "results" / "two-vehicle"
    assert main(["publish", str(two_vehicle_smoke), str(dest), "--max-mb", "0.14"]) == 0
    printed = capsys.readouterr().out
    kinds = ("md", "csv", "png", "json")  # report.html is not among them
    top = {
        p.name: p
        for p in two_vehicle_smoke.iterdir()
        if p.name.rsplit(".", 1)[-1] in kinds and not p.name.startswith(".")  # not .folder.json
    }
    big = {n for n, p in top.items() if p.stat().st_size > 140_000}
    assert "fig5_q_scatter.csv" in big  # 3000 rows, about 150 kB
    for name in big:
        assert f"skipped {name}" in printed
    assert "provenance.json" in top  # timings of this session: never published
    shared = set(top) - big - {"provenance.json"}
    assert {"table3.md", "table3.csv", "fig4_convergence.csv"} <= shared
    assert {p.name for p in dest.iterdir()} == shared  # no runs/, no report.html
    for name in shared:
        assert (dest / name).read_bytes() == top[name].read_bytes(), name
    assert main(["publish", str(tmp_path / "missing"), str(dest)]) == 2
    assert "is not a folder" in capsys.readouterr().err


def test_analysis_without_trained_vehicles_says_what_is_missing(tmp_path, capsys):
    assert main(["analyze", "value-of-information", str(tmp_path)]) == 2
    assert "lacks trained vehicles [1, 2, 3]" in capsys.readouterr().err


def test_platoon_ablation_smoke_writes_every_row(tmp_path, capsys):
    out = tmp_path / "ablation"
    cmd = ["reproduce", "platoon-ablation", "--preset", "smoke", "--out", str(out), "--quiet"]
    assert main([*cmd, "--rows", "none,preset,hand-tuned", "--backend", "serial"]) == 0
    out_text = capsys.readouterr().out
    assert "the same with paired actions (the preset) |" in out_text
    with (out / "ablation.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["row"], r["ssdp"]) for r in rows] == [
        (row, s) for row in ("none", "preset", "hand-tuned") for s in ("P4", "P5", "P5-P4")
    ]
    gaps = {(r["row"], r["ssdp"]): r for r in rows}
    # the hand-tuned row trains on rewards x20 but reports on the preset's scale
    ref = [float(r["reference_mean"]) for (row, s), r in gaps.items() if s == "P4"]
    assert ref[2] == pytest.approx(ref[0], rel=1e-9) and ref[0] == ref[1]
    assert {p.name for p in (out / "runs").iterdir()} == {
        "ablation-none",
        "ablation-preset",
        "ablation-hand-tuned",
    }
    assert not table_problems((out / "ablation.md").read_text())
    assert main([*cmd, "--rows", "nonsense"]) != 0
    assert "unknown ['nonsense']" in capsys.readouterr().err


def test_platoon_ablation_reads_a_row_from_a_finished_run(platoon_smoke, tmp_path, capsys):
    from v2xplatoon.experiments.ablation import ABLATION_ROWS, _spec, reusable
    from v2xplatoon.experiments.presets import preset

    linear = platoon_smoke / "runs" / "vehicle4_linear"
    base = preset("platoon", "smoke")["spec"]
    rows = {r.name: r for r in ABLATION_ROWS}
    assert reusable(_spec(base, rows["preset"], ["P4", "P5"]), linear)
    assert not reusable(_spec(base, rows["none"], ["P4", "P5"]), linear)
    assert not reusable(_spec(base, rows["both"], ["P4", "P5"]), linear)  # others by column
    recorded = json.loads((linear / "config.json").read_text())
    old = tmp_path / "old"  # a run recorded before rollout_others existed trained with "box"
    shutil.copytree(linear, old)
    del recorded["spec"]["fhddpg"]["rollout_others"]  # and its widening: the defaults
    del recorded["spec"]["fhddpg"]["rollout_others_widen"]
    recorded["spec"]["fhddpg"]["critic_hidden"] = [64, 64]  # the rows' pinned settings
    recorded["spec"]["fhddpg"].pop("batch_size")  # the default, as the rows pin it
    recorded["spec"]["fhddpg"].pop("paired_actions")  # unpaired, as the rows pin it
    (old / "config.json").write_text(json.dumps(recorded))
    assert reusable(_spec(base, rows["both"], ["P4", "P5"]), old)
    assert not reusable(_spec(base, rows["preset"], ["P4", "P5"]), old)
    assert not reusable(_spec(base, rows["preset"], ["P4", "P5"]), tmp_path)  # no run there
    # the ablation chooses on the validation seed: a reproduction's run, scored on the test
    # seed, is not reused; a run of the ablation's own settings is
    from v2xplatoon.experiments.ablation import ablation_base

    assert not reusable(_spec(ablation_base("smoke"), rows["preset"], ["P4", "P5"]), linear)
    first, out = tmp_path / "first", tmp_path / "ablation"
    cmd = ["reproduce", "platoon-ablation", "--preset", "smoke", "--quiet", "--rows", "preset"]
    assert main([*cmd, "--out", str(first)]) == 0
    trained = first / "runs" / "ablation-preset"
    assert main([*cmd, "--out", str(out), "--reuse", str(trained)]) == 0
    assert not (out / "runs").exists()  # nothing trained
    assert "`preset` from `first/runs/ablation-preset`" in (out / "ablation.md").read_text()
    assert (out / "ablation.csv").read_bytes() == (first / "ablation.csv").read_bytes()


def test_ablation_rows_keep_the_settings_they_were_measured_with():
    from v2xplatoon.experiments.ablation import ABLATION_ROWS, _spec
    from v2xplatoon.experiments.presets import preset

    base = preset("platoon", "quick")["spec"]
    rows = {r.name: r for r in ABLATION_ROWS}
    for name in ("none", "widened", "b128", "e200", "quadratic", "hand-tuned"):
        cfg = _spec(base, rows[name], ["P4", "P5"]).fhddpg_config()
        # batches of 128 and pass 2 as pass 1, as their runs trained
        assert (cfg.batch_size, cfg.rollout_pass_episodes) == (128, 0), name
    for row in ABLATION_ROWS:  # the last two presets' rows have uniform inputs before pass 1
        cfg = _spec(base, row, ["P4", "P5"]).fhddpg_config()
        assert (cfg.rollout_prepass == "uniform") == (row.name in ("b64-p2e400", "preset"))
        assert cfg.paired_actions == (row.name == "preset"), row.name  # paired: only it
    for name in ("b64-p2e400", "preset"):
        cfg = _spec(base, rows[name], ["P4", "P5"]).fhddpg_config()
        pinned = (cfg.batch_size, cfg.episodes_per_step, cfg.rollout_pass_episodes)
        assert pinned == (64, 300, 400), name


def test_the_platoon_probe_configs_are_the_quick_preset_with_the_named_settings():
    from pathlib import Path

    from v2xplatoon.experiments.presets import preset

    unpaired = {"paired_actions": False}  # the presets' earlier settings, named explicitly
    zero_prepass = {"rollout_prepass": "zero", **unpaired}
    batch_128 = {"batch_size": 128, "rollout_pass_episodes": 0, **zero_prepass}
    folder = Path(__file__).resolve().parents[1] / "studies" / "platoon-probes"
    files = sorted(folder.glob("*.toml"))
    assert len(files) == 81
    # the preset when these probes ran: batches of 128, pass 2 as pass 1
    quick = preset("platoon", "quick", batch_128)["spec"]["fhddpg"]
    # the two-vehicle preset then: unpaired, batches of 128, E = 500
    two_vehicle = preset(
        "two-vehicle", "quick", {**unpaired, "batch_size": 128, "episodes_per_step": 500}
    )
    two_vehicle = two_vehicle["spec"]["fhddpg"]
    pooled, c64 = {"rollout_centre": "pooled"}, {"critic_hidden": [64, 64]}
    before = {**pooled, **c64}  # the preset when the first vehicle-1 probes ran
    b64e400 = {"batch_size": 64, "episodes_per_step": 400}
    # the preset when the later probes ran: before the uniform pre-pass inputs
    today = preset("platoon", "quick", zero_prepass)["spec"]["fhddpg"]
    # the preset when the pre-pass probes ran: before paired actions
    now = preset("platoon", "quick", unpaired)["spec"]["fhddpg"]
    ou = {"exploration": "ou", "ou_theta": 1.0, "ou_sigma": 0.5}
    paired = {"paired_actions": True}
    vehicle1 = {  # vehicle 1 behind the leader: the file's base and its named settings
        "v1-preset": (quick, before),
        "v1-e600": (quick, {**before, "episodes_per_step": 600}),
        "v1-step": (quick, c64),
        "v1-c128": (quick, pooled),
        "v1-step-c128": (quick, {}),
        "v1-p2e900": (quick, {**before, "rollout_pass_episodes": 900}),
        "v1-e200": (quick, {"episodes_per_step": 200}),
        "v1-p1e150": (quick, {"episodes_per_step": 150, "rollout_pass_episodes": 300}),
        "v1-compile": (quick, {}),  # compile = "on": speed and float rounding only
        "v1-p2e200": (quick, {"rollout_pass_episodes": 200}),
        "v1-b64": (quick, {"batch_size": 64}),
        "v1-b32": (quick, {"batch_size": 32}),
        "v1-b64-e200": (quick, {"batch_size": 64, "episodes_per_step": 200}),
        "v1-b64-la3e-4": (quick, {"batch_size": 64, "lr_actor": 3e-4}),
        "v1-b64-e400": (quick, b64e400),
        "v1-b64-e400-compile": (quick, b64e400),  # compile = "on"
        "v1-b64-e400-seeds5-9": (quick, b64e400),
        "v1-seeds5-9": (quick, {}),
        "v1-b64-e400-lrc5e-4": (quick, {**b64e400, "lr_critic": 5e-4}),
        "v1-b64-p2e400": (quick, {"batch_size": 64, "rollout_pass_episodes": 400}),
        "v1-b64-p1e400": (quick, {**b64e400, "rollout_pass_episodes": 300}),
        "v1-2v": (two_vehicle, {}),
        "v1-2v-norm": (two_vehicle, {"target_norm": "std"}),
        "v1-b64-p2e400-elu": (today, {"critic_activation": "elu"}),
        "v1-b64-p2e400-tanh": (today, {"critic_activation": "tanh"}),
        "v1-b64-p2e400-last1600": (today, {"last_step_episodes": 1600}),
        "v1-b64-p2e400-ou0.5": (today, ou),
        "v1-b64-p2e400-seeds5-9": (today, {}),
        "v1-b64-p2e400-seeds10-14": (today, {}),
        "v1-b64-p2e400-paired": (today, paired),
        "v1-b64-p2e400-paired-seeds5-9": (today, paired),
        "v1-b64-p2e400-paired-seeds10-14": (today, paired),
        "v1-b64-p2e400-paired-w0-seeds5-9": (today, {**paired, "pair_weight": 0.0}),
        "v1-b64-p2e400-paired-w0.3-seeds5-9": (today, {**paired, "pair_weight": 0.3}),
        "v1-b64-p2e400-paired-w10-seeds5-9": (today, {**paired, "pair_weight": 10.0}),
        "v1-b64-p2e400-paired-distinct": (
            today,
            {**paired, "actor_distinct_states": True, "critic_distinct_states": True},
        ),
    }
    vehicle4_linear = {  # the file's base and its named settings
        "v4lin-p6": (today, {}),
        "v4lin-pf2": (today, {}),
        "v4lin-p5": (today, {}),
        "v4lin-p6-p2e600": (today, {"rollout_pass_episodes": 600}),
        "v4lin-p6-a128": (today, {"actor_hidden": [128, 128]}),
        "v4lin-p6-elu": (today, {"critic_activation": "elu"}),
        "v4lin-p6-last1600": (today, {"last_step_episodes": 1600}),
        "v4lin-p6-ou0.5": (today, ou),
        "v4lin-p6-prepass": (now, {}),
        "v4lin-p5-prepass": (now, {}),
        "v4lin-p6-paired": (now, paired),
        "v4lin-pf2-paired": (today, paired),
        "v4lin-p5-paired": (today, paired),
    }
    for path in files:
        spec = load_spec(path)  # every field valid
        fh = spec.fhddpg_config().to_dict()
        named_seeds = re.search(r"-seeds(\d+)-\d+$", path.stem)  # else seeds 0-4
        first = int(named_seeds[1]) if named_seeds else 0
        seeds = list(range(first, first + 5))
        if path.stem.startswith("v1-"):
            assert spec.controlled == 1 and not spec.others, path.name
            assert list(spec.seeds) == seeds, path.name
            base, named = vehicle1[path.stem]
            expected = FHDDPGConfig.from_dict({**base, **named}).to_dict()
            assert fh == {**expected, "compile": fh["compile"]}, path.name
            continue
        if path.stem.startswith("v4lin-"):  # the linear platoon, the preset of today
            assert spec.controlled == 4 and not spec.others, path.name
            assert list(spec.seeds) == seeds, path.name
            base, named = vehicle4_linear[path.stem.rsplit("-seeds", 1)[0]]
            expected = FHDDPGConfig.from_dict({**base, **named}).to_dict()
            assert fh == expected, path.name
            continue
        assert spec.controlled == 4 and set(spec.others) == {"1", "2", "3", "5"}, path.name
        e600 = path.stem in ("p1-e600", "lrc3e-4-pass1-init-e600")
        episodes = 600 if e600 else quick["episodes_per_step"]  # pass 1
        assert fh["episodes_per_step"] == episodes, path.name
        assert fh["box"]["spacing_error"] == quick["box"]["spacing_error"], path.name


def test_platoon_runs_start_after_exactly_the_runs_they_drive_behind(tmp_path):
    from v2xplatoon.experiments.platoon import plan
    from v2xplatoon.experiments.presets import preset

    jobs = plan(tmp_path, preset("platoon", "quick")["spec"]).jobs()
    by_name = {j.name: j for j in jobs}
    assert len(by_name) == len(jobs) == 9
    for i, job in enumerate(jobs):
        behind = set(job.spec["others"].values())
        assert {by_name[n].out_dir for n in job.after} == behind, job.name
        assert all(jobs.index(by_name[n]) < i for n in job.after)  # priority order is valid
    assert by_name["vehicle4_P6"].after == tuple(f"vehicle{j}_P4" for j in (1, 2, 3, 5))
    assert by_name["vehicle4_linear"].after == ()


def test_every_published_preset_is_scored_on_the_test_seed():
    """Published tables come from the test seed, never the validation seed (docs/seeds.md)."""
    from v2xplatoon.experiments.channel_exp import channel_jobs
    from v2xplatoon.experiments.presets import PRESETS
    from v2xplatoon.seeds import TEST_SEED

    for scenario, presets in PRESETS.items():
        for name, p in presets.items():
            assert p["spec"]["eval_seed"] == TEST_SEED, (scenario, name)
    jobs = channel_jobs(Path("/nonexistent"), "quick")
    assert {TrainSpec.from_dict(j.spec).eval_seed for j in jobs} == {TEST_SEED}
    assert all(len(TrainSpec.from_dict(j.spec).seeds) >= 5 for j in jobs)


def test_best_linear_behind_the_trained_predecessors(platoon_smoke, capsys):
    """analyze best-linear: one row per SSDP and seed, fitted on the validation seed,
    scored on the run's test episodes; P6 (it sees vehicle 5) is left out."""
    from v2xplatoon.seeds import VALIDATION_SEED

    out = platoon_smoke
    assert main(["analyze", "best-linear", str(out), "--fit-episodes", "40"]) == 0
    with (out / "voi_trained.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert {r["ssdp"] for r in rows} == {"P4", "PF2", "PLF", "TPF", "TPLF", "P5"}
    assert {r["seed"] for r in rows} == {"0", "1"}
    assert {int(r["fit_seed"]) for r in rows} == {VALIDATION_SEED}
    assert {int(r["test_seed"]) for r in rows} != {VALIDATION_SEED}
    table6 = {r["name"]: r for r in csv.DictReader((out / "table6.csv").open())}
    p4 = [float(r["fhddpg"]) for r in rows if r["ssdp"] == "P4"]
    assert np.mean(p4) == pytest.approx(float(table6["P4"]["average"]), abs=1e-9)
    md = (out / "voi_trained.md").read_text()
    assert "best linear - P4" in md and not table_problems(md)
    assert main(["analyze", "best-linear", str(out), "--fit-episodes", "0"]) == 2


def test_step_curves_follow_the_steps_the_preset_names(two_vehicle_smoke):
    """fig4_step_curves.csv: one row per member and evaluation of step 5 (smoke preset), the
    last point equal to the member's finished policy from the same states."""
    rows = list(csv.DictReader((two_vehicle_smoke / "fig4_step_curves.csv").open()))
    assert {r["step"] for r in rows} == {"5"}
    assert {(r["ssdp"], r["seed"]) for r in rows} == {
        (s, str(seed)) for s in ("P1", "P2", "P3") for seed in range(5)
    }
    assert len({r["lqr"] for r in rows}) == 1  # the same LQR states for every member
    assert (two_vehicle_smoke / "fig4_step_curves.png").stat().st_size > 0


def test_return_to_go_is_the_tail_of_the_whole_episode():
    from v2xplatoon.control.lqr import default_controllers
    from v2xplatoon.sim.evaluation import return_to_go, test_leader_inputs
    from v2xplatoon.sim.leader import GaussianLeader
    from v2xplatoon.sim.params import paper_platoon
    from v2xplatoon.sim.rollout import rollout

    p = paper_platoon()
    ctrls = default_controllers(p)
    inputs = test_leader_inputs(GaussianLeader(), 8, p.horizon, 3)
    traj = rollout(p, ctrls, inputs)
    for k in (0, 37, p.horizon - 1):
        tail = traj.rewards[k:, :, 4].sum(axis=0)
        got = return_to_go(p, ctrls, 4, inputs, k, traj.state_at(k))
        np.testing.assert_allclose(got, tail, rtol=1e-12, atol=1e-15)
    with pytest.raises(ValueError, match="start"):
        return_to_go(p, ctrls, 4, inputs, p.horizon, traj.state_at(0))


def test_curve_steps_are_checked():
    with pytest.raises(ValueError, match="curve_steps: needs decision steps in 0..98"):
        TrainSpec.from_dict({"curve_steps": [99]})
    with pytest.raises(ValueError, match="unique"):
        TrainSpec.from_dict({"curve_steps": [3, 3]})
    assert "curve_steps" not in TrainSpec().to_dict()  # old records keep their bytes
    assert TrainSpec.from_dict({"curve_steps": [4]}).to_dict()["curve_steps"] == [4]


def test_interrupted_run_keeps_the_learning_curves_of_finished_steps(tmp_path):
    """curve_steps: a run stopped after step 5 and resumed writes the same step_curves.csv as
    one that ran through; training is the same as without curves."""
    spec = {**TINY, "curve_steps": [5, 1]}
    full, cut, plain = tmp_path / "full", tmp_path / "cut", tmp_path / "plain"
    train_run(spec, full)
    with pytest.raises(_Stop):
        train_run(spec, cut, progress=_stop_after(2))  # steps 6 and 5 done
    assert {r["step"] for r in read_rows(RunFolder(cut).step_curves)} == {"5"}
    train_run(spec, cut)
    assert RunFolder(cut).step_curves.read_bytes() == RunFolder(full).step_curves.read_bytes()
    rows = read_rows(RunFolder(full).step_curves)
    assert {(r["step"], r["episode"]) for r in rows} == {
        (k, e) for k in ("5", "1") for e in ("6", "12")
    }
    train_run(TINY, plain)
    assert (plain / "eval_returns.csv").read_bytes() == (full / "eval_returns.csv").read_bytes()


def test_the_ablation_chooses_on_the_validation_seed():
    from v2xplatoon.experiments.ablation import ablation_base
    from v2xplatoon.seeds import VALIDATION_SEED

    for name in ("smoke", "quick"):
        assert ablation_base(name)["eval_seed"] == VALIDATION_SEED

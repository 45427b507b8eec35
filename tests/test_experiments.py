"""End-to-end: resumable runs, the smoke reproductions, analysis and report from their files."""

import csv
import json

import pytest

from v2xplatoon.cli import main
from v2xplatoon.runs.train import TrainSpec, load_policies, load_spec, train_run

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


def _bytes(folder, name):
    return (folder / name).read_bytes()


def test_interrupted_run_resumes_to_identical_results(tmp_path):
    full, cut = tmp_path / "full", tmp_path / "cut"
    train_run(TINY, full)
    with pytest.raises(_Stop):
        train_run(TINY, cut, progress=_stop_after(3))
    assert len(list((cut / "checkpoints").glob("step_*.pt"))) == 3
    assert not (cut / "eval.json").exists()
    train_run(TINY, cut)
    for name in ("eval_returns.csv", "q_scatter.csv", "trajectory.csv", "convergence.csv"):
        assert _bytes(full, name) == _bytes(cut, name), name
    a, b = load_policies(full), load_policies(cut)
    for key in a:
        for (wa, _), (wb, _) in zip(a[key].actor, b[key].actor, strict=True):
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


def test_rerun_of_finished_reproduction_trains_nothing(two_vehicle_smoke, capsys):
    before = (two_vehicle_smoke / "table3.csv").read_bytes()
    assert (
        main(
            [
                "reproduce",
                "two-vehicle",
                "--preset",
                "smoke",
                "--out",
                str(two_vehicle_smoke),
                "--quiet",
                "--backend",
                "serial",
            ]
        )
        == 0
    )
    assert (two_vehicle_smoke / "table3.csv").read_bytes() == before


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


def test_platoon_smoke_end_to_end_and_value_of_information(tmp_path, capsys):
    assert (
        main(["reproduce", "platoon", "--preset", "smoke", "--out", str(tmp_path), "--quiet"]) == 0
    )
    with (tmp_path / "table6.csv").open() as fh:
        names = [r["name"] for r in csv.DictReader(fh)]
    assert names[:7] == ["P4", "PF2", "PLF", "TPF", "TPLF", "P5", "P6"]
    assert "LQR (P4), trained predecessors" in names
    assert (
        main(
            [
                "analyze",
                "value-of-information",
                str(tmp_path),
                "--episodes",
                "30",
                "--shuffles",
                "1",
                "--methods",
                "gaussian,histogram",
            ]
        )
        == 0
    )
    with (tmp_path / "fig7_kl.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert {r["pm"] for r in rows} == {"P4", "PF2", "PLF", "TPF", "TPLF"}
    assert (tmp_path / "fig7_kl.png").exists()


def test_analysis_without_trained_vehicles_says_what_is_missing(tmp_path, capsys):
    assert main(["analyze", "value-of-information", str(tmp_path)]) == 2
    assert "lacks trained vehicles [1, 2, 3]" in capsys.readouterr().err

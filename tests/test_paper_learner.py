"""``reproduce paper-learner``: the plan, the table's columns, resuming."""

import csv
from pathlib import Path

import numpy as np
import pytest

from v2xplatoon.experiments import paper_learner as pl
from v2xplatoon.runs.spec import TrainSpec
from v2xplatoon.seeds import TEST_SEED, VALIDATION_SEED


def test_plan_trains_the_chain_before_vehicle_4_and_evaluates_on_the_test_seed(tmp_path):
    runs = pl.plan(tmp_path, {"fhddpg": {"episodes_per_step": 1000}}, [[0, 1], [2]])
    names = [j.name for j in runs.jobs()]
    assert names[:2] == ["vehicle4_P4-P5_lqr_s0-1", "vehicle4_P4-P5_lqr_s2"]
    for chain, v4 in zip(runs.chain, runs.trained, strict=True):
        assert [TrainSpec.from_dict(j.spec).controlled for j in chain] == [1, 2, 3]
        assert v4.after == tuple(Path(j.out_dir).name for j in chain)
        assert names.index(v4.name) > max(names.index(j.name) for j in chain)
    for job in runs.jobs():
        spec = TrainSpec.from_dict(job.spec)
        assert spec.eval_seed == TEST_SEED != VALIDATION_SEED
        cfg = spec.fhddpg_config()
        assert (cfg.episodes_per_step, cfg.actor_hidden, cfg.sampling) == (
            1000,
            (400, 300, 100),
            "replay",
        )
        assert (cfg.exploration, cfg.start_states, cfg.weight_transfer) == ("ou", "box", False)


def test_paper_preset_keeps_table_2_but_e():
    base, groups = pl._preset("paper", None)
    assert base == {"fhddpg": {"episodes_per_step": 1000}} and groups == [[0, 1, 2, 3, 4]]
    with pytest.raises(ValueError, match="preset: unknown preset 'quick'"):
        pl._preset("quick", None)


def test_smoke_writes_the_table_and_resumes(tmp_path):
    out = tmp_path / "pl"
    pl.reproduce_paper_learner(out, "smoke", backend="serial", quiet=True)
    with open(out / "table.csv") as f:
        rows = list(csv.DictReader(f))
    head = ["ssdp", "predecessors", "episodes_per_step", "seeds", "average", "std_err"]
    assert list(rows[0])[:6] == head
    assert list(rows[0])[6:] == ["optimum", "paper", "run1", "run2", "run3"]
    assert [(r["ssdp"], r["predecessors"]) for r in rows] == [
        ("P4", "lqr"),
        ("P5", "lqr"),
        ("P4", "trained"),
        ("P5", "trained"),
    ]
    for r in rows:
        runs = np.array([float(r[f"run{i}"]) for i in (1, 2, 3)])
        assert float(r["average"]) == pytest.approx(runs.mean())
        assert float(r["std_err"]) == pytest.approx(runs.std(ddof=1))
        assert r["seeds"] == "3" and r["episodes_per_step"] == "12"
    assert float(rows[0]["paper"]) == -0.1179 and float(rows[1]["paper"]) == -0.1040
    assert "Paired P5 - P4 across seeds" in (out / "table.md").read_text()
    conv = (out / "fig4_convergence.csv").read_text()
    assert "P5, trained predecessors" in conv and (out / "fig4_convergence.png").stat().st_size
    before = {p.name: p.read_bytes() for p in out.glob("*.csv")}
    pl.reproduce_paper_learner(out, "smoke", backend="serial", quiet=True)  # all finished
    assert {p.name: p.read_bytes() for p in out.glob("*.csv")} == before


def test_the_linear_contrast_is_written_while_the_chain_still_trains(tmp_path):
    out = tmp_path / "pl"
    base, groups = pl._preset("smoke", None)
    runs = pl.plan(out, base, groups)
    assert pl.write_results(out, runs) == {}  # nothing finished: nothing written
    assert not (out / "table.csv").exists()
    from v2xplatoon.runs.backends import run_jobs

    run_jobs(runs.linear, backend="serial")
    status = pl.training_status(runs)
    assert status["lqr"] == [] and len(status["trained"]) == 8  # 2 groups x (3 chain + v4)
    assert status["trained"][0] == "vehicle1_P4_s0-1: 0/5 steps"
    pl.write_results(out, runs)
    with open(out / "table.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["ssdp"], r["predecessors"]) for r in rows] == [("P4", "lqr"), ("P5", "lqr")]
    md = (out / "table.md").read_text()
    assert "Still training (trained predecessors): vehicle1_P4_s0-1: 0/5 steps" in md
    assert "lqr predecessors" in md and "trained predecessors [" not in md
    conv = (out / "fig4_convergence.csv").read_text()
    assert "P5, lqr predecessors" in conv and "trained predecessors" not in conv

"""Progress bars of long commands go to stderr only: the results and --json stdout are
the same with and without them."""

import json

import numpy as np

from v2xplatoon.cli import main
from v2xplatoon.control.registry import make_task_controller
from v2xplatoon.runs.progress import rollout_progress
from v2xplatoon.scenarios import make_task
from v2xplatoon.sim.evaluation import evaluate_task


def test_rollout_bars_count_steps_and_leave_the_numbers_alone(capsys):
    task = make_task("platoon")
    ctrl = make_task_controller("lqr", task, 1.0)
    plain = evaluate_task(task, ctrl, episodes=3, seed=5).trajectory
    assert capsys.readouterr().err == ""
    with rollout_progress("test", min_steps=1):
        barred = evaluate_task(task, ctrl, episodes=3, seed=5).trajectory
    err = capsys.readouterr().err
    horizon = task.params.horizon
    assert f"{horizon}/{horizon}" in err and "test" in err
    for name in ("spacing_error", "velocity", "inputs", "rewards", "min_gap"):
        assert np.array_equal(getattr(plain, name), getattr(barred, name)), name
    with rollout_progress("test"):  # shorter than LONG_ROLLOUT: no bar
        evaluate_task(task, ctrl, episodes=3, seed=5)
    assert capsys.readouterr().err == ""


def test_evaluate_profile_shows_a_bar_unless_quiet_and_prints_the_same_json(tmp_path, capsys):
    f = tmp_path / "cruise.csv"
    f.write_text("time_s,speed_mps\n0,10\n60,14\n150,14\n")  # 1500 steps of 0.1 s
    argv = ["evaluate", "--controller", "lqr", "--leader-profile", str(f), "--json"]
    assert main(argv) == 0
    loud = capsys.readouterr()
    assert main([*argv, "--quiet"]) == 0
    quiet = capsys.readouterr()
    assert "1500/1500" in loud.err and quiet.err == ""
    a, b = json.loads(loud.out), json.loads(quiet.out)
    assert a["steps"] == 1500
    a.pop("wall_s"), b.pop("wall_s")
    assert a == b


def test_report_shows_a_bar_unless_quiet_and_writes_the_same_files(tmp_path, capsys):
    (tmp_path / "runs" / "a").mkdir(parents=True)
    (tmp_path / "table.md").write_text("| x | y |\n|---|---|\n| 1 | 2 |\n")
    (tmp_path / "runs" / "a" / "config.json").write_text(json.dumps({"seed": 1}))
    assert main(["report", str(tmp_path), "--quiet"]) == 0
    quiet = capsys.readouterr()
    files = {p: (tmp_path / p).read_bytes() for p in ("report.md", "report.html")}
    assert main(["report", str(tmp_path)]) == 0
    loud = capsys.readouterr()
    assert quiet.err == "" and "2/2" in loud.err and "file" in loud.err
    assert loud.out == quiet.out
    assert {p: (tmp_path / p).read_bytes() for p in files} == files

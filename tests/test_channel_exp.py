"""``v2xplatoon reproduce channel`` on a tiny grid: files, tables, safety, the reading."""

import csv
import math

import numpy as np
import pytest

from markdown_tables import table_problems
from v2xplatoon.cli import main
from v2xplatoon.experiments import channel_exp
from v2xplatoon.experiments.channel_exp import ChannelPoint
from v2xplatoon.experiments.channel_render import readings


@pytest.fixture(scope="module")
def channel_smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("channel")
    saved = channel_exp.CHANNEL_PRESETS["smoke"]
    channel_exp.CHANNEL_PRESETS["smoke"] = {
        **saved,
        "seeds": [0],
        "channels": [ChannelPoint(1.0), ChannelPoint(0.6, 1)],
        "ss_delays": [0, 2],
    }
    try:
        assert (
            main(
                [
                    "reproduce",
                    "channel",
                    "--preset",
                    "smoke",
                    "--out",
                    str(out),
                    "--backend",
                    "serial",
                    "--quiet",
                ]
            )
            == 0
        )
    finally:
        channel_exp.CHANNEL_PRESETS["smoke"] = saved
    return out


def test_channel_smoke_writes_every_file(channel_smoke):
    for name in (
        "channel.csv",
        "channel.md",
        "fig_channel_return.png",
        "references.csv",
        "string_stability.csv",
        "string_stability.md",
    ):
        assert (channel_smoke / name).stat().st_size > 0, name
    rows = list(csv.DictReader(open(channel_smoke / "channel.csv")))
    trained = {(r["channel"], r["ssdp"]) for r in rows if r["controller"].startswith("FH-DDPG")}
    assert {s for _, s in trained} == set(channel_exp.CHANNEL_SSDPS)
    assert {c for c, _ in trained} == {"q1_d0_b1", "q0.6_d1_b1"}
    for r in rows:  # safety in every row
        assert float(r["min_gap"]) > 0 and int(r["collisions"]) >= 0
        assert float(r["min_gap_vehicle"]) >= float(r["min_gap"])
        if r["ssdp"] != "P1":
            assert float(r["diff_low"]) <= float(r["diff_p1"]) <= float(r["diff_high"])
    exact = [r for r in rows if r["exact"]]
    assert [r["channel"] for r in exact] == ["q1_d0_b1"]  # fixed delay, no loss only
    for channel in ("q1_d0_b1", "q0.6_d1_b1"):  # optimal-linear P4 paired with its own P1
        ref = {r["controller"]: r for r in rows if r["channel"] == channel}
        p4, p1 = ref["optimal-linear (P4)"], ref["optimal-linear (P1)"]
        assert p1["diff_p1"] == "" and ref["LQR (P1)"]["diff_p1"] == ""
        assert math.isclose(
            float(p4["diff_p1"]), float(p4["mean"]) - float(p1["mean"]), abs_tol=1e-12
        )


def test_channel_markdown_tables_are_well_formed(channel_smoke):
    for name in ("channel.md", "string_stability.md"):
        assert table_problems((channel_smoke / name).read_text()) == [], name
    text = (channel_smoke / "channel.md").read_text()
    assert "## Reading" in text and "**P4**" in text


def test_perfect_channel_references_equal_no_channel(channel_smoke):
    from v2xplatoon.control.lqr import lqr_controller
    from v2xplatoon.experiments.presets import preset
    from v2xplatoon.runs.spec import TrainSpec
    from v2xplatoon.scenarios import make_task
    from v2xplatoon.sim.evaluation import evaluate_task

    spec = TrainSpec.from_dict(
        {**preset("platoon", "smoke")["spec"], "scenario": "platoon", "ssdps": ["P4"], "vehicle": 4}
    )
    p = spec.platoon_params()
    res = evaluate_task(
        make_task("platoon", ssdp="P4", params=p),
        lqr_controller(p, 4, "P4"),
        spec.eval_episodes,
        spec.eval_seed,
    )
    rows = [
        r
        for r in csv.DictReader(open(channel_smoke / "references.csv"))
        if r["channel"] == "q1_d0_b1" and r["controller"] == "LQR (P4)"
    ]
    assert [float(r["return"]) for r in rows] == res.returns.tolist()


def test_reading_finds_where_information_stops_paying():
    def row(q, d, diff, low):
        return {
            "controller": "FH-DDPG (P4)",
            "ssdp": "P4",
            "age": "off",
            "delivery": q,
            "delay": d,
            "burst": 1.0,
            "diff_p1": diff,
            "diff_low": low,
            "diff_high": diff + 1,
        }

    rows = [
        row(1.0, 0, 0.02, 0.01),
        row(0.9, 0, 0.01, 0.001),
        row(0.7, 0, 0.0, -0.01),
        row(0.5, 0, -0.01, -0.02),
        row(1.0, 3, -0.01, -0.02),
    ]
    (text,) = readings(rows, ["P1", "P4"])
    assert "stops paying from delivery 0.7 on" in text and "stops paying from delay 3 on" in text


def test_string_stability_table_values(channel_smoke):
    rows = list(csv.DictReader(open(channel_smoke / "string_stability.csv")))
    h = {(int(r["delay"]), int(r["vehicle"])): float(r["min_time_gap"]) for r in rows}
    assert all(math.isfinite(v) for v in h.values())
    assert h[2, 1] > h[0, 1]


def test_bad_preset_is_an_error(tmp_path, capsys):
    assert main(["reproduce", "channel", "--preset", "paper", "--out", str(tmp_path)]) == 2
    assert "unknown preset" in capsys.readouterr().err


def test_a_colliding_controller_is_marked():
    from markdown_tables import table_problems as problems
    from v2xplatoon.experiments.channel_render import channel_markdown

    row = {
        "controller": "FH-DDPG (P4)",
        "ssdp": "P4",
        "age": "off",
        "delivery": 0.5,
        "delay": 0,
        "burst": 1.0,
        "runs": 1,
        "mean": -1.0,
        "ci_low": -1.1,
        "ci_high": -0.9,
        "diff_p1": "",
        "diff_low": "",
        "diff_high": "",
        "min_gap_vehicle": -0.5,
        "collisions_vehicle": 3,
        "min_gap": -0.5,
        "collisions": 3,
        "exact": "",
    }
    text = channel_markdown([row], "smoke", ["P1", "P4"])
    assert "FH-DDPG (P4) **collides**" in text and "| 3 / 3 |" in text
    assert problems(text) == []


def test_seed_differences_pair_each_run_with_p1_of_its_seed():
    from v2xplatoon.experiments.channel_exp import seed_differences
    from v2xplatoon.experiments.channel_render import seeds_markdown

    returns = {
        ("P1", 0): np.array([-1.0, -3.0]),  # mean -2
        ("P1", 1): np.array([-4.0, -4.0]),
        ("P4", 0): np.array([-1.0, -1.0]),  # +1 over seed 0's P1
        ("P4", 1): np.array([-5.0, -5.0]),  # -1 under seed 1's P1
        ("P4", 2): np.array([0.0, 0.0]),  # no P1 run of seed 2: left out
    }
    diffs = seed_differences(returns)
    assert diffs == {"P4": [{"seed": 0, "diff_p1": 1.0}, {"seed": 1, "diff_p1": -1.0}]}
    rows = [{"channel": "q1_d0_b1", "ssdp": "P4", "age": "off", **d} for d in diffs["P4"]]
    text = "\n".join(seeds_markdown(rows))
    assert "2 differences, 1 of them negative" in text
    assert "| q1_d0_b1 | P4 | off | +1.0000, -1.0000 | 2.0000 |" in text
    assert seeds_markdown([]) == []


def test_channel_figure_axis_spans_the_learned_controllers_and_the_optima():
    from v2xplatoon.experiments.plots import channel_focus

    def row(controller: str, low: float, high: float) -> dict[str, str]:
        return {"controller": controller, "ci_low": str(low), "ci_high": str(high)}

    rows = [
        row("FH-DDPG (P4)", -0.110, -0.108),
        row("optimal-linear (P4)", -0.107, -0.106),
        row("CACC (P4)", -0.40, -0.30),
    ]
    low, high = channel_focus(rows, pad=0.1)
    assert (low, high) == pytest.approx((-0.1104, -0.1056))
    assert channel_focus(rows[2:], pad=0.0) == (-0.40, -0.30)  # nothing learned: all rows


def test_quick_grid_trains_the_platoon_quick_learner(tmp_path):
    from v2xplatoon.experiments.presets import preset

    platoon = preset("platoon", "quick")["spec"]["fhddpg"]
    for job in channel_exp.channel_jobs(tmp_path, "quick"):
        assert job.spec["fhddpg"] == platoon
    assert platoon["batch_size"] == 64 and platoon["rollout_pass_episodes"] == 400
    over = channel_exp.channel_jobs(tmp_path, "quick", {"batch_size": None, "lr_critic": 5e-4})
    fh = over[0].spec["fhddpg"]
    assert "batch_size" not in fh and fh["lr_critic"] == 5e-4


def test_fallback_only_on_burst_channels_and_rows_pair_with_hold(channel_smoke):
    from v2xplatoon.control.fallback import FallbackConfig
    from v2xplatoon.experiments.channel_render import fallback_markdown
    from v2xplatoon.runs.folder import run_dir
    from v2xplatoon.runs.spec import read_spec

    assert not (channel_smoke / "fallback.csv").exists()  # no bursts in this grid
    assert "Fallback" not in (channel_smoke / "channel.md").read_text()
    grid = [ChannelPoint(1.0), ChannelPoint(0.7), ChannelPoint(0.7, 0, 5.0)]
    assert channel_exp.fallback_points(grid) == [ChannelPoint(0.7, 0, 5.0)]
    point = ChannelPoint(0.6, 1)
    folder = run_dir(channel_smoke, point.slug)
    cfg = FallbackConfig(age=1, back=2)  # a delay of 1 step: stale at the first loss
    rows = channel_exp.fallback_rows(read_spec(folder), folder, point, cfg)
    names = [(r["controller"], r["age"], r["onboard"]) for r in rows]
    assert names[:3] == [
        ("LQR (P4)", "off", "ACC"),
        ("LQR (P4)", "off", "LQR (P1)"),
        ("CACC (P4)", "off", "ACC"),
    ]
    trained = {(c, a) for c, a, o in names[3:] if o == "FH-DDPG (P1)"}
    assert trained == {
        (f"FH-DDPG ({s})", a) for s in ("P4", "PLF", "TPF", "P5") for a in ("on", "off")
    }
    for r in rows:
        assert math.isclose(r["diff_hold"], r["mean"] - r["hold_mean"], abs_tol=1e-12)
        assert r["diff_low"] <= r["diff_hold"] <= r["diff_high"]
        assert 0 < r["onboard_fraction"] < 1 and r["runs"] == 1
    text = fallback_markdown(rows, cfg)
    assert table_problems(text) == [] and text.count("\n| q0.6_d1_b1 |") == len(rows)

"""The emergency-braking campaign: its metrics on hand-made trajectories, the divergence
rule, the scenarios and platoons, and the campaign end to end (docs/emergency-braking.md)."""

from __future__ import annotations

import csv
import math
from types import SimpleNamespace

import numpy as np
import pytest

from markdown_tables import table_problems
from v2xplatoon.cli import main
from v2xplatoon.experiments.emergency_braking_metrics import braking_metrics
from v2xplatoon.sim.metrics import DIVERGENCE_BOUND, diverged
from v2xplatoon.sim.params import paper_platoon, two_vehicle


def _two_vehicle_traj(gap, v_follower, acc_follower, interventions=None):
    """A hand-made two-vehicle trajectory: the leader at 10 m/s from 100 m, the follower
    ``gap`` [m] (K+1,) behind its rear bumper (length 4 m)."""
    gap = np.asarray(gap, dtype=np.float64)
    steps = gap.size
    lead_pos = 100.0 + np.arange(steps) * 1.0
    pos = np.stack([lead_pos, lead_pos - 4.0 - gap], axis=1)[:, None, :]  # (K+1, 1, 2)
    vel = np.stack([np.full(steps, 10.0), np.asarray(v_follower, float)], axis=1)[:, None, :]
    acc = np.stack([np.zeros(steps), np.asarray(acc_follower, float)], axis=1)[:, None, :]
    zeros = np.zeros_like(pos)
    rewards = np.full((steps - 1, 1, 2), -0.01)
    traj = SimpleNamespace(
        position=pos,
        velocity=vel,
        acc=acc,
        spacing_error=zeros + np.array([0.0, 1.0]),
        speed_error=zeros,
        inputs=np.zeros((steps - 1, 1, 2)),
        rewards=rewards,
    )
    if interventions is not None:
        traj.interventions = np.asarray(interventions, dtype=np.float64)
    return traj


def test_braking_metrics_on_a_hand_made_stop():
    p = two_vehicle()
    # gap 5, 4, 2, -0.5 m (a collision at step 3) then 3 m; speeds and accelerations known
    traj = _two_vehicle_traj(
        gap=[5.0, 4.0, 2.0, -0.5, 3.0],
        v_follower=[10.0, 8.0, 4.0, 0.5, 0.0],
        acc_follower=[0.0, -2.0, -2.6, -1.0, 0.0],
    )
    m = braking_metrics(traj, p)
    assert m["min_gap"][0, 0] == -0.5 and m["collision"][0, 0] == 1.0
    # time gap over v >= 1 m/s only: 5/10, 4/8, 2/4 -> 0.5 s (the 0.5 m/s step is skipped)
    assert m["min_time_gap"][0, 0] == pytest.approx(0.5)
    assert m["strongest_decel"][0, 0] == -2.6
    assert m["jerk_max"][0, 0] == pytest.approx(20.0)  # |-2 - 0| / 0.1 and |-1 + 2.6| / 0.1
    assert m["min_speed"][0, 0] == 0.0
    assert m["return"][0, 0] == pytest.approx(-0.04)
    assert m["interventions"][0, 0] == 0  # recorded without a filter


def test_braking_metrics_stop_at_each_episodes_own_length_and_count_interventions():
    p = two_vehicle()
    iv = np.zeros((4, 1, 2))
    iv[1, 0, 1], iv[3, 0, 1] = 0.7, 1.2  # the second one after the episode's end
    traj = _two_vehicle_traj(
        gap=[5.0, 4.0, 3.0, -1.0, -2.0],
        v_follower=[10.0, 9.0, 8.0, 7.0, 6.0],
        acc_follower=[0.0, -1.0, -1.0, -1.0, -2.6],
        interventions=iv,
    )
    m = braking_metrics(traj, p, lengths=[2])  # states 0..2, inputs 0..1
    assert m["min_gap"][0, 0] == 3.0 and m["collision"][0, 0] == 0.0
    assert m["strongest_decel"][0, 0] == -1.0
    assert m["interventions"][0, 0] == 1 and m["intervention_max"][0, 0] == 0.7
    assert m["intervention_sum"][0, 0] == pytest.approx(0.7)
    assert m["return"][0, 0] == pytest.approx(-0.02)
    with pytest.raises(ValueError, match="lengths"):
        braking_metrics(traj, p, lengths=[5])


def test_the_divergence_rule():
    ok = {"return": [[-0.3, -0.2]], "spacing_max": [[2.0, 3.0]], "min_gap": [[-0.6, 1.0]]}
    assert not diverged(ok)[0]  # a collision is not a divergence
    far = {**ok, "spacing_max": [[2.0, DIVERGENCE_BOUND + 1.0]]}
    through = {**ok, "min_gap": [[-DIVERGENCE_BOUND - 1.0, 1.0]]}
    nan = {**ok, "return": [[math.nan, -0.2]]}
    infinite = {**ok, "spacing_max": [[math.inf, 1.0]]}
    assert [bool(diverged(m)[0]) for m in (far, through, nan, infinite)] == [True] * 4
    # only the names present are judged; several episodes at once
    assert diverged({"min_gap": [[-161.0], [7.1]]}).tolist() == [True, False]
    with pytest.raises(ValueError, match="at least one"):
        diverged({"jerk_max": [[1.0]]})


def test_scenarios_and_the_wide_lag_platoon():
    from v2xplatoon.experiments.emergency_braking import (
        EB_PRESETS,
        STAND_SECONDS,
        WIDE_LAG_TAU,
        BrakeScenario,
        scenarios,
        wide_lag_platoon,
    )

    sc = scenarios(EB_PRESETS["quick"], -2.6)
    assert [s.name for s in sc][:2] == ["brake-v10-a1", "brake-v10-a2"]
    assert sc[-1].name == "stop-go-v20-a2.6" and sc[-1].restart
    stop = BrakeScenario(30.0, -1.0).profile()
    assert stop.duration == pytest.approx(10.0 + 30.0 + STAND_SECONDS, abs=0.11)
    assert stop.speed[-1] == 0.0 and stop.speed.max() == 30.0
    go = BrakeScenario(20.0, -2.6, restart=True).profile()
    assert go.speed[-1] == pytest.approx(20.0)
    with pytest.raises(ValueError, match="below u_min"):
        scenarios({**EB_PRESETS["smoke"], "levels": [-3.0]}, -2.6)
    with pytest.raises(ValueError, match="levels"):
        BrakeScenario(20.0, 1.0)
    wide = wide_lag_platoon(paper_platoon())
    assert wide.driveline_tau == WIDE_LAG_TAU and wide.name == "platoon-wide-lag"
    assert wide.time_gap == paper_platoon().time_gap


def test_stacked_drives_keep_each_start_and_length():
    from v2xplatoon.experiments.emergency_braking import BrakeScenario, stack_drives
    from v2xplatoon.sim.profiles import derive_leader_inputs

    p = paper_platoon()
    drives = [derive_leader_inputs(BrakeScenario(v, -2.6).profile(), p) for v in (10.0, 30.0)]
    batch = stack_drives(p, drives, 3)
    assert batch.inputs.shape == (6, drives[1].horizon)
    assert batch.lengths.tolist() == [drives[0].horizon] * 3 + [drives[1].horizon] * 3
    assert batch.initial.velocity[:, 0].tolist() == [10.0] * 3 + [30.0] * 3
    assert np.all(batch.initial.spacing_error == 0.0)
    assert batch.episode.tolist() == [0, 1, 2, 0, 1, 2]
    assert np.all(batch.inputs[0, drives[0].horizon :] == 0.0)


def _stand_in_fh(params):
    """Stationary clipped LQR(P4) in the place of FH-DDPG policies (they act on P4 and
    accept any ``k``): the campaign's plumbing without training."""
    from v2xplatoon.control.deploy import stationary_lqr_controller

    return {0: {j: stationary_lqr_controller(params, j) for j in range(1, 6)}}


def test_campaign_files_end_to_end_with_stand_in_policies(tmp_path):
    from v2xplatoon.experiments.emergency_braking import (
        DEFAULT_SAFETY,
        EB_PRESETS,
        campaign_files,
    )
    from v2xplatoon.runs.spec import TrainSpec

    spec = TrainSpec.from_dict(
        {"scenario": "platoon", "params": {"horizon": 10}, "eval_episodes": 4, "seeds": [0]}
    )
    # one scenario, one lossy run, the cycles cut to 10 s: the plumbing, quickly
    settings = {**EB_PRESETS["smoke"], "stop_and_go": [], "channel_episodes": 1}
    settings["cycle_seconds"] = 10.0
    context = {"preset": "smoke", "platoon_dir": "stand-in", "k_mean": {"0": -0.1}}
    summary = campaign_files(
        tmp_path, spec, _stand_in_fh(spec.platoon_params()), 0, settings, DEFAULT_SAFETY, context
    )
    for name in (
        "campaign.csv",
        "campaign_summary.csv",
        "campaign_totals.csv",
        "safety_cost_gaussian.csv",
        "safety_cost_cycles.csv",
        "series_worst.csv",
        "fig_worst.png",
        "emergency_braking.md",
        "reaction_bound.csv",
    ):
        assert (tmp_path / name).stat().st_size > 0, name
    with (tmp_path / "campaign.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    # 2 platoons x (1 perfect + 1 lossy run) x 4 controllers x 2 filter settings
    assert len(rows) == 2 * 2 * 4 * 2
    assert {r["filter"] for r in rows} == {"off", "on"}
    with_filter = [r for r in rows if r["filter"] == "on"]
    # the guaranteed filter (brake=full): no collision anywhere, the controllers alone collide
    assert all(r["collided"] == "0" for r in with_filter)
    assert any(r["collided"] == "1" for r in rows if r["filter"] == "off")
    assert any(int(r["interventions"]) > 0 for r in with_filter)
    assert all(float(r["min_speed"]) >= 0.0 for r in rows)  # standstill_mode = "hold"
    assert all(r["interventions"] == "0" for r in rows if r["filter"] == "off")
    md = (tmp_path / "emergency_braking.md").read_text()
    assert table_problems(md) == []
    assert "no run collided" in md and "outside their training distribution" in md
    assert "Stops from formation, paper platoon" in md and "what any controller can do" in md
    assert "h = -1.37 m for follower 1" in md  # the paper's start is not certified
    assert "The latched filter leaves every follower" in md
    assert len(summary) == 2 * 1 * 2 * 4 * 2  # platoon x scenario x channel x controller x filter


@pytest.mark.slow
def test_reproduce_emergency_braking_smoke(tmp_path):
    out = tmp_path / "eb"
    argv = ["reproduce", "emergency-braking", "--preset", "smoke", "--out", str(out)]
    assert main([*argv, "--backend", "serial", "--quiet"]) == 0
    md = (out / "emergency_braking.md").read_text()
    assert table_problems(md) == []
    assert (out / "provenance.json").exists() and (out / "fig_worst.png").exists()
    with (out / "campaign_totals.csv").open() as fh:
        totals = list(csv.DictReader(fh))
    assert {r["controller"] for r in totals} == {"FH-DDPG", "LQR", "MPC", "CACC"}
    assert all(r["collided_runs"].startswith("0/") for r in totals if r["filter"] == "on")
    # the trained platoon folder is reused: no training the second time, the same bytes
    again = tmp_path / "again"
    argv2 = ["reproduce", "emergency-braking", "--preset", "smoke", "--out", str(again)]
    assert main([*argv2, "--platoon-dir", str(out / "platoon"), "--quiet"]) == 0
    assert not (again / "platoon").exists()
    for name in ("campaign.csv", "safety_cost_gaussian.csv", "safety_cost_cycles.csv"):
        assert (again / name).read_bytes() == (out / name).read_bytes(), name


def test_unknown_preset_is_a_clear_error(tmp_path, capsys):
    argv = ["reproduce", "emergency-braking", "--preset", "paper", "--out", str(tmp_path / "o")]
    assert main([*argv, "--quiet"]) == 2
    assert "preset" in capsys.readouterr().err


def test_reaction_bound_from_formation():
    from v2xplatoon.experiments.reaction_bound import braking_onset, reaction_bound
    from v2xplatoon.sim.dynamics import PlatoonState
    from v2xplatoon.sim.params import PlatoonParams

    def formation(p, speed):
        n = p.n_vehicles
        gap = np.array(p.standstill[1:]) + np.array(p.time_gap[1:]) * speed
        pos = np.concatenate([[0.0], -np.cumsum(gap + np.array(p.length[:-1]))])
        zero = np.zeros((1, n))
        return PlatoonState(zero, zero, zero, pos[None], np.full((1, n), speed))

    inputs = np.zeros((3, 120))
    inputs[1, 10:] = -2.6  # a full stop from step 10 on
    inputs[2, 30:50] = -1.0  # a braking that starts later
    assert braking_onset(inputs).tolist() == [120, 10, 30]
    same = PlatoonParams(driveline_tau=(0.3, 0.3), horizon=120, standstill_mode="hold")
    start = formation(same, 20.0)
    d0 = 2.0 + 0.3 * 20.0
    # no stop: the gap never changes; equal lags braking together: neither does it
    bound = reaction_bound(same, inputs[:2], PlatoonState(*(np.repeat(f, 2, 0) for f in start)))
    np.testing.assert_allclose(bound.gap, d0, atol=1e-9)
    np.testing.assert_allclose(bound.room, d0, atol=1e-9)  # one follower: room = its gap
    # a slower driveline behind a faster one closes in by about v * (tau_f - tau_p)
    gaps = []
    for tau_f in (0.4, 0.6, 0.9):
        p = same.replace(driveline_tau=(0.3, tau_f))
        gaps.append(reaction_bound(p, inputs[1:2], formation(p, 20.0)).gap[0, 0])
    assert gaps[0] > gaps[1] > gaps[2]
    assert d0 - gaps[2] == pytest.approx(20.0 * 0.6, rel=0.15)
    assert gaps[2] < 0  # 8 m at 20 m/s is not enough for 0.6 s more lag
    # only each row's own steps count
    p = same.replace(driveline_tau=(0.3, 0.9))
    short = reaction_bound(p, inputs[1:2], formation(p, 20.0), lengths=np.array([10]))
    assert short.gap[0, 0] == pytest.approx(d0)
    # three cars: a quick middle car braking fully crushes the slow last one (gap < 0), yet
    # the gaps ahead of it still sum to more than 0 (room): a softer middle car could help
    p3 = PlatoonParams(
        driveline_tau=(0.5, 0.1, 0.8),
        time_gap=(0.3,) * 3,
        standstill=(2.0,) * 3,
        length=(4.0,) * 3,
        horizon=120,
        standstill_mode="hold",
    )
    b3 = reaction_bound(p3, inputs[1:2], formation(p3, 20.0))
    assert b3.gap[0, 1] < 0 < b3.room[0, 1]
    np.testing.assert_allclose(b3.room[0, 0], b3.gap[0, 0])

"""Leader speed profiles, the derived leader inputs, driving metrics and long episodes."""

import json
import math

import numpy as np
import pytest

from markdown_tables import table_problems
from v2xplatoon.cli import main
from v2xplatoon.control.deploy import (
    RecedingActor,
    platoon_controllers,
    select_k_star,
    stationary_lqr_controller,
    stationary_lqr_gains,
)
from v2xplatoon.control.lqr import lqr_gains
from v2xplatoon.driving import profile_task
from v2xplatoon.envs import PlatoonEnv
from v2xplatoon.sim.leader import GaussianLeader
from v2xplatoon.sim.metrics import amplification, driving_metrics, per_vehicle_rows
from v2xplatoon.sim.params import paper_platoon, two_vehicle
from v2xplatoon.sim.profiles import (
    DRIVE_CYCLES,
    PROFILE_NAMES,
    SpeedProfile,
    derive_leader_inputs,
    drive_cycle,
    get_profile,
    leader_drive,
    load_speed_csv,
    profile_params,
    resample,
    smooth,
)
from v2xplatoon.sim.rollout import rollout


@pytest.mark.parametrize(
    ("name", "duration", "vmax_kmh"),
    [("us06", 600, 129.2), ("udds", 1369, 91.2), ("hwfet", 765, 96.4), ("wltc3b", 1800, 131.3)],
)
def test_vendored_cycles_have_their_published_length_and_top_speed(name, duration, vmax_kmh):
    prof = drive_cycle(name)
    assert prof.duration == duration
    assert np.all(np.diff(prof.time) == 1.0)  # 1 Hz
    assert prof.speed[0] == 0.0 and prof.speed[-1] == 0.0
    assert prof.speed.max() * 3.6 == pytest.approx(vmax_kmh, abs=0.1)


def test_every_builtin_profile_loads_by_name():
    assert set(DRIVE_CYCLES) <= set(PROFILE_NAMES)
    for name in PROFILE_NAMES:
        assert get_profile(name).name == name


def test_unknown_profile_lists_the_names():
    with pytest.raises(ValueError, match="unknown profile 'nope'.*wltc3b"):
        get_profile("nope")


def test_user_csv_is_read_like_the_vendored_ones(tmp_path):
    f = tmp_path / "mine.csv"
    f.write_text("time_s,speed_mps\n0,5\n1,6\n2,6.5\n")
    prof = get_profile(str(f))
    assert prof.name == "mine" and prof.duration == 2.0
    np.testing.assert_array_equal(prof.speed, [5.0, 6.0, 6.5])


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("time_s,speed_mps\n0,5\n1,abc\n", "line 3: not numbers"),
        ("time_s,speed_mps\n0,5\n1\n", "line 3: needs time and speed"),
        ("time_s,speed_mps\n0,5\n0,6\n", "strictly increasing"),
        ("time_s,speed_mps\n1,5\n2,6\n", "first time must be 0"),
        ("time_s,speed_mps\n0,5\n1,-1\n", "speeds must be >= 0"),
        ("time_s,speed_mps\n0,5\n", ">= 2 samples"),
        ("", "needs a header"),
    ],
)
def test_malformed_csv_names_file_and_problem(tmp_path, text, needle):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(ValueError, match=needle) as err:
        load_speed_csv(f)
    assert "bad.csv" in str(err.value)


def test_missing_csv_file_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="is not a file"):
        get_profile(str(tmp_path / "absent.csv"))


def test_resample_and_smooth():
    prof = SpeedProfile("ramp", np.array([0.0, 1.0, 2.0]), np.array([0.0, 1.0, 1.0]))
    v = resample(prof, 0.1)
    assert v.shape == (21,) and v[5] == pytest.approx(0.5) and v[15] == 1.0
    s = smooth(v, 11)
    assert s.shape == v.shape and 0.0 < s[0] < 0.5 and s[-1] == pytest.approx(1.0)  # padded
    assert smooth(np.ones(7), 5) == pytest.approx(np.ones(7))  # constants stay


def test_leader_tracks_a_smooth_profile_exactly_and_simulation_matches_the_plan():
    p = paper_platoon()
    t = np.arange(0.0, 60.0 + 1e-9, 1.0)
    prof = SpeedProfile("smooth", t, 15.0 - 3.0 * np.cos(2 * np.pi * t / 30.0))
    drive = derive_leader_inputs(prof, p, smoothing=0.0)
    assert drive.horizon == 600 and drive.clipped_fraction == 0.0
    assert drive.tracking()["speed_error_max"] < 0.02  # 1-s linear pieces, lag inverted
    params = profile_params(p, drive)
    assert params.horizon == 600 and params.initial_speed == 12.0
    assert params.initial_error == (0.0, 0.0, 0.0)
    traj = rollout(params, platoon_controllers("lqr", params), drive.inputs[None])
    np.testing.assert_allclose(traj.velocity[:, 0, 0], drive.speed, atol=1e-12)
    np.testing.assert_allclose(traj.acc[:, 0, 0], drive.acc, atol=1e-12)


def test_us06_exceeds_the_input_bound_and_the_clipping_is_reported():
    _, drive = leader_drive("us06", paper_platoon())
    tr = drive.tracking()
    assert tr["clipped_fraction"] > 0.01 and tr["raw_input_peak"] > 2.6
    assert np.all(np.abs(drive.inputs) <= 2.6)
    # the speed feedback brings the leader back to the cycle after clipping
    assert abs(tr["distance_error_end"]) < 20.0 and tr["speed_error_rms"] < 0.3


def test_wltc_leader_inputs_stay_within_the_bound():
    _, drive = leader_drive("wltc3b", paper_platoon())
    assert drive.horizon == 18000 and drive.clipped_fraction == 0.0
    assert drive.tracking()["speed_error_max"] < 0.3


def test_bad_derivation_settings_are_rejected():
    with pytest.raises(ValueError, match="speed_time_constant"):
        derive_leader_inputs(get_profile("step"), paper_platoon(), speed_time_constant=0.0)
    with pytest.raises(ValueError, match="smoothing"):
        derive_leader_inputs(get_profile("step"), paper_platoon(), smoothing=-1.0)


def test_brake_manoeuvre_brakes_at_the_input_bound_to_standstill():
    prof = get_profile("brake")
    assert prof.speed.min() == 0.0 and prof.speed[0] == 20.0 and prof.speed[-1] == 20.0
    _, drive = leader_drive("brake", paper_platoon())
    assert drive.inputs.min() == pytest.approx(-2.6)
    assert drive.speed.min() == pytest.approx(0.0, abs=0.05)


def test_sine_manoeuvre_is_72_plus_minus_10_kmh_at_02_hz():
    prof = get_profile("sine")
    assert prof.speed.max() * 3.6 == pytest.approx(82.0, abs=0.05)
    assert prof.speed.min() * 3.6 == pytest.approx(62.0, abs=0.05)


def test_stationary_lqr_is_the_riccati_limit():
    p = paper_platoon()
    g = stationary_lqr_gains(p, 4)
    np.testing.assert_allclose(g, lqr_gains(p, 4)[0], atol=1e-8)  # K = 100 is long enough
    ctrl = stationary_lqr_controller(p.replace(horizon=18000), 4)
    obs = np.ones((2, ctrl.ssdp.dim(4, 6)))
    np.testing.assert_array_equal(ctrl.act(obs, 0), ctrl.act(obs, 17999))


class _Indexed:
    """A time-indexed policy whose output is its step index (checks which actor is used)."""

    horizon = 10

    def __init__(self):
        from v2xplatoon.sim.ssdp import get_ssdp

        self.ssdp = get_ssdp("P4")
        self.calls = []

    def act(self, obs, k):
        if not 0 <= k < self.horizon:
            raise ValueError("k out of range")
        self.calls.append(k)
        return np.full(obs.shape[0], 0.01 * k)


def test_receding_actor_uses_one_actor_at_every_step():
    pol = _Indexed()
    ctrl = RecedingActor(pol, 3)
    assert ctrl.act(np.zeros((2, 4)), 5000).tolist() == [0.03, 0.03]
    assert pol.calls == [3]
    with pytest.raises(ValueError, match="k_star"):
        RecedingActor(pol, 9)  # step K-1 is the myopic one, no actor


def test_select_k_star_picks_the_best_measured_actor():
    p = paper_platoon(horizon=10)
    pols = {j: _Indexed() for j in range(1, 6)}
    k, rows = select_k_star(p, pols, GaussianLeader(), [0, 5, 8], episodes=3, horizon=50)
    assert [r["k"] for r in rows] == [0, 5, 8]
    best = max(rows, key=lambda r: r["platoon_return_per_10s"])
    assert k == best["k"]


def test_driving_metrics_shapes_and_values_on_the_wltc():
    params, drive = leader_drive("wltc3b", paper_platoon())
    traj = rollout(params, platoon_controllers("lqr", params), drive.inputs[None])
    m = driving_metrics(traj, params)
    for name, arr in m.items():
        assert arr.shape == (1, 5), name
    assert np.isnan(m["error_amplification"][0, 0])
    assert np.all(m["collision"] == 0) and np.all(m["min_gap"] > 1.0)
    assert np.all(m["min_time_gap"] >= 0.3)  # r + h v over v, h = 0.3 s
    np.testing.assert_allclose(m["return"][0, 3], traj.returns(4)[0])
    # profiles hold at standstill (docs/model.md §5): nobody rolls back at the stops ...
    assert params.standstill_mode == "hold" and m["min_speed"].min() == 0.0
    # ... while the paper's model, which has no standstill constraint, rolls back
    free, _ = leader_drive("wltc3b", paper_platoon(), standstill_mode="none")
    back = rollout(free, platoon_controllers("lqr", free), drive.inputs[None])
    assert driving_metrics(back, free)["min_speed"].min() < 0.0
    rows = per_vehicle_rows(m, profile="wltc3b")
    assert [r["vehicle"] for r in rows] == [1, 2, 3, 4, 5] and rows[0]["profile"] == "wltc3b"


def test_amplification_of_a_growing_signal():
    x = np.ones((4, 1, 3)) * np.array([1.0, 2.0, 2.0])
    np.testing.assert_allclose(amplification(x), [[2.0, 1.0]])
    np.testing.assert_allclose(amplification(x, peak=True), [[2.0, 1.0]])
    assert np.isnan(amplification(np.zeros((3, 1, 2))))[0, 0]


def test_profile_task_and_env_run_the_whole_profile():
    task, drive = profile_task("platoon", "brake")
    assert task.params.horizon == drive.horizon == 554 and task.vehicle == 4
    env = PlatoonEnv("platoon", leader_profile="step", vehicle=2)
    env.reset(seed=0)
    steps, truncated = 0, False
    while not truncated:
        _, _, _, truncated, _ = env.step(np.zeros(1, dtype=np.float32))
        steps += 1
    assert steps == 600
    with pytest.raises(ValueError, match="cannot be combined"):
        profile_task("platoon", "brake", leader_std=0.5)


def test_two_vehicle_profile_task():
    task, _ = profile_task("two-vehicle", "hwfet", params=two_vehicle())
    assert task.params.n_vehicles == 2 and task.params.horizon == 7650


def test_cli_evaluate_drives_the_whole_wltc(capsys):
    argv = ["evaluate", "--controller", "lqr", "--scenario", "platoon", "--vehicle", "5"]
    assert main([*argv, "--ssdp", "P4", "--leader-profile", "wltc3b", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["steps"] == 18000 and out["vehicle"] == 5 and out["episodes"] == 1
    assert out["collisions"] == 0 and len(out["vehicles"]) == 5
    assert out["leader"]["clipped_fraction"] == 0.0


def test_cli_unknown_profile_exits_2(capsys):
    assert main(["evaluate", "--scenario", "platoon", "--leader-profile", "nope"]) == 2
    assert "unknown profile 'nope'" in capsys.readouterr().err


def test_cli_profile_with_a_run_folder_is_refused(tmp_path, capsys):
    assert main(["evaluate", str(tmp_path), "--leader-profile", "brake"]) == 2
    assert "not with RUN_DIR" in capsys.readouterr().err


def test_cli_profile_from_a_csv_file(tmp_path, capsys):
    f = tmp_path / "ramp.csv"
    f.write_text("time_s,speed_mps\n0,10\n10,12\n20,12\n")
    argv = ["evaluate", "--scenario", "platoon", "--controller", "cacc", "--leader-profile"]
    assert main([*argv, str(f)]) == 0
    out = capsys.readouterr().out
    assert "profile ramp: 200 steps (20 s)" in out and "vehicle 5:" in out


def test_default_evaluate_is_unchanged_by_the_profile_option(capsys):
    assert main(["evaluate", "--scenario", "platoon", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["mean"] == pytest.approx(-0.1098, abs=5e-5)  # docs/model.md §12


@pytest.mark.slow
def test_reproduce_drive_cycles_smoke(tmp_path, capsys):
    out = tmp_path / "dc"
    argv = ["reproduce", "drive-cycles", "--preset", "smoke", "--out", str(out)]
    assert main([*argv, "--backend", "serial", "--quiet"]) == 0
    md = (out / "drive_cycles.md").read_text()
    assert table_problems(md) == []
    assert "## Reading" in md and "FH-DDPG" in md
    for name in ("drive_cycles.csv", "drive_cycles_summary.csv", "fig_wltc3b.png", "fig_brake.png"):
        assert (out / name).exists(), name
    rows = (out / "drive_cycles_summary.csv").read_text().splitlines()
    assert len(rows) == 1 + len(PROFILE_NAMES) * 5
    # reuse of the trained platoon folder: no training the second time
    again = tmp_path / "again"
    argv2 = ["reproduce", "drive-cycles", "--preset", "smoke", "--out", str(again)]
    assert main([*argv2, "--platoon-dir", str(out / "platoon"), "--quiet"]) == 0
    assert not (again / "platoon").exists()
    # same policies, DDPG retrained from the same seed: the same bytes
    for name in ("drive_cycles.csv", "k_selection.csv", "gaussian.csv", "leader_profiles.csv"):
        assert (again / name).read_bytes() == (out / name).read_bytes(), name


def test_leader_flag_is_drive_cycles_only_and_not_with_a_platoon_dir(tmp_path, capsys):
    out = ["--out", str(tmp_path / "o"), "--quiet"]
    leader = ["--leader", "segments:cycles=udds+hwfet"]
    dc = ["reproduce", "drive-cycles", "--preset", "smoke", *out, *leader]
    assert main([*dc, "--platoon-dir", str(tmp_path)]) == 2
    assert "--leader: not with --platoon-dir" in capsys.readouterr().err
    assert main(["reproduce", "platoon", "--preset", "smoke", *out, *leader]) == 2
    assert "--leader: only with reproduce drive-cycles" in capsys.readouterr().err
    assert main([*dc[:-1], "segments:cycles=nope"]) == 2
    assert "nope" in capsys.readouterr().err


@pytest.mark.slow
def test_reproduce_drive_cycles_with_segment_trained_policies(tmp_path):
    out = tmp_path / "dc"
    argv = ["reproduce", "drive-cycles", "--preset", "smoke", "--out", str(out), "--quiet"]
    assert main([*argv, "--leader", "segments:cycles=udds+hwfet", "--backend", "serial"]) == 0
    spec = json.loads((out / "platoon" / "runs" / "vehicle3_P4" / "job.json").read_text())
    assert spec["spec"]["leader"] == {"model": "segments", "cycles": ["udds", "hwfet"]}
    md = (out / "drive_cycles.md").read_text()
    assert table_problems(md) == []
    assert "trained behind the leader `segments:cycles=udds+hwfet`" in md
    assert "## Choice of k* (`segments:cycles=udds+hwfet` episodes" in md
    assert json.loads((out / "drive_cycles.json").read_text())["platoon_dir"] == "platoon"


def test_platoon_dir_without_runs_is_a_clear_error(tmp_path):
    argv = ["reproduce", "drive-cycles", "--preset", "smoke", "--out", str(tmp_path / "o")]
    assert main([*argv, "--platoon-dir", str(tmp_path), "--quiet"]) == 2


def _fake_results(folder):
    """A results folder with the files write_markdown reads (two profiles, three controllers)."""
    from v2xplatoon.experiments.drive_cycles import ROW_COLUMNS
    from v2xplatoon.io import atomic_write_json, write_csv

    rows = []
    for profile, bad in (("wltc3b", 1.0), ("brake", 50.0)):
        for ctrl, scale, seeds in (
            ("FH-DDPG", bad, [0, 1]),
            ("LQR", 1.0, ["-"]),
            ("CACC", 1.5, ["-"]),
        ):
            for seed in seeds:
                for j in range(1, 6):
                    row = {c: 0.5 for c in ROW_COLUMNS}
                    row.update(profile=profile, controller=ctrl, seed=seed, vehicle=j)
                    row.update(return_per_10s=-0.01 * scale, min_gap=1.0 if scale < 10 else -0.5)
                    row.update(collision=0.0 if scale < 10 else 1.0, min_speed=-0.1)
                    row.update(error_amplification=float("nan") if j == 1 else 0.9)
                    row.update(acc_amplification=1.2 if ctrl == "FH-DDPG" else 0.95)
                    rows.append(row)
    write_csv(folder / "drive_cycles.csv", rows, ROW_COLUMNS)
    lead = [
        {
            "profile": "wltc3b",
            "steps": 18000,
            "clipped_fraction": 0.0,
            "clipped_amount": 0.0,
            "raw_input_peak": 1.8,
            "speed_error_rms": 0.01,
            "speed_error_max": 0.2,
        },
        {
            "profile": "brake",
            "steps": 554,
            "clipped_fraction": 0.25,
            "clipped_amount": 12.5,
            "raw_input_peak": 4.3,
            "speed_error_rms": 0.1,
            "speed_error_max": 0.47,
        },
    ]
    write_csv(folder / "leader_profiles.csv", lead, list(lead[0]))
    atomic_write_json(folder / "timings.json", {"total_s": 1.0})
    atomic_write_json(
        folder / "drive_cycles.json",
        {
            "preset": "quick",
            "platoon_dir": "p",
            "seeds": [0, 1],
            "k_star": 0,
            "k_mean": {"0": -0.1, "50": -0.2},
            "horizon": 100,
            "k_episodes": 20,
            "k_horizon": 600,
            "profile_seconds": None,
        },
    )


def test_drive_cycles_markdown_tables_render_and_the_reading_follows_the_numbers(tmp_path):
    from v2xplatoon.experiments.drive_cycles import write_markdown

    _fake_results(tmp_path)
    summary = write_markdown(tmp_path)
    assert [(r["profile"], r["controller"]) for r in summary][:3] == [
        ("wltc3b", "FH-DDPG"),
        ("wltc3b", "LQR"),
        ("wltc3b", "CACC"),
    ]
    fh = summary[0]
    assert fh["return_per_10s"] == pytest.approx(-0.05) and fh["runs"] == 2
    assert summary[3]["collided_followers"] == "10/10"  # brake, FH-DDPG: 5 followers x 2 seeds
    assert summary[3]["collided_runs"] == "2/2"  # ... in both platoons
    md = (tmp_path / "drive_cycles.md").read_text()
    assert table_problems(md) == []
    assert "within 25 % of LQR on 1 of 2 profiles (wltc3b)" in md
    assert "fails (more than twice LQR's cost, a collision or divergence) on brake" in md
    assert "collided in 2/2 platoons (10/10 followers)" in md
    assert "brake 25.0 % of steps" in md


def test_a_diverged_run_is_reported_as_diverged_not_as_numbers(tmp_path):
    from v2xplatoon.experiments.drive_cycles import ROW_COLUMNS, write_markdown
    from v2xplatoon.io import read_rows, write_csv

    _fake_results(tmp_path)
    rows = read_rows(tmp_path / "drive_cycles.csv")
    for j in range(1, 6):  # a DDPG platoon that drove through itself (wltc3b), one that did not
        for profile, gap in (("wltc3b", -4.19e6), ("brake", 1.0)):
            row = {c: "0.5" for c in ROW_COLUMNS}
            row.update(profile=profile, controller="DDPG", seed="0", vehicle=str(j))
            row.update(return_per_10s="-2e12" if gap < 0 else "-0.01", min_gap=str(gap))
            row.update(spacing_max="4.19e6" if gap < 0 else "0.5", collision="1.0")
            rows.append(row)
    write_csv(tmp_path / "drive_cycles.csv", rows, ROW_COLUMNS)
    summary = write_markdown(tmp_path)
    ddpg = {r["profile"]: r for r in summary if r["controller"] == "DDPG"}
    assert ddpg["wltc3b"]["diverged"] == "1/1" and math.isnan(ddpg["wltc3b"]["min_gap"])
    assert ddpg["wltc3b"]["collided_runs"] == "1/1"  # a diverged run's collision still counts
    assert ddpg["brake"]["diverged"] == "0/1" and ddpg["brake"]["min_gap"] == 1.0
    md = (tmp_path / "drive_cycles.md").read_text()
    line = next(x for x in md.splitlines() if x.startswith("| wltc3b | DDPG |"))
    assert "diverged" in line and "e+12" not in line and "e+06" not in line
    assert "-4.19e+06" not in md
    csv_row = next(
        r
        for r in read_rows(tmp_path / "drive_cycles_summary.csv")
        if (r["profile"], r["controller"]) == ("wltc3b", "DDPG")
    )
    assert csv_row["min_gap"] == "diverged" and csv_row["collided_runs"] == "1/1"


@pytest.mark.parametrize("folder", ["drive-cycles", "drive-cycles-segments"])
def test_committed_drive_cycle_results_render_and_regenerate(folder, tmp_path):
    import shutil
    from pathlib import Path

    from v2xplatoon.experiments.drive_cycles import write_markdown

    results = Path(__file__).resolve().parents[1] / "docs" / "results" / folder
    if not (results / "drive_cycles.md").exists():
        pytest.skip("no committed drive-cycle results")
    md = (results / "drive_cycles.md").read_text()
    assert table_problems(md) == []
    copy = tmp_path / folder
    shutil.copytree(results, copy)
    write_markdown(copy)  # the committed text is what its committed files render to
    assert (copy / "drive_cycles.md").read_text() == md

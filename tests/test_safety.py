"""The CBF safety filter (docs/safety.md): parsing, the roll-out hook and its intervention
report, and the guarantee against adversarial followers and predecessors."""

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from v2xplatoon.cli import main
from v2xplatoon.control.lqr import default_controllers
from v2xplatoon.control.safety import SafetyFilter, parse_safety
from v2xplatoon.envs import PlatoonVectorEnv, SafetyVectorWrapper, SafetyWrapper
from v2xplatoon.sim import channel as chan
from v2xplatoon.sim import dynamics, params
from v2xplatoon.sim.leader import make_leader
from v2xplatoon.sim.rollout import rollout
from v2xplatoon.sim.ssdp import get_ssdp
from v2xplatoon.sim.state import SimState


class Floor:
    """A follower that always asks for ``u`` (an adversary at ``u_max``)."""

    def __init__(self, u, ssdp="P4"):
        self.u, self.ssdp = u, get_ssdp(ssdp)

    def act(self, obs, k):
        return np.full(obs.shape[0], self.u)


def test_parse_safety():
    assert parse_safety(None) is None and parse_safety("none") is None
    assert parse_safety("cbf") == SafetyFilter()
    f = parse_safety("cbf:headway=0.4, margin=1,brake=full,gamma=0.5,v2x=off")
    assert f == SafetyFilter(headway=0.4, margin=1.0, brake=np.inf, gamma=0.5, v2x=False)
    assert parse_safety(f.spec()) == f and parse_safety(SafetyFilter().spec()) == SafetyFilter()
    for text, field in [
        ("cbf:speed=3", "speed"),
        ("cbf:headway=-1", "headway"),
        ("cbf:margin=x", "margin"),
        ("cbf:gamma=0", "gamma"),
        ("cbf:brake=0", "brake"),
        ("cbf:v2x=maybe", "v2x"),
        ("barrier", "barrier"),
    ]:
        with pytest.raises(ValueError, match=field) as err:
            parse_safety(text)
        assert "\n" not in str(err.value)


def test_without_a_filter_nothing_changes_and_interventions_are_zero():
    p = params.paper_platoon()
    inputs = make_leader(p).sample(np.random.default_rng(1), 20, p.horizon)
    traj = rollout(p, default_controllers(p), inputs)
    assert traj.interventions.shape == traj.inputs.shape and not traj.interventions.any()
    assert "interventions" not in traj.summary(4)
    assert traj.intervention_summary()["interventions"] == 0


def test_interventions_are_requested_minus_applied():
    p = params.paper_platoon(standstill_mode="hold")
    ctrls = {j: Floor(p.u_max) for j in range(1, p.n_vehicles)}
    inputs = np.full((3, 200), p.u_min)  # the leader brakes to a stop
    f = parse_safety("cbf:brake=full")
    traj = rollout(p, ctrls, inputs, safety=f)
    iv = traj.interventions
    assert (iv >= 0).all() and not iv[:, :, 0].any()
    np.testing.assert_allclose(traj.inputs[:, :, 1:] + iv[:, :, 1:], p.u_max)
    s = traj.summary(3)
    assert s["interventions"] == int((iv[:, :, 3] > 0).sum()) > 0
    assert s["intervention_max"] == pytest.approx(p.u_max - p.u_min)
    assert 0 < s["intervention_rate"] <= 1 and s["collisions"] == 0


def _certified_starts(p, f, rng, batch):
    """Random states (gaps 1-12 m beyond the standstill distance, speeds 0-25 m/s, any
    accelerations) that the filter certifies (barrier >= 0 for every follower)."""
    n = p.n_vehicles
    e_p = rng.uniform(-1.0, 10.0, (batch, n))
    e_v = rng.uniform(-3.0, 3.0, (batch, n))
    acc = rng.uniform(p.acc_min, p.acc_max, (batch, n))
    state = dynamics.state_from_errors(e_p, e_v, acc, p)
    keep = (f.barrier(SimState(state), p) >= 0).all(axis=1) & (state.velocity >= 0).all(axis=1)
    return dynamics.PlatoonState(*(x[keep] for x in state))


def _adversarial_leader(rng, batch, steps, p):
    """Bursts of full braking, full acceleration and noise."""
    pick = rng.integers(0, 3, (batch, steps // 10)).repeat(10, axis=1)
    noise = rng.normal(0, 2, (batch, steps))
    return np.choose(pick, [np.full_like(noise, p.u_min), np.full_like(noise, p.u_max), noise])


@pytest.mark.parametrize("scenario", ["two-vehicle", "platoon"])
def test_certified_platoon_never_collides_whatever_the_controllers_ask(scenario):
    # docs/safety.md §2: with brake=full the gap stays >= margin under hold, from a
    # certified start, against followers asking for u_max and a leader braking at u_min
    p = params.PRESETS[scenario](standstill_mode="hold", horizon=300)
    f = parse_safety("cbf:brake=full,margin=0.5")
    rng = np.random.default_rng(7)
    start = _certified_starts(p, f, rng, 400)
    assert start.acc.shape[0] > 20
    inputs = _adversarial_leader(rng, start.acc.shape[0], p.horizon, p)
    ctrls = {j: Floor(p.u_max) for j in range(1, p.n_vehicles)}
    traj = rollout(p, ctrls, inputs, SimState(start), safety=f)
    assert traj.min_gap.min() >= 0.5 - 1e-9
    assert traj.velocity.min() >= 0.0
    unsafe = rollout(p, ctrls, inputs, SimState(start))
    assert unsafe.collided.any()  # the same adversaries collide without the filter


def test_guarantee_holds_under_a_lossy_delayed_channel():
    p = params.paper_platoon(standstill_mode="hold", horizon=300)
    f = parse_safety("cbf:brake=full")
    rng = np.random.default_rng(11)
    start = _certified_starts(p, f, rng, 300)
    batch = start.acc.shape[0]
    ctrls = {j: Floor(p.u_max) for j in range(1, p.n_vehicles)}
    cfg = chan.parse_channel("delay=3,loss=0.3,burst=4")
    links = chan.channel_links(p.n_vehicles, ctrls)
    ch = chan.init_channel(cfg, start, chan.test_keys(0, batch), links=links)
    inputs = _adversarial_leader(rng, batch, p.horizon, p)
    traj = rollout(p, ctrls, inputs, SimState(start, ch), safety=f)
    assert traj.min_gap.min() >= f.margin - 1e-9
    # stale messages cost: the filter without V2X (acc_min assumed) is never less cautious
    blind = rollout(p, ctrls, inputs, SimState(start, ch), safety=parse_safety("cbf:v2x=off"))
    assert blind.min_gap.min() >= 0.0


def test_refine_uses_the_predecessors_input_of_the_same_step():
    p = params.paper_platoon()
    start = dynamics.initial_state(p, 2)
    pos = start.position.copy()
    pos[:, 2:] += 5.0  # followers 2-5 five metres closer to vehicle 1: follower 2 is tight
    state = SimState(start._replace(position=pos))
    f = parse_safety("cbf")
    caps = f.bounds(state, 0, p, np.zeros(2))
    u = np.zeros((2, p.n_vehicles))
    u[0, 1], u[1, 1] = p.u_min, -1.0  # row 0: vehicle 1 brakes at full; row 1: below `brake`
    refined = caps.copy()
    f.refine(state, 0, p, u, 1, refined)
    assert refined[0, 2] < 0 < caps[0, 2]  # follower 2 now has to brake
    known = np.full((2, p.n_vehicles), np.nan)
    known[:, :2] = u[:, :2]
    assert refined[0, 2] == pytest.approx(f.bounds(state, 0, p, u[:, 0], known)[0, 2])
    np.testing.assert_array_equal(refined[1], caps[1])  # braking within `brake`: no change
    np.testing.assert_array_equal(np.delete(refined, 2, axis=1), np.delete(caps, 2, axis=1))
    full = parse_safety("cbf:brake=full")  # the worst case is assumed anyway
    caps_full = full.bounds(state, 0, p, np.zeros(2))
    same = caps_full.copy()
    full.refine(state, 0, p, u, 1, same)
    np.testing.assert_array_equal(same, caps_full)


def test_default_filter_is_free_on_the_papers_gaussian_episodes():
    p = params.paper_platoon()
    inputs = make_leader(p).sample(np.random.default_rng(2022), 50, p.horizon)
    base = rollout(p, default_controllers(p), inputs)
    safe = rollout(p, default_controllers(p), inputs, safety=parse_safety("cbf"))
    cost = 1 - safe.rewards[:, :, 1:].sum() / base.rewards[:, :, 1:].sum()
    assert abs(cost) <= 0.005


def test_cli_evaluate_brake_manoeuvre_with_filter(capsys):
    argv = "evaluate --controller lqr --scenario platoon --vehicle 5 --ssdp P4 "
    argv += "--leader-profile brake --quiet --json"
    assert main(argv.split()) == 0
    plain = json.loads(capsys.readouterr().out)
    assert plain["standstill_mode"] == "hold" and plain["collisions"] == 1
    assert main([*argv.split(), "--safety", "cbf"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["collisions"] == 0 and out["interventions"] > 0
    assert out["safety"] == SafetyFilter().spec()
    assert min(v["min_speed"] for v in out["vehicles"]) >= 0.0


def test_cli_rejects_bad_filters(capsys):
    assert main(["evaluate", "--safety", "cbf:headway=-2"]) == 2
    assert "--safety: headway must be >= 0" in capsys.readouterr().err


def test_gymnasium_wrappers_report_interventions():
    env = SafetyWrapper(gym.make("v2xplatoon/Platoon-v0", leader_profile="brake", vehicle=5))
    check_env(env.unwrapped, skip_render_check=True)
    env.reset(seed=0)
    total, done = 0.0, False
    while not done:
        _, _, term, trunc, info = env.step(np.array([-2.6], dtype=np.float32))
        total += info["safety"]["intervention"]
        done = term or trunc
    assert total == 0.0 and info["interventions"] == 0  # braking is never cut
    venv = SafetyVectorWrapper(PlatoonVectorEnv(3, "platoon", vehicle=5), "cbf:brake=full")
    venv.reset(seed=1)
    cut = []
    for _ in range(20):
        _, _, _, _, info = venv.step(np.full(3, 2.6))
        cut.append(info["safety"]["intervention"])
        np.testing.assert_allclose(info["safety"]["requested"] - info["safety"]["applied"], cut[-1])
    assert np.max(cut) > 0

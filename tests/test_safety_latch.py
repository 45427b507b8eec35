"""The latched safety filter (docs/safety.md §2.4): its parameters, its memory in the
state, and the guarantee it keeps once a follower is certified."""

import gymnasium as gym
import numpy as np
import pytest

from test_safety import Floor, _adversarial_leader, _certified_starts
from v2xplatoon.control.safety import STEER_LEVEL, SafetyFilter, parse_safety
from v2xplatoon.envs import SafetyWrapper
from v2xplatoon.sim import channel as chan
from v2xplatoon.sim import dynamics, params
from v2xplatoon.sim.rollout import carry_memory, iterate, rollout
from v2xplatoon.sim.state import SimState, map_arrays


def test_parse_latch_and_its_errors():
    f = parse_safety("cbf:latch=on,grace=2,recover=0.1")
    assert f == SafetyFilter(latch=True, grace=2.0, recover=0.1) and f.latched
    assert parse_safety(f.spec()) == f
    assert "latch" not in SafetyFilter().spec()  # the filters without memory keep their text
    assert not parse_safety("cbf:latch=on,brake=full").latched  # brake=full needs none
    for text, field in [
        ("cbf:latch=maybe", "latch"),
        ("cbf:latch=on,grace=-1", "grace"),
        ("cbf:latch=on,recover=0", "recover"),
        ("cbf:recover=1.5", "recover"),
    ]:
        with pytest.raises(ValueError, match=field) as err:
            parse_safety(text)
        assert "\n" not in str(err.value)


def _tight_state(p, batch=4):
    """The paper's start with follower 1 closer: its full-braking barrier is < 0."""
    start = dynamics.initial_state(p, batch)
    pos = start.position.copy()
    pos[:, 2:] += 6.0
    return SimState(start._replace(position=pos))


def test_memory_picks_the_full_filter_for_a_follower_once_certified():
    p = params.paper_platoon(standstill_mode="hold")
    f = parse_safety("cbf:latch=on,grace=1")
    full, weak = parse_safety("cbf:brake=full"), parse_safety("cbf")
    state = _tight_state(p)
    lead = np.zeros(4)
    h = full.barrier(state, p)
    assert (h[:, 1] < 0).all() and (h[:, 2] >= 0).all()  # follower 2 is not, 3 is certified
    np.testing.assert_array_equal(f.certified(state, p), h >= -1e-9)
    seen = np.zeros((4, p.n_vehicles - 1), dtype=bool)
    seen[:, 1] = True
    kept = state._replace(safety_memory=seen)
    # within the grace: the filter without memory's caps, whatever is certified
    np.testing.assert_array_equal(f.bounds(kept, 5, p, lead), weak.bounds(state, 5, p, lead))
    assert f.remember(state, 5, p) is None
    k = int(round(f.grace / p.dt))  # the first step after the grace
    assert f.remember(state, k, p) is not None
    # remembered (follower 2) or certified now (follower 3): brake=full's caps
    caps = f.bounds(kept, k, p, lead)
    np.testing.assert_array_equal(caps[:, 2:4], full.bounds(state, k, p, lead)[:, 2:4])
    # uncertified and not remembered: the caps without memory lowered by the steer
    steer = SafetyFilter(brake=np.inf, gamma=f.recover, margin=f.margin + STEER_LEVEL)
    expect = np.minimum(weak.bounds(state, k, p, lead), steer.bounds(state, k, p, lead))
    np.testing.assert_array_equal(f.bounds(state, k, p, lead)[:, 2], expect[:, 2])
    # a filter without memory keeps none
    assert weak.remember(state, k, p) is None
    nxt = SimState(state.vehicles)
    assert carry_memory(weak, state, k, nxt, p) is nxt
    assert carry_memory(f, kept, k, nxt, p).safety_memory[:, 1].all()


def test_roll_out_carries_the_memory_and_it_only_grows():
    p = params.paper_platoon(standstill_mode="hold", horizon=60)
    f = parse_safety("cbf:latch=on")
    ctrls = {j: Floor(p.u_max) for j in range(1, p.n_vehicles)}
    inputs = np.random.default_rng(3).normal(0, 1, (8, p.horizon))
    seen = []
    for _, state, _, _ in iterate(p, ctrls, inputs, safety=f):
        seen.append(
            np.zeros((8, p.n_vehicles - 1), bool)
            if state.safety_memory is None
            else state.safety_memory
        )
    assert seen[0].sum() == 0  # every episode starts with nothing remembered
    grace = int(round(f.grace / p.dt))
    assert not any(m.any() for m in seen[: grace + 1])  # nothing kept within the grace
    assert all((b >= a).all() for a, b in zip(seen[:-1], seen[1:], strict=True))
    assert seen[-1].any()
    half = map_arrays(lambda x: x[:4], state)  # the trainer's batching keeps the memory rows
    assert half.safety_memory.shape == (4, p.n_vehicles - 1)


@pytest.mark.parametrize("lossy", [False, True])
def test_latched_certified_platoon_never_collides(lossy):
    # docs/safety.md §2.4: certified at the start, the latched filter is brake=full's
    p = params.paper_platoon(standstill_mode="hold", horizon=300)
    f = parse_safety("cbf:latch=on")
    rng = np.random.default_rng(5)
    start = _certified_starts(p, parse_safety("cbf:brake=full"), rng, 300)
    batch = start.acc.shape[0]
    ctrls = {j: Floor(p.u_max) for j in range(1, p.n_vehicles)}
    initial = SimState(start)
    if lossy:
        cfg = chan.parse_channel("delay=3,loss=0.3,burst=4")
        links = chan.channel_links(p.n_vehicles, ctrls)
        initial = SimState(
            start, chan.init_channel(cfg, start, chan.test_keys(0, batch), links=links)
        )
    inputs = _adversarial_leader(rng, batch, p.horizon, p)
    traj = rollout(p, ctrls, inputs, initial, safety=f)
    assert traj.min_gap.min() >= f.margin - 1e-9
    assert traj.velocity.min() >= 0.0


def test_an_uncertified_platoon_is_steered_to_certification_before_a_stop():
    # the wide-lag platoon in formation is not certified against a full stop; after the
    # grace period the steer opens the gaps, so the stop after a 10 s cruise is safe
    lags = (0.45, 0.9, 0.1, 0.7, 0.15, 0.6)
    p = params.paper_platoon(
        standstill_mode="hold", horizon=400, driveline_tau=lags, initial_speed=20.0
    )
    zeros = np.zeros((2, p.n_vehicles))
    start = dynamics.state_from_errors(zeros, zeros, zeros, p)  # in formation at 20 m/s
    full = parse_safety("cbf:brake=full")
    assert (full.barrier(SimState(start), p) < 0).any()
    ctrls = {j: Floor(p.u_max) for j in range(1, p.n_vehicles)}
    inputs = np.zeros((2, p.horizon))
    inputs[:, 100:] = p.u_min  # cruise 10 s, then a full stop
    f = parse_safety("cbf:latch=on")
    states = list(iterate(p, ctrls, inputs, SimState(start), safety=f))
    assert states[100][1].safety_memory.all()  # every follower certified before the stop
    traj = rollout(p, ctrls, inputs, SimState(start), safety=f)
    assert traj.min_gap.min() >= f.margin - 1e-9 and traj.velocity.min() >= 0.0
    weak = rollout(p, ctrls, inputs, SimState(start), safety=parse_safety("cbf"))
    assert weak.collided.any()  # the same filter without memory and steer does not


def test_wrapper_keeps_and_resets_the_memory():
    env = SafetyWrapper(
        gym.make("v2xplatoon/Platoon-v0", leader_profile="brake", vehicle=5), "cbf:latch=on"
    )
    for seed in (0, 1):
        env.reset(seed=seed)
        assert env._memory is None
        done = False
        while not done:
            _, _, term, trunc, info = env.step(np.array([2.6], dtype=np.float32))
            assert info["min_gap"] > 0
            done = term or trunc
        assert env._memory is not None and env._memory[:, 4].all()

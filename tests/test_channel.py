"""The V2X channel (docs/channel.md): semantics, statistics, determinism and byte identity."""

import numpy as np
import pytest

from v2xplatoon.control.registry import make_task_controller
from v2xplatoon.scenarios import make_task
from v2xplatoon.sim import channel as chan
from v2xplatoon.sim import dynamics, evaluation, rollout
from v2xplatoon.sim.channel import ChannelConfig, parse_channel
from v2xplatoon.sim.evaluation import evaluate_task
from v2xplatoon.sim.params import paper_platoon
from v2xplatoon.sim.ssdp import get_ssdp
from v2xplatoon.sim.state import SimState, map_arrays
from v2xplatoon.sim.task import StartBox


def test_parse_round_trip_and_defaults():
    cfg = parse_channel("delay=2,loss=0.1,burst=3,age=on")
    assert cfg == ChannelConfig(delay=2, loss=0.1, burst=3.0, age=True)
    assert parse_channel(cfg.spec()) == cfg
    assert parse_channel("perfect") == ChannelConfig() and ChannelConfig().is_perfect
    assert parse_channel(None) is None and parse_channel("none") is None
    rng = parse_channel("delay=1..3")
    assert rng.pmf().tolist() == pytest.approx([0, 1 / 3, 1 / 3, 1 / 3]) and rng.max_delay == 3
    pmf = parse_channel("delay_pmf=0.5/0.5")
    assert pmf.max_delay == 1 and pmf.fixed_delay is None
    assert parse_channel("delay=2").fixed_delay == 2
    assert ChannelConfig.from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize(
    "text,match",
    [
        ("loss=1.5", "channel.loss"),
        ("loss=-0.1", "channel.loss"),
        ("delay=-1", "channel.delay"),
        ("delay=x", "channel.delay"),
        ("delay=3..1", "channel.delay"),
        ("burst=0.5", "channel.burst"),
        ("loss=0.9,burst=2", "channel.burst"),
        ("age=maybe", "channel.age"),
        ("delay_pmf=0.5/0.4", "sum to 1"),
        ("colour=red", "unknown key"),
        ("loss", "key=value"),
        ("loss=0.1,loss=0.2", "twice"),
    ],
)
def test_bad_channel_text_is_rejected(text, match):
    with pytest.raises(ValueError, match=match):
        parse_channel(text)


def _links(cfg, steps=400, batch=64, n=3, seed=0):
    """Drive the channel alone: sender states are the step index, u = -step."""
    p = paper_platoon()
    v = dynamics.initial_state(p, batch)
    v = dynamics.PlatoonState(*(f[:, :n] for f in v))

    def at(k):
        x = np.full((batch, n), float(k))
        return dynamics.PlatoonState(x, x, x, v.position, v.velocity)

    ch = chan.init_channel(cfg, at(0), chan.channel_keys(np.random.default_rng(seed), batch))
    held, lost, age = [], [], []
    for k in range(steps):
        held.append(ch.dense(ch.held[..., 2]))  # acc field = send step of the held message
        lost.append(ch.dense(ch.delay == -1, False))
        age.append(ch.dense(chan.ages(ch, 10**6)))
        ch = chan.end_step(ch, np.full((batch, n), -float(k)), at(k + 1))
    return np.array(held), np.array(lost), np.array(age), ch


def test_fixed_delay_holds_the_message_sent_d_steps_ago():
    held, lost, age, ch = _links(ChannelConfig(delay=2), steps=10)
    off = ~np.eye(3, dtype=bool)  # links between different vehicles
    assert not lost.any()
    assert np.all(held[5][:, off] == 3.0) and np.all(age[5][:, off] == 2)
    assert np.all(held[1] == 0.0) and np.all(age[1][:, off] >= 10**5)  # nothing received yet
    # after 10 steps (clock 10) the step-8 message is held, its u committed with it
    assert np.all(ch.held[..., 2] == 8.0) and np.all(ch.held[..., 3] == -8.0)
    assert ch.held.shape == (64, 6, 4)  # the 6 links between 3 vehicles


def test_delay_zero_input_is_read_from_the_step():
    p = paper_platoon()
    task = make_task("platoon", ssdp="P4", channel=parse_channel("perfect"))
    state = task.initial_state(4)
    u, obs = task.observe(state, np.full(4, 1.5), 0)
    ref = make_task("platoon", ssdp="P4")
    u0, obs0 = ref.observe(ref.initial_state(4), np.full(4, 1.5), 0)
    assert np.array_equal(obs, obs0) and np.array_equal(u, u0)
    assert obs.shape == (4, 5) and p.n_vehicles == 6


def test_bernoulli_loss_rate_and_hold_last_value():
    held, lost, age, _ = _links(ChannelConfig(loss=0.3))
    assert lost[:, :, ~np.eye(3, dtype=bool)].mean() == pytest.approx(0.3, abs=0.01)
    # a lost link keeps the previous held message: its age grows by one
    k = 100
    off = np.broadcast_to(~np.eye(3, dtype=bool), lost[k].shape)
    gone = lost[k] & off
    assert np.all(age[k][gone] == age[k - 1][gone] + 1)
    assert np.all(age[k][~lost[k] & off] == 0)


def test_gilbert_elliott_mean_loss_and_burst_length():
    _, lost, _, _ = _links(ChannelConfig(loss=0.3, burst=5.0), steps=2000, batch=32, n=2)
    assert lost[:, :, ~np.eye(2, dtype=bool)].mean() == pytest.approx(0.3, abs=0.02)
    x = lost[:, :, 0, 1].T  # (episodes, steps) of one link
    starts = (x[:, 1:] & ~x[:, :-1]).sum()
    assert x[:, 1:].sum() / starts == pytest.approx(5.0, rel=0.1)


def test_random_delay_keeps_the_newest_message():
    held, lost, age, _ = _links(ChannelConfig(delay=3, delay_min=0), steps=300)
    assert not lost.any()
    off = ~np.eye(3, dtype=bool)
    send_step = np.arange(300)[:, None, None, None] - age
    assert np.array_equal(held[10:][:, :, off], send_step[10:][:, :, off].astype(float))
    assert np.all(np.diff(held, axis=0) >= 0)  # never an older message after a newer
    assert 0 < (age[:, :, off] == 0).mean() < 1 and age[20:][:, :, off].max() <= 3


def test_perfect_channel_returns_are_byte_identical():
    for ssdp in ("P1", "P4", "PLF", "TPF", "P5", "P6", "TPLF", "PF2"):
        for ctrl in ("lqr", "cacc"):
            t0 = make_task("platoon", ssdp=ssdp)
            t1 = make_task("platoon", ssdp=ssdp, channel=parse_channel("perfect"))
            c = make_task_controller(ctrl, t0, 1.0)
            r0 = evaluate_task(t0, c, 20, 5)
            r1 = evaluate_task(t1, c, 20, 5)
            assert r0.returns.tobytes() == r1.returns.tobytes(), (ssdp, ctrl)
            assert r0.trajectory.min_gap.tobytes() == r1.trajectory.min_gap.tobytes()


def test_two_vehicle_perfect_channel_byte_identical():
    t0 = make_task("two-vehicle", ssdp="P3")
    t1 = make_task("two-vehicle", ssdp="P3", channel=parse_channel("delay=0,loss=0"))
    c = make_task_controller("lqr", t0, 1.0)
    assert evaluate_task(t0, c, 30, 1).returns.tobytes() == (
        evaluate_task(t1, c, 30, 1).returns.tobytes()
    )


def test_common_random_numbers_across_controllers():
    """The channel's draws depend on the test seed only, not on what the vehicles do."""
    cfg = parse_channel("loss=0.4,burst=3,delay=1..2")
    t = make_task("platoon", ssdp="P4", channel=cfg)
    p = t.params
    lead = evaluation.test_leader_inputs(t.leader, 8, p.horizon, 2)
    lost = []
    for name in ("lqr", "zero"):
        ctrls = {**t.controllers, t.vehicle: make_task_controller(name, t, 1.0)}
        v = dynamics.initial_state(p, 8)
        state = SimState(v, chan.init_channel(t.channel, v, chan.test_keys(2, 8)))
        rec = [s.channel.delay.copy() for _, s, _, _ in rollout.iterate(p, ctrls, lead, state)]
        lost.append(np.array(rec))
    assert np.array_equal(lost[0], lost[1])
    assert (lost[0] == -1).any()


def test_lossy_channel_degrades_and_is_deterministic():
    t = make_task("platoon", ssdp="P4", channel=parse_channel("delay=3,loss=0.3,burst=5"))
    c = make_task_controller("lqr", t, 1.0)
    a, b = evaluate_task(t, c, 20, 0), evaluate_task(t, c, 20, 0)
    assert a.returns.tobytes() == b.returns.tobytes()
    perfect = evaluate_task(make_task("platoon", ssdp="P4"), c, 20, 0)
    assert a.returns.mean() < perfect.returns.mean()


def test_own_state_is_not_delayed():
    t = make_task("platoon", ssdp="P4", channel=parse_channel("delay=3"))
    state = t.initial_state(2)
    _, obs = t.observe(state, np.zeros(2), 0)
    v = state.vehicles
    assert np.array_equal(
        obs[:, :3], np.stack([v.spacing_error[:, 4], v.speed_error[:, 4], v.acc[:, 4]], 1)
    )
    assert np.all(obs[:, 3:] == 0.0)  # nothing received yet: zeros (docs/channel.md §4)


def test_age_feature_columns():
    t = make_task("platoon", ssdp="TPF", channel=parse_channel("delay=2,age=on"))
    assert t.ssdp.name == "TPF+age" and t.obs_dim == get_ssdp("TPF").dim(4, 6) + 2
    state = t.initial_state(3)
    _, obs = t.observe(state, np.zeros(3), 0)
    assert np.all(obs[:, -2:] == 10)  # never received: age_max
    for k in range(4):
        u, _ = t.observe(state, np.zeros(3), k)
        state, _, _ = t.advance(state, u, np.zeros(3), k)
    _, obs = t.observe(state, np.zeros(3), 4)
    assert np.all(obs[:, -2:] == 2)
    # without a channel the age columns read 0
    plain = make_task("platoon", ssdp="TPF+age")
    _, obs = plain.observe(plain.initial_state(1), np.zeros(1), 0)
    assert np.all(obs[:, -2:] == 0)


def test_sample_start_draws_channel_state_consistently():
    t = make_task("platoon", ssdp="P4", channel=parse_channel("delay=1,loss=0.5"))
    rng = np.random.default_rng(0)
    s = t.sample_start(rng, 4000, StartBox())
    ages = chan.ages(s.channel, 10**6)[:, s.channel.link_index(3, 4)]
    # stationary age of a fixed delay 1 with Bernoulli(0.5) loss: 1 + Geometric(0.5) - 1
    assert (ages >= 1).all()
    assert np.mean(ages == 1) == pytest.approx(0.5, abs=0.03)
    assert np.mean(ages == 2) == pytest.approx(0.25, abs=0.03)
    # rows can be sliced and stacked like any state
    part = map_arrays(lambda f: f[:10], s)
    assert part.channel.held.shape == (10, len(t.channel_links), 4)
    # a perfect channel draws nothing: the same stream as without a channel
    a = make_task("platoon", channel=parse_channel("perfect")).sample_start(
        np.random.default_rng(1), 5, StartBox()
    )
    b = make_task("platoon").sample_start(np.random.default_rng(1), 5, StartBox())
    assert a.vehicles.acc.tobytes() == b.vehicles.acc.tobytes()
    u, oa = make_task("platoon", channel=parse_channel("perfect")).observe(a, np.ones(5), 3)
    _, ob = make_task("platoon").observe(b, np.ones(5), 3)
    assert oa.tobytes() == ob.tobytes()


def test_randomised_channel_per_episode():
    cfg = parse_channel("loss=0.6,burst=4,delay=3,randomize=on")
    t = make_task("platoon", channel=cfg)
    s = t.sample_start(np.random.default_rng(0), 200, StartBox())
    trans = s.channel.trans
    p_bad = trans[:, 0] / (trans[:, 0] + trans[:, 1])
    assert 0 <= p_bad.min() and p_bad.max() <= 0.6 and p_bad.std() > 0.1
    delays = s.channel.delay_cdf.argmax(axis=1)
    assert set(delays.tolist()) == {0, 1, 2, 3}
    with pytest.raises(ValueError, match="randomize"):
        chan.init_channel(cfg, t.initial_state(1).vehicles, np.zeros(1, np.uint64))


def test_task_refuses_a_state_without_channel():
    t = make_task("platoon", channel=parse_channel("loss=0.1"))
    bare = SimState(dynamics.initial_state(t.params, 1))
    with pytest.raises(ValueError, match="channel"):
        t.observe(bare, np.zeros(1), 0)


def test_simulated_links_do_not_change_the_results():
    """Only the links SSDPs read are simulated; simulating every link gives the same bytes."""
    t = make_task("platoon", ssdp="TPF", channel=parse_channel("delay=1..2,loss=0.3,burst=3"))
    p = t.params
    ctrls = {**t.controllers, t.vehicle: make_task_controller("lqr", t, 1.0)}
    lead = evaluation.test_leader_inputs(t.leader, 10, p.horizon, 4)
    out = []
    for links in (t.channel_links, chan.all_links(p.n_vehicles)):
        v = dynamics.initial_state(p, 10)
        ch = chan.init_channel(t.channel, v, chan.test_keys(4, 10), links=links)
        out.append(rollout.rollout(p, ctrls, lead, SimState(v, ch)).returns(4))
    assert len(t.channel_links) < len(chan.all_links(p.n_vehicles))
    assert out[0].tobytes() == out[1].tobytes()
    few = chan.init_channel(t.channel, v, chan.test_keys(4, 10), links=[3 * 6 + 4])
    with pytest.raises(ValueError, match="not simulated"):
        rollout.observe(SimState(v, few), np.zeros((10, 6)), t.ssdp, 4)

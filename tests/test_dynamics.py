"""Simulator physics: hand-computed steps, the T/tau = 1 case, clipping, determinism."""

import numpy as np
import pytest

from v2xplatoon.control import lqr
from v2xplatoon.sim import dynamics, leader, params, rollout
from v2xplatoon.sim.ssdp import get_ssdp


def _state(e_p, e_v, acc, p):
    return dynamics.state_from_errors(np.array([e_p]), np.array([e_v]), np.array([acc]), p)


def test_follower_step_by_hand():
    p = params.two_vehicle()  # T = 0.1, tau = (0.45, 0.5), h = 0.3
    s = _state([0.0, 2.5], [0.0, 1.0], [0.4, 0.2], p)
    nxt = dynamics.step(s, np.array([[1.0, -0.5]]), p)
    # eq30: e_p' = e_p + T (e_v - h acc) = 2.5 + 0.1 (1.0 - 0.3 * 0.2) = 2.594
    assert nxt.spacing_error[0, 1] == pytest.approx(2.594)
    # e_v' = e_v + T (acc_pred - acc) = 1.0 + 0.1 (0.4 - 0.2) = 1.02
    assert nxt.speed_error[0, 1] == pytest.approx(1.02)
    # acc' = acc + T/tau (u - acc) = 0.2 + 0.2 (-0.5 - 0.2) = 0.06
    assert nxt.acc[0, 1] == pytest.approx(0.06)


def test_leader_step_by_hand():
    p = params.two_vehicle()
    s = _state([0.0, 0.0], [0.0, 0.0], [0.4, 0.0], p)
    nxt = dynamics.step(s, np.array([[1.3, 0.0]]), p)
    # eq15/16: acc_0' = acc_0 + T/tau_0 (u_0 - acc_0); errors stay 0
    assert nxt.acc[0, 0] == pytest.approx(0.4 + 0.1 / 0.45 * (1.3 - 0.4))
    assert nxt.spacing_error[0, 0] == 0.0 and nxt.speed_error[0, 0] == 0.0
    assert nxt.velocity[0, 0] == pytest.approx(20.0 + 0.1 * 0.4)


def test_tau_equal_dt_gives_acc_equal_previous_input():
    # docs/model.md §4: correction of eq12: with tau = T, acc_{k+1} = u_k exactly.
    p = params.two_vehicle(driveline_tau=(0.1, 0.1))
    s = _state([0.0, 1.0], [0.0, 0.5], [0.7, -0.3], p)
    u = np.array([[-1.1, 2.0]])
    nxt = dynamics.step(s, u, p)
    np.testing.assert_allclose(nxt.acc[0], u[0])


def test_input_and_acc_clipping():
    p = params.two_vehicle(acc_max=1.0)
    s = _state([0.0, 0.0], [0.0, 0.0], [0.0, 0.9], p)
    nxt = dynamics.step(s, np.array([[100.0, 100.0]]), p)
    # u clipped to 2.6 (eq44): acc_0' = 0 + 0.1/0.45 * 2.6; acc_1 clipped to acc_max (eq43)
    assert nxt.acc[0, 0] == pytest.approx(0.1 / 0.45 * 2.6)
    assert nxt.acc[0, 1] == 1.0
    r = dynamics.reward(s, np.array([[0.0, 100.0]]), p, scaled=False)
    assert r[0, 1] == pytest.approx(-(0.1 * 2.6**2))


def test_errors_consistent_with_positions():
    p = params.paper_platoon()
    rng = np.random.default_rng(3)
    s = dynamics.initial_state(p, 4)
    _, h, r, length = dynamics.as_arrays(p)
    for _ in range(50):
        s = dynamics.step(s, rng.uniform(-2, 2, (4, 6)), p)
    d = dynamics.gaps(s, p)
    np.testing.assert_allclose(
        s.spacing_error[:, 1:], d - (r[1:] + h[1:] * s.velocity[:, 1:]), atol=1e-9
    )
    np.testing.assert_allclose(
        s.speed_error[:, 1:], s.velocity[:, :-1] - s.velocity[:, 1:], atol=1e-9
    )


def test_initial_state_is_papers():
    s = dynamics.initial_state(params.paper_platoon(), 3)
    np.testing.assert_array_equal(s.spacing_error[:, 1:], 1.5)
    np.testing.assert_array_equal(s.speed_error[:, 1:], -1.0)
    np.testing.assert_array_equal(s.acc, 0.0)


def test_same_seed_same_trajectory_and_different_seed_differs():
    p = params.paper_platoon()
    ctrls = {j: lqr.lqr_controller(p, j, "P4") for j in range(1, 6)}
    model = leader.GaussianLeader()

    def run(seed):
        return rollout.rollout(p, ctrls, model.sample(np.random.default_rng(seed), 5, 100))

    a, b, c = run(7), run(7), run(8)
    np.testing.assert_array_equal(a.spacing_error, b.spacing_error)
    np.testing.assert_array_equal(a.inputs, b.inputs)
    assert not np.array_equal(a.spacing_error, c.spacing_error)


def test_leader_profile_and_collision_flag():
    p = params.two_vehicle()
    zero = {1: lqr.LinearController(get_ssdp("P1"), 1, np.zeros((100, 3)))}
    hard_brake = leader.ProfileLeader(np.full(100, -2.6))
    tr = rollout.rollout(p, zero, hard_brake.sample(np.random.default_rng(0), 2, 100))
    assert tr.collided.all()  # the follower never brakes: it must hit the leader
    assert tr.min_gap.min() <= 0
    with pytest.raises(ValueError, match="profile"):
        leader.ProfileLeader(np.full(10, 0.0)).sample(np.random.default_rng(0), 1, 100)

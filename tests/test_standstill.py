"""The standstill option (docs/model.md §5): "none" is the paper's model bit for bit, "hold"
never lets a car reverse and keeps the error coordinates consistent."""

import numpy as np
import pytest

from v2xplatoon.control.deploy import platoon_controllers
from v2xplatoon.sim import dynamics, params
from v2xplatoon.sim.profiles import leader_drive
from v2xplatoon.sim.rollout import rollout


def _paper_step(state, u, p):
    """The paper's forward-Euler step (eq2-eq4, eq30, eq43, eq44) written out here."""
    tau, h, _, _ = dynamics.as_arrays(p)
    u = np.clip(u, p.u_min, p.u_max)
    acc = state.acc
    pred = np.concatenate([np.zeros_like(acc[:, :1]), acc[:, :-1]], axis=1)
    mask = np.r_[0.0, np.ones(acc.shape[1] - 1)]
    return dynamics.PlatoonState(
        state.spacing_error + p.dt * (state.speed_error - h * acc) * mask,
        state.speed_error + p.dt * (pred - acc) * mask,
        np.clip(acc + (p.dt / tau) * (u - acc), p.acc_min, p.acc_max),
        state.position + p.dt * state.velocity,
        state.velocity + p.dt * acc,
    )


def test_none_is_the_paper_model_bit_for_bit():
    p = params.paper_platoon()
    assert p.standstill_mode == "none"
    rng = np.random.default_rng(3)
    e = rng.uniform(-3, 3, size=(3, 50, 6))
    state = dynamics.state_from_errors(e[0], e[1], e[2].clip(-2.6, 2.6), p)
    state = state._replace(velocity=rng.uniform(-1, 3, size=(50, 6)))  # near and below 0
    for _ in range(30):
        u = rng.uniform(-4, 4, size=(50, 6))
        got, want = dynamics.step(state, u, p), _paper_step(state, u, p)
        for a, b in zip(got, want, strict=True):
            assert np.array_equal(a, b)
        state = got


def test_mode_is_validated_and_left_out_of_records_when_none():
    with pytest.raises(ValueError, match="standstill_mode"):
        params.paper_platoon(standstill_mode="stop")
    assert "standstill_mode" not in params.paper_platoon().to_dict()
    held = params.paper_platoon(standstill_mode="hold")
    assert held.to_dict()["standstill_mode"] == "hold"
    assert params.from_dict(held.to_dict()) == held


def _brake_rollout(mode):
    base = params.paper_platoon(standstill_mode=mode)
    p, drive = leader_drive("brake", base, standstill_mode=mode)
    return p, rollout(p, platoon_controllers("cacc", p), drive.inputs[None, :])


def test_hold_never_reverses_and_errors_stay_consistent():
    p, traj = _brake_rollout("hold")
    _, free = _brake_rollout("none")
    assert free.velocity.min() < -0.1  # the paper's model reverses at this stop
    assert traj.velocity.min() >= 0.0
    assert np.diff(traj.position, axis=0).min() >= 0.0  # nobody moves backwards
    assert (traj.velocity[:, 0, 1:] == 0.0).any()  # the followers did stop
    # e_v = v_{i-1} - v_i and e_p = d - (r + h v) hold along the whole episode (eq5-eq8)
    _, h, r, length = dynamics.as_arrays(p)
    v, pos = traj.velocity[:, 0], traj.position[:, 0]
    np.testing.assert_allclose(traj.speed_error[:, 0, 1:], v[:, :-1] - v[:, 1:], atol=1e-9)
    gap = pos[:, :-1] - pos[:, 1:] - length[:-1]
    np.testing.assert_allclose(
        traj.spacing_error[:, 0, 1:], gap - (r[1:] + h[1:] * v[:, 1:]), atol=1e-9
    )
    assert traj.velocity[-1, 0].min() > 15.0  # every car left the hold and drove on


def test_a_held_car_keeps_acc_zero_until_its_command_turns_positive():
    p = params.two_vehicle(standstill_mode="hold")
    s = dynamics.state_from_errors(
        np.zeros((1, 2)), np.zeros((1, 2)), np.array([[-2.0, -2.0]]), p
    )._replace(velocity=np.array([[0.1, 0.1]]))
    s = dynamics.step(s, np.array([[-2.6, -2.6]]), p)  # stops within the step
    assert np.array_equal(s.velocity, [[0.0, 0.0]]) and np.array_equal(s.acc, [[0.0, 0.0]])
    for _ in range(5):  # held while the command is <= 0
        s = dynamics.step(s, np.array([[-1.0, 0.0]]), p)
        assert np.array_equal(s.velocity, [[0.0, 0.0]]) and np.array_equal(s.acc, [[0.0, 0.0]])
    s = dynamics.step(s, np.array([[1.0, 1.0]]), p)
    assert (s.acc > 0).all() and np.array_equal(s.velocity, [[0.0, 0.0]])
    s = dynamics.step(s, np.array([[1.0, 1.0]]), p)
    assert (s.velocity > 0).all()


def test_profiles_default_to_hold_and_gaussian_scenarios_to_none():
    p, _ = leader_drive("brake", params.paper_platoon())
    assert p.standstill_mode == "hold"
    p, _ = leader_drive("brake", params.paper_platoon(), standstill_mode="none")
    assert p.standstill_mode == "none"

"""Optimal-control references (docs/references.md): exact linear-platoon moments, LQR-full,
optimal linear feedback, MPC, CACC, the controller registry and exact eq38."""

import math
import subprocess
import sys

import numpy as np
import pytest
from scipy import optimize

from v2xplatoon.control import cacc, linear_platoon, lqr, lqr_full, mpc, optimal_linear
from v2xplatoon.control import value_of_information as voi
from v2xplatoon.control.registry import CONTROLLERS, make_controller, register_controller
from v2xplatoon.sim import leader, params, rollout
from v2xplatoon.sim.ssdp import get_ssdp


def _p4_platoon(p):
    return {j: lqr.lqr_controller(p, j, "P4") for j in range(1, p.n_vehicles)}


def _draws(p, std, episodes, seed=0):
    return leader.make_leader(p, std).sample(np.random.default_rng(seed), episodes, p.horizon)


def _three_vehicles():
    return params.paper_platoon(
        driveline_tau=(0.45, 0.5, 0.25),
        time_gap=(0.3,) * 3,
        standstill=(2.0,) * 3,
        length=(4.0,) * 3,
    )


# ----------------------------------------------------------------- exact moments


def test_exact_returns_equal_deterministic_rollout_when_nothing_clips():
    p = params.paper_platoon(initial_error=(0.5, -0.3, 0.0))
    ctrls = _p4_platoon(p)
    traj = rollout.rollout(p, ctrls, np.zeros((1, p.horizon)))
    assert np.abs(traj.inputs).max() < p.u_max  # the linear model is then exact
    exact = linear_platoon.expected_returns(p, ctrls, leader_std=0.0)
    np.testing.assert_allclose(exact, traj.rewards.sum(axis=0)[0], rtol=1e-10, atol=1e-14)


def test_moments_match_monte_carlo_with_small_noise():
    p = params.paper_platoon(initial_error=(0.5, -0.3, 0.0))
    ctrls = _p4_platoon(p)
    std, episodes = 0.3, 2000
    traj = rollout.rollout(p, ctrls, _draws(p, std, episodes))
    assert np.abs(traj.inputs).max() < p.u_max  # clipping never binds
    loop = linear_platoon.closed_loop(p, ctrls)
    m, v = linear_platoon.leader_moments(p, std)
    mom = linear_platoon.propagate(loop, m, v)
    ret = traj.rewards.sum(axis=0)  # (B, N)
    exact = linear_platoon.expected_rewards(loop, mom).sum(axis=0)
    se = ret.std(axis=0, ddof=1) / math.sqrt(episodes)
    assert np.all(np.abs(ret.mean(axis=0) - exact) < 4 * se + 1e-12)
    # state covariance at k = 60 (layout: acc_0, then e_p, e_v, acc per follower)
    k = 60
    s = np.concatenate(
        [traj.acc[k, :, :1]]
        + [
            np.stack([traj.spacing_error[k, :, j], traj.speed_error[k, :, j], traj.acc[k, :, j]], 1)
            for j in range(1, p.n_vehicles)
        ],
        axis=1,
    )
    np.testing.assert_allclose(
        s.mean(axis=0),
        mom.state_mean[k],
        atol=4 * float(np.sqrt(np.diag(mom.state_cov[k]).max() / episodes)),
    )
    sd = np.sqrt(np.diag(mom.state_cov[k]))
    np.testing.assert_allclose(s.std(axis=0, ddof=1), sd, rtol=0.08)


def test_clipped_gaussian_leader_moments():
    p = params.two_vehicle()
    for std in (0.5, 3.0):
        m, v = linear_platoon.leader_moments(p, std)
        x = _draws(p, std, 20000).ravel()  # 2e6 samples
        assert m == pytest.approx(x.mean(), abs=5e-3)
        assert v == pytest.approx(x.var(), rel=5e-3)
    assert linear_platoon.leader_moments(p, 3.0)[1] < 9.0  # clipping shrinks the variance
    assert linear_platoon.leader_moments(p, 0.0) == (0.0, 0.0)
    assert linear_platoon.leader_moments(p, 2.0, clipped=False) == (0.0, 4.0)


def test_non_linear_controller_is_rejected():
    p = params.two_vehicle()
    with pytest.raises(ValueError, match="not linear"):
        linear_platoon.closed_loop(p, {1: mpc.mpc_controller(p, 1)})


# ----------------------------------------------------------------- LQR on full information


def test_riccati_time_varying_form_equals_time_invariant_form():
    a, b, q, r = lqr.follower_model(params.two_vehicle(), 1)
    g1, p1 = lqr.riccati(a, b, q, r, 50)
    g2, p2 = lqr.riccati(np.repeat(a[None], 50, 0), np.repeat(b[None], 50, 0), q, r)
    assert g1.shape == (50, 1, 5) and p1.shape == (51, 5, 5)
    np.testing.assert_array_equal(g2, g1)  # the same recursion, the same operations
    np.testing.assert_array_equal(p2, p1)
    with pytest.raises(ValueError, match="horizon"):
        lqr.riccati(a, b, q, r)
    with pytest.raises(ValueError, match="horizon"):
        lqr.riccati(np.repeat(a[None], 50, 0), np.repeat(b[None], 50, 0), q, r, 40)


def test_lqr_full_on_p3_is_the_two_vehicle_lqr():
    p = params.two_vehicle()
    g = lqr_full.lqr_full_gains(p, 1, "P3", {})
    np.testing.assert_allclose(g, lqr.lqr_controller(p, 1, "P3").gains, atol=1e-12)


def test_p5_lqr_beats_lqr_p4_in_exact_expectation():
    p = params.paper_platoon()
    ctrls = _p4_platoon(p)
    base = linear_platoon.expected_returns(p, ctrls)[4]
    p5 = {**ctrls, 4: lqr_full.lqr_full_controller(p, 4, "P5", ctrls)}
    best = linear_platoon.expected_returns(p, p5)[4]
    assert best > base
    assert 0.01 < (best - base) / abs(base) < 0.06  # about 3 % (docs/references.md §2)
    # optimal over every linear P5 policy: perturbing the gains never helps
    prob = optimal_linear.design_problem(p, 4, "P5", ctrls)
    _, grad = optimal_linear.cost_and_gradient(prob, p5[4].gains)
    assert np.abs(grad).max() < 1e-7


def test_p6_gains_on_followers_are_zero_and_value_equals_p5():
    p = params.paper_platoon()
    ctrls = _p4_platoon(p)
    c5 = lqr_full.lqr_full_controller(p, 4, "P5", ctrls)
    c6 = lqr_full.lqr_full_controller(p, 4, "P6", ctrls)
    layout = get_ssdp("P6").columns(4, p.n_vehicles)
    follower_cols = [c for c, (j, _) in enumerate(layout) if j > 4]
    assert follower_cols and np.all(c6.gains[:, follower_cols] == 0.0)
    np.testing.assert_array_equal(c6.gains[:, :17], c5.gains)
    e5 = linear_platoon.expected_returns(p, {**ctrls, 4: c5})[4]
    e6 = linear_platoon.expected_returns(p, {**ctrls, 4: c6})[4]
    assert e5 == e6
    u = _draws(p, 1.0, 20)
    r5 = rollout.rollout(p, {**ctrls, 4: c5}, u).returns(4)
    r6 = rollout.rollout(p, {**ctrls, 4: c6}, u).returns(4)
    np.testing.assert_allclose(r5, r6, rtol=1e-13)  # 0 * x terms reorder the sums


def test_lqr_full_refuses_partial_information():
    p = params.paper_platoon()
    with pytest.raises(ValueError, match="not full-information"):
        lqr_full.lqr_full_gains(p, 4, "PLF")


# ----------------------------------------------------------------- optimal linear feedback


def test_expected_cost_gradient_matches_finite_differences():
    p = params.paper_platoon()
    prob = optimal_linear.design_problem(p, 3, "PLF", _p4_platoon(p), leader_std=1.0)
    g = lqr.lqr_controller(p, 3, "PLF").gains
    cost, grad = optimal_linear.cost_and_gradient(prob, g)
    ctrl = lqr.LinearController(get_ssdp("PLF"), 3, g)
    exact = linear_platoon.expected_returns(p, {**_p4_platoon(p), 3: ctrl})[3]
    assert -cost * p.reward_scale == pytest.approx(exact, rel=1e-12)
    d = np.random.default_rng(1).standard_normal(g.shape)
    eps = 1e-6
    fd = (
        optimal_linear.expected_cost(prob, g + eps * d)
        - optimal_linear.expected_cost(prob, g - eps * d)
    ) / (2 * eps)
    assert fd == pytest.approx(float(np.sum(grad * d)), rel=1e-6)


def test_optimal_linear_p1_between_lqr_on_p1_and_p3():
    p = params.two_vehicle()
    res = optimal_linear.optimal_linear_gains(p, 1, "P1", {}, 1.0)
    p3 = linear_platoon.expected_returns(p, {1: lqr.lqr_controller(p, 1, "P3")})[1]
    p1_lqr = linear_platoon.expected_returns(p, {1: lqr.lqr_controller(p, 1, "P1")})[1]
    assert res.initial_return == pytest.approx(p1_lqr, rel=1e-12)
    assert p1_lqr < res.expected_return < p3
    assert 0.002 < p3 - res.expected_return < 0.008  # about 0.005 at sigma = 1
    ctrl = optimal_linear.optimal_linear_controller(p, 1, "P1", {}, 1.0)
    assert linear_platoon.expected_returns(p, {1: ctrl})[1] == pytest.approx(res.expected_return)
    assert optimal_linear.optimal_linear_gains(p, 1, "P1", {}, 1.0) is res  # cached


def test_optimal_linear_keeps_the_optimal_p2_lqr():
    p = params.two_vehicle()
    res = optimal_linear.optimal_linear_gains(p, 1, "P2", {}, 1.0, use_cache=False)
    assert res.expected_return == pytest.approx(res.initial_return, rel=1e-12)
    np.testing.assert_allclose(res.gains, lqr.lqr_controller(p, 1, "P2").gains, atol=1e-6)


def test_optimal_linear_p4_in_platoon_improves_on_lqr_p4():
    p = params.paper_platoon()
    ctrls = _p4_platoon(p)
    res = optimal_linear.optimal_linear_gains(p, 4, "P4", ctrls, 1.0)
    p5 = linear_platoon.expected_returns(
        p, {**ctrls, 4: lqr_full.lqr_full_controller(p, 4, "P5", ctrls)}
    )[4]
    assert res.initial_return < res.expected_return <= p5 + 1e-12
    assert np.abs(res.gains).max() < 10  # the ridge keeps the gains tame


# ----------------------------------------------------------------- MPC


def test_mpc_equals_lqr_without_active_bounds():
    p = params.two_vehicle(u_min=-1e3, u_max=1e3, acc_min=-1e3, acc_max=1e3)
    ctrl = mpc.mpc_controller(p, 1, "P3", horizon=p.horizon)
    ref = lqr.lqr_controller(p, 1, "P3")
    obs = np.random.default_rng(0).normal(size=(16, 5))
    for k in (0, 1, 50, 98, 99):
        np.testing.assert_allclose(ctrl.act(obs, k), ref.act(obs, k), rtol=1e-9, atol=1e-9)


def test_mpc_box_qp_matches_scipy_and_respects_bounds():
    p = params.two_vehicle()
    ctrl = mpc.mpc_controller(p, 1, "P3", horizon=20)
    qp = ctrl.qp(20)
    z0 = np.random.default_rng(2).normal(scale=3.0, size=(6, 5))
    f = z0 @ qp.linear
    u = mpc.solve_box_qp(qp, f, p.u_min, p.u_max)
    assert np.all((u >= p.u_min) & (u <= p.u_max))
    assert np.any(np.isclose(np.abs(u), p.u_max))  # some bound is active
    for b in range(len(f)):

        def obj(x, b=b):
            return 0.5 * x @ qp.hessian @ x + f[b] @ x

        res = optimize.minimize(
            obj,
            np.zeros(20),
            jac=lambda x, b=b: qp.hessian @ x + f[b],
            bounds=[(p.u_min, p.u_max)] * 20,
            method="L-BFGS-B",
            options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 10000},
        )
        assert obj(u[b]) <= res.fun + 1e-9
        np.testing.assert_allclose(u[b], res.x, atol=1e-5)
    traj = rollout.rollout(p, {1: ctrl}, _draws(p, 1.0, 20))
    assert np.all(np.abs(traj.inputs) <= p.u_max)
    clipped_lqr = rollout.rollout(p, {1: lqr.lqr_controller(p, 1, "P3")}, _draws(p, 1.0, 20))
    assert traj.returns(1).mean() == pytest.approx(clipped_lqr.returns(1).mean(), abs=2e-3)


@pytest.mark.slow
def test_long_horizon_mpc_reaches_the_constrained_deterministic_optimum():
    # docs/model.md §12: at sigma = 0 the constrained optimum equals clipped LQR's -1.834
    p = params.two_vehicle()
    ret = rollout.rollout(
        p, {1: mpc.mpc_controller(p, 1, "P3", p.horizon)}, np.zeros((1, p.horizon))
    ).returns(1)
    ref = rollout.rollout(p, {1: lqr.lqr_controller(p, 1, "P3")}, np.zeros((1, p.horizon))).returns(
        1
    )
    assert ret[0] == pytest.approx(-1.834, abs=1e-3)
    assert ret[0] >= ref[0] - 1e-9


def test_mpc_on_p1_drops_predecessor_terms():
    p = params.two_vehicle()
    c1 = mpc.mpc_controller(p, 1, "P1")
    c3 = mpc.mpc_controller(p, 1, "P3")
    obs = np.array([[0.3, -0.2, 0.1]])
    np.testing.assert_allclose(c1.act(obs, 5), c3.act(np.hstack([obs, [[0.0, 0.0]]]), 5))


# ----------------------------------------------------------------- CACC


def test_cacc_gains_implement_the_pd_feedforward_law():
    p = params.paper_platoon()
    g = cacc.cacc_gain_vector(p, 3, "P4")  # obs [e_p, e_v, acc, acc_2, u_2]
    obs = np.array([1.0, 0.5, 0.2, 0.3, -0.4])
    law = 0.2 * 1.0 + 0.7 * (0.5 - 0.3 * 0.2) + 1.0 * (-0.4)
    assert -g @ obs == pytest.approx(law)
    assert np.all(cacc.cacc_gain_vector(p, 3, "P1") == -np.array([0.2, 0.7, -0.21]))
    with pytest.raises(ValueError, match="k_p"):
        cacc.CACCGains(k_p=0.0)


def test_cacc_string_stability_and_internal_stability():
    p = params.paper_platoon()
    for i in range(1, p.n_vehicles):
        peak, _ = cacc.string_stability_peak(p, i)  # continuous time, input ratio
        assert peak <= 1.0 + 1e-9
        assert np.all(np.abs(cacc.closed_loop_poles(p, i)) < 1.0)
        # what is true of the simulator's Euler model: a peak above 1 near Nyquist
        peak_d, w_d = cacc.string_stability_peak(p, i, discrete=True)
        assert peak_d > 1.0 and w_d > 0.9 * math.pi / p.dt
    # the acceleration ratio exceeds 1 when a faster car follows a slower one (tau 0.2 -> 0.1)
    assert cacc.string_stability_peak(p, 4, quantity="acc")[0] > 1.5


def test_cacc_is_linear_and_its_exact_value_matches_monte_carlo():
    p = params.paper_platoon()
    ctrls = {j: cacc.cacc_controller(p, j, "P4") for j in range(1, p.n_vehicles)}
    exact = linear_platoon.expected_returns(p, ctrls, 0.05)
    traj = rollout.rollout(p, ctrls, _draws(p, 0.05, 400))
    assert np.abs(traj.inputs).max() < p.u_max
    ret = traj.rewards.sum(axis=0)
    se = ret.std(axis=0, ddof=1) / math.sqrt(ret.shape[0])
    assert np.all(np.abs(ret.mean(axis=0) - exact) < 4 * se + 1e-12)


# ----------------------------------------------------------------- registry


BUILTIN = ["cacc", "cacc-plf", "lqr", "lqr-full", "mpc", "optimal-linear", "zero"]


def test_registry_lists_every_builtin_without_importing_other_modules():
    # a fresh interpreter: nothing may depend on which modules happen to be imported
    code = "from v2xplatoon.control.registry import CONTROLLERS; print(sorted(CONTROLLERS))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == str(BUILTIN)
    assert set(BUILTIN) <= set(CONTROLLERS)


def test_register_controller_adds_a_user_factory():
    p = params.two_vehicle()

    def factory(params, vehicle, ssdp, context):
        return lqr.LinearController(ssdp, vehicle, np.full((params.horizon, 3), context["g"]))

    assert register_controller("test-constant", "a test gain", factory) is factory
    try:
        assert CONTROLLERS["test-constant"] == (factory, "a test gain")
        ctrl = make_controller("test-constant", p, 1, get_ssdp("P1"), {"g": -0.5})
        np.testing.assert_array_equal(ctrl.act(np.ones((2, 3)), 0), [1.5, 1.5])
        with pytest.raises(ValueError, match="already registered"):
            register_controller("test-constant", "again", factory)
        with pytest.raises(ValueError, match="already registered"):
            register_controller("lqr", "shadowing a built-in", factory)
    finally:
        del CONTROLLERS["test-constant"]
    with pytest.raises(ValueError, match="unknown controller 'test-constant'"):
        make_controller("test-constant", p, 1, get_ssdp("P1"))


def test_builtin_controllers_act_on_their_ssdp():
    p = params.paper_platoon()
    ctx = {"others": _p4_platoon(p), "leader_std": 1.0}
    for name, ssdp in [
        ("lqr-full", "P5"),
        ("optimal-linear", "TPF"),
        ("mpc", "P4"),
        ("cacc", "P4"),
        ("cacc-plf", "PLF"),
    ]:
        ctrl = make_controller(name, p, 4, get_ssdp(ssdp), ctx)
        obs = np.zeros((2, get_ssdp(ssdp).dim(4, p.n_vehicles)))
        assert ctrl.act(obs, 0).shape == (2,)
    with pytest.raises(ValueError, match="leader"):
        make_controller("cacc-plf", p, 4, get_ssdp("P4"), ctx)


# ----------------------------------------------------------------- exact eq38


def test_eq38_zero_for_independent_information():
    p = params.two_vehicle()
    # u_{0,k+1} is i.i.d.: nothing at step k predicts it
    v = voi.exact_value_of_information(p, {1: lqr.lqr_controller(p, 1, "P3")}, 1, "P2", "P3")
    assert v.shape == (p.horizon - 1,) and np.all(v == 0.0)


def test_eq38_positive_finite_and_infinite_cases():
    p = _three_vehicles()
    ctrls = {1: lqr.lqr_controller(p, 1, "P4"), 2: lqr.lqr_controller(p, 2, "P4")}
    v = voi.exact_value_of_information(p, ctrls, 2, "P4", "P5")
    assert np.all(np.isfinite(v)) and v.max() > 0.01 and np.all(v >= 0)
    # independent of the leader's std (every covariance scales with it)
    np.testing.assert_allclose(
        voi.exact_value_of_information(p, ctrls, 2, "P4", "P5", 3.0), v, atol=1e-9
    )
    # a P1 predecessor's next input is a deterministic function of P5's information
    ctrls_p1 = {1: lqr.lqr_controller(p, 1, "P1"), 2: ctrls[2]}
    v_inf = voi.exact_value_of_information(p, ctrls_p1, 2, "P4", "P5")
    assert np.all(np.isinf(v_inf[1:-2]))  # the last two LQR steps have zero gains
    with pytest.raises(ValueError, match="not contained"):
        voi.exact_value_of_information(p, ctrls, 2, "P5", "P4")


def test_eq38_matches_regression_on_simulated_samples_and_chain_rule():
    # unclipped linear platoon (wide bounds): eq38 = 1/2 log(RSS given I_m / RSS given I_n)
    p = params.paper_platoon(u_min=-1e3, u_max=1e3, acc_min=-1e3, acc_max=1e3)
    ctrls = _p4_platoon(p)
    k, episodes = 50, 20000
    traj = rollout.rollout(p, ctrls, _draws(p, 1.0, episodes, seed=7))
    src = {"e_p": traj.spacing_error, "e_v": traj.speed_error, "acc": traj.acc}
    cols, y, z = voi.eq38_columns(p, 4, "PF2", "P5", include_own_state=True)
    data = np.stack([traj.inputs[k, :, j] if q == "u" else src[q][k, :, j] for j, q in cols], 1)
    target = traj.inputs[k + 1, :, 3]

    def rss(idx):
        design = np.hstack([np.ones((episodes, 1)), data[:, idx]])  # means are not zero
        coef = np.linalg.lstsq(design, target, rcond=1e-10)[0]
        return float(np.sum((target - design @ coef) ** 2))

    sampled = 0.5 * math.log(rss(z) / rss(z + y))
    exact = voi.exact_value_of_information(p, ctrls, 4, "PF2", "P5", include_own_state=True)
    assert exact[k] == pytest.approx(0.0770, abs=1e-3)
    assert sampled == pytest.approx(exact[k], abs=0.01)
    v4 = voi.exact_value_of_information(p, ctrls, 4, "P4", "P5")
    vt = voi.exact_value_of_information(p, ctrls, 4, "TPF", "P5")
    vtl = voi.exact_value_of_information(p, ctrls, 4, "TPLF", "P5")
    assert np.all(v4 >= vt - 1e-12) and np.all(vt >= vtl - 1e-12)  # forced by the chain rule
    assert np.all(np.isfinite(v4))  # every predecessor observes an input: no exact prediction
    assert v4[50] == pytest.approx(1.040, abs=1e-3)  # value_of_information's module doc
    assert np.all(v4[-2:] == 0.0)  # the last two LQR steps have zero gains: u_3 is known

"""LQR reference: docs/model.md §12's sanity values and the optimality of the Riccati gains."""

import numpy as np
import pytest

from v2xplatoon.control import lqr
from v2xplatoon.sim import evaluation, leader, params


def _score(p, ssdp, std, episodes=200):
    ctrl = lqr.lqr_controller(p, 1, ssdp)
    return evaluation.evaluate(p, {1: ctrl}, 1, leader.make_leader(p, std), episodes, 0)


def test_two_vehicle_clipped_lqr_deterministic_score():
    res = _score(params.two_vehicle(), "P3", 0.0, episodes=2)
    assert res.returns.mean() == pytest.approx(-1.834, abs=1e-3)


def test_two_vehicle_lqr_scale_and_ordering():
    p = params.two_vehicle()
    r = {s: _score(p, s, 1.0).returns for s in ("P1", "P2", "P3")}
    assert -1.87 < r["P3"].mean() < -1.82  # docs/model.md §12: about -1.83 to -1.86
    # paired on common episodes: more information does not hurt the LQR family here
    assert (r["P3"] - r["P2"]).mean() > 0 and (r["P2"] - r["P1"]).mean() > 0


def test_platoon_vehicle4_lqr_scale():
    p = params.paper_platoon()
    ctrls = {j: lqr.lqr_controller(p, j, "P4") for j in range(1, 6)}
    res = evaluation.evaluate(p, ctrls, 4, leader.make_leader(p, 1.0), 200, 0)
    assert res.returns.mean() == pytest.approx(-0.11, abs=0.01)


def test_riccati_cost_matches_simulated_cost():
    # The unclipped closed loop's cost from z0 equals z0' P_0 z0 (no noise).
    p = params.two_vehicle()
    a, b, q, r = lqr.follower_model(p, 1)
    gains, cost = lqr.riccati(a, b, q, r, p.horizon)
    z = np.array([2.5, 2.5, 0.0, 0.0, 0.0])
    expected = z @ cost[0] @ z
    total = 0.0
    for k in range(p.horizon):
        u = -gains[k] @ z
        total += z @ q @ z + u @ r @ u
        z = a @ z + b @ u
    assert total == pytest.approx(expected, rel=1e-10)
    assert np.all(gains[-1] == 0)  # myopic last step: u = 0


def test_perturbing_gains_does_not_improve_deterministic_cost():
    p = params.two_vehicle()
    a, b, q, r = lqr.follower_model(p, 1)
    gains, cost = lqr.riccati(a, b, q, r, p.horizon)
    z0 = np.array([2.5, 2.5, 0.0, 0.0, 0.0])

    def run(g):
        z, total = z0.copy(), 0.0
        for k in range(p.horizon):
            u = -g[k] @ z
            total += z @ q @ z + u @ r @ u
            z = a @ z + b @ u
        return total

    base = run(gains)
    rng = np.random.default_rng(0)
    for _ in range(5):
        assert run(gains + 0.01 * rng.normal(size=gains.shape)) >= base

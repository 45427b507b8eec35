"""The fitted linear feedback behind vehicles the follower cannot move (control/fitted_linear)."""

import dataclasses

import numpy as np
import pytest

from v2xplatoon.control.fitted_linear import (
    ExogenousEpisodes,
    cost_and_gradient,
    fit_linear_feedback,
)
from v2xplatoon.control.lqr import LinearController, lqr_controller
from v2xplatoon.experiments.voi_trained import record_episodes
from v2xplatoon.scenarios import make_task
from v2xplatoon.sim.evaluation import evaluate_task
from v2xplatoon.sim.params import paper_platoon


def _task(ssdp: str, horizon: int = 12, **params):
    p = dataclasses.replace(paper_platoon(), horizon=horizon, **params)
    return make_task("platoon", ssdp=ssdp, vehicle=4, params=p)


@pytest.mark.parametrize("ssdp", ["P4", "P5", "TPLF"])
def test_cost_is_the_rollout_return_of_the_same_gains(ssdp):
    # tight input bounds, so that the clip binds on some steps
    task = _task(ssdp, u_min=-0.4, u_max=0.4)
    ep = record_episodes(task, 64, seed=5)
    gains = lqr_controller(task.params, 4, ssdp).gains * 1.3
    cost, _ = cost_and_gradient(gains, ep, task.params)
    ctrl = LinearController(task.ssdp, 4, gains, task.params.u_min, task.params.u_max)
    returns = evaluate_task(task, ctrl, 64, seed=5).returns
    assert -cost == pytest.approx(returns.mean(), rel=1e-12, abs=1e-14)


def test_gradient_matches_finite_differences():
    task = _task("P5", horizon=8, u_min=-0.5, u_max=0.5)
    ep = record_episodes(task, 32, seed=1)
    rng = np.random.default_rng(0)
    gains = lqr_controller(task.params, 4, "P5").gains + 0.1 * rng.standard_normal((8, ep.dim))
    _, grad = cost_and_gradient(gains, ep, task.params)
    eps = 1e-6
    for k, c in [(0, 0), (3, 2), (7, 1), (5, ep.dim - 1)]:
        up, dn = gains.copy(), gains.copy()
        up[k, c] += eps
        dn[k, c] -= eps
        num = cost_and_gradient(up, ep, task.params)[0] - cost_and_gradient(dn, ep, task.params)[0]
        assert grad[k, c] == pytest.approx(num / (2 * eps), rel=1e-5, abs=1e-12)


def test_fit_improves_on_its_start_and_on_held_out_episodes():
    task = _task("P5", horizon=20)
    p = task.params
    start = lqr_controller(p, 4, "P5").gains * 0.5  # a poor start
    fit = fit_linear_feedback(record_episodes(task, 400, seed=2), p, start)
    assert fit.fit_return > fit.start_return
    held_out = [
        evaluate_task(task, LinearController(task.ssdp, 4, g, p.u_min, p.u_max), 400, 3).returns
        for g in (start, fit.gains)
    ]
    assert held_out[1].mean() > held_out[0].mean()


def test_errors_name_what_is_wrong():
    with pytest.raises(ValueError, match="observes followers"):
        record_episodes(_task("P6"), 4, 0)
    ep = record_episodes(_task("P4"), 4, 0)
    with pytest.raises(ValueError, match="start: gains must be"):
        fit_linear_feedback(ep, _task("P4").params, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="ExogenousEpisodes"):
        ExogenousEpisodes(4, np.zeros((2, 3)), np.zeros((5, 3, 2)), np.zeros((5, 3)))

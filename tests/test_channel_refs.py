"""References under a V2X channel: exact delayed costs, the predictor, CACC string stability."""

import dataclasses

import numpy as np
import pytest

from v2xplatoon.control.cacc import cacc_controller, string_stability_peak
from v2xplatoon.control.channel_refs import (
    delayed_expected_returns,
    delayed_string_stability_peak,
    min_string_stable_headway,
    predictor,
)
from v2xplatoon.control.linear_platoon import expected_returns
from v2xplatoon.control.lqr import default_controllers, lqr_controller
from v2xplatoon.scenarios import make_task
from v2xplatoon.sim.channel import parse_channel
from v2xplatoon.sim.evaluation import evaluate_task
from v2xplatoon.sim.params import paper_platoon


def test_delay_zero_is_the_channel_free_exact_return():
    p = paper_platoon()
    ctrls = default_controllers(p)
    np.testing.assert_allclose(
        delayed_expected_returns(p, ctrls, 0), expected_returns(p, ctrls), rtol=1e-12
    )


@pytest.mark.parametrize("delay", [1, 2, 3])
def test_delayed_exact_return_equals_a_deterministic_simulation(delay):
    # leader input 0 and small start errors: one episode is the expectation, nothing clips
    p = dataclasses.replace(paper_platoon(), initial_error=(0.3, -0.2, 0.1))
    ctrls = default_controllers(p)
    exact = delayed_expected_returns(p, ctrls, delay, leader_std=0.0)
    task = make_task(
        "platoon", params=p, ssdp="P4", channel=parse_channel(f"delay={delay}"), leader_std=0.0
    )
    res = evaluate_task(task, ctrls[4], 1, 0)
    assert np.abs(res.trajectory.inputs).max() < p.u_max
    np.testing.assert_allclose(res.trajectory.rewards.sum(axis=0)[0], exact, rtol=1e-9)
    assert exact[4] != pytest.approx(delayed_expected_returns(p, ctrls, 0, leader_std=0.0)[4])


def test_delayed_exact_return_within_monte_carlo_interval():
    p = dataclasses.replace(paper_platoon(), initial_error=(0.3, -0.2, 0.0))
    ctrls = default_controllers(p)
    exact = delayed_expected_returns(p, ctrls, 2, leader_std=0.3)[1:4]
    task = make_task(
        "platoon", params=p, ssdp="P4", channel=parse_channel("delay=2"), leader_std=0.3
    )
    res = evaluate_task(task, ctrls[4], 400, 3)
    ret = res.trajectory.rewards.sum(axis=0)[:, 1:4]
    se = ret.std(axis=0, ddof=1) / np.sqrt(ret.shape[0])
    assert np.all(np.abs(ret.mean(axis=0) - exact) < 4 * se)


def test_exact_delayed_refuses_nonlinear_or_bad_delay():
    p = paper_platoon()
    with pytest.raises(ValueError, match="delay"):
        delayed_expected_returns(p, default_controllers(p), -1)
    with pytest.raises(ValueError, match="every follower"):
        delayed_expected_returns(p, {1: lqr_controller(p, 1, "P4")}, 1)


def test_predictor_is_identity_on_fresh_messages_and_helps_under_delay():
    p = paper_platoon()
    base = lqr_controller(p, 4, "P4")
    pred = predictor(base, p, 4)
    assert pred.ssdp.name == "P4+age"
    perfect = make_task("platoon", ssdp="P4", channel=parse_channel("perfect"))
    a = evaluate_task(perfect, base, 30, 0).returns
    b = evaluate_task(perfect, pred, 30, 0).returns
    assert a.tobytes() == b.tobytes()
    delayed = make_task("platoon", ssdp="P4", channel=parse_channel("delay=3"))
    assert (
        evaluate_task(delayed, pred, 100, 0).returns.mean()
        > evaluate_task(delayed, base, 100, 0).returns.mean()
    )
    with pytest.raises(ValueError, match="age"):
        predictor(pred, p, 4)


def test_cacc_string_stability_degrades_with_delay():
    p = paper_platoon()
    peak0 = delayed_string_stability_peak(p, 1, 0)
    assert peak0 == pytest.approx(string_stability_peak(p, 1)[0], rel=1e-6)
    peaks = [delayed_string_stability_peak(p, 1, d) for d in range(5)]
    assert all(b > a for a, b in zip(peaks[1:], peaks[2:], strict=False)) and peaks[3] > 1
    h = [min_string_stable_headway(p, 1, d) for d in (0, 2, 4)]
    assert h[0] < h[1] < h[2] < 5
    assert delayed_string_stability_peak(p, 1, 2, time_gap=h[1] + 0.01) <= 1 + 1e-6
    assert delayed_string_stability_peak(p, 1, 2, time_gap=h[1] - 0.05) > 1
    # CACC under a fixed delay is a linear loop: its exact return is computable too
    q = dataclasses.replace(p, initial_error=(0.3, -0.2, 0.1))
    ctrls = {j: cacc_controller(q, j, "P4") for j in range(1, 6)}
    task = make_task(
        "platoon", params=q, ssdp="P4", channel=parse_channel("delay=2"), leader_std=0.0
    )
    task = dataclasses.replace(task, controllers={j: c for j, c in ctrls.items() if j != 4})
    sim = evaluate_task(task, ctrls[4], 1, 0).trajectory.rewards.sum(axis=0)[0]
    np.testing.assert_allclose(
        delayed_expected_returns(q, ctrls, 2, leader_std=0.0), sim, rtol=1e-9
    )

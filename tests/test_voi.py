"""eq38 pipeline: synthetic linear-Gaussian chain with a known answer, structure, bad input."""

import numpy as np
import pytest

from v2xplatoon.analysis.voi import (
    VoISamples,
    info_columns,
    record_samples,
    value_of_information,
)
from v2xplatoon.control import lqr
from v2xplatoon.sim import leader, params


def _chain_samples(n=4000, seed=0):
    """A 4-vehicle chain (N = 4, vehicle 3) whose target is linear in the P5 information:
    u_{2,k+1} = a * acc_1,k + noise, everything else independent noise. Then
    eq38(P4 vs P5) = I(u_2'; acc_1 | acc_2, u_2) = 1/2 log(1 + a^2 var / noise_var)."""
    rng = np.random.default_rng(seed)
    horizon, n_veh = 4, 4
    q = {name: rng.normal(size=(horizon, n, n_veh)) for name in ("e_p", "e_v", "acc", "u")}
    a, noise = 0.8, 0.5
    for k in range(horizon - 1):
        q["u"][k + 1, :, 2] = a * q["acc"][k, :, 1] + noise * rng.normal(size=n)
    truth = 0.5 * np.log(1 + a**2 / noise**2)
    return VoISamples(3, n_veh, q), truth


def test_gaussian_pipeline_recovers_known_cmi_and_shuffle_floor_is_zero():
    samples, truth = _chain_samples()
    res = value_of_information(
        samples, ["P4", "TPF"], "P5", "gaussian", shuffles=3, steps=[0, 1, 2]
    )
    np.testing.assert_allclose(res.values["P4"], truth, atol=0.05)
    # TPF adds acc_1 (vehicle i-2 = 1): nothing is left for P5 to add
    np.testing.assert_allclose(res.values["TPF"], 0.0, atol=0.01)
    assert np.all(np.abs(res.shuffled["P4"]) < 0.01)
    rows = res.rows()
    assert len(rows) == 6 and {"method", "pm", "k", "value", "shuffled"} <= set(rows[0])


def test_info_columns_exclude_own_state_and_are_nested():
    p4, p5 = info_columns("P4", 4, 6), info_columns("P5", 4, 6)
    assert (4, "e_p") not in p4 and len(p4) == 2 and len(p5) == 14
    assert set(p4) <= set(p5)


def test_platoon_lqr_samples_have_the_chain_rule_ordering():
    p = params.paper_platoon()
    preds = {j: lqr.lqr_controller(p, j, "P4") for j in (1, 2, 3)}
    s = record_samples(p, preds, 4, leader.GaussianLeader(), 200, 0)
    res = value_of_information(s, ["P4", "TPF", "TPLF"], steps=range(5, 80, 15), shuffles=1)
    assert np.all(res.values["P4"] >= res.values["TPF"] - 1e-9)
    assert np.all(res.values["TPF"] >= res.values["TPLF"] - 1e-9)
    assert res.values["P4"].mean() > 0.3  # the predecessor's next input is predictable


def test_missing_predecessors_and_non_nested_ssdps_are_errors():
    p = params.paper_platoon()
    with pytest.raises(ValueError, match=r"predecessors \[2, 3\]"):
        record_samples(p, {1: lqr.lqr_controller(p, 1, "P4")}, 4, leader.GaussianLeader(), 5)
    samples, _ = _chain_samples(n=50)
    with pytest.raises(ValueError, match="not in"):
        value_of_information(samples, ["TPF"], "P4", steps=[0])
    res = value_of_information(samples, ["P6"], "P5", steps=[0])  # P6 = P5 for the last car
    assert res.values["P6"][0] == 0.0

"""Estimators of eq38 against the exact value for a platoon of linear controllers.

Predecessors 1-3 of vehicle 4 in the paper platoon run clipped LQR(P4). For a Gaussian
leader and no clipping, ``u_{3,k+1}`` and the V2X information at step ``k`` are jointly
Gaussian and :func:`~v2xplatoon.control.value_of_information.exact_value_of_information`
gives eq38 exactly (``include_own_state=False``: the V2X information only, like
:func:`~v2xplatoon.analysis.voi.value_of_information`).

The Monte-Carlo samples use leader std 0.5 m/s^2: the leader's clip at 2.6 m/s^2 is then
5.2 std away (about one clipped draw per 5e6) and the followers' input and acceleration
bounds (2.6 m/s^2) are never reached (checked below), so the samples are, to sampling
accuracy, drawn from the linear-Gaussian model of the exact reference (the value does not
depend on the leader's std).

Measured (4000 episodes, seed 1; exact / gaussian / knn [nats]):

====  ====  ======  ========  ======
Pm    k     exact   gaussian  knn
====  ====  ======  ========  ======
P4    30    1.021   1.027     0.184
P4    80    1.044   1.031     0.165
PF2   50    0.192   0.192     0.143
PLF   50    0.177   0.190     0.098
TPF   50    0.004   0.005     0.001
====  ====  ======  ========  ======
"""

from __future__ import annotations

import numpy as np
import pytest

from v2xplatoon.analysis import voi as avoi
from v2xplatoon.analysis.cmi import conditional_mutual_information
from v2xplatoon.control import lqr
from v2xplatoon.control import value_of_information as cvoi
from v2xplatoon.sim import params
from v2xplatoon.sim.leader import GaussianLeader

VEHICLE = 4
EPISODES = 4000
LEADER_STD = 0.5
GAUSS_STEPS = [10, 30, 50, 80]
GAUSS_PMS = ["P4", "PF2", "PLF", "TPF"]
BOOTSTRAP = 50
# Allowance for what the bootstrap SE does not cover: the dof-corrected estimator's
# remaining small-sample bias (O(dim / n), a few 1e-3 nats at n = 4000, dim <= 14),
# the noise of a 50-replicate bootstrap SE, and clipping (measured: none). Observed
# deviations over seeds 1-3: at most 0.027 nats, |dev| / SE at most 2.9.
SYSTEMATIC = 0.02
N_SE = 3.0


@pytest.fixture(scope="module")
def platoon() -> params.PlatoonParams:
    return params.paper_platoon()


@pytest.fixture(scope="module")
def controllers(platoon: params.PlatoonParams) -> dict[int, lqr.LinearController]:
    return {j: lqr.lqr_controller(platoon, j, "P4") for j in range(1, platoon.n_vehicles)}


@pytest.fixture(scope="module")
def samples(
    platoon: params.PlatoonParams, controllers: dict[int, lqr.LinearController]
) -> avoi.VoISamples:
    preds = {j: controllers[j] for j in range(1, VEHICLE)}
    leader = GaussianLeader(std=LEADER_STD)
    return avoi.record_samples(platoon, preds, VEHICLE, leader, episodes=EPISODES, seed=1)


@pytest.fixture(scope="module")
def exact(
    platoon: params.PlatoonParams, controllers: dict[int, lqr.LinearController]
) -> dict[str, np.ndarray]:
    pms = ["P4", "PF2", "PLF", "TPF", "TPLF"]
    return {
        pm: cvoi.exact_value_of_information(
            platoon, controllers, VEHICLE, pm, "P5", LEADER_STD, include_own_state=False
        )
        for pm in pms
    }


def _columns(
    samples: avoi.VoISamples, pm: str, k: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``x = u_{i-1,k+1}``, ``y = I_n \\ I_m``, ``z = I_m`` as value_of_information builds them."""
    n = samples.n_vehicles
    cols_n = avoi.info_columns("P5", VEHICLE, n)
    cols_m = avoi.info_columns(pm, VEHICLE, n)
    cols_y = [c for c in cols_n if c not in cols_m]
    x = samples.column(k + 1, VEHICLE - 1, "u")
    y = np.stack([samples.column(k, j, q) for j, q in cols_y], axis=1)
    z = np.stack([samples.column(k, j, q) for j, q in cols_m], axis=1)
    return x, y, z


def test_clipping_does_not_bind(platoon: params.PlatoonParams, samples: avoi.VoISamples) -> None:
    # The exact reference assumes the linear (unclipped) closed loop.
    u = samples.quantities["u"][:, :, :VEHICLE]
    acc = samples.quantities["acc"][:, :, :VEHICLE]
    assert np.abs(u).max() < min(platoon.u_max, -platoon.u_min, 2.6)
    assert acc.max() < platoon.acc_max and acc.min() > platoon.acc_min


def test_exact_default_is_v2x_information_only(
    platoon: params.PlatoonParams,
    controllers: dict[int, lqr.LinearController],
    exact: dict[str, np.ndarray],
) -> None:
    default = cvoi.exact_value_of_information(platoon, controllers, VEHICLE, "P4", "P5")
    np.testing.assert_array_equal(default, exact["P4"])
    with_own = cvoi.exact_value_of_information(
        platoon, controllers, VEHICLE, "P4", "P5", include_own_state=True
    )
    assert exact["P4"][50] == pytest.approx(1.0402, abs=1e-4)
    assert with_own[50] == pytest.approx(0.6441, abs=1e-4)


@pytest.mark.parametrize("pm", GAUSS_PMS)
def test_gaussian_estimator_tracks_exact_eq38(
    pm: str, samples: avoi.VoISamples, exact: dict[str, np.ndarray]
) -> None:
    res = avoi.value_of_information(samples, [pm], method="gaussian", shuffles=1, steps=GAUSS_STEPS)
    est = res.values[pm]
    truth = exact[pm][GAUSS_STEPS]
    se = np.empty(len(GAUSS_STEPS))
    for s, k in enumerate(GAUSS_STEPS):
        x, y, z = _columns(samples, pm, k)
        boot = conditional_mutual_information(x, y, z, bootstrap=BOOTSTRAP, rng=k)
        assert boot.value == pytest.approx(est[s], abs=1e-12)  # same columns as the pipeline
        assert boot.ci_low is not None and boot.ci_high is not None
        se[s] = (boot.ci_high - boot.ci_low) / (2 * 1.96)
    assert np.all(np.isfinite(est))
    np.testing.assert_array_less(np.abs(est - truth), SYSTEMATIC + N_SE * se)
    # The shuffled-y bias floor of the dof-corrected estimator is ~0.
    assert np.all(res.shuffled[pm] < 0.005)


def test_knn_is_biased_low_when_the_value_is_large(
    samples: avoi.VoISamples, exact: dict[str, np.ndarray]
) -> None:
    # KSG in dy = 14 (P4: nothing conditioned) or dy = 10 given dz = 4 (PLF) is biased
    # low (docs/ssdps.md §8); here it recovers about 1/6 of P4's 1 nat and half of PLF's 0.18.
    for pm, steps in (("P4", [30, 80]), ("PLF", [50, 80])):
        res = avoi.value_of_information(samples, [pm], method="knn", shuffles=1, steps=steps)
        knn, truth = res.values[pm], exact[pm][steps]
        assert np.all(truth > 0.15)
        assert np.all(knn < truth - 0.05), (pm, knn, truth)
        assert np.all(knn > res.shuffled[pm] + 0.05)  # but it does see information
    res = avoi.value_of_information(samples, ["P4"], method="knn", shuffles=1, steps=[50])
    assert res.values["P4"][0] < 0.5 * exact["P4"][50]


@pytest.mark.parametrize("pm", ["TPF", "TPLF"])
def test_knn_near_zero_where_the_value_is_near_zero(
    pm: str, samples: avoi.VoISamples, exact: dict[str, np.ndarray]
) -> None:
    steps = [50, 80]
    truth = exact[pm][steps]
    assert np.all(truth < 0.005)
    res = avoi.value_of_information(samples, [pm], method="knn", shuffles=1, steps=steps)
    assert np.all(np.abs(res.values[pm]) < 0.01)
    assert np.all(np.abs(res.values[pm] - truth) < 0.01)

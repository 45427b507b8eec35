"""Tests of the conditional-mutual-information estimators (docs/ssdps.md §8, eq38).

Every accuracy test uses jointly Gaussian data whose CMI is known exactly from its
covariance (``gaussian_cmi_from_covariance``), which is itself checked against
closed forms first.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from typing import Any

import numpy as np
import pytest

from v2xplatoon.analysis import (
    ESTIMATORS,
    CMIResult,
    EstimatorBiasWarning,
    conditional_mutual_information,
    gaussian_cmi_from_covariance,
    register_estimator,
    shuffle_baseline,
)

FloatArray = np.ndarray


def structural_cov(
    dx: int, dy: int, dz: int, target: float, seed: int, *, xz: float = 0.7
) -> FloatArray:
    """Covariance of ``(x, y, z)`` for ``x = C z + A y + e_x``, ``y = B z + e_y``.

    ``Var(e_x) = I`` and, for ``dx = 1``, ``A`` is scaled so that
    ``I(X; Y | Z) = 1/2 log(1 + A Var(e_y) A^T) = target`` exactly. For ``dx > 1``
    ``target`` is the squared scale of ``A`` and the truth comes from the covariance.
    Both ``x`` and ``y`` depend on ``z`` (through ``C`` and ``B``), so ``target = 0`` is
    the "dependent marginally, independent given z" case.
    """
    r = np.random.default_rng(seed)
    lz = r.normal(size=(dz, dz))
    cov_z = lz @ lz.T / max(dz, 1) + np.eye(dz)
    b = 0.8 * r.normal(size=(dy, dz))
    ly = r.normal(size=(dy, dy))
    cov_ey = ly @ ly.T / dy + 0.5 * np.eye(dy)
    c = xz * r.normal(size=(dx, dz))
    a0 = r.normal(size=(dx, dy))
    scale2 = (math.exp(2.0 * target) - 1.0) / np.trace(a0 @ cov_ey @ a0.T) if dx == 1 else target
    a = math.sqrt(scale2) * a0
    # (x, y, z) = M (z, e_y, e_x) with independent blocks.
    m_z = np.hstack([np.eye(dz), np.zeros((dz, dy + dx))])
    m_y = np.hstack([b, np.eye(dy), np.zeros((dy, dx))])
    m_x = c @ m_z + a @ m_y + np.hstack([np.zeros((dx, dz + dy)), np.eye(dx)])
    m = np.vstack([m_x, m_y, m_z])
    d = dx + dy + dz
    cov_w = np.zeros((d, d))
    cov_w[:dz, :dz] = cov_z
    cov_w[dz : dz + dy, dz : dz + dy] = cov_ey
    cov_w[dz + dy :, dz + dy :] = np.eye(dx)
    return m @ cov_w @ m.T


def indices(dx: int, dy: int, dz: int) -> tuple[list[int], list[int], list[int]]:
    return list(range(dx)), list(range(dx, dx + dy)), list(range(dx + dy, dx + dy + dz))


def sample(
    cov: FloatArray, dx: int, dy: int, n: int, seed: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    w = np.random.default_rng(seed).standard_normal((n, cov.shape[0])) @ np.linalg.cholesky(cov).T
    return w[:, :dx], w[:, dx : dx + dy], w[:, dx + dy :]


def gaussian_case(
    dx: int, dy: int, dz: int, target: float, n: int, seed: int = 0
) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    cov = structural_cov(dx, dy, dz, target, seed=seed + 100)
    truth = gaussian_cmi_from_covariance(cov, *indices(dx, dy, dz))
    x, y, z = sample(cov, dx, dy, n, seed)
    return x, y, z, truth


# ------------------------------------------------------------------ exact reference


@pytest.mark.parametrize("rho", [0.0, 0.3, 0.8, -0.95])
def test_reference_matches_bivariate_closed_form(rho: float) -> None:
    cov = np.array([[1.0, rho], [rho, 1.0]]) * 2.5
    got = gaussian_cmi_from_covariance(cov, [0], [1], [])
    assert got == pytest.approx(-0.5 * math.log(1.0 - rho**2), abs=1e-12)


@pytest.mark.parametrize(("dy", "dz", "target"), [(1, 1, 0.0), (3, 4, 0.05), (5, 8, 1.0)])
def test_reference_matches_structural_closed_form(dy: int, dz: int, target: float) -> None:
    cov = structural_cov(1, dy, dz, target, seed=5)
    assert gaussian_cmi_from_covariance(cov, *indices(1, dy, dz)) == pytest.approx(target, abs=1e-9)


def test_reference_infinite_and_chain_rule() -> None:
    cov = structural_cov(1, 2, 2, 0.4, seed=6)
    ix, iy, iz = indices(1, 2, 2)
    # Chain rule: I(X; Y1, Y2 | Z) = I(X; Y1 | Z) + I(X; Y2 | Y1, Z).
    whole = gaussian_cmi_from_covariance(cov, ix, iy, iz)
    part = gaussian_cmi_from_covariance(cov, ix, iy[:1], iz)
    rest = gaussian_cmi_from_covariance(cov, ix, iy[1:], iy[:1] + iz)
    assert whole == pytest.approx(part + rest, abs=1e-10)
    # X an exact copy of Y1: infinite.
    sing = np.array([[1.0, 1.0, 0.2], [1.0, 1.0, 0.2], [0.2, 0.2, 1.0]])
    assert gaussian_cmi_from_covariance(sing, [0], [1], [2]) == math.inf


def low_rank_factor(
    dx: int, dy: int, dz: int, r: int, rz: int, ry: int, seed: int, *, grade: float = 3.0
) -> FloatArray:
    """Factor ``L (d, r)`` of ``cov = L L^T``: rank-deficient and ill-conditioned.

    Rows are ``(x, y, z)`` as linear maps of ``r < d`` i.i.d. latent noises with
    geometrically graded scales ``1 ... 10^-grade`` (like a platoon's observations,
    linear in a few leader noises): ``z`` (``dz > rz`` rows) uses the first ``rz``
    latents only, ``y`` the first ``ry``, ``x`` all of them with an O(1) share in the
    ``r - ry`` latents nothing else sees (finite CMI). Row scales span four decades
    (variances eight), as the platoon's quantities do.
    """
    g = np.random.default_rng(seed)
    scale = 10.0 ** -np.linspace(0.0, grade, r)
    lz = np.zeros((dz, r))
    lz[:, :rz] = g.normal(size=(dz, rz))
    ly = np.zeros((dy, r))
    ly[:, :ry] = g.normal(size=(dy, ry))
    lx = g.normal(size=(dx, r)) * scale
    lx[:, ry:] = g.normal(size=(dx, r - ry)) * scale[ry - 1]
    factor = np.vstack([lx, ly * scale, lz * scale])
    return factor * 10.0 ** g.uniform(-4.0, 0.0, size=(dx + dy + dz, 1))


def factor_cmi(factor: FloatArray, ix: list[int], iy: list[int], iz: list[int]) -> float:
    """``I(X; Y | Z)`` from the factor, in latent coordinates (no covariance formed).

    ``Sigma_{X|W} = R^T R`` with ``R`` the residual of ``L_X^T`` after projecting on
    the column space of ``L_W^T`` (an orthonormal basis from the SVD): the
    square-root form, whose accuracy depends on ``cond(L_W)``, not ``cond(L_W)^2``.
    """

    def conditional(given: list[int]) -> FloatArray:
        a = factor[ix].T
        if given:
            u, sv, _ = np.linalg.svd(factor[given].T, full_matrices=False)
            u = u[:, sv > 1e-12 * sv[0]]
            a = a - u @ (u.T @ a)
        return a.T @ a

    return 0.5 * (
        np.linalg.slogdet(conditional(iz))[1] - np.linalg.slogdet(conditional(iy + iz))[1]
    )


LOW_RANK_SHAPES = [(1, 5, 7, 8, 4, 6), (2, 4, 6, 9, 3, 7), (1, 3, 9, 10, 5, 8)]


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize(("dx", "dy", "dz", "r", "rz", "ry"), LOW_RANK_SHAPES)
def test_reference_on_low_rank_ill_conditioned_covariance(
    dx: int, dy: int, dz: int, r: int, rz: int, ry: int, seed: int
) -> None:
    factor = low_rank_factor(dx, dy, dz, r, rz, ry, seed)
    cov = factor @ factor.T
    ix, iy, iz = indices(dx, dy, dz)
    assert np.linalg.matrix_rank(cov) < cov.shape[0]  # rank-deficient by construction
    truth = factor_cmi(factor, ix, iy, iz)
    assert 0.0 < truth < 12.0
    assert gaussian_cmi_from_covariance(cov, ix, iy, iz) == pytest.approx(truth, abs=1e-6)
    # Invariant under rescaling the variables (correlation scaling inside).
    d = np.diag(10.0 ** np.linspace(-3.0, 3.0, cov.shape[0]))
    assert gaussian_cmi_from_covariance(d @ cov @ d, ix, iy, iz) == pytest.approx(truth, abs=1e-6)


def test_low_rank_factor_formula_matches_mpmath() -> None:
    mpmath = pytest.importorskip("mpmath")
    dx, dy, dz, r, rz, ry = LOW_RANK_SHAPES[0]
    factor = low_rank_factor(dx, dy, dz, r, rz, ry, seed=0)
    ix, iy, iz = indices(dx, dy, dz)
    with mpmath.workdps(60):
        big = mpmath.matrix(factor.tolist())

        def cond_var(given: list[int]) -> Any:
            # Var(x | W) = a^T (I - P) a with P the projection on span(L_W^T): Gram-Schmidt.
            basis: list[Any] = []
            for j in given:
                v = big[j, :].T
                for q in basis:
                    v = v - (q.T * v)[0] * q
                norm = mpmath.norm(v)
                if norm > mpmath.mpf(10) ** -40 * mpmath.norm(big[j, :]):
                    basis.append(v / norm)
            a = big[ix[0], :].T
            for q in basis:
                a = a - (q.T * a)[0] * q
            return (a.T * a)[0]

        exact = float(mpmath.log(cond_var(iz) / cond_var(iy + iz)) / 2)
    assert factor_cmi(factor, ix, iy, iz) == pytest.approx(exact, abs=1e-9)
    cov = factor @ factor.T
    assert gaussian_cmi_from_covariance(cov, ix, iy, iz) == pytest.approx(exact, abs=1e-6)


def test_reference_exact_zero_and_infinite_on_low_rank_covariance() -> None:
    dx, dy, dz, r, rz, ry = LOW_RANK_SHAPES[0]
    factor = low_rank_factor(dx, dy, dz, r, rz, ry, seed=3)
    ix, iy, iz = indices(dx, dy, dz)
    # y replaced by linear combinations of z: it adds nothing, exactly 0.
    g = np.random.default_rng(0)
    f0 = factor.copy()
    f0[iy] = g.normal(size=(dy, dz)) @ factor[iz]
    assert gaussian_cmi_from_covariance(f0 @ f0.T, ix, iy, iz) == 0.0
    # x a linear function of (y, z), z rank-deficient: infinite.
    f1 = factor.copy()
    f1[ix] = g.normal(size=(1, dy)) @ factor[iy] + g.normal(size=(1, dz)) @ factor[iz]
    assert gaussian_cmi_from_covariance(f1 @ f1.T, ix, iy, iz) == math.inf
    # x a linear function of z alone: 0 (nothing left to learn), also with y informative.
    f2 = factor.copy()
    f2[ix] = g.normal(size=(1, dz)) @ factor[iz]
    assert gaussian_cmi_from_covariance(f2 @ f2.T, ix, iy, iz) == 0.0
    # a constant (zero-variance) variable in z changes nothing.
    f3 = factor.copy()
    f3[iz[0]] = 0.0
    truth = factor_cmi(f3, ix, iy, iz)
    assert gaussian_cmi_from_covariance(f3 @ f3.T, ix, iy, iz) == pytest.approx(truth, abs=1e-6)


PLATOON_STEPS = [10, 30, 50, 80]


@pytest.mark.parametrize("include_own_state", [True, False])
def test_reference_matches_exact_eq38_on_the_platoon(include_own_state: bool) -> None:
    """The covariance route agrees with the square-root exact eq38.

    The platoon's covariances are rank-deficient (at step k everything is linear in
    k + 2 leader noises) with variances over six decades; before the rank-revealing
    Schur complements this gave 0.618 instead of 0.644 nats (P4, k = 50, own state
    included) and 0.115 / 0.163 instead of 0.077 / 0.089 (PF2, k = 50 / 80).
    """
    from v2xplatoon.control import lqr
    from v2xplatoon.control import value_of_information as voi
    from v2xplatoon.sim import params

    p = params.paper_platoon()
    ctrls = {j: lqr.lqr_controller(p, j, "P4") for j in range(1, p.n_vehicles)}
    own = include_own_state
    cov = voi.joint_covariance(p, ctrls, 4, "P5", include_own_state=own)
    for pm in ("P4", "PF2", "PLF", "TPF", "TPLF"):
        exact = voi.exact_value_of_information(p, ctrls, 4, pm, "P5", include_own_state=own)
        _, y, z = voi.eq38_columns(p, 4, pm, "P5", include_own_state=own)
        iy, iz = [1 + c for c in y], [1 + c for c in z]
        got = [gaussian_cmi_from_covariance(cov[k], [0], iy, iz) for k in PLATOON_STEPS]
        np.testing.assert_allclose(got, exact[PLATOON_STEPS], atol=1e-4, err_msg=pm)
    if own:
        _, y, z = voi.eq38_columns(p, 4, "P4", "P5", include_own_state=True)
        value = gaussian_cmi_from_covariance(cov[50], [0], [1 + c for c in y], [1 + c for c in z])
        assert value == pytest.approx(0.6441, abs=1e-4)


# ----------------------------------------------------------------- gaussian estimator

GAUSSIAN_CASES = [
    (1, 1, 1, 0.0),
    (1, 3, 4, 0.0),
    (1, 3, 4, 0.05),
    (1, 5, 8, 0.4),
    (1, 5, 8, 1.0),
    (1, 2, 0, 0.4),
    (2, 3, 2, 0.3),
]


@pytest.mark.parametrize(("dx", "dy", "dz", "target"), GAUSSIAN_CASES)
def test_gaussian_estimator_accuracy(dx: int, dy: int, dz: int, target: float) -> None:
    x, y, z, truth = gaussian_case(dx, dy, dz, target, n=2000, seed=1)
    res = conditional_mutual_information(x, y, z, method="gaussian")
    assert res.method == "gaussian" and res.n == 2000 and not res.infinite
    assert abs(res.value - truth) < 0.08


def test_gaussian_dof_correction_removes_small_sample_bias() -> None:
    # n = 100 with 13 regressors: the uncorrected 1/2 log(RSS_z / RSS_yz) is biased up
    # by about 1/2 log((n - r_z) / (n - r_yz)) = 0.028 nats; the corrected one is not.
    cov = structural_cov(1, 5, 8, 0.4, seed=23)
    values = [
        conditional_mutual_information(*sample(cov, 1, 5, 100, seed)).value for seed in range(200)
    ]
    assert np.mean(values) == pytest.approx(0.4, abs=0.015)


def test_true_zero_despite_marginal_dependence() -> None:
    x, y, z, truth = gaussian_case(1, 3, 4, 0.0, n=2000, seed=2)
    assert truth == pytest.approx(0.0, abs=1e-12)
    # x and y are strongly dependent marginally (both driven by z) ...
    assert conditional_mutual_information(x, y, None).value > 0.1
    # ... but conditionally independent given z.
    assert conditional_mutual_information(x, y, z).value < 0.01


def test_gaussian_invariant_under_linear_maps() -> None:
    x, y, z, _ = gaussian_case(1, 3, 4, 0.4, n=500, seed=3)
    r = np.random.default_rng(30)
    my = r.normal(size=(3, 3)) + 2 * np.eye(3)
    mz = r.normal(size=(4, 4)) + 2 * np.eye(4)
    base = conditional_mutual_information(x, y, z).value
    mapped = conditional_mutual_information(3.0 * x - 1.0, y @ my + 5.0, z @ mz - 2.0).value
    assert base > 0.2
    assert mapped == pytest.approx(base, abs=1e-8)


def test_gaussian_infinite_when_x_is_linear_in_y_and_z() -> None:
    _, y, z, _ = gaussian_case(1, 3, 2, 0.4, n=300, seed=4)
    x = y @ np.array([0.5, -1.0, 2.0]) + z @ np.array([1.5, 0.3]) + 4.0
    res = conditional_mutual_information(x, y, z)
    assert res.infinite and res.value == math.inf and res.p_value == 0.0
    # One deterministic column of a 2-d x suffices.
    x2 = np.column_stack([x, np.random.default_rng(40).normal(size=300)])
    assert conditional_mutual_information(x2, y, z).infinite


def test_gaussian_zero_when_x_is_determined_by_z_alone() -> None:
    _, y, z, _ = gaussian_case(1, 2, 2, 0.4, n=300, seed=5)
    res = conditional_mutual_information(z @ np.array([1.0, -2.0]), y, z)
    assert res.value == 0.0 and not res.infinite
    assert res.diagnostics["x_directions_determined_by_z"] == 1


def test_gaussian_rank_deficient_y_matches_full_rank() -> None:
    x, y, z, _ = gaussian_case(1, 3, 2, 0.4, n=400, seed=6)
    base = conditional_mutual_information(x, y, z)
    y_dup = np.column_stack([y, y[:, 0], y[:, 1] - 2.0 * y[:, 2]])
    dup = conditional_mutual_information(x, y_dup, z)
    assert dup.diagnostics["rank_yz"] == base.diagnostics["rank_yz"] == 1 + 3 + 2
    assert dup.value == pytest.approx(base.value, abs=1e-10)
    assert dup.p_value == pytest.approx(base.p_value, rel=1e-8)


def test_gaussian_f_test_p_values() -> None:
    x, y, z, _ = gaussian_case(1, 3, 4, 0.05, n=2000, seed=7)
    signal = conditional_mutual_information(x, y, z).p_value
    x, y, z, _ = gaussian_case(1, 3, 4, 0.0, n=2000, seed=7)
    noise = conditional_mutual_information(x, y, z).p_value
    assert signal is not None and noise is not None
    assert signal < 1e-6
    assert noise > 0.01


@pytest.mark.parametrize("dx", [1, 2])
def test_gaussian_p_value_is_calibrated_under_the_null(dx: int) -> None:
    cov = structural_cov(dx, 2, 3, 0.0, seed=8)
    gen = np.random.default_rng(80)
    p_values = []
    for _ in range(400):
        x, y, z = sample(cov, dx, 2, 60, int(gen.integers(2**31)))
        p = conditional_mutual_information(x, y, z).p_value
        assert p is not None
        p_values.append(p)
    rejection = np.mean(np.array(p_values) < 0.05)
    assert 0.02 < rejection < 0.09  # nominal 0.05; F-test is exact for dx <= 2


def test_gaussian_bootstrap_interval_contains_truth_and_is_seeded() -> None:
    x, y, z, truth = gaussian_case(1, 3, 4, 0.4, n=2000, seed=0)
    res = conditional_mutual_information(x, y, z, bootstrap=200, rng=90)
    assert res.ci_low is not None and res.ci_high is not None
    assert res.ci_low < truth < res.ci_high
    assert res.ci_low < res.value < res.ci_high
    assert res.ci_high - res.ci_low < 0.2
    again = conditional_mutual_information(x, y, z, bootstrap=200, rng=90)
    assert (again.ci_low, again.ci_high) == (res.ci_low, res.ci_high)


def test_gaussian_bootstrap_coverage() -> None:
    # Measured while writing this test: over 100 datasets (n = 2000, 200 resamples)
    # the 95% interval covered the truth 92 times; here a cheaper version.
    cov = structural_cov(1, 3, 4, 0.4, seed=22)
    covered = 0
    for seed in range(40):
        x, y, z = sample(cov, 1, 3, 500, 220 + seed)
        res = conditional_mutual_information(x, y, z, bootstrap=100, rng=seed)
        assert res.ci_low is not None and res.ci_high is not None
        covered += res.ci_low < 0.4 < res.ci_high
    assert covered >= 32


def test_shuffle_baseline_of_gaussian_is_near_zero() -> None:
    x, y, z, truth = gaussian_case(1, 3, 4, 0.4, n=2000, seed=10)
    assert truth > 0.3
    baseline = shuffle_baseline(x, y, z, "gaussian", repeats=10, rng=100)
    assert 0.0 <= baseline < 0.01
    assert baseline == shuffle_baseline(x, y, z, "gaussian", repeats=10, rng=100)


# ------------------------------------------------------------------------ knn estimator


@pytest.mark.parametrize(("target", "tolerance"), [(0.0, 0.03), (0.4, 0.12)])
def test_knn_low_dimension(target: float, tolerance: float) -> None:
    x, y, z, truth = gaussian_case(1, 1, 1, target, n=2000, seed=11)
    res = conditional_mutual_information(x, y, z, method="knn", k=5)
    assert res.method == "knn"
    assert abs(res.value - truth) < tolerance


def test_knn_mutual_information_without_z() -> None:
    rho = 0.6
    w = np.random.default_rng(12).multivariate_normal([0, 0], [[1, rho], [rho, 1]], size=2000)
    res = conditional_mutual_information(w[:, 0], w[:, 1], None, method="knn")
    assert res.value == pytest.approx(-0.5 * math.log(1 - rho**2), abs=0.05)


def test_knn_local_permutation_null() -> None:
    x, y, z, _ = gaussian_case(1, 1, 1, 0.4, n=500, seed=13)
    signal = conditional_mutual_information(x, y, z, "knn", permutations=20, rng=130)
    assert signal.p_value == pytest.approx(1 / 21)  # no null replicate reaches the value
    assert signal.null_mean is not None and abs(signal.null_mean) < 0.05
    x, y, z, _ = gaussian_case(1, 1, 1, 0.0, n=500, seed=13)
    noise = conditional_mutual_information(x, y, z, "knn", permutations=20, rng=130)
    assert noise.p_value is not None and noise.p_value > 0.05


def test_knn_is_biased_low_in_high_dimension() -> None:
    # docs/ssdps.md §8: KSG is biased low in high dimensions (-0.25 at dy = 12, n = 2000),
    # while the Gaussian estimator stays close to the truth on the same data.
    x, y, z, truth = gaussian_case(1, 12, 2, 0.4, n=2000, seed=14)
    knn = conditional_mutual_information(x, y, z, "knn").value
    gauss = conditional_mutual_information(x, y, z, "gaussian").value
    assert knn < truth - 0.1
    assert abs(gauss - truth) < 0.05


def test_knn_warns_on_ties_and_jitter_fixes_it() -> None:
    r = np.random.default_rng(15)
    x, y, z = (r.integers(0, 3, size=300).astype(float) for _ in range(3))
    with pytest.warns(EstimatorBiasWarning, match="jitter"):
        conditional_mutual_information(x, y, z, "knn")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        conditional_mutual_information(x, y, z, "knn", jitter=1e-10, rng=150)


# ------------------------------------------------------------------ histogram estimator


def test_histogram_is_exact_plug_in_on_discrete_low_dimensional_data() -> None:
    r = np.random.default_rng(16)
    y = r.integers(0, 5, size=5000).astype(float)
    z = r.integers(0, 5, size=5000).astype(float)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        copy = conditional_mutual_information(y.copy(), y, z, "histogram")
        indep = conditional_mutual_information(r.permutation(y), y, z, "histogram")
    assert copy.value == pytest.approx(math.log(5), abs=0.01)  # I(Y; Y | Z) = H(Y)
    assert indep.value < 0.01
    assert copy.diagnostics["occupied_yz_cells"] == 25
    assert copy.diagnostics["fraction_alone_yz"] == 0.0


def test_histogram_bias_at_paper_sample_size() -> None:
    # docs/ssdps.md §8: at n = 200 and ~14 dimensions every (y, z) cell holds one
    # sample, and the 5-bin plug-in reads about 1 nat whether the truth is 0 or 1.
    values = {}
    for target in (0.0, 1.0):
        x, y, z, truth = gaussian_case(1, 11, 2, target, n=200, seed=17)
        assert truth == pytest.approx(target, abs=1e-9)
        with pytest.warns(EstimatorBiasWarning, match="alone"):
            res = conditional_mutual_information(x, y, z, "histogram", bins=5)
        assert res.diagnostics["fraction_alone_yz"] == 1.0
        assert res.diagnostics["singleton_yz_cells"] == res.diagnostics["occupied_yz_cells"]
        values[target] = res.value
    assert values[0.0] > 0.5  # truth is 0
    assert abs(values[1.0] - values[0.0]) < 0.3  # blind to a 1-nat difference


# ------------------------------------------------------------------- API and validation


def test_z_none_empty_and_1d_inputs_agree() -> None:
    x, y, _, _ = gaussian_case(1, 1, 0, 0.4, n=300, seed=18)
    a = conditional_mutual_information(x, y, None).value
    b = conditional_mutual_information(x[:, 0], y[:, 0], np.empty((300, 0))).value
    assert a == b and a > 0.2


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"y": np.zeros((99, 1))}, "y"),
        ({"z": np.zeros((99, 2))}, "z"),
        ({"x": np.full(100, np.nan)}, "x"),
        ({"z": np.full((100, 1), np.inf)}, "z"),
        ({"y": np.zeros((100, 1, 1))}, "y"),
        ({"method": "mine"}, "method"),
        ({"method": "gaussian", "boostrap": 10}, "boostrap"),
        ({"method": "knn", "k": 0}, "k"),
        ({"method": "histogram", "bins": 1}, "bins"),
        ({"method": "gaussian", "confidence": 1.5}, "confidence"),
    ],
)
def test_bad_input_raises_value_error_naming_the_argument(
    kwargs: dict[str, object], needle: str
) -> None:
    r = np.random.default_rng(19)
    args: dict[str, object] = {
        "x": r.normal(size=100),
        "y": r.normal(size=(100, 1)),
        "z": r.normal(size=(100, 2)),
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=needle):
        conditional_mutual_information(**args)  # type: ignore[arg-type]


def test_unknown_method_and_option_list_allowed_values() -> None:
    x = np.random.default_rng(20).normal(size=(50, 3))
    with pytest.raises(ValueError, match="gaussian.*histogram.*knn"):
        conditional_mutual_information(x[:, 0], x[:, 1], x[:, 2], method="ksg")
    with pytest.raises(ValueError, match="bins"):
        conditional_mutual_information(x[:, 0], x[:, 1], x[:, 2], method="histogram", k=3)


def test_registry_accepts_new_estimators() -> None:
    def constant(x: FloatArray, y: FloatArray, z: FloatArray, *, level: float = 1.0) -> CMIResult:
        return CMIResult(value=level * z.shape[1], method="constant", n=x.shape[0])

    assert set(ESTIMATORS) >= {"gaussian", "knn", "histogram"}
    register_estimator("constant", constant)
    try:
        x = np.zeros(10)
        res = conditional_mutual_information(x, x, np.zeros((10, 2)), "constant", level=0.5)
        assert res.value == 1.0 and res.n == 10
        with pytest.raises(ValueError, match="level"):
            conditional_mutual_information(x, x, None, "constant", lvl=0.5)
        with pytest.raises(ValueError, match="already registered"):
            register_estimator("constant", constant)
    finally:
        ESTIMATORS.pop("constant", None)


def test_result_is_frozen_and_serialisable() -> None:
    x, y, z, _ = gaussian_case(1, 2, 1, 0.4, n=200, seed=21)
    res = conditional_mutual_information(x, y, z)
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.value = 0.0  # type: ignore[misc]
    d = res.to_dict()
    assert d["value"] == res.value and d["method"] == "gaussian" and d["n"] == 200
    assert set(d) == {f.name for f in dataclasses.fields(CMIResult)}
    assert d["diagnostics"]["df_hypothesis"] == 2

r"""Conditional-mutual-information estimators for the value of V2X information (eq38).

The paper's eq38 measures how much the extra information of a richer information
topology ``P_n`` tells about the preceding vehicle's next control input, beyond what
the topology ``P_m`` already provides. It equals the conditional mutual information

.. math::

    \mathrm{eq38} = I\bigl(u_{i-1,k+1};\ I_n \setminus I_m \,\big|\, I_m\bigr)
                  = I(u_{i-1,k+1}; I_n) - I(u_{i-1,k+1}; I_m),

so in this module ``x = u_{i-1,k+1}``, ``y = I_n \ I_m`` and ``z = I_m``.

Two consequences of the chain rule (docs/ssdps.md §7) matter when reading results:

* the value is *decreasing* in ``I_m``: if ``I_a ⊆ I_b`` then
  ``eq38(P_a) >= eq38(P_b)``. Since P4's information set is contained in every
  other topology's, ``P4 >= Pm`` for all ``m``, and since TPF's set is contained in
  TPLF's, ``TPF >= TPLF``. Those orderings are forced and are not evidence.
* if ``u_{i-1,k+1}`` is a deterministic function of ``I_n`` the true value is
  infinite; the Gaussian estimator reports this as ``value = inf`` and
  ``infinite = True`` instead of a large finite number.

Three estimators are registered in :data:`ESTIMATORS`:

``"gaussian"`` (main)
    Nested least squares, exact for jointly Gaussian data, with an F-test and a
    bootstrap interval. See :func:`gaussian_cmi`.
``"knn"``
    Frenzel-Pompe / Kraskov (KSG) nearest-neighbour estimator with a
    local-permutation null. See :func:`knn_cmi`.
``"histogram"``
    The paper's quantise-and-count plug-in. Severely biased at the paper's sample
    sizes and dimensions; kept for reproduction. See :func:`histogram_cmi`.

All values are in nats. Sample arrays are ``(n, d)``: one row per sample.
"""

from __future__ import annotations

import inspect
import math
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import special, stats
from scipy.spatial import cKDTree

__all__ = [
    "ESTIMATORS",
    "CMIEstimator",
    "CMIResult",
    "EstimatorBiasWarning",
    "conditional_mutual_information",
    "gaussian_cmi",
    "gaussian_cmi_from_covariance",
    "histogram_cmi",
    "knn_cmi",
    "register_estimator",
    "shuffle_baseline",
]

FloatArray = NDArray[np.float64]
RngLike = np.random.Generator | int | None


class EstimatorBiasWarning(UserWarning):
    """An estimate is dominated by estimator bias rather than by information.

    Raised, for example, by the histogram estimator when every occupied ``(y, z)``
    cell holds a single sample, so that the estimate depends only on cell occupancy.
    """


@dataclass(frozen=True)
class CMIResult:
    """Estimate of a conditional mutual information ``I(X; Y | Z)``.

    Attributes
    ----------
    value : float
        The estimate [nats]; may be ``math.inf``.
    method : str
        Registry name of the estimator that produced it.
    n : int
        Number of samples used.
    infinite : bool
        True when ``x`` is numerically a deterministic function of ``(y, z)``
        (then ``value`` is ``math.inf``).
    p_value : float or None
        p-value of the test of ``I(X; Y | Z) = 0`` where the estimator offers one
        (F-test for ``"gaussian"``, local permutation for ``"knn"``).
    ci_low, ci_high : float or None
        Bootstrap percentile interval [nats] where offered.
    null_mean : float or None
        Mean of the permutation null distribution [nats] where computed.
    diagnostics : dict
        Estimator-specific details (ranks, degrees of freedom, cell occupancy, ...).
    """

    value: float
    method: str
    n: int
    infinite: bool = False
    p_value: float | None = None
    ci_low: float | None = None
    ci_high: float | None = None
    null_mean: float | None = None
    diagnostics: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Return the result as a plain ``dict`` (diagnostics copied)."""
        return asdict(self)


CMIEstimator = Callable[..., CMIResult]
"""Estimator protocol: ``fn(x, y, z, **options) -> CMIResult``.

``x``, ``y``, ``z`` arrive validated as float64 arrays of shape ``(n, dx)``,
``(n, dy)``, ``(n, dz)`` (``dz`` may be 0). Options must be keyword-only parameters
so that :func:`conditional_mutual_information` can reject unknown ones.
"""

ESTIMATORS: dict[str, CMIEstimator] = {}
"""Registry of CMI estimators by name; extend with :func:`register_estimator`."""


def register_estimator(name: str, fn: CMIEstimator, *, overwrite: bool = False) -> CMIEstimator:
    """Register ``fn`` under ``name`` in :data:`ESTIMATORS`.

    Parameters
    ----------
    name : str
        Method name used by :func:`conditional_mutual_information`.
    fn : callable
        ``fn(x, y, z, *, option=default, ...) -> CMIResult``; see :data:`CMIEstimator`.
    overwrite : bool
        Allow replacing an existing entry.

    Returns
    -------
    callable
        ``fn`` itself.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"name must be a non-empty string, got {name!r}")
    if not callable(fn):
        raise ValueError(f"fn must be callable, got {type(fn).__name__}")
    if name in ESTIMATORS and not overwrite:
        raise ValueError(f"estimator {name!r} is already registered (pass overwrite=True)")
    ESTIMATORS[name] = fn
    return fn


# --------------------------------------------------------------------------- validation


def _as_2d(a: ArrayLike | None, name: str, *, allow_empty: bool) -> FloatArray | None:
    if a is None:
        if allow_empty:
            return None
        raise ValueError(f"{name} is required")
    try:
        arr = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array: {exc}") from exc
    if arr.ndim == 1:
        arr = arr[:, None]
    elif arr.ndim != 2:
        raise ValueError(f"{name} must be 1-d (n,) or 2-d (n, d), got shape {arr.shape}")
    if arr.shape[1] == 0 and not allow_empty:
        raise ValueError(f"{name} must have at least one column, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    return arr


def _validate_samples(
    x: ArrayLike, y: ArrayLike, z: ArrayLike | None
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Return ``x, y, z`` as float64 ``(n, d)`` arrays; ``z`` may have 0 columns."""
    xa = _as_2d(x, "x", allow_empty=False)
    ya = _as_2d(y, "y", allow_empty=False)
    za = _as_2d(z, "z", allow_empty=True)
    assert xa is not None and ya is not None
    n = xa.shape[0]
    if za is None:
        za = np.empty((n, 0), dtype=np.float64)
    for name, arr in (("y", ya), ("z", za)):
        if arr.shape[0] != n:
            raise ValueError(f"{name} has {arr.shape[0]} samples (rows) but x has {n}")
    if n < 3:
        raise ValueError(f"x, y, z need at least 3 samples (rows), got {n}")
    return xa, ya, za


def _check_int(name: str, value: object, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if value < low or (high is not None and value > high):
        upper = "" if high is None else f", <= {high}"
        raise ValueError(f"{name} must be >= {low}{upper}, got {value}")
    return int(value)


def _check_fraction(name: str, value: float) -> float:
    if not (isinstance(value, int | float) and 0.0 < float(value) < 1.0):
        raise ValueError(f"{name} must be in the open interval (0, 1), got {value!r}")
    return float(value)


def _check_positive(name: str, value: float, *, allow_zero: bool = False) -> float:
    ok = isinstance(value, int | float) and math.isfinite(value)
    ok = ok and (value >= 0.0 if allow_zero else value > 0.0)
    if not ok:
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be a finite number {bound}, got {value!r}")
    return float(value)


def _percentile_interval(samples: FloatArray, confidence: float) -> tuple[float, float]:
    """Percentile interval without interpolation (robust to ``inf`` replicates)."""
    alpha = (1.0 - confidence) / 2.0
    low = np.quantile(samples, alpha, method="inverted_cdf")
    high = np.quantile(samples, 1.0 - alpha, method="inverted_cdf")
    return float(low), float(high)


# ----------------------------------------------------------------- Gaussian (main) method


@dataclass(frozen=True)
class _RatioSpectrum:
    """Canonical variance ratios ``Var(X|Y,Z) / Var(X|Z)`` per direction of ``x``."""

    ratios: FloatArray  # (p,) in (0, 1]; only directions not determined by z
    infinite: bool
    determined_by_z: int  # directions of x that z determines exactly (contribute 0)


def _ratio_spectrum(small: FloatArray, big: FloatArray, tol: float) -> _RatioSpectrum:
    """Generalised eigenvalues of ``big`` relative to ``small``.

    ``small`` is the (scaled) residual covariance of ``x`` given ``z`` and ``big`` the
    one given ``(y, z)``, both in units where the total covariance of ``x`` has a unit
    diagonal, so ``big <= small`` in the PSD order. ``x``-directions with
    ``small``-eigenvalue ``<= tol`` are determined by ``z`` alone and carry no
    conditional information; a ratio ``<= tol`` (or an absolute residual ``<= tol``)
    means ``x`` is a deterministic function of ``(y, z)`` along that direction.
    """
    small = 0.5 * (small + small.T)
    big = 0.5 * (big + big.T)
    s, u = np.linalg.eigh(small)
    keep = s > tol
    if not np.any(keep):
        return _RatioSpectrum(np.empty(0), False, int(s.size))
    u_keep = u[:, keep]
    whiten = u_keep / np.sqrt(s[keep])
    ratios = np.linalg.eigvalsh(whiten.T @ big @ whiten)
    absolute = np.linalg.eigvalsh(u_keep.T @ big @ u_keep)
    infinite = bool(ratios.min() <= tol or absolute.min() <= tol)
    ratios = np.clip(ratios, 0.0, 1.0)
    return _RatioSpectrum(ratios, infinite, int(np.count_nonzero(~keep)))


def _wilks_p_value(log_lambda: float, p: int, nu_h: int, nu_e: int) -> float:
    """p-value of Wilks' ``Lambda`` by Rao's F approximation (exact for ``p <= 2``).

    For ``p = 1`` this is the usual nested-model F-test
    ``F = ((RSS_z - RSS_yz) / nu_h) / (RSS_yz / nu_e)``.
    """
    if p == 0 or nu_h == 0:
        return 1.0
    if not math.isfinite(log_lambda):
        return 0.0
    denom = p * p + nu_h * nu_h - 5
    t = math.sqrt((p * p * nu_h * nu_h - 4) / denom) if denom > 0 else 1.0
    df1 = p * nu_h
    df2 = (nu_e + nu_h - (p + nu_h + 1) / 2.0) * t - (p * nu_h - 2) / 2.0
    if df2 > 0:
        root = math.exp(log_lambda / t)
        f_stat = (1.0 - root) / root * df2 / df1
        return float(stats.f.sf(f_stat, df1, df2))
    # Bartlett's chi-square approximation when Rao's df2 is not positive.
    chi2 = -(nu_e - (p - nu_h + 1) / 2.0) * log_lambda
    return float(stats.chi2.sf(chi2, df1))


@dataclass(frozen=True)
class _GaussianFit:
    value: float
    infinite: bool
    log_lambda: float  # log Wilks' Lambda = sum log(RSS_yz / RSS_z), uncorrected
    p: int  # directions of x not determined by z
    rank_z: int  # rank of [1, z]
    rank_yz: int  # rank of [1, y, z]
    determined_by_z: int


def _design(*blocks: FloatArray) -> FloatArray:
    """``[1, blocks...]`` with centred, unit-scaled columns (better rank decisions)."""
    raw = np.concatenate(blocks, axis=1)
    cols = raw - raw.mean(axis=0)
    cols[:, np.ptp(raw, axis=0) == 0] = 0.0  # exact constants: no rounding-noise regressor
    scale = np.sqrt(np.mean(cols**2, axis=0))
    cols = cols / np.where(scale > 0, scale, 1.0)
    return np.concatenate([np.ones((raw.shape[0], 1)), cols], axis=1)


def _residuals(target: FloatArray, design: FloatArray) -> tuple[FloatArray, int]:
    coef, _, rank, _ = np.linalg.lstsq(design, target, rcond=None)
    return target - design @ coef, int(rank)


def _gaussian_fit(x: FloatArray, y: FloatArray, z: FloatArray, tol: float) -> _GaussianFit:
    n = x.shape[0]
    xc = x - x.mean(axis=0)
    tss = np.sum(xc**2, axis=0)
    constant = np.ptp(x, axis=0) == 0
    xs = xc / np.sqrt(np.where(constant | (tss == 0), 1.0, tss))  # unit total SS per column
    res_z, rank_z = _residuals(xs, _design(z))
    res_yz, rank_yz = _residuals(xs, _design(y, z))
    nu_e = n - rank_yz
    if nu_e < 1:
        raise ValueError(
            f"y, z: need more samples than regressors, got n={n} and rank([1, y, z])={rank_yz}"
        )
    spec = _ratio_spectrum(res_z.T @ res_z, res_yz.T @ res_yz, tol)
    p = int(spec.ratios.size)
    nu_h = rank_yz - rank_z
    if spec.infinite:
        return _GaussianFit(math.inf, True, -math.inf, p, rank_z, rank_yz, spec.determined_by_z)
    if p == 0 or nu_h == 0:
        return _GaussianFit(0.0, False, 0.0, p, rank_z, rank_yz, spec.determined_by_z)
    log_lambda = float(np.sum(np.log(spec.ratios)))
    # dof correction: residual variances RSS / (n - rank) instead of RSS, per direction.
    dof_term = p * math.log((n - rank_yz) / (n - rank_z))
    value = max(0.0, 0.5 * (dof_term - log_lambda))
    return _GaussianFit(value, False, log_lambda, p, rank_z, rank_yz, spec.determined_by_z)


def gaussian_cmi(
    x: ArrayLike,
    y: ArrayLike,
    z: ArrayLike | None,
    *,
    bootstrap: int = 0,
    confidence: float = 0.95,
    rng: RngLike = None,
    tol: float = 1e-10,
) -> CMIResult:
    r"""Gaussian (nested least squares) estimate of ``I(X; Y | Z)`` [nats].

    For scalar ``x`` the estimate is

    .. math::

        \hat I = \tfrac12 \log \frac{RSS_z / (n - r_z)}{RSS_{yz} / (n - r_{yz})},

    where ``RSS_z`` and ``RSS_yz`` are the residual sums of squares of the
    regressions of ``x`` on ``[1, z]`` and on ``[1, y, z]`` (``numpy.linalg.lstsq``)
    and ``r_z``, ``r_yz`` the effective ranks of those designs. It is the plug-in of
    the exact Gaussian identity ``I(X;Y|Z) = 1/2 log(Var(X|Z) / Var(X|Y,Z))`` with the
    residual *variances* ``RSS / (n - rank)`` in place of ``RSS`` (degrees-of-freedom
    correction, which removes most of the upward bias of ``1/2 log(RSS_z/RSS_yz)``);
    negative results are clipped to 0. Rank-deficient ``y`` or ``z`` (duplicate or
    collinear columns) are handled through the effective rank. The value is invariant
    under invertible linear (affine) maps of ``x``, of ``y`` and of ``z``.

    For ``dx > 1`` the log-det formula with residual covariance matrices is used,
    ``1/2 log det(Sigma_{x|z}) / det(Sigma_{x|yz})``, computed as
    ``-1/2 sum_j log(lambda_j)`` over the generalised eigenvalues ``lambda_j`` of the
    residual cross-product matrices (``1 - lambda_j`` are the squared partial
    canonical correlations), with the same per-direction dof correction
    ``1/2 log((n - r_yz) / (n - r_z))``. Directions of ``x`` that ``z`` determines
    exactly contribute 0.

    Parameters
    ----------
    x : array_like, shape (n, dx) or (n,)
        Target samples (eq38: ``u_{i-1,k+1}``).
    y : array_like, shape (n, dy) or (n,)
        Candidate extra information (eq38: ``I_n \ I_m``).
    z : array_like, shape (n, dz) or (n,), or None
        Conditioning information (eq38: ``I_m``); ``dz`` may be 0.
    bootstrap : int
        Number of row-resampling bootstrap replicates for a percentile interval
        (0: no interval).
    confidence : float
        Coverage of the bootstrap interval, in (0, 1).
    rng : numpy.random.Generator, int or None
        Randomness for the bootstrap.
    tol : float
        Relative tolerance: ``RSS_yz <= tol * RSS_z`` (or ``RSS_yz <= tol * TSS``)
        reports ``value = inf``, ``infinite = True``; ``RSS_z <= tol * TSS`` means
        ``x`` is determined by ``z`` and contributes 0.

    Returns
    -------
    CMIResult
        ``value`` [nats]; ``p_value`` of the nested-model F-test (Rao's F
        approximation to Wilks' Lambda for ``dx > 1``, exact for ``dx <= 2``),
        computed from the uncorrected RSS ratio; ``ci_low``/``ci_high`` when
        ``bootstrap > 0``; diagnostics with ranks and degrees of freedom.
    """
    xa, ya, za = _validate_samples(x, y, z)
    bootstrap = _check_int("bootstrap", bootstrap, 0)
    confidence = _check_fraction("confidence", confidence)
    tol = _check_positive("tol", tol)
    n = xa.shape[0]
    fit = _gaussian_fit(xa, ya, za, tol)
    p_value = _wilks_p_value(fit.log_lambda, fit.p, fit.rank_yz - fit.rank_z, n - fit.rank_yz)
    ci_low = ci_high = None
    if bootstrap > 0:
        if fit.infinite:
            ci_low = ci_high = math.inf
        else:
            gen = np.random.default_rng(rng)
            reps = np.empty(bootstrap)
            for b in range(bootstrap):
                idx = gen.integers(0, n, size=n)
                reps[b] = _gaussian_fit(xa[idx], ya[idx], za[idx], tol).value
            ci_low, ci_high = _percentile_interval(reps, confidence)
    diagnostics = {
        "rank_z": fit.rank_z,
        "rank_yz": fit.rank_yz,
        "df_hypothesis": fit.rank_yz - fit.rank_z,
        "df_error": n - fit.rank_yz,
        "x_directions": fit.p,
        "x_directions_determined_by_z": fit.determined_by_z,
    }
    return CMIResult(
        value=fit.value,
        method="gaussian",
        n=n,
        infinite=fit.infinite,
        p_value=p_value,
        ci_low=ci_low,
        ci_high=ci_high,
        diagnostics=diagnostics,
    )


def _eliminate(s: FloatArray, block: list[int], threshold: float) -> tuple[FloatArray, int]:
    """Condition ``s`` on the variables ``block`` by pivoted (outer-product) Cholesky.

    ``s`` is a covariance in correlation units (unit diagonal for non-constant
    variables). The variable of ``block`` with the largest remaining conditional
    variance is eliminated first; elimination stops when that variance is
    ``<= threshold`` (relative to the variable's own variance): the remaining ones are
    numerically linear functions of those already eliminated and are dropped (the
    pseudo-inverse restricted to the numerical range of ``s[block, block]``). Returns
    the Schur complement ``s - s[:, B] s[B, B]^{-1} s[B, :]`` (rows and columns of the
    eliminated ``B`` zeroed) and the numerical rank ``|B|``. Pivoted Cholesky is
    backward stable for positive semi-definite matrices, so the conditional
    variances are accurate to about ``d * eps`` in correlation units however
    ill-conditioned ``s[block, block]`` is.
    """
    s = s.copy()
    remaining = list(block)
    rank = 0
    while remaining:
        residual = np.array([s[j, j] for j in remaining])
        q = int(np.argmax(residual))
        if residual[q] <= threshold:
            break
        p = remaining.pop(q)
        v = s[:, p].copy()
        s -= np.outer(v, v) / v[p]
        s[p, :] = 0.0
        s[:, p] = 0.0
        rank += 1
    return s, rank


def gaussian_cmi_from_covariance(
    cov: ArrayLike,
    ix: list[int] | tuple[int, ...],
    iy: list[int] | tuple[int, ...],
    iz: list[int] | tuple[int, ...] = (),
    *,
    tol: float = 1e-12,
) -> float:
    r"""Exact ``I(X; Y | Z)`` [nats] of a jointly Gaussian vector with covariance ``cov``.

    .. math::

        I(X;Y|Z) = \tfrac12 \log \frac{\det \Sigma_{X|Z}}{\det \Sigma_{X|Y,Z}},
        \qquad \Sigma_{X|W} = \Sigma_{XX} - \Sigma_{XW} \Sigma_{WW}^{+} \Sigma_{WX}

    (Schur complements, ``Sigma_WW^+`` the inverse on the numerical range of
    ``Sigma_WW``, so singular ``Sigma_WW`` is allowed). This is the reference against
    which the estimators are tested.

    The computation is built for rank-deficient, badly scaled and ill-conditioned
    covariances (e.g. a platoon's observations at step ``k``, linear in a few leader
    noises, with variances over six decades): ``cov`` is scaled to a correlation
    matrix, then ``Z`` and afterwards ``Y`` are eliminated by pivoted Cholesky
    (largest remaining conditional variance first), dropping any conditioning
    variable whose conditional variance given those already eliminated is
    ``<= max(tol, d * eps)`` times its own variance (numerically a linear function of
    them). Both ``Sigma_{X|Z}`` and ``Sigma_{X|Y,Z}`` come out of one factorisation,
    and their accuracy is about ``d * eps`` relative to ``Var(X)`` regardless of the
    condition number of ``Sigma_WW``: relative conditional variances down to
    ``~1e-11`` give values to ``~1e-4`` nats or better, smaller ones are limited by the
    float64 covariance itself (forming a covariance squares the condition number; use
    a square-root form such as
    :func:`v2xplatoon.control.value_of_information.exact_value_of_information` when
    the factor is available).

    Parameters
    ----------
    cov : array_like, shape (d, d)
        Symmetric positive semi-definite covariance of the full vector.
    ix, iy, iz : sequence of int
        Disjoint index lists of ``X``, ``Y`` and ``Z`` in ``cov``; ``iz`` may be empty.
    tol : float
        Relative tolerance. A conditional variance ratio ``Var(X|Y,Z) / Var(X|Z) <= tol``
        (or ``Var(X|Y,Z) <= tol * Var(X)``, below float64 resolution) along some
        direction of ``X`` means ``X`` is a deterministic function of ``(Y, Z)`` there
        and returns ``math.inf``; directions with ``Var(X|Z) <= tol * Var(X)`` are
        determined by ``Z`` alone and contribute 0; and it is the pivot threshold
        above (floored at ``d * eps``).

    Returns
    -------
    float
        The conditional mutual information [nats], possibly ``math.inf``; exactly 0
        when ``Y`` is (numerically) a linear function of ``Z`` or ``X`` of ``Z``.
    """
    c = np.asarray(cov, dtype=np.float64)
    if c.ndim != 2 or c.shape[0] != c.shape[1]:
        raise ValueError(f"cov must be a square matrix, got shape {c.shape}")
    if not np.all(np.isfinite(c)):
        raise ValueError("cov contains non-finite values")
    if not np.allclose(c, c.T, rtol=1e-10, atol=1e-12 * max(1.0, float(np.abs(c).max()))):
        raise ValueError("cov must be symmetric")
    d = c.shape[0]
    idx: dict[str, list[int]] = {}
    for name, ind in (("ix", ix), ("iy", iy), ("iz", iz)):
        lst = [int(i) for i in ind]
        if any(i < 0 or i >= d for i in lst):
            raise ValueError(f"{name} has indices outside [0, {d}): {lst}")
        idx[name] = lst
    if not idx["ix"] or not idx["iy"]:
        raise ValueError("ix and iy must be non-empty")
    all_idx = idx["ix"] + idx["iy"] + idx["iz"]
    if len(set(all_idx)) != len(all_idx):
        raise ValueError(f"ix, iy, iz must be disjoint without repeats, got {ix}, {iy}, {iz}")
    tol = _check_positive("tol", tol)
    diag = np.diag(c)
    if np.any(diag < -1e-10 * max(float(diag.max()), 0.0)) or not diag.max() >= 0:
        raise ValueError("cov must be positive semi-definite (negative variance on the diagonal)")

    # Restrict to the variables involved (in X, Y, Z order) and scale to correlations;
    # constant variables become zero rows and columns (never pivots, never informative).
    sub = 0.5 * (c + c.T)[np.ix_(all_idx, all_idx)]
    std = np.sqrt(np.clip(np.diag(sub), 0.0, None))
    inv = np.where(std > 0, 1.0 / np.where(std > 0, std, 1.0), 0.0)
    corr = sub * np.outer(inv, inv)
    np.fill_diagonal(corr, np.where(std > 0, 1.0, 0.0))
    nx, ny = len(idx["ix"]), len(idx["iy"])
    px = list(range(nx))
    py = list(range(nx, nx + ny))
    pz = list(range(nx + ny, len(all_idx)))
    threshold = max(tol, len(all_idx) * float(np.finfo(np.float64).eps))
    given_z, _ = _eliminate(corr, pz, threshold)
    given_yz, rank_y = _eliminate(given_z, py, threshold)
    if rank_y == 0:  # Y is a linear function of Z: it adds nothing
        return 0.0
    spec = _ratio_spectrum(given_z[np.ix_(px, px)], given_yz[np.ix_(px, px)], tol)
    if spec.infinite:
        return math.inf
    if spec.ratios.size == 0:  # X is determined by Z alone
        return 0.0
    return max(0.0, -0.5 * float(np.sum(np.log(spec.ratios))))


# -------------------------------------------------------------------------- k-NN (KSG)


def _count_within(points: FloatArray, radii: FloatArray) -> NDArray[np.int64]:
    """Points (self included) within max-norm distance ``<= radii`` of each point."""
    tree = cKDTree(points)
    return np.asarray(tree.query_ball_point(points, radii, p=np.inf, return_length=True))


def _ksg_value(x: FloatArray, y: FloatArray, z: FloatArray, k: int) -> tuple[float, int]:
    """Frenzel-Pompe CMI (KSG MI when ``dz = 0``) and the number of zero k-NN radii."""
    n = x.shape[0]
    joint = np.concatenate([x, y, z], axis=1)
    dist, _ = cKDTree(joint).query(joint, k=k + 1, p=np.inf)  # neighbour 0 is the point
    eps = dist[:, k]
    radii = np.nextafter(eps, 0.0)  # strictly inside the k-th neighbour distance
    n_zero = int(np.count_nonzero(eps == 0.0))
    if z.shape[1] == 0:
        n_x = _count_within(x, radii)  # counts include the point itself: n_x + 1
        n_y = _count_within(y, radii)
        terms = special.digamma(n_x) + special.digamma(n_y)
        return float(special.digamma(k) + special.digamma(n) - terms.mean()), n_zero
    n_xz = _count_within(np.concatenate([x, z], axis=1), radii)
    n_yz = _count_within(np.concatenate([y, z], axis=1), radii)
    n_z = _count_within(z, radii)
    terms = special.digamma(n_xz) + special.digamma(n_yz) - special.digamma(n_z)
    return float(special.digamma(k) - terms.mean()), n_zero


def _local_permutation(neighbors: NDArray[np.intp], gen: np.random.Generator) -> NDArray[np.intp]:
    """Runge (2018) restricted permutation: each sample draws among its z-neighbours."""
    n, n_nb = neighbors.shape
    shuffled = np.take_along_axis(neighbors, np.argsort(gen.random((n, n_nb)), axis=1), axis=1)
    used = np.zeros(n, dtype=bool)
    perm = np.empty(n, dtype=np.intp)
    for i in gen.permutation(n):
        row = shuffled[i]
        free = row[~used[row]]
        j = free[0] if free.size else row[-1]
        perm[i] = j
        used[j] = True
    return perm


def knn_cmi(
    x: ArrayLike,
    y: ArrayLike,
    z: ArrayLike | None,
    *,
    k: int = 5,
    standardize: bool = True,
    jitter: float = 0.0,
    permutations: int = 0,
    shuffle_neighbors: int = 10,
    rng: RngLike = None,
) -> CMIResult:
    r"""Frenzel-Pompe / KSG nearest-neighbour estimate of ``I(X; Y | Z)`` [nats].

    With the max-norm, let ``eps_i`` be the distance from sample ``i`` to its
    ``k``-th nearest neighbour in the joint ``(x, y, z)`` space, and ``n_xz``,
    ``n_yz``, ``n_z`` the numbers of other samples strictly closer than ``eps_i`` in
    the marginal spaces. Then

    .. math::

        \hat I = \psi(k) - \langle \psi(n_{xz}+1) + \psi(n_{yz}+1)
                  - \psi(n_z+1) \rangle,

    and for ``dz = 0`` the KSG mutual-information formula
    ``psi(k) + psi(n) - <psi(n_x+1) + psi(n_y+1)>`` is used. The estimate is not
    clipped and may be slightly negative (variance), so that it can be compared with
    its permutation null.

    The estimator is biased *low* in high dimensions (docs/ssdps.md §8: measured -0.25 at
    ``dy = 12``, ``n = 2000``) and needs continuous data: tied samples make the
    neighbour counts ill-defined (use ``jitter``).

    Parameters
    ----------
    x, y : array_like, shape (n, dx), (n, dy) or (n,)
        Samples of ``X`` and ``Y``.
    z : array_like, shape (n, dz) or (n,), or None
        Samples of ``Z``; ``dz`` may be 0.
    k : int
        Number of neighbours in the joint space (``1 <= k < n``).
    standardize : bool
        Scale every column to unit variance first (the max-norm is not scale-free).
    jitter : float
        Standard deviation of Gaussian noise added to every column (after
        standardising) to break ties, e.g. ``1e-10``; drawn from ``rng``.
    permutations : int
        Number of local-permutation null replicates (Runge 2018): ``x`` is permuted
        among samples whose ``z`` are neighbours, which keeps ``X-Z`` and ``Y-Z`` but
        breaks ``X-Y | Z``. The p-value is ``(1 + #{null >= value}) / (1 +
        permutations)``. With ``dz = 0`` the permutation is unrestricted.
    shuffle_neighbors : int
        Number of ``z``-neighbours (self included) each sample may draw from.
    rng : numpy.random.Generator, int or None
        Randomness for jitter and permutations.

    Returns
    -------
    CMIResult
        ``value`` [nats]; ``p_value`` and ``null_mean`` when ``permutations > 0``.
    """
    xa, ya, za = _validate_samples(x, y, z)
    n = xa.shape[0]
    k = _check_int("k", k, 1, n - 1)
    permutations = _check_int("permutations", permutations, 0)
    shuffle_neighbors = _check_int("shuffle_neighbors", shuffle_neighbors, 1, n)
    jitter = _check_positive("jitter", jitter, allow_zero=True)
    if not isinstance(standardize, bool):
        raise ValueError(f"standardize must be a bool, got {standardize!r}")
    gen = np.random.default_rng(rng)

    def prepare(a: FloatArray) -> FloatArray:
        if standardize:
            std = a.std(axis=0)
            a = (a - a.mean(axis=0)) / np.where(std > 0, std, 1.0)
        if jitter > 0:
            a = a + jitter * gen.standard_normal(a.shape)
        return a

    xa, ya, za = prepare(xa), prepare(ya), prepare(za)
    value, n_zero = _ksg_value(xa, ya, za, k)
    if n_zero:
        warnings.warn(
            f"knn: {n_zero} of {n} samples have a zero k-th neighbour distance (tied "
            "samples); the estimate is unreliable, pass jitter=1e-10 and an rng",
            EstimatorBiasWarning,
            stacklevel=2,
        )
    p_value = null_mean = None
    null = np.empty(permutations)
    if permutations > 0:
        neighbors: NDArray[np.intp] | None = None
        if za.shape[1] > 0:
            _, nb = cKDTree(za).query(za, k=shuffle_neighbors, p=np.inf)
            neighbors = np.asarray(nb, dtype=np.intp).reshape(n, shuffle_neighbors)
        for b in range(permutations):
            if neighbors is None:
                perm = gen.permutation(n)
            else:
                perm = _local_permutation(neighbors, gen)
            null[b] = _ksg_value(xa[perm], ya, za, k)[0]
        p_value = float((1 + np.count_nonzero(null >= value)) / (1 + permutations))
        null_mean = float(null.mean())
    diagnostics = {
        "k": k,
        "zero_radius_samples": n_zero,
        "permutations": permutations,
        "null_std": float(null.std()) if permutations > 1 else None,
    }
    return CMIResult(
        value=value,
        method="knn",
        n=n,
        infinite=False,
        p_value=p_value,
        null_mean=null_mean,
        diagnostics=diagnostics,
    )


# ----------------------------------------------------------------- histogram (paper's)


def _quantise(a: FloatArray, bins: int) -> NDArray[np.int64]:
    """Equal-width bin index of each entry over its column's range, in ``[0, bins)``."""
    lo = a.min(axis=0)
    width = a.max(axis=0) - lo
    codes = np.floor((a - lo) / np.where(width > 0, width, 1.0) * bins)
    return np.clip(codes, 0, bins - 1).astype(np.int64)


def _cell_counts(codes: NDArray[np.int64]) -> NDArray[np.int64]:
    if codes.shape[1] == 0:
        return np.array([codes.shape[0]], dtype=np.int64)
    _, counts = np.unique(codes, axis=0, return_counts=True)
    return np.asarray(counts, dtype=np.int64)


def _plugin_entropy(counts: NDArray[np.int64]) -> float:
    p = counts / counts.sum()
    return float(-np.sum(p * np.log(p)))


def histogram_cmi(
    x: ArrayLike,
    y: ArrayLike,
    z: ArrayLike | None,
    *,
    bins: int = 5,
) -> CMIResult:
    r"""The paper's quantise-and-count plug-in estimate of ``I(X; Y | Z)`` [nats].

    Every column is quantised into ``bins`` equal-width bins over its sample range
    and

    .. math::

        \hat I = H(X,Z) + H(Y,Z) - H(X,Y,Z) - H(Z)

    with plug-in entropies of the joint cell counts. When every occupied ``(y, z)``
    cell holds a single sample, ``H(X,Y,Z) = H(Y,Z) = log n`` and the estimate is the
    plug-in ``H(X|Z)``: it depends on cell occupancy, not on the information, and an
    :class:`EstimatorBiasWarning` is emitted. docs/ssdps.md §8: at ``n = 200`` and ~14
    dimensions the 5-bin plug-in reads about 1 nat whatever the truth (0 ... 1).

    Parameters
    ----------
    x, y : array_like, shape (n, dx), (n, dy) or (n,)
        Samples of ``X`` and ``Y``.
    z : array_like, shape (n, dz) or (n,), or None
        Samples of ``Z``; ``dz`` may be 0.
    bins : int
        Number of equal-width bins per column (>= 2).

    Returns
    -------
    CMIResult
        ``value`` [nats, >= 0]; diagnostics ``occupied_yz_cells``,
        ``singleton_yz_cells``, ``fraction_alone_yz`` (fraction of samples alone in
        their ``(y, z)`` cell), ``occupied_xyz_cells`` and ``possible_yz_cells``.
    """
    xa, ya, za = _validate_samples(x, y, z)
    bins = _check_int("bins", bins, 2)
    n = xa.shape[0]
    cx, cy, cz = _quantise(xa, bins), _quantise(ya, bins), _quantise(za, bins)
    counts_yz = _cell_counts(np.concatenate([cy, cz], axis=1))
    counts_xyz = _cell_counts(np.concatenate([cx, cy, cz], axis=1))
    h_xz = _plugin_entropy(_cell_counts(np.concatenate([cx, cz], axis=1)))
    h_z = _plugin_entropy(_cell_counts(cz))
    value = h_xz + _plugin_entropy(counts_yz) - _plugin_entropy(counts_xyz) - h_z
    value = max(0.0, value)  # >= 0 up to rounding: it is the CMI of the empirical law
    singletons = int(np.count_nonzero(counts_yz == 1))
    if singletons == counts_yz.size:
        warnings.warn(
            f"histogram: all {n} samples sit alone in their (y, z) cell; the estimate "
            "equals the plug-in H(X|Z) and reflects occupancy, not information",
            EstimatorBiasWarning,
            stacklevel=2,
        )
    diagnostics = {
        "bins": bins,
        "occupied_yz_cells": int(counts_yz.size),
        "singleton_yz_cells": singletons,
        "fraction_alone_yz": singletons / n,
        "occupied_xyz_cells": int(counts_xyz.size),
        "possible_yz_cells": bins ** (ya.shape[1] + za.shape[1]),
    }
    return CMIResult(value=value, method="histogram", n=n, diagnostics=diagnostics)


register_estimator("gaussian", gaussian_cmi)
register_estimator("knn", knn_cmi)
register_estimator("histogram", histogram_cmi)


# ---------------------------------------------------------------------------- front end


def _estimator_options(fn: CMIEstimator) -> tuple[list[str], bool]:
    """Keyword-only option names of ``fn`` and whether it takes ``**kwargs``."""
    params = inspect.signature(fn).parameters.values()
    names = [p.name for p in params if p.kind is inspect.Parameter.KEYWORD_ONLY]
    var_kw = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params)
    return names, var_kw


def _lookup(method: str) -> CMIEstimator:
    if method not in ESTIMATORS:
        raise ValueError(f"unknown method {method!r}; allowed: {sorted(ESTIMATORS)}")
    return ESTIMATORS[method]


def _check_options(method: str, fn: CMIEstimator, options: dict[str, Any]) -> None:
    allowed, var_kw = _estimator_options(fn)
    unknown = sorted(set(options) - set(allowed))
    if unknown and not var_kw:
        raise ValueError(
            f"unknown option(s) {unknown} for method {method!r}; allowed: {sorted(allowed)}"
        )


def conditional_mutual_information(
    x: ArrayLike,
    y: ArrayLike,
    z: ArrayLike | None = None,
    method: str = "gaussian",
    **options: Any,
) -> CMIResult:
    r"""Estimate ``I(X; Y | Z)`` [nats] with the estimator registered as ``method``.

    For eq38 of the paper pass ``x = u_{i-1,k+1}``, ``y = I_n \ I_m``, ``z = I_m``:
    eq38 equals ``I(u_{i-1,k+1}; I_n \ I_m | I_m)``. By the chain rule it decreases
    as ``I_m`` grows, which forces ``P4 >= Pm`` and ``TPF >= TPLF``; those orderings
    alone are not evidence of anything.

    Parameters
    ----------
    x : array_like, shape (n, dx) or (n,)
        Samples of ``X``.
    y : array_like, shape (n, dy) or (n,)
        Samples of ``Y``.
    z : array_like, shape (n, dz) or (n,), or None
        Samples of ``Z``; ``None`` or ``dz = 0`` gives the mutual information.
    method : str
        A key of :data:`ESTIMATORS`: ``"gaussian"`` (main), ``"knn"``,
        ``"histogram"``, or one added with :func:`register_estimator`.
    **options
        Options of the chosen estimator (see :func:`gaussian_cmi`,
        :func:`knn_cmi`, :func:`histogram_cmi`); unknown ones raise ``ValueError``.

    Returns
    -------
    CMIResult
        The estimate with the estimator's test, interval and diagnostics.
    """
    fn = _lookup(method)
    _check_options(method, fn, options)
    xa, ya, za = _validate_samples(x, y, z)
    return fn(xa, ya, za, **options)


def shuffle_baseline(
    x: ArrayLike,
    y: ArrayLike,
    z: ArrayLike | None = None,
    method: str = "gaussian",
    *,
    repeats: int = 20,
    rng: RngLike = None,
    **options: Any,
) -> float:
    """Mean estimate [nats] with the rows of ``y`` permuted.

    Permuting ``y`` breaks its dependence on ``(x, z)`` so the true CMI of the
    shuffled data is 0: the baseline is the estimator's bias at this ``n`` and these
    dimensions, to be compared with the unshuffled estimate.

    Parameters
    ----------
    x, y, z : array_like
        As in :func:`conditional_mutual_information`.
    method : str
        Estimator name in :data:`ESTIMATORS`.
    repeats : int
        Number of independent permutations averaged.
    rng : numpy.random.Generator, int or None
        Randomness of the permutations; when the estimator takes an ``rng`` option
        (bootstrap, jitter, permutation null), each repeat also passes it an
        independent child generator spawned from this one.
    **options
        Options passed to the estimator.

    Returns
    -------
    float
        Mean of the shuffled estimates [nats] (``inf`` if any replicate is infinite).
    """
    fn = _lookup(method)
    _check_options(method, fn, options)
    repeats = _check_int("repeats", repeats, 1)
    xa, ya, za = _validate_samples(x, y, z)
    gen = np.random.default_rng(rng)
    takes_rng = "rng" in _estimator_options(fn)[0]
    values = np.empty(repeats)
    for r in range(repeats):
        perm = gen.permutation(xa.shape[0])
        opts = dict(options)
        if takes_rng:
            opts["rng"] = gen.spawn(1)[0]
        values[r] = fn(xa, ya[perm], za, **opts).value
    return float(values.mean())

"""Numerical checks of the paper's Lemmas 1-3 and distances of DRL results to their references.

The numerical core of ``v2xplatoon theorems`` (docs/references.md §7). Each SSDP is
evaluated under its optimal policy where one is computable exactly (LQR for
full-information SSDPs: P3, P5, P6, via :mod:`~v2xplatoon.control.lqr_full`)
and under the optimal *linear* feedback otherwise (P1, P2, P4 in the platoon,
via :mod:`~v2xplatoon.control.optimal_linear`), clipped to the input bounds:

* Monte Carlo with common random numbers: the same leader draws
  (``numpy.random.default_rng(seed)``) for every policy, paired differences
  over common episodes with a Student-t interval;
* exact expected values (unclipped followers, clipped-Gaussian leader moments)
  from :mod:`~v2xplatoon.control.linear_platoon`.

Lemma 1 (two-vehicle): P3 >= P2 >= P1. Lemma 2 (platoon): P5 >= P4.
Lemma 3 (platoon): P6 = P5. The exact checks are rigorous for the
unclipped system as far as the compared policies are optimal (LQR); the
optimal-linear ones are lower bounds of their SSDP's optimum.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from v2xplatoon.control.linear_platoon import expected_returns
from v2xplatoon.control.lqr import LinearController, lqr_controller
from v2xplatoon.control.lqr_full import linear_others, lqr_full_controller
from v2xplatoon.control.optimal_linear import optimal_linear_controller
from v2xplatoon.sim.evaluation import test_leader_inputs
from v2xplatoon.sim.leader import make_leader
from v2xplatoon.sim.params import PlatoonParams, paper_platoon, two_vehicle
from v2xplatoon.sim.rollout import rollout
from v2xplatoon.sim.ssdp import SSDP, get_ssdp
from v2xplatoon.stats import Interval, mean_interval, paired_difference

__all__ = [
    "PolicyScore",
    "Comparison",
    "TheoremResult",
    "reference_controller",
    "reference_returns",
    "ReferenceGap",
    "reference_gap",
    "check_theorems",
]

Array = NDArray[np.float64]


def reference_controller(
    params: PlatoonParams,
    vehicle: int,
    ssdp: str | SSDP,
    others: Mapping[int, Any] | None = None,
    leader_std: float = 1.0,
) -> tuple[LinearController, str]:
    """Reference policy of ``vehicle`` on ``ssdp``, and its kind (lqr-full or optimal-linear).

    Exact LQR where ``ssdp`` is full-information given ``others`` (default:
    clipped LQR(P4) for every other follower), the optimal linear feedback otherwise.
    """
    s = get_ssdp(ssdp)
    try:
        return lqr_full_controller(params, vehicle, s, others), "lqr-full"
    except ValueError:
        return optimal_linear_controller(params, vehicle, s, others, leader_std), "optimal-linear"


def reference_returns(
    params: PlatoonParams,
    vehicle: int,
    ssdp: str | SSDP,
    others: Mapping[int, Any] | None = None,
    leader_std: float = 1.0,
    episodes: int = 200,
    seed: int = 0,
    controller: Any = None,
) -> tuple[Array, float]:
    """Per-episode returns ``(episodes,)`` on test set ``seed`` and the exact expected return.

    ``controller`` overrides :func:`reference_controller`. The leader draws are
    :func:`~v2xplatoon.sim.evaluation.test_leader_inputs` (``default_rng(seed)``), so
    the returns pair with any other evaluation on the same seed.
    """
    ctrl = (
        controller
        if controller is not None
        else reference_controller(params, vehicle, ssdp, others, leader_std)[0]
    )
    ctrls = {**linear_others(params, vehicle, others), vehicle: ctrl}
    inputs = test_leader_inputs(make_leader(params, leader_std), episodes, params.horizon, seed)
    ret = rollout(params, ctrls, inputs).returns(vehicle)
    exact = float(expected_returns(params, ctrls, leader_std)[vehicle])
    return ret, exact


@dataclass(frozen=True)
class PolicyScore:
    """One SSDP under one policy: Monte Carlo (clipped) and exact (unclipped) performance."""

    scenario: str
    ssdp: str
    policy: str
    vehicle: int
    exact: float
    """Exact expected scaled return (unclipped followers)."""
    mc: Interval
    """Mean scaled return over the test episodes (clipped) with its t-interval."""
    returns: Array = field(repr=False)
    """``(episodes,)`` per-episode returns."""

    @property
    def label(self) -> str:
        """``"P4 (optimal-linear)"``."""
        return f"{self.ssdp} ({self.policy})"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (without the per-episode returns)."""
        return {
            "scenario": self.scenario,
            "ssdp": self.ssdp,
            "policy": self.policy,
            "vehicle": self.vehicle,
            "exact": self.exact,
            "mc": self.mc.to_dict(),
        }


@dataclass(frozen=True)
class Comparison:
    """``better relation worse`` (``>=`` or ``==``) checked exactly and on paired episodes."""

    lemma: str
    better: str
    worse: str
    relation: str
    exact_difference: float
    """Exact ``J(better) - J(worse)``."""
    difference: Interval
    """Paired Monte Carlo ``mean(ret_better - ret_worse)`` with its t-interval."""
    holds_exact: bool
    holds_mc: bool
    """``>=``: the interval's upper end is >= 0; ``==``: the interval contains 0."""
    significant: bool
    """The interval excludes 0."""

    @property
    def claim(self) -> str:
        """``"P3 >= P2"``."""
        return f"{self.better} {self.relation} {self.worse}"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {
            "lemma": self.lemma,
            "claim": self.claim,
            "better": self.better,
            "worse": self.worse,
            "relation": self.relation,
            "exact_difference": self.exact_difference,
            "difference": self.difference.to_dict(),
            "holds_exact": self.holds_exact,
            "holds_mc": self.holds_mc,
            "significant": self.significant,
        }


@dataclass(frozen=True)
class TheoremResult:
    """Scores and lemma checks of :func:`check_theorems`."""

    scores: tuple[PolicyScore, ...]
    comparisons: tuple[Comparison, ...]
    config: dict[str, Any]

    @property
    def passed(self) -> bool:
        """Every comparison holds exactly and is not contradicted by the Monte Carlo interval."""
        return all(c.holds_exact and c.holds_mc for c in self.comparisons)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {
            "config": dict(self.config),
            "passed": self.passed,
            "scores": [s.to_dict() for s in self.scores],
            "comparisons": [c.to_dict() for c in self.comparisons],
        }

    def to_markdown(self) -> str:
        """Two Markdown tables: the scores, then the lemma checks."""
        conf = int(round(100 * float(self.config.get("confidence", 0.95))))
        lines = [
            f"| scenario | SSDP (policy) | vehicle | exact | Monte Carlo [{conf} % CI] |",
            "|---|---|---|---|---|",
        ]
        for s in self.scores:
            lines.append(
                f"| {s.scenario} | {s.label} | {s.vehicle} | {s.exact:.5f} | "
                f"{s.mc.mean:.5f} [{s.mc.low:.5f}, {s.mc.high:.5f}] |"
            )
        lines += [
            "",
            f"| lemma | claim | exact difference | paired difference [{conf} % CI] | holds |",
            "|---|---|---|---|---|",
        ]
        for c in self.comparisons:
            ok = "yes" if c.holds_exact and c.holds_mc else "NO"
            lines.append(
                f"| {c.lemma} | {c.claim} | {c.exact_difference:+.3e} | "
                f"{c.difference.mean:+.3e} [{c.difference.low:+.3e}, "
                f"{c.difference.high:+.3e}] | {ok} |"
            )
        return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class _Settings:
    leader_std: float
    episodes: int
    seed: int
    confidence: float


def _score(
    scenario: str,
    params: PlatoonParams,
    vehicle: int,
    ssdp: str,
    policy: str,
    controller: Any,
    others: Mapping[int, Any],
    cfg: _Settings,
) -> PolicyScore:
    ret, exact = reference_returns(
        params, vehicle, ssdp, others, cfg.leader_std, cfg.episodes, cfg.seed, controller=controller
    )
    return PolicyScore(
        scenario, ssdp, policy, vehicle, exact, mean_interval(ret, cfg.confidence), ret
    )


def _compare(
    lemma: str, better: PolicyScore, worse: PolicyScore, relation: str, confidence: float
) -> Comparison:
    d_exact = better.exact - worse.exact
    diff = paired_difference(better.returns, worse.returns, confidence)
    scale = max(abs(better.exact), abs(worse.exact), 1e-300)
    if relation == ">=":
        holds_exact = d_exact >= -1e-10 * scale
        holds_mc = diff.high >= 0.0
    else:
        holds_exact = abs(d_exact) <= 1e-10 * scale
        holds_mc = diff.low <= 0.0 <= diff.high
    significant = diff.low > 0.0 or diff.high < 0.0
    return Comparison(
        lemma,
        better.label,
        worse.label,
        relation,
        d_exact,
        diff,
        bool(holds_exact),
        bool(holds_mc),
        bool(significant),
    )


def check_theorems(
    two_vehicle_params: PlatoonParams | None = None,
    platoon_params: PlatoonParams | None = None,
    *,
    vehicle: int = 4,
    leader_std: float = 1.0,
    episodes: int = 200,
    seed: int = 0,
    confidence: float = 0.95,
    lemmas: Sequence[str] = ("1", "2", "3"),
) -> TheoremResult:
    """Check Lemmas 1-3 exactly and on ``episodes`` common test episodes.

    Parameters
    ----------
    two_vehicle_params : scenario of Lemma 1 (default :func:`~v2xplatoon.sim.params.two_vehicle`).
    platoon_params : scenario of Lemmas 2-3 (default :func:`~v2xplatoon.sim.params.paper_platoon`);
        the other followers run clipped LQR(P4) as in the paper (Sec. VI-C).
    vehicle : the platoon follower under study.
    leader_std : std of the leader's Gaussian input [m/s^2].
    episodes, seed : test set (``numpy.random.default_rng(seed)`` leader draws).
    confidence : level of the t-intervals.
    lemmas : which of ``"1"``, ``"2"``, ``"3"`` to check.
    """
    unknown = sorted(set(lemmas) - {"1", "2", "3"})
    if unknown:
        raise ValueError(f"lemmas: unknown {unknown}; allowed '1', '2', '3'")
    cfg = _Settings(leader_std, episodes, seed, confidence)
    scores: list[PolicyScore] = []
    comps: list[Comparison] = []
    if "1" in lemmas:
        p = two_vehicle_params or two_vehicle()
        sc = "two-vehicle"
        p3 = _score(sc, p, 1, "P3", "lqr-full", lqr_full_controller(p, 1, "P3", {}), {}, cfg)
        p2 = _score(sc, p, 1, "P2", "lqr", lqr_controller(p, 1, "P2"), {}, cfg)
        p1 = _score(
            sc,
            p,
            1,
            "P1",
            "optimal-linear",
            optimal_linear_controller(p, 1, "P1", {}, leader_std),
            {},
            cfg,
        )
        p1_lqr = _score(sc, p, 1, "P1", "lqr", lqr_controller(p, 1, "P1"), {}, cfg)
        scores += [p3, p2, p1, p1_lqr]
        comps += [
            _compare("1b", p3, p2, ">=", confidence),
            _compare("1a", p2, p1, ">=", confidence),
        ]
    if "2" in lemmas or "3" in lemmas:
        p = platoon_params or paper_platoon()
        sc = "platoon"
        others = linear_others(p, vehicle)
        p5 = _score(
            sc,
            p,
            vehicle,
            "P5",
            "lqr-full",
            lqr_full_controller(p, vehicle, "P5", others),
            others,
            cfg,
        )
        scores.append(p5)
        if "2" in lemmas:
            p4 = _score(
                sc,
                p,
                vehicle,
                "P4",
                "optimal-linear",
                optimal_linear_controller(p, vehicle, "P4", others, leader_std),
                others,
                cfg,
            )
            p4_lqr = _score(
                sc, p, vehicle, "P4", "lqr", lqr_controller(p, vehicle, "P4"), others, cfg
            )
            scores += [p4, p4_lqr]
            comps += [
                _compare("2", p5, p4, ">=", confidence),
                _compare("2", p5, p4_lqr, ">=", confidence),
            ]
        if "3" in lemmas:
            p6 = _score(
                sc,
                p,
                vehicle,
                "P6",
                "lqr-full",
                lqr_full_controller(p, vehicle, "P6", others),
                others,
                cfg,
            )
            scores.append(p6)
            comps.append(_compare("3", p6, p5, "==", confidence))
    config = {
        "leader_std": leader_std,
        "episodes": episodes,
        "seed": seed,
        "confidence": confidence,
        "vehicle": vehicle,
        "lemmas": list(lemmas),
        "predecessors": "clipped LQR(P4)",
    }
    return TheoremResult(tuple(scores), tuple(comps), config)


@dataclass(frozen=True)
class ReferenceGap:
    """A DRL result's distance to its reference on common episodes (negative = below it)."""

    gap: Interval
    """Paired ``mean(drl - reference)`` with its t-interval."""
    drl: Interval
    reference: Interval
    exact_reference: float | None
    """Exact expected return of the reference, if known."""
    relative: float
    """``gap.mean / |reference.mean|``."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {
            "gap": self.gap.to_dict(),
            "drl": self.drl.to_dict(),
            "reference": self.reference.to_dict(),
            "exact_reference": self.exact_reference,
            "relative": self.relative,
        }


def reference_gap(
    drl_returns: ArrayLike,
    reference_returns: ArrayLike,
    exact_reference: float | None = None,
    confidence: float = 0.95,
) -> ReferenceGap:
    """Gap of per-episode DRL returns ``(B,)`` to the reference's ``(B,)`` on the same seeds.

    Get ``reference_returns`` (and ``exact_reference``) from :func:`reference_returns`
    with the DRL evaluation's ``seed`` and ``episodes``.
    """
    drl = np.asarray(drl_returns, dtype=np.float64)
    ref = np.asarray(reference_returns, dtype=np.float64)
    gap = paired_difference(drl, ref, confidence)
    ref_iv = mean_interval(ref, confidence)
    return ReferenceGap(
        gap,
        mean_interval(drl, confidence),
        ref_iv,
        exact_reference,
        gap.mean / max(abs(ref_iv.mean), 1e-300),
    )

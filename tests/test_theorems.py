"""Numerical checks of Lemmas 1-3 and the DRL-to-reference gap (docs/references.md §7)."""

import json

import numpy as np
import pytest

from v2xplatoon.control import lqr, theorems
from v2xplatoon.sim import evaluation, leader, params


@pytest.fixture(scope="module")
def result():
    return theorems.check_theorems(episodes=60, seed=3)


def test_lemma_checks_have_the_right_signs(result):
    assert result.passed
    by = {(c.lemma, c.worse): c for c in result.comparisons}
    assert by["1b", "P2 (lqr)"].exact_difference > 0  # P3 > P2
    assert by["1a", "P1 (optimal-linear)"].exact_difference > 0  # P2 > P1
    assert by["2", "P4 (optimal-linear)"].exact_difference > 0  # P5 > P4
    assert by["2", "P4 (lqr)"].significant and by["2", "P4 (lqr)"].difference.low > 0
    lemma3 = by["3", "P5 (lqr-full)"]
    assert lemma3.exact_difference == 0.0 and abs(lemma3.difference.mean) < 1e-15
    # most of P5's edge over LQR(P4) is the policy, not the information
    info_gain = by["2", "P4 (optimal-linear)"].exact_difference
    assert info_gain < 0.1 * by["2", "P4 (lqr)"].exact_difference


def test_result_serialises(result):
    d = json.loads(json.dumps(result.to_dict()))
    assert d["passed"] is True and len(d["scores"]) == len(result.scores)
    md = result.to_markdown()
    assert md.count("\n| 3 |") == 1 and "P6 (lqr-full) == P5 (lqr-full)" in md


def test_reference_returns_pair_with_evaluation():
    p = params.two_vehicle()
    ret, exact = theorems.reference_returns(p, 1, "P3", episodes=30, seed=5)
    ev = evaluation.evaluate(
        p, {1: lqr.lqr_controller(p, 1, "P3")}, 1, leader.make_leader(p, 1.0), 30, 5
    )
    np.testing.assert_allclose(ret, ev.returns, rtol=1e-12)
    assert exact == pytest.approx(-0.7861, abs=1e-4)  # exact, unclipped
    ctrl, kind = theorems.reference_controller(p, 1, "P1")
    assert kind == "optimal-linear" and ctrl.gains.shape == (p.horizon, 3)


def test_reference_gap_is_paired():
    rng = np.random.default_rng(0)
    ref = rng.normal(-1.8, 0.2, size=50)
    gap = theorems.reference_gap(ref - 0.01, ref, exact_reference=-1.8)
    assert gap.gap.mean == pytest.approx(-0.01)
    assert gap.gap.high - gap.gap.low < 1e-12  # common episodes: no sampling noise left
    assert gap.relative == pytest.approx(-0.01 / abs(ref.mean()))
    d = json.loads(json.dumps(gap.to_dict()))
    assert set(d) == {"gap", "drl", "reference", "exact_reference", "relative"}
    assert d["gap"] == gap.gap.to_dict() and d["gap"]["mean"] == pytest.approx(-0.01)
    assert d["drl"]["mean"] == pytest.approx(ref.mean() - 0.01)
    assert d["reference"]["mean"] == pytest.approx(ref.mean())
    assert d["exact_reference"] == -1.8 and d["relative"] == gap.relative


def test_unknown_lemma_is_rejected():
    with pytest.raises(ValueError, match="lemmas"):
        theorems.check_theorems(lemmas=("4",))

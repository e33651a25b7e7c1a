"""SR-1 / SR-5 arithmetic of Procedure 1, the paired bootstrap, Spearman and declutter counts."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import metrics
from pipeline.errors import MvpError


def scripted_detector(outcomes_by_trial: list[list[bool]]):
    """A stand-in detector + executor: trial t's candidates succeed as scripted, in rank order."""

    def run(t: int) -> list[bool]:
        return outcomes_by_trial[t][: metrics.TOP_N]

    return run


def test_sr_arithmetic_matches_procedure_1():
    script = [
        [True, False, True, True, False],  # c1 = 1, c5 = 3
        [False, True, True, True, True],  # c1 = 0, c5 = 4
        [True, True, True, True, True, True],  # 6 proposed, only the top 5 executed: 1, 5
        [False, False, False],  # only 3 candidates: 0, 0 (missing ones count as failures)
    ]
    det = scripted_detector(script)
    counts = metrics.counts_from_outcomes([det(t) for t in range(len(script))])
    np.testing.assert_array_equal(counts.c1, [1, 0, 1, 0])
    np.testing.assert_array_equal(counts.c5, [3, 4, 5, 0])
    assert metrics.sr1(counts) == pytest.approx(100 * 2 / 4)
    assert metrics.sr5(counts) == pytest.approx(100 * 12 / (5 * 4))


def test_bad_counts_raise():
    with pytest.raises(MvpError, match="c5"):
        metrics.TrialCounts(np.array([1]), np.array([0]))  # first succeeded but c5 = 0
    with pytest.raises(MvpError, match="c1"):
        metrics.TrialCounts(np.array([2]), np.array([2]))
    with pytest.raises(MvpError, match="top_n"):
        metrics.counts_from_outcomes([[True] * 6])
    with pytest.raises(MvpError, match="zero trials"):
        metrics.sr1(metrics.TrialCounts(np.zeros(0, int), np.zeros(0, int)))


def _simulate(rng: np.random.Generator, n: int, p: float) -> metrics.TrialCounts:
    wins = rng.random((n, 5)) < p  # (n, 5) independent candidate outcomes
    return metrics.counts_from_outcomes(wins.tolist())


def test_bootstrap_ci_contains_true_difference_and_is_deterministic():
    data_rng = np.random.default_rng(3)
    a = _simulate(data_rng, 400, 0.5)
    b = _simulate(data_rng, 400, 0.7)
    ci = metrics.paired_bootstrap(a, b, np.random.default_rng(0), resamples=2000)
    for key in ("sr1", "sr5"):
        assert ci[key].low <= 20.0 <= ci[key].high  # true difference: 70 % - 50 %
        assert ci[key].low <= ci[key].diff <= ci[key].high
    assert ci["sr1"].diff == pytest.approx(metrics.sr1(b) - metrics.sr1(a))
    assert ci["sr5"].diff == pytest.approx(metrics.sr5(b) - metrics.sr5(a))
    # SR-5 pools 5 candidates per trial: a tighter interval than SR-1
    assert ci["sr5"].high - ci["sr5"].low < ci["sr1"].high - ci["sr1"].low
    again = metrics.paired_bootstrap(a, b, np.random.default_rng(0), resamples=2000)
    assert again == ci
    other = metrics.paired_bootstrap(a, b, np.random.default_rng(1), resamples=2000)
    assert other["sr1"].low != ci["sr1"].low or other["sr1"].high != ci["sr1"].high


def test_bootstrap_is_paired():
    # b = a on every trial: the paired difference is exactly zero whatever the resample
    a = _simulate(np.random.default_rng(5), 50, 0.5)
    ci = metrics.paired_bootstrap(a, a, np.random.default_rng(0), resamples=500)
    assert (ci["sr1"].low, ci["sr1"].high, ci["sr5"].diff) == (0.0, 0.0, 0.0)
    with pytest.raises(MvpError, match="same"):
        metrics.paired_bootstrap(a, _simulate(np.random.default_rng(6), 49, 0.5), None)


def test_spearman():
    x = np.arange(10.0)
    rho, p = metrics.spearman(x, x**3)
    assert rho == pytest.approx(1.0) and p < 1e-6
    rho, _ = metrics.spearman(x, -x)
    assert rho == pytest.approx(-1.0)
    with pytest.raises(MvpError, match="NaN"):
        metrics.spearman(np.array([1.0, np.nan, 2.0]), np.array([1.0, 2.0, 3.0]))


def test_declutter_counting():
    log = [
        ("a", True),  # a removed
        ("b", False),
        ("c", True),  # c removed
        ("b", False),  # b: two consecutive failures -> given up
        ("d", False),
        ("d", True),  # d removed on its second try
    ]
    r = metrics.declutter_counts(log, n_objects=5)  # e never attempted
    assert (r.attempts, r.successes, r.removed) == (6, 3, 3)
    assert r.gsr == pytest.approx(3 / 6)
    assert r.dr == pytest.approx(3 / 5)
    with pytest.raises(MvpError, match="given up"):
        metrics.declutter_counts(log + [("b", True)], n_objects=5)
    with pytest.raises(MvpError, match="already removed"):
        metrics.declutter_counts([("a", True), ("a", True)], n_objects=1)

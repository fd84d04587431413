"""rliable-style aggregation: normalisation, IQM, stratified bootstrap, PoI, shared ranks."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats

from roadmimic.bench.boards.ranking import (
    iqm,
    normalise,
    probability_of_improvement,
    probability_of_improvement_ci,
    separated_pairs,
    shared_ranks,
    stratified_bootstrap_ci,
)

# --- normalise ---------------------------------------------------------------------------------


def test_normalise_maps_expert_to_one_and_reference_to_zero():
    assert normalise(30.0, expert=30.0, reference=10.0) == 1.0
    assert normalise(10.0, expert=30.0, reference=10.0) == 0.0
    assert normalise(20.0, expert=30.0, reference=10.0) == 0.5
    assert normalise(40.0, expert=30.0, reference=10.0) == 1.5  # no clipping


def test_normalise_lower_is_better_takes_its_sign_from_the_references():
    # Expert error 0, random error 0.8: an error of 0.2 closes 3/4 of the gap.
    assert normalise(0.2, expert=0.0, reference=0.8) == pytest.approx(0.75)


def test_normalise_is_nan_when_the_metric_cannot_separate_the_references():
    assert math.isnan(normalise(0.5, expert=1.0, reference=1.0))
    assert math.isnan(normalise(0.5, expert=1.0, reference=1.0 + 1e-13))


# --- iqm ---------------------------------------------------------------------------------------


def test_iqm_is_the_mean_of_the_middle_half():
    # 8 values: trim_mean cuts int(0.25 * 8) = 2 from each end, leaving 3, 4, 5, 6.
    assert iqm(np.arange(1.0, 9.0)) == (3 + 4 + 5 + 6) / 4


def test_iqm_ignores_an_outlier_seed():
    assert iqm(np.array([1, 2, 3, 4, 5, 6, 7, 1000.0])) == 4.5
    assert iqm(np.array([[-1e9, 2], [3, 4], [5, 6], [7, 8.0]])) == 4.5  # pooled over tasks


def test_iqm_matches_scipy_trim_mean_on_random_scores():
    scores = np.random.default_rng(3).normal(size=(10, 7))
    assert iqm(scores) == pytest.approx(scipy.stats.trim_mean(scores, 0.25, axis=None), rel=1e-12)


def test_iqm_drops_nan_and_is_nan_when_nothing_is_left():
    assert iqm(np.array([np.nan, 1, 2, 3, 4, 5, 6, 7, 8])) == 4.5
    assert math.isnan(iqm(np.array([np.nan, np.nan])))


def test_iqm_pools_ragged_per_task_runs():
    assert iqm([np.array([1.0, 2, 3]), np.array([4.0, 5, 6, 7, 8])]) == 4.5


# --- stratified bootstrap ----------------------------------------------------------------------


def test_constant_scores_give_a_zero_width_interval_at_the_constant():
    assert stratified_bootstrap_ci(np.full((5, 3), 0.7)) == (0.7, 0.7, 0.7)


def test_bootstrap_is_seeded():
    scores = np.random.default_rng(0).normal(size=(10, 8))
    first = stratified_bootstrap_ci(scores, seed=1)
    assert stratified_bootstrap_ci(scores, seed=1) == first
    assert stratified_bootstrap_ci(scores, seed=2) != first
    point, lower, upper = first
    assert point == iqm(scores) and lower < point < upper


def test_bootstrap_is_stratified_by_task():
    # Task 0 all 0, task 1 all 1: resampling within tasks keeps half zeros in every replicate,
    # so the mean never moves; pooling runs across tasks would make it vary.
    scores = np.column_stack([np.zeros(4), np.ones(4)])
    assert stratified_bootstrap_ci(scores, np.mean) == (0.5, 0.5, 0.5)
    # Ragged: 3 zeros and 7 ones in every replicate; the IQM keeps sorted[2:8] = 0 + five 1s.
    ragged = [np.zeros(3), np.ones(7)]
    point, lower, upper = stratified_bootstrap_ci(ragged)
    assert point == lower == upper == pytest.approx(5 / 6)


def test_percentile_interval_levels():
    # One task with runs 0 and 1: a replicate's mean is 0, 0.5 or 1 w.p. 1/4, 1/2, 1/4.
    scores = np.array([[0.0], [1.0]])
    assert stratified_bootstrap_ci(scores, np.mean, confidence=0.95) == (0.5, 0.0, 1.0)
    # 30th and 70th percentiles both fall inside the 0.5 mass (cumulative 0.25 .. 0.75).
    assert stratified_bootstrap_ci(scores, np.mean, confidence=0.4) == (0.5, 0.5, 0.5)


def test_interval_shrinks_with_more_runs():
    rng = np.random.default_rng(5)

    def width(n_runs: int) -> float:
        _, lower, upper = stratified_bootstrap_ci(rng.normal(size=(n_runs, 3)), seed=0)
        return upper - lower

    assert width(50) < 0.6 * width(5)


def test_matrix_and_its_columns_give_the_same_interval():
    scores = np.random.default_rng(1).normal(size=(6, 4))
    assert stratified_bootstrap_ci(scores) == stratified_bootstrap_ci(list(scores.T))


def test_vectorised_iqm_agrees_with_calling_the_statistic_per_replicate():
    scores = np.random.default_rng(2).normal(size=(7, 5))
    fast = stratified_bootstrap_ci(scores, iqm, seed=4)
    looped = stratified_bootstrap_ci(scores, lambda sample: iqm(sample), seed=4)
    np.testing.assert_allclose(fast, looped, rtol=1e-12)


def test_bootstrap_replicates_are_computed_in_one_pass_not_one_call_each(monkeypatch):
    """2000 replicates cost a handful of vectorised calls, whatever the number of replicates
    (the speed itself is measured, not asserted in a timed test)."""
    import scipy.stats

    from roadmimic.bench.boards import ranking

    calls = {"trim_mean": 0, "wins": 0}
    trim_mean, wins = scipy.stats.trim_mean, ranking._wins

    def counted_trim_mean(*args, **kwargs):
        calls["trim_mean"] += 1
        return trim_mean(*args, **kwargs)

    def counted_wins(*args, **kwargs):
        calls["wins"] += 1
        return wins(*args, **kwargs)

    monkeypatch.setattr(scipy.stats, "trim_mean", counted_trim_mean)
    monkeypatch.setattr(ranking, "_wins", counted_wins)
    scores = np.random.default_rng(0).normal(size=(10, 8))
    point, lo, hi = stratified_bootstrap_ci(scores, reps=2000)
    poi = probability_of_improvement_ci(scores, scores + 0.1, reps=2000)
    assert lo <= point <= hi and poi[1] <= poi[0] <= poi[2]
    assert calls["trim_mean"] <= 2  # the point and all 2000 replicates
    assert calls["wins"] <= 2 * scores.shape[1]  # per task, not per replicate


@pytest.mark.parametrize(
    ("scores", "kwargs", "message"),
    [
        (np.zeros(5), {}, r"shape \(n_runs, n_tasks\)"),
        ([np.zeros(2), np.zeros(0)], {}, "task with no runs"),
        (np.zeros((3, 2)), {"confidence": 1.0}, "confidence"),
        (np.zeros((3, 2)), {"reps": 0}, "reps"),
    ],
)
def test_bootstrap_refuses_bad_input(scores, kwargs, message):
    with pytest.raises(ValueError, match=message):
        stratified_bootstrap_ci(scores, **kwargs)


# --- probability of improvement ----------------------------------------------------------------


def test_probability_of_improvement_by_hand():
    # One task, x runs {1, 2}, y runs {0, 2}: S(1,0)=1, S(1,2)=0, S(2,0)=1, S(2,2)=0.5.
    x, y = np.array([[1.0], [2.0]]), np.array([[0.0], [2.0]])
    assert probability_of_improvement(x, y) == (1 + 0 + 1 + 0.5) / 4 == 0.625


def test_probability_of_improvement_averages_tasks_with_different_run_counts():
    # Task 0 as above (0.625); task 1: x {3} vs y {1, 5, 3} gives (1 + 0 + 0.5) / 3 = 0.5.
    x = [np.array([1.0, 2.0]), np.array([3.0])]
    y = [np.array([0.0, 2.0]), np.array([1.0, 5.0, 3.0])]
    assert probability_of_improvement(x, y) == pytest.approx((0.625 + 0.5) / 2)


def test_probability_of_improvement_is_symmetric():
    rng = np.random.default_rng(0)
    x, y = rng.integers(0, 4, size=(6, 3)).astype(float), rng.integers(0, 4, size=(9, 3))
    assert probability_of_improvement(x, x) == 0.5
    assert probability_of_improvement(x, y) + probability_of_improvement(y, x) == pytest.approx(1)


def test_probability_of_improvement_matches_mann_whitney_u():
    rng = np.random.default_rng(1)
    x, y = rng.normal(size=(5, 2)), rng.normal(size=(8, 2))
    u = [scipy.stats.mannwhitneyu(x[:, m], y[:, m]).statistic / (5 * 8) for m in range(2)]
    assert probability_of_improvement(x, y) == pytest.approx(np.mean(u))


def test_probability_of_improvement_refuses_mismatched_tasks():
    with pytest.raises(ValueError, match="x has 2 tasks but y has 3"):
        probability_of_improvement(np.zeros((4, 2)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="NaN"):
        probability_of_improvement(np.array([[np.nan]]), np.array([[0.0]]))


def test_probability_of_improvement_interval():
    # Separated methods win in every replicate; a method against itself always ties at 0.5.
    x, y = np.arange(5.0).reshape(5, 1) + 10, np.arange(5.0).reshape(5, 1)
    assert probability_of_improvement_ci(x, y) == (1.0, 1.0, 1.0)
    assert probability_of_improvement_ci(np.ones((4, 2)), np.ones((4, 2))) == (0.5, 0.5, 0.5)
    # x runs {0, 1} vs y {0.5}: a replicate's P is the share of 1s drawn, 0 / 0.5 / 1 w.p.
    # 1/4, 1/2, 1/4, so the 20th/80th percentiles reach 0 and 1 but the 30th/70th stay at 0.5.
    x, y = np.array([[0.0], [1.0]]), np.array([[0.5]])
    assert probability_of_improvement_ci(x, y, confidence=0.6) == (0.5, 0.0, 1.0)
    assert probability_of_improvement_ci(x, y, confidence=0.4) == (0.5, 0.5, 0.5)


def test_probability_of_improvement_interval_is_seeded_and_contains_the_point():
    rng = np.random.default_rng(2)
    x, y = [rng.normal(size=6), rng.normal(size=3)], [rng.normal(size=4), rng.normal(size=9)]
    first = probability_of_improvement_ci(x, y, seed=3)
    assert probability_of_improvement_ci(x, y, seed=3) == first
    assert probability_of_improvement_ci(x, y, seed=4) != first
    point, lower, upper = first
    assert point == probability_of_improvement(x, y) and lower < point < upper


# --- shared ranks ------------------------------------------------------------------------------


def test_overlapping_intervals_share_a_rank():
    # A and C are separated; B overlaps both.
    intervals = {"C": (0.3, 0.2, 0.4), "A": (0.7, 0.6, 0.8), "B": (0.5, 0.35, 0.65)}
    ranks = shared_ranks(intervals)
    assert ranks == {"A": 1, "B": 1, "C": 2}
    assert list(ranks) == ["A", "B", "C"]  # ordered by point estimate
    assert separated_pairs(intervals) == [("A", "C")]


def test_all_separated_and_all_overlapping():
    separated = {"a": (3.0, 2.5, 3.5), "b": (2.0, 1.5, 2.4), "c": (1.0, 0.5, 1.4)}
    assert shared_ranks(separated) == {"a": 1, "b": 2, "c": 3}
    assert separated_pairs(separated) == [("a", "b"), ("a", "c"), ("b", "c")]
    overlapping = {"a": (3.0, 0.0, 4.0), "b": (2.0, 0.5, 3.5), "c": (1.0, 0.9, 3.1)}
    assert shared_ranks(overlapping) == {"a": 1, "b": 1, "c": 1}
    assert separated_pairs(overlapping) == []


def test_nan_methods_rank_last():
    intervals = {
        "diverged": (math.nan, math.nan, math.nan),
        "good": (0.9, 0.8, 1.0),
        "bad": (0.1, 0.0, 0.2),
    }
    ranks = shared_ranks(intervals)
    assert ranks == {"good": 1, "bad": 2, "diverged": 3}
    assert list(ranks)[-1] == "diverged"
    assert separated_pairs(intervals) == [("good", "bad")]


def test_ranks_refuse_an_inverted_interval():
    with pytest.raises(ValueError, match="'a' has lower bound"):
        shared_ranks({"a": (0.5, 0.6, 0.4)})


def test_a_validity_ordering_says_whether_the_seed_cis_separate_it():
    """The board claims an ordering of theory only as far as its seeds do."""
    from roadmimic.bench.boards.pages import _verdict
    from roadmimic.bench.boards.scores import _ordered

    def method(mean, lo, hi):
        return {"per_scenario": {"s": {"error_on_policy": mean}},
                "seed_ci": {"s": {"error_on_policy": (mean, lo, hi)}}}

    apart = {"dagger": method(0.1, 0.05, 0.15), "bc": method(0.3, 0.2, 0.4)}
    row = _ordered(apart, "s", "error_on_policy", lower="dagger", than="bc", name="x")
    assert row["x"] is True and row["x_separated"] is True
    assert _verdict(row, "x", "lower") == "lower, CIs separate"
    close = {"dagger": method(0.25, 0.1, 0.35), "bc": method(0.3, 0.2, 0.4)}
    row = _ordered(close, "s", "error_on_policy", lower="dagger", than="bc", name="x")
    assert row["x"] is True and row["x_separated"] is False
    assert _verdict(row, "x", "lower") == "lower, within the CIs"
    wrong = {"dagger": method(0.5, 0.45, 0.55), "bc": method(0.3, 0.2, 0.4)}
    row = _ordered(wrong, "s", "error_on_policy", lower="dagger", than="bc", name="x")
    assert _verdict(row, "x", "lower") == "NOT lower, CIs separate"
    same = {"dagger": method(0.0, 0.0, 0.0), "bc": method(0.0, 0.0, 0.0)}
    assert _verdict(_ordered(same, "s", "error_on_policy", lower="dagger", than="bc",
                             name="x"), "x", "lower") == "equal"
    nan = float("nan")  # e.g. no α: no mistakes to grow
    none = {"dagger": method(nan, nan, nan), "bc": method(0.3, 0.2, 0.4)}
    row = _ordered(none, "s", "error_on_policy", lower="dagger", than="bc", name="x")
    assert _verdict(row, "x", "lower") == "n/a"


def test_gails_safety_check_reads_departures_from_the_road_beside_collisions():
    """A BC car that leaves the road collides no more (merge: BC off the road on 0.81 of its
    vehicles, colliding on 0.12): the check against PS-GAIL's finding reads both rates."""
    from roadmimic.bench.boards.pages import _validity_lines
    from roadmimic.bench.boards.scores import _validity

    def method(collisions, off_road):
        rates = {"collision_rate": collisions, "off_road_rate": off_road}
        return {"per_scenario": {"merge": rates},
                "seed_ci": {"merge": {k: (v, v - 0.02, v + 0.02) for k, v in rates.items()}}}

    methods = {"bc": method(0.12, 0.81), "gail": method(0.31, 0.03)}
    row = _validity(methods, {"bc": 1, "gail": 2}, ["merge"])["gail_vs_bc"]["merge"]
    assert row["gail_collisions_below_bc"] is False and row["gail_off_road_below_bc"] is True
    (line,) = _validity_lines({"validity": {"gail_vs_bc": {"merge": row}}})
    assert "collision rate 0.310 vs BC's 0.120 (NOT lower, CIs separate)" in line
    assert "off-road rate 0.030 vs BC's 0.810 (lower, CIs separate)" in line

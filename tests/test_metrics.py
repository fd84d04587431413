"""bench.scoring.metrics: known answers for every metric, seeded determinism, refusal of bad configs."""

from __future__ import annotations

import math
import re
from dataclasses import replace

import numpy as np
import pytest

from roadmimic.bench.scoring import metrics
from roadmimic.bench.scoring.metrics import (
    FEATURES,
    FeatureBins,
    c2st_auc,
    energy_distance,
    fit_power_law,
    horizon_rmse,
    kinematic_features,
    load_realism_config,
    mistakes_so_far,
    mmd2_rbf,
    realism,
    realism_ceiling,
)

# --- kinematic features ---------------------------------------------------------------------------


def _track() -> dict[str, np.ndarray]:
    """Four hand-built steps, dt = 0.5 s."""
    return {
        "x": np.array([0.0, 10.0, 20.0, 30.0]),
        "y": np.zeros(4),
        "heading": np.array([3.0, 3.1, -3.1, -3.0]),  # crosses ±π between steps 1 and 2
        "speed": np.array([20.0, 20.0, 0.0, 10.0]),
        "accel": np.array([0.0, 1.0, -2.0, -2.0]),
        "lane_index": np.zeros(4, dtype=int),
        "lane_offset": np.array([0.1, -0.2, 0.0, 0.3]),
        "length": np.full(4, 5.0),
        "width": np.full(4, 2.0),
        "leader_id": np.array(["a", "a", "b", ""]),
        "gap": np.array([30.0, 25.0, 8.0, np.inf]),
        "collided": np.zeros(4, dtype=bool),
        "off_road": np.zeros(4, dtype=bool),
    }


def test_kinematic_features_by_hand():
    f = kinematic_features(_track(), dt=0.5)
    assert tuple(f) == FEATURES
    np.testing.assert_allclose(f["speed"], [20, 20, 0, 10])
    np.testing.assert_allclose(f["acceleration"], [0, 1, -2, -2])
    np.testing.assert_allclose(f["jerk"], [2, -6, 0])
    # 3.1 -> -3.1 is a small left turn of 2π - 6.2 rad, not -6.2 rad
    np.testing.assert_allclose(f["yaw_rate"], [0.2, (2 * np.pi - 6.2) / 0.5, 0.2], atol=1e-12)
    assert f["yaw_rate"][1] > 0
    np.testing.assert_allclose(f["distance_ahead"], [30, 25, 8])  # the inf gap is skipped
    # only steps 0->1 keep the same leader: closing speed (30 - 25) / 0.5 = 10 m/s
    np.testing.assert_allclose(f["time_to_collision"], [3.0])
    np.testing.assert_allclose(f["time_headway"], [1.5, 1.25])  # speed 0 and gap inf skipped
    np.testing.assert_allclose(f["lane_offset"], [0.1, -0.2, 0, 0.3])
    assert all(np.isfinite(v).all() for v in f.values())


def test_time_to_collision_needs_a_closing_same_leader():
    track = _track()
    track["leader_id"] = np.array(["a", "a", "a", "a"])
    track["gap"] = np.array([30.0, 35.0, 35.0, 20.0])  # opening, constant, closing at 30 m/s
    assert kinematic_features(track, dt=0.5)["time_to_collision"].tolist() == [35.0 / 30.0]


def test_kinematic_features_refuses_bad_input():
    with pytest.raises(ValueError, match="dt"):
        kinematic_features(_track(), dt=0.0)
    track = _track()
    track["gap"] = track["gap"][:3]
    with pytest.raises(ValueError, match="lengths"):
        kinematic_features(track, dt=0.5)


# --- realism --------------------------------------------------------------------------------------


def _traffic(seed: int, n: int = 5000, *, faster: float = 0.0, headway: float = 1.0,
             harsh: float = 1.0) -> dict[str, np.ndarray]:
    """Feature samples of a toy driver population; distance and TTC follow from speed/headway."""
    rng = np.random.default_rng(seed)
    speed = rng.normal(25.0, 3.0, n) + faster
    time_headway = rng.lognormal(np.log(1.5), 0.3, n) * headway
    closing = rng.normal(0.0, harsh, n)
    distance = time_headway * speed
    return {
        "speed": speed,
        "acceleration": rng.normal(0.0, 0.8 * harsh, n),
        "jerk": rng.normal(0.0, 2.0 * harsh, n),
        "yaw_rate": rng.normal(0.0, 0.03 * harsh, n),
        "distance_ahead": distance,
        "time_to_collision": distance[closing > 0] / closing[closing > 0],
        "time_headway": time_headway,
        "lane_offset": rng.normal(0.0, 0.3 * harsh, n),
    }


def test_realism_known_answer():
    config = replace(load_realism_config(), smoothing=1.0,
                     features={"speed": FeatureBins(0.0, 2.0, 2, 1.0)})
    # learner counts [3, 1] -> p = [(3 + 1) / 6, (1 + 1) / 6]; the expert's 100 m/s is clipped
    # into the top bin
    scores = realism({"speed": np.array([0.5, 0.5, 0.5, 1.5])}, {"speed": np.array([0.5, 100.0])},
                     config)
    assert scores["speed"] == pytest.approx(math.sqrt(2 / 3 * 1 / 3), rel=1e-12)
    assert scores["meta"] == scores["speed"]
    # the ceiling scores the expert by its own smoothed histogram: counts [1, 2] -> [2/5, 3/5]
    ceiling = realism_ceiling({"speed": np.array([0.5, 1.5, 1.5])}, config)
    assert ceiling["speed"] == pytest.approx((2 / 5 * (3 / 5) ** 2) ** (1 / 3), rel=1e-12)


def test_realism_ceiling_and_independent_sample():
    expert = _traffic(seed=0)
    ceiling = realism_ceiling(expert)
    assert set(ceiling) == {*FEATURES, "meta"}
    assert all(0 < v <= 1 for v in ceiling.values())
    same = realism(_traffic(seed=1), expert)
    assert all(0 < v <= 1 for v in same.values())
    assert same["meta"] >= 0.95 * ceiling["meta"]


def test_realism_scores_a_different_driver_much_lower():
    expert = _traffic(seed=0)
    ceiling = realism_ceiling(expert)
    # faster by 10 m/s with half the headway: those two features collapse ...
    scores = realism(_traffic(seed=1, faster=10.0, headway=0.5), expert)
    assert scores["speed"] < 0.1 * ceiling["speed"]
    assert scores["time_headway"] < 0.1 * ceiling["time_headway"]
    # ... and a driver that is also 3x harsher and weavier collapses the meta-metric
    scores = realism(_traffic(seed=1, faster=10.0, headway=0.5, harsh=3.0), expert)
    assert scores["meta"] < 0.5 * ceiling["meta"]


def test_realism_feature_without_values_is_nan_and_left_out_of_meta():
    expert = _traffic(seed=0)
    learner = _traffic(seed=1)
    learner["time_to_collision"] = np.array([])  # e.g. nobody ever closed in on a leader
    del learner["jerk"]
    scores = realism(learner, expert)
    assert math.isnan(scores["time_to_collision"]) and math.isnan(scores["jerk"])
    weights = {n: b.weight for n, b in load_realism_config().features.items()}
    kept = [n for n in FEATURES if n not in ("time_to_collision", "jerk")]
    expected = sum(weights[n] * scores[n] for n in kept) / sum(weights[n] for n in kept)
    assert scores["meta"] == pytest.approx(expected, rel=1e-12)
    assert math.isnan(realism({}, expert)["meta"])


def test_packaged_realism_config():
    config = load_realism_config()
    assert config.version == 1
    assert tuple(config.features) == FEATURES
    assert config.smoothing > 0
    assert config.features["speed"] == (0.0, 40.0, 40, 1.0)
    assert metrics.REALISM_CONFIG.name == "realism.yaml"


_GOOD = metrics.REALISM_CONFIG.read_text()


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("bins: 40, weight: 1.0}  # [m/s]", "bins: -3, weight: 1.0}  # [m/s]",
         "features.speed.bins: must be >= 1, got -3"),
        ("range: [0.0, 40.0]", "range: [40.0, 0.0]", "features.speed.range: expected lo < hi"),
        ("bins: 50, weight: 2.0}", "bins: 50, weight: -1}",
         "features.distance_ahead.weight: must be >= 0, got -1"),
        ("  lane_offset:", "  lane_ofset:", "features.lane_ofset: unknown field 'lane_ofset'; did you mean 'lane_offset'?"),
        ("smoothing: 0.1", "", "smoothing: missing required field"),
        ("range: [-8.0, 4.0],   bins: 24, ", "bins: 24, ", "features.acceleration.range: missing required field"),
        ("version: 1", "version: one", "version: expected an integer, got a string ('one')"),
        ("version: 1", "version: 1\nversion: 2", "version: duplicate key"),
        ("smoothing: 0.1", "smoothing: .nan", "smoothing: must be a finite number"),
    ],
)
def test_load_realism_config_refuses_bad_files(tmp_path, old, new, message):
    assert old in _GOOD
    path = tmp_path / "bad.yaml"
    path.write_text(_GOOD.replace(old, new, 1))
    with pytest.raises(ValueError) as info:
        load_realism_config(path)
    first = str(info.value).splitlines()[0]  # one line per problem, the named one first
    assert re.match(rf"{re.escape(str(path))}:\d+: {re.escape(message)}", first), first


def test_load_realism_config_refuses_a_non_mapping(tmp_path):
    path = tmp_path / "list.yaml"
    path.write_text("- 1\n- 2\n")
    with pytest.raises(ValueError, match=r"list\.yaml:1: <root>: the document must be a mapping"):
        load_realism_config(path)


# --- occupancy divergence -------------------------------------------------------------------------


def _gaussian(seed: int, n: int = 1000, d: int = 4, shift: float = 0.0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(n, d)) + shift


def test_identical_samples_have_zero_divergence():
    x = _gaussian(0)
    assert mmd2_rbf(x, x) == 0.0
    assert energy_distance(x, x) == 0.0
    big = _gaussian(1, n=3000)  # subsampled: both sides draw the same rows
    assert mmd2_rbf(big, big, max_samples=500) == 0.0
    assert energy_distance(big, big, max_samples=500) == 0.0


def test_c2st_on_identical_or_overlapping_samples_is_chance():
    x = _gaussian(0)
    assert c2st_auc(x, x) == 0.5  # the expert against its own rollout
    # half the rows shared (a learner that copies the expert for a while): the shared rows are
    # matched away, the rest are independent draws of one distribution
    y = np.concatenate([x[:500], _gaussian(1)[:500]])
    assert abs(c2st_auc(x, y) - 0.5) < 0.1


def test_same_distribution_is_indistinguishable():
    x, y = _gaussian(0), _gaussian(1)
    assert abs(c2st_auc(x, y) - 0.5) < 0.08
    assert 0 <= mmd2_rbf(x, y) < 0.01
    assert 0 <= energy_distance(x, y) < 0.02


def test_disjoint_samples_are_separated():
    x, y = _gaussian(0), _gaussian(1) + np.array([10.0, 0, 0, 0])  # means 10σ apart
    assert c2st_auc(x, y) > 0.99
    assert mmd2_rbf(x, y) > 0.5
    assert energy_distance(x, y) > 10.0


def test_divergence_grows_with_the_shift():
    x = _gaussian(0)
    small, large = _gaussian(1, shift=0.5), _gaussian(1, shift=2.0)
    assert 0 < mmd2_rbf(x, small) < mmd2_rbf(x, large)
    assert 0 < energy_distance(x, small) < energy_distance(x, large)
    assert 0.5 < c2st_auc(x, small) < c2st_auc(x, large)
    # a fixed bandwidth keeps the ordering too
    assert mmd2_rbf(x, small, bandwidth=2.0) < mmd2_rbf(x, large, bandwidth=2.0)


def test_c2st_catches_a_variance_difference():
    x, y = _gaussian(0), _gaussian(1) * 2.0  # same mean, twice the spread
    assert c2st_auc(x, y) > 0.75


def test_divergences_are_seeded():
    x, y = _gaussian(0, n=3000), _gaussian(1, n=3000, shift=0.3)
    assert c2st_auc(x, y, seed=3) == c2st_auc(x, y, seed=3)
    assert mmd2_rbf(x, y, max_samples=1000, seed=3) == mmd2_rbf(x, y, max_samples=1000, seed=3)
    assert energy_distance(x, y, max_samples=1000, seed=3) == energy_distance(
        x, y, max_samples=1000, seed=3)
    assert mmd2_rbf(x, y, max_samples=1000, seed=3) != mmd2_rbf(x, y, max_samples=1000, seed=4)


def test_divergences_refuse_bad_input():
    x = _gaussian(0)
    with pytest.raises(ValueError, match="10 rows"):
        c2st_auc(x, x[:9])
    with pytest.raises(ValueError, match="widths"):
        mmd2_rbf(x, x[:, :3])
    with pytest.raises(ValueError, match="non-finite"):
        energy_distance(x, np.full((5, 4), np.nan))


# --- compounding error ----------------------------------------------------------------------------


T = np.arange(1, 201)  # steps taken; J[age] counts the first age + 1 steps


def test_constant_mistake_rate_grows_linearly():
    alpha, r2 = fit_power_law(T, mistakes_so_far([np.full(200, 0.1)] * 3))
    assert abs(alpha - 1) < 0.02 and r2 > 0.99
    # the same from sampled indicators (seeded Bernoulli(0.1), 500 trajectories)
    sampled = list(np.random.default_rng(0).random((500, 200)) < 0.1)
    alpha, r2 = fit_power_law(T, mistakes_so_far(sampled))
    assert abs(alpha - 1) < 0.02 and r2 > 0.99


def test_mistake_rate_growing_with_age_grows_quadratically():
    # e(t) = c t gives J = c t (t + 1) / 2; the + t term pulls the log-log slope over t = 1..200
    # to 1.95, so 0.1 is the honest tolerance
    alpha, r2 = fit_power_law(T, mistakes_so_far([0.001 * T]))
    assert abs(alpha - 2) < 0.1 and r2 > 0.99


def test_exact_power_law():
    alpha, r2 = fit_power_law(T, T**1.5)
    assert alpha == pytest.approx(1.5, abs=1e-12) and r2 == pytest.approx(1.0, abs=1e-12)


def test_fit_power_law_needs_three_usable_points():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    assert all(math.isnan(v) for v in fit_power_law(t, np.array([1.0, 0.0, 2.0, np.nan])))
    assert not math.isnan(fit_power_law(t, np.array([5.0, 1.0, 2.0, 3.0]))[0])


def test_fit_power_law_can_ask_for_a_decade_of_usable_points():
    j = np.zeros(200)
    j[150:] = np.arange(1, 51)  # no mistake until age 150: 150..199 is not a decade
    assert math.isnan(fit_power_law(T, j, min_span=10)[0])
    assert not math.isnan(fit_power_law(T, j)[0])
    j[15:] = np.arange(1, 186)
    assert not math.isnan(fit_power_law(T, j, min_span=10)[0])


def test_mistakes_so_far_averages_over_trajectories_alive():
    j = mistakes_so_far([np.array([1, 0, 1], dtype=bool), np.array([0, 0], dtype=bool)])
    np.testing.assert_allclose(j, [0.5, 0.5, 1.5])
    assert mistakes_so_far([]).size == 0


def test_linear_drift_doubles_rmse_when_the_horizon_doubles():
    t = np.arange(30.0)
    expert = [np.column_stack([v * t, np.zeros_like(t)]) for v in (20.0, 25.0, 30.0)]
    learner = [e + np.column_stack([0.3 * t, np.zeros_like(t)]) for e in expert]
    rmse = horizon_rmse(learner, expert, [0, 10, 20])
    assert rmse[0] == 0.0
    assert rmse[1] == pytest.approx(3.0, rel=1e-12)
    assert rmse[2] == pytest.approx(2 * rmse[1], rel=1e-12)


def test_horizon_rmse_uses_only_pairs_that_reach_the_step():
    learner = [np.array([0.0, 1.0, 2.0]), np.array([0.0, 3.0])]
    expert = [np.zeros(3), np.zeros(5)]  # pair 1 ends at row 1 on the learner's side
    rmse = horizon_rmse(learner, expert, [1, 2, 4])
    assert rmse[0] == pytest.approx(math.sqrt((1 + 9) / 2))
    assert rmse[1] == 2.0
    assert math.isnan(rmse[2])
    with pytest.raises(ValueError, match="trajectories"):
        horizon_rmse(learner, expert[:1], [1])

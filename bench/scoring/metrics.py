"""Metrics of covariate shift between a learner's rollouts and the expert's
(docs/architecture.md#metrics-and-the-theory-they-stand-on).

Every function is pure: numpy arrays in, floats or arrays out, no simulator and no files (except
the realism configuration). Inputs are built by ``bench.scoring.evaluation`` from the uniform
kinematic record (``envs.records``), so the numbers mean the same on highway-env and SUMO.

- Kinematic features of one vehicle's trajectory (``kinematic_features``, WOSAC's feature set).
- Realism: likelihood of expert feature values under smoothed histograms of the learner's
  (``realism``, ``realism_ceiling``; Montali et al. 2023), configured by
  ``bench/scoring/realism.yaml``.
- Occupancy divergence between sample matrices: ``mmd2_rbf``, ``energy_distance``, ``c2st_auc``.
- Action error in physical units lives with the action codec that defines the units
  (``envs.actions.command_errors`` and ``action_mistakes``, their tolerances documented there):
  DAgger selects its rounds with it too, and the methods sit below this layer.
- Compounding error: ``horizon_rmse`` (RWSE), ``mistakes_so_far`` (J(t)), ``fit_power_law`` (α of
  J(t) ∝ t^α and β of RMSE(t) ∝ t^β).

Every random choice (subsampling, the classifier's split and training) takes a ``seed``: the same
seed gives the same numbers.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from scipy.spatial.distance import cdist

from roadmimic.core.userinput import Field, Validator, read_yaml

FEATURES: tuple[str, ...] = (
    "speed",
    "acceleration",
    "jerk",
    "yaw_rate",
    "distance_ahead",
    "time_to_collision",
    "time_headway",
    "lane_offset",
)
"""The realism features, in the order ``kinematic_features`` returns them."""

REALISM_CONFIG = Path(__file__).with_name("realism.yaml")
"""The packaged, versioned realism configuration."""

MIN_HEADWAY_SPEED = 0.1  # [m/s] below this a vehicle is stopped and gap/speed means nothing


# --- kinematic features ---------------------------------------------------------------------------


def _finite(values: Any) -> np.ndarray:
    array = np.asarray(values, dtype=float).ravel()
    return array[np.isfinite(array)]


def _wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped into (-π, π]."""
    return np.pi - np.mod(np.pi - angle, 2.0 * np.pi)


def kinematic_features(track: Mapping[str, np.ndarray], dt: float) -> dict[str, np.ndarray]:
    """WOSAC-style kinematic and interaction features of one vehicle's trajectory.

    After the Waymo Open Sim Agents Challenge feature set (Montali et al. 2023, "The Waymo Open
    Sim Agents Challenge", NeurIPS Datasets & Benchmarks), computed from kinematic records only.

    Args:
        track: record field -> 1-D array over the steps of ONE vehicle, in time order (fields of
            ``envs.records.KinematicRecord``; ``leader_id`` is a string array, ``""`` when there is
            no leader, and ``gap`` is ``inf`` then).
        dt: seconds between consecutive steps.

    Returns:
        ``FEATURES`` -> 1-D float array holding only finite values (lengths differ per feature):

        - ``speed`` [m/s] and ``acceleration`` [m/s²]: the record's ``speed`` and ``accel``.
        - ``jerk`` [m/s³]: ``diff(accel) / dt``.
        - ``yaw_rate`` [rad/s]: heading change wrapped into (-π, π], over ``dt``.
        - ``distance_ahead`` [m]: bumper-to-bumper gap to the vehicle ahead in the lane, where
          there is one. WOSAC uses the distance to the nearest object; records carry only the
          leader, so this is our stand-in.
        - ``time_to_collision`` [s]: ``gap_t / closing_speed_t`` with
          ``closing_speed_t = (gap_t - gap_{t+1}) / dt``, only where the leader is the same
          vehicle at t and t+1, both gaps are finite and the gap is closing.
        - ``time_headway`` [s]: ``gap / speed`` where the gap is finite and speed > 0.1 m/s.
        - ``lane_offset`` [m]: lateral offset from the lane centre.
    """
    if not dt > 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    speed, accel, heading, gap, lane_offset = (
        np.asarray(track[field], dtype=float).ravel()
        for field in ("speed", "accel", "heading", "gap", "lane_offset")
    )
    leader = np.asarray(track["leader_id"]).astype(str).ravel()
    lengths = {len(a) for a in (speed, accel, heading, gap, lane_offset, leader)}
    if len(lengths) > 1:
        raise ValueError(f"track fields have different lengths: {sorted(lengths)}")

    has_gap = np.isfinite(gap)
    same_leader = (leader[:-1] == leader[1:]) & (leader[:-1] != "") & has_gap[:-1] & has_gap[1:]
    gap_now, gap_next = gap[:-1][same_leader], gap[1:][same_leader]
    closing_speed = (gap_now - gap_next) / dt
    closing = closing_speed > 0
    moving = has_gap & (speed > MIN_HEADWAY_SPEED)

    features = {
        "speed": speed,
        "acceleration": accel,
        "jerk": np.diff(accel) / dt,
        "yaw_rate": _wrap_angle(np.diff(heading)) / dt,
        "distance_ahead": gap[has_gap],
        "time_to_collision": gap_now[closing] / closing_speed[closing],
        "time_headway": gap[moving] / speed[moving],
        "lane_offset": lane_offset,
    }
    return {name: _finite(features[name]) for name in FEATURES}


# --- realism (WOSAC-style) ------------------------------------------------------------------------


class FeatureBins(NamedTuple):
    """Histogram of one realism feature: range [lo, hi], equal-width bins, meta-metric weight."""

    lo: float
    hi: float
    bins: int
    weight: float


@dataclass(frozen=True)
class RealismConfig:
    """A versioned realism configuration (``bench/scoring/realism.yaml``).

    Attributes:
        version: bumps whenever a range, bin count, the smoothing or a weight changes; realism
            numbers compare only between runs scored with the same version.
        smoothing: additive pseudo-count per histogram bin (> 0).
        features: feature name -> ``FeatureBins(lo, hi, bins, weight)``, for every name of
            ``FEATURES``.
    """

    version: int
    smoothing: float
    features: dict[str, FeatureBins]


_FEATURE_BINS = Field(dict, "histogram of one feature", required=True, schema={
    "range": Field(list, "[lo, hi] in SI units", required=True, length=2,
                   items=Field((int, float), required=True)),
    "bins": Field(int, "equal-width bins", required=True, min=1, max=10_000),
    "weight": Field((int, float), "weight in the meta-metric", required=True, min=0, max=1e6)})
# bench/scoring/realism.yaml (docs/architecture.md#realism)
REALISM_SCHEMA: dict[str, Field] = {
    "version": Field(int, "configuration version", required=True, min=1),
    "smoothing": Field((int, float), "pseudo-count per bin", required=True, above=0, max=1e6),
    "features": Field(dict, "one histogram per feature", required=True,
                      schema={name: _FEATURE_BINS for name in FEATURES}),
}


def load_realism_config(path: str | Path | None = None) -> RealismConfig:
    """Read and validate a realism configuration; ``None`` reads the packaged ``realism.yaml``.

    Raises:
        InputError: one line per problem naming the file, line and field path, e.g.
            ``realism.yaml:24: features.speed.bins: must be >= 1, got -3``.
    """
    file = Path(path) if path is not None else REALISM_CONFIG
    data, lines = read_yaml(file)
    v = Validator(str(file), lines)
    v.mapping(data, REALISM_SCHEMA)
    v.raise_problems()
    for name, entry in data["features"].items():
        lo, hi = entry["range"]
        if lo >= hi:
            v.problem(f"features.{name}.range", f"expected lo < hi, got [{lo}, {hi}]")
    if sum(entry["weight"] for entry in data["features"].values()) <= 0:
        v.problem("features", "weights sum to 0; the meta-metric needs a positive weight")
    v.raise_problems()
    bins_of = {name: FeatureBins(float(data["features"][name]["range"][0]),
                                 float(data["features"][name]["range"][1]),
                                 data["features"][name]["bins"],
                                 float(data["features"][name]["weight"])) for name in FEATURES}
    return RealismConfig(version=data["version"], smoothing=float(data["smoothing"]),
                         features=bins_of)


def _bin_index(values: np.ndarray, bins: FeatureBins) -> np.ndarray:
    """Bin of each value, outliers clipped into the edge bins (np.histogram's bin convention)."""
    scaled = (np.clip(values, bins.lo, bins.hi) - bins.lo) / (bins.hi - bins.lo) * bins.bins
    return np.minimum(scaled.astype(np.int64), bins.bins - 1)


def realism(
    learner: Mapping[str, np.ndarray],
    expert: Mapping[str, np.ndarray],
    config: RealismConfig | None = None,
) -> dict[str, float]:
    """WOSAC-style realism: how likely the expert's feature values are under the learner's.

    After the Waymo Open Sim Agents Challenge (Montali et al. 2023): per feature, a histogram of
    the LEARNER's (simulated) values on the configured bins, values clipped into [lo, hi] so
    outliers fall in the edge bins, smoothed to ``p_b = (c_b + s) / (N + s * n_bins)``; the
    feature's likelihood is ``exp(mean over the EXPERT's (logged) values v of log p_bin(v))``,
    in (0, 1]. It is a probability mass per bin, so its scale depends on the bins and on how
    spread the expert's values are; compare it with ``realism_ceiling`` rather than with 1.

    Args:
        learner: feature name -> 1-D values pooled over the learner's rollouts (non-finite
            values are ignored; missing names count as no values).
        expert: the same for the expert's rollouts.
        config: ranges, bins, smoothing and weights; ``None`` loads the packaged configuration.

    Returns:
        Each configured feature -> likelihood (``nan`` when either side has no values), and
        ``"meta"``: the weighted mean of the non-nan features (``nan`` if none).
    """
    config = config if config is not None else load_realism_config()
    s = config.smoothing
    scores: dict[str, float] = {}
    for name, bins in config.features.items():
        simulated = _finite(learner.get(name, ()))
        logged = _finite(expert.get(name, ()))
        if simulated.size == 0 or logged.size == 0:
            scores[name] = math.nan
            continue
        counts = np.bincount(_bin_index(simulated, bins), minlength=bins.bins)
        p = (counts + s) / (simulated.size + s * bins.bins)
        scores[name] = float(np.exp(np.mean(np.log(p[_bin_index(logged, bins)]))))
    scored = [(config.features[n].weight, v) for n, v in scores.items() if not math.isnan(v)]
    total = sum(w for w, _ in scored)
    scores["meta"] = sum(w * v for w, v in scored) / total if total > 0 else math.nan
    return scores


def realism_ceiling(
    expert: Mapping[str, np.ndarray], config: RealismConfig | None = None
) -> dict[str, float]:
    """The upper reference for ``realism``: the expert scored against its own histograms.

    ``realism(expert, expert, config)``. A learner whose histograms match the expert's reaches it
    (up to sampling noise); divide by it to put realism on a [0, ~1] scale per scenario.
    """
    return realism(expert, expert, config)


# --- occupancy divergence -------------------------------------------------------------------------


def _samples(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both sample sets as finite 2-D float arrays of the same width (1-D -> one column)."""
    out = []
    for name, a in (("x", x), ("y", y)):
        a = np.asarray(a, dtype=float)
        a = a.reshape(-1, 1) if a.ndim == 1 else a
        if a.ndim != 2 or len(a) == 0:
            raise ValueError(f"{name} must be a non-empty (n, d) array, got shape {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"{name} has non-finite values")
        out.append(a)
    if out[0].shape[1] != out[1].shape[1]:
        raise ValueError(f"x and y have different widths: {out[0].shape[1]} and {out[1].shape[1]}")
    return out[0], out[1]


def _subsample(a: np.ndarray, max_samples: int, seed: int) -> np.ndarray:
    """At most ``max_samples`` rows without replacement. Each side gets its own generator seeded
    with ``seed``, so two identical inputs stay identical after subsampling."""
    if len(a) <= max_samples:
        return a
    rng = np.random.default_rng(seed)
    return a[np.sort(rng.choice(len(a), size=max_samples, replace=False))]


def mmd2_rbf(
    x: np.ndarray,
    y: np.ndarray,
    *,
    bandwidth: float | None = None,
    max_samples: int = 2000,
    seed: int = 0,
) -> float:
    """Squared maximum mean discrepancy with an RBF kernel, biased (V-statistic) estimate.

    Gretton, Borgwardt, Rasch, Schölkopf & Smola 2012, "A Kernel Two-Sample Test", JMLR, eq. 5:
    ``MMD² = mean k(x, x') + mean k(y, y') - 2 mean k(x, y)`` with
    ``k(a, b) = exp(-||a - b||² / (2 σ²))``. The V-statistic is >= 0 and exactly 0 for identical
    samples.

    Args:
        x: (n, d) samples (a 1-D array is one feature).
        y: (m, d) samples.
        bandwidth: σ; ``None`` takes the median heuristic, the median Euclidean distance between
            distinct points of the pooled sample (1.0 if all points coincide). Pass a fixed σ to
            compare values across runs on the same footing.
        max_samples: each side is subsampled without replacement to at most this many rows.
        seed: seeds the subsampling.
    """
    x, y = _samples(x, y)
    x, y = _subsample(x, max_samples, seed), _subsample(y, max_samples, seed)
    sq_xx, sq_yy, sq_xy = (cdist(a, b, "sqeuclidean") for a, b in ((x, x), (y, y), (x, y)))
    if bandwidth is None:
        pooled = np.concatenate([sq_xx[np.triu_indices(len(x), 1)],
                                 sq_yy[np.triu_indices(len(y), 1)], sq_xy.ravel()])
        pooled = pooled[pooled > 0]
        bandwidth = float(np.sqrt(np.median(pooled))) if pooled.size else 1.0
    if not bandwidth > 0:
        raise ValueError(f"bandwidth must be > 0, got {bandwidth}")
    gamma = 1.0 / (2.0 * bandwidth**2)
    k_xx, k_yy, k_xy = (np.exp(-gamma * sq).mean() for sq in (sq_xx, sq_yy, sq_xy))
    return max(0.0, float(k_xx + k_yy - 2.0 * k_xy))


def energy_distance(
    x: np.ndarray, y: np.ndarray, *, max_samples: int = 2000, seed: int = 0
) -> float:
    """Energy distance ``2 E||X - Y|| - E||X - X'|| - E||Y - Y'||``, V-statistic estimate.

    Székely & Rizzo 2013, "Energy statistics: A class of statistics based on distances", J. Stat.
    Planning and Inference. The V-statistic is the energy distance between the two empirical
    distributions: >= 0, 0 for identical samples, and free of any bandwidth.

    Args:
        x: (n, d) samples (a 1-D array is one feature).
        y: (m, d) samples.
        max_samples: each side is subsampled without replacement to at most this many rows.
        seed: seeds the subsampling.
    """
    x, y = _samples(x, y)
    x, y = _subsample(x, max_samples, seed), _subsample(y, max_samples, seed)
    d_xx, d_yy, d_xy = (cdist(a, b).mean() for a, b in ((x, x), (y, y), (x, y)))
    return max(0.0, float(2.0 * d_xy - d_xx - d_yy))


def c2st_auc(
    x: np.ndarray,
    y: np.ndarray,
    *,
    seed: int = 0,
    test_fraction: float = 0.5,
    max_samples: int = 4000,
) -> float:
    """Classifier two-sample test: held-out ROC AUC of a fresh classifier telling x from y.

    Lopez-Paz & Oquab 2017, "Revisiting Classifier Two-Sample Tests", ICLR. Rows of x are labelled
    0 and rows of y 1; both sides are subsampled to the same size (at most ``max_samples``) so the
    classes are balanced; a stratified split holds out ``test_fraction``; a fresh
    ``sklearn.ensemble.HistGradientBoostingClassifier(max_iter=100)`` is trained on the rest (no
    feature scaling needed, and its trees pick up differences in spread or shape that a linear
    classifier misses). Returns ``sklearn.metrics.roc_auc_score`` on the held-out rows: 0.5 =
    indistinguishable, 1 = separable. Values a little under 0.5 are sampling noise and are
    returned as they are.

    Rows present in both samples are dropped pairwise first (each common row, as many times as
    it occurs in both): a classifier that memorises a training copy would score its held-out twin
    as the wrong class and pull the AUC below 0.5 (the expert scored against its own rollout is
    the extreme case). If fewer than 10 rows are left on a side, the samples are the same but for
    a handful of rows and the result is 0.5.

    Args:
        x: (n, d) samples, n >= 10 (a 1-D array is one feature).
        y: (m, d) samples, m >= 10.
        seed: seeds the subsampling, the split and the classifier.
        test_fraction: share of rows held out for the AUC.
        max_samples: rows per side at most.

    Raises:
        ValueError: either side has fewer than 10 rows.
    """
    # sklearn takes about a second to import; only this metric needs it.
    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.metrics import roc_auc_score
    from sklearn.model_selection import train_test_split

    x, y = _samples(x, y)
    if min(len(x), len(y)) < 10:
        raise ValueError(f"c2st_auc needs >= 10 rows per side, got {len(x)} and {len(y)}")
    if not 0 < test_fraction < 1:
        raise ValueError(f"test_fraction must be in (0, 1), got {test_fraction}")
    x, y = _drop_shared_rows(x, y)
    if min(len(x), len(y)) < 10:
        return 0.5
    n = min(len(x), len(y), max_samples)
    rng = np.random.default_rng(seed)
    x = x[rng.choice(len(x), size=n, replace=False)]
    y = y[rng.choice(len(y), size=n, replace=False)]
    features = np.concatenate([x, y])
    labels = np.concatenate([np.zeros(n, dtype=int), np.ones(n, dtype=int)])
    f_train, f_test, l_train, l_test = train_test_split(
        features, labels, test_size=test_fraction, stratify=labels, random_state=seed
    )
    classifier = HistGradientBoostingClassifier(max_iter=100, random_state=seed)
    classifier.fit(f_train, l_train)
    return float(roc_auc_score(l_test, classifier.predict_proba(f_test)[:, 1]))


def _drop_shared_rows(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x and y without the rows they share, matched one for one (a multiset difference)."""
    left: dict[bytes, list[int]] = {}
    for i, row in enumerate(x):
        left.setdefault(row.tobytes(), []).append(i)
    drop_x, keep_y = set(), []
    for j, row in enumerate(y):
        twins = left.get(row.tobytes())
        if twins:
            drop_x.add(twins.pop())
        else:
            keep_y.append(j)
    return x[[i for i in range(len(x)) if i not in drop_x]], y[keep_y]


# --- compounding error ----------------------------------------------------------------------------


def horizon_rmse(
    learner: Sequence[np.ndarray], expert: Sequence[np.ndarray], steps: Sequence[int]
) -> np.ndarray:
    """Root-mean-square error between paired trajectories at given ages (RWSE).

    The root-weighted square error of PS-GAIL (Bhattacharyya, Phillips, Wulfe, Morton, Kuefler &
    Kochenderfer 2018, "Multi-Agent Imitation Learning for Driving Simulation", IROS), which makes
    the compounding error of Ross & Bagnell 2010 visible as growth with the horizon.

    Args:
        learner: per pair i, an array (T_i, d) or (T_i,) indexed by age (row 0 = first step) of
            the learner's rollout from the same initial state as ``expert[i]``.
        expert: the paired expert rollouts; lengths may differ from the learner's.
        steps: ages k to evaluate (e.g. horizons 1…H s converted to steps).

    Returns:
        For each k, ``sqrt(mean over pairs that have row k in both of ||learner[i][k] -
        expert[i][k]||²)``; ``nan`` where no pair reaches k.
    """
    if len(learner) != len(expert):
        raise ValueError(f"learner has {len(learner)} trajectories, expert has {len(expert)}")
    pairs = []
    for i, (a, b) in enumerate(zip(learner, expert)):
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        a, b = (v.reshape(-1, 1) if v.ndim == 1 else v for v in (a, b))
        if a.shape[1:] != b.shape[1:]:
            raise ValueError(f"pair {i}: learner rows {a.shape[1:]} != expert rows {b.shape[1:]}")
        n = min(len(a), len(b))
        pairs.append(np.sum((a[:n] - b[:n]) ** 2, axis=1))
    out = np.full(len(steps), np.nan)
    for j, k in enumerate(steps):
        if k < 0:
            raise ValueError(f"steps must be ages >= 0, got {k}")
        at_k = [sq[k] for sq in pairs if len(sq) > k]
        if at_k:
            out[j] = math.sqrt(float(np.mean(at_k)))
    return out


def mistakes_so_far(mistakes: Sequence[np.ndarray]) -> np.ndarray:
    """Expected mistakes (or cost) so far, J(t), from per-trajectory mistake indicators.

    The cost-so-far whose growth with the horizon T separates behavioural cloning, O(εT²), from
    DAgger, O(εT) (Ross & Bagnell 2010; Ross, Gordon & Bagnell 2011, "A Reduction of Imitation
    Learning and Structured Prediction to No-Regret Online Learning", AISTATS).

    Args:
        mistakes: per trajectory, a 1-D array over age of mistake indicators (bool) or costs.

    Returns:
        J indexed by age, length = the longest trajectory: ``J[t] = sum over ages u <= t of
        e(u)``, where e(u) is the mean over the trajectories still alive at age u. J[t] is the
        expected number of mistakes in the first t + 1 steps, so fit it against
        ``np.arange(1, len(J) + 1)`` (steps taken), not against the age.
    """
    arrays = [np.asarray(m, dtype=float).ravel() for m in mistakes]
    horizon = max((len(a) for a in arrays), default=0)
    total = np.zeros(horizon)
    alive = np.zeros(horizon)
    for a in arrays:
        total[: len(a)] += a
        alive[: len(a)] += 1
    return np.cumsum(total / np.maximum(alive, 1))


def fit_power_law(t: np.ndarray, j: np.ndarray, *, min_span: float = 1.0) -> tuple[float, float]:
    """Exponent α of J(t) ∝ t^α: least squares on ``log J = log c + α log t``.

    A constant per-step mistake rate ε gives J = εt, α ≈ 1 (DAgger's O(εT)); a per-step rate that
    grows linearly with age, because each mistake leads to more, gives J ∝ t², α ≈ 2 (behavioural
    cloning's O(εT²), Ross & Bagnell 2010). The fit weighs every point equally in log space.
    The same fit gives β of the position error's growth RMSE(t) ∝ t^β (``horizon_rmse`` at
    log-spaced horizons): a constant velocity offset grows as t (β = 1), a constant acceleration
    offset as t² (β = 2); drift that compounds bends it upwards, corrections downwards.

    Args:
        t: horizons (steps or seconds); only points with t > 0 and J > 0 (finite) are used.
        j: J(t), e.g. from ``mistakes_so_far``, or RMSE(t).
        min_span: the usable t must cover at least this ratio (largest / smallest): a J(t) that
            is 0 until late in the horizon (a policy with a handful of mistakes) leaves a short
            stretch whose slope says nothing about growth; 10 asks for a decade.

    Returns:
        ``(alpha, r2)``: the slope and the coefficient of determination of the log-log fit;
        ``(nan, nan)`` with fewer than 3 usable points, a single distinct t, or usable t that
        span less than ``min_span``.
    """
    t, j = np.asarray(t, dtype=float).ravel(), np.asarray(j, dtype=float).ravel()
    if t.shape != j.shape:
        raise ValueError(f"t and j have different lengths: {t.size} and {j.size}")
    usable = np.isfinite(t) & np.isfinite(j) & (t > 0) & (j > 0)
    log_t, log_j = np.log(t[usable]), np.log(j[usable])
    if log_t.size < 3 or np.ptp(log_t) == 0 or np.ptp(log_t) < math.log(min_span):
        return math.nan, math.nan
    alpha, intercept = np.polyfit(log_t, log_j, 1)
    residual = float(np.sum((log_j - (alpha * log_t + intercept)) ** 2))
    spread = float(np.sum((log_j - log_j.mean()) ** 2))
    r2 = 1.0 - residual / spread if spread > 0 else 1.0
    return float(alpha), r2

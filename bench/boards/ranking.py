"""Aggregate normalised scores and rank methods by interval estimates, as rliable does.

Agarwal et al. 2021, "Deep Reinforcement Learning at the Edge of the Statistical Precipice"
(NeurIPS; the ``rliable`` library): with a handful of seeds per scenario, report the
interquartile mean (IQM) of normalised scores with a stratified-bootstrap confidence interval,
and the average probability of improvement between two methods, rather than point estimates.
The definitions follow ``rliable.metrics`` (``aggregate_iqm``, ``probability_of_improvement``)
and ``rliable.library`` (``StratifiedBootstrap``, ``StratifiedIndependentBootstrap``,
percentile intervals). rliable itself is not imported: its ``arch`` dependency breaks on
current pandas.

Scores use rliable's layout. An ``ndarray`` has shape ``(n_runs, n_tasks)``: runs are seeds,
tasks are scenarios. A list (or tuple) holds one 1-D array of runs per task, for tasks with
different numbers of seeds. The type decides the layout, so a nested Python list is read per
task: write ``np.array(...)`` for the matrix layout.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np
import scipy.stats

Scores = np.ndarray | Sequence[np.ndarray]
Interval = tuple[float, float, float]
"""``(point, lower, upper)``: a point estimate and its confidence interval."""

_DEGENERATE_SPAN = 1e-12


def normalise(value: float, *, expert: float, reference: float) -> float:
    """``(value - reference) / (expert - reference)``: the expert scores 1, the reference 0.

    ``reference`` is the baseline policy (random actions). The sign comes from the two
    references, so lower-is-better metrics (collision rate, error) need no special case. Scores
    are not clipped: beating the expert gives more than 1, doing worse than random less than 0.
    Returns NaN when ``|expert - reference| < 1e-12``, since the metric cannot tell them apart.
    """
    span = float(expert) - float(reference)
    if abs(span) < _DEGENERATE_SPAN:
        return math.nan
    return (float(value) - float(reference)) / span


def _flatten(values: Scores) -> np.ndarray:
    if isinstance(values, np.ndarray):
        return values.astype(float).ravel()
    parts = [np.asarray(part, dtype=float).ravel() for part in values]
    return np.concatenate(parts) if parts else np.empty(0)


def iqm(values: Scores) -> float:
    """Interquartile mean of all scores pooled over runs and tasks (rliable's ``aggregate_iqm``).

    The 25% trimmed mean ``scipy.stats.trim_mean(values, 0.25, axis=None)``: it drops
    ``int(0.25 * n)`` scores from each end, so it is robust to outlier seeds yet uses more data
    than the median. NaNs are dropped first; with no score left the result is NaN.
    """
    flat = _flatten(values)
    flat = flat[~np.isnan(flat)]
    if flat.size == 0:
        return math.nan
    return float(scipy.stats.trim_mean(flat, proportiontocut=0.25, axis=None))


def _per_task(scores: Scores, name: str) -> list[np.ndarray]:
    """One float 1-D array of runs per task, whichever layout ``scores`` came in."""
    if isinstance(scores, np.ndarray):
        if scores.ndim != 2:
            raise ValueError(
                f"{name} must have shape (n_runs, n_tasks) or be a list of per-task 1-D arrays, "
                f"got an array of shape {scores.shape}"
            )
        tasks = list(scores.astype(float).T)
    else:
        tasks = [np.asarray(task, dtype=float) for task in scores]
        if any(task.ndim != 1 for task in tasks):
            raise ValueError(f"{name}: each per-task entry must be a 1-D array of runs")
    if not tasks:
        raise ValueError(f"{name} has no tasks")
    if any(task.size == 0 for task in tasks):
        raise ValueError(f"{name} has a task with no runs")
    return tasks


def _check_bootstrap(reps: int, confidence: float) -> None:
    if reps < 1:
        raise ValueError(f"reps must be at least 1, got {reps}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie strictly between 0 and 1, got {confidence}")


def _percentile_interval(replicates: np.ndarray, confidence: float) -> tuple[float, float]:
    """The percentile method: the (1-c)/2 and 1-(1-c)/2 quantiles of the replicates."""
    alpha = 1.0 - confidence
    lower, upper = np.percentile(replicates, [100 * alpha / 2, 100 * (1 - alpha / 2)])
    return float(lower), float(upper)


def stratified_bootstrap_ci(
    scores: Scores,
    statistic: Callable[[Scores], float] = iqm,
    *,
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> Interval:
    """``statistic(scores)`` and its stratified-bootstrap percentile confidence interval.

    Each replicate resamples runs with replacement within every task independently (rliable's
    ``StratifiedBootstrap`` over runs, no task bootstrap): the interval is the uncertainty of
    rerunning the same scenarios with other seeds, and every replicate keeps each task with its
    own number of runs.

    Args:
        scores: ``(n_runs, n_tasks)`` array, or a list of per-task 1-D arrays of runs.
        statistic: aggregate of one set of scores, given in the layout ``scores`` came in (an
            ``(n_runs, n_tasks)`` array, or a list of per-task arrays). Defaults to :func:`iqm`.
        reps: number of bootstrap replicates.
        confidence: coverage of the interval.
        seed: seed of ``np.random.default_rng`` drawing the resamples.

    Returns:
        ``(point, lower, upper)``.
    """
    tasks = _per_task(scores, "scores")
    _check_bootstrap(reps, confidence)
    matrix = isinstance(scores, np.ndarray)
    point = float(statistic(scores.astype(float) if matrix else tasks))
    rng = np.random.default_rng(seed)
    # Drawn task by task in both layouts, so a matrix and the list of its columns agree.
    resampled = [task[rng.integers(0, task.size, size=(reps, task.size))] for task in tasks]
    if statistic is iqm and not any(np.isnan(task).any() for task in tasks):
        # The default statistic over all replicates in one call; the IQM pools tasks anyway.
        replicates = scipy.stats.trim_mean(np.concatenate(resampled, axis=1), 0.25, axis=1)
    elif matrix:
        stacked = np.stack(resampled, axis=-1)
        replicates = np.array([statistic(sample) for sample in stacked], dtype=float)
    else:
        replicates = np.array(
            [statistic([block[r] for block in resampled]) for r in range(reps)], dtype=float
        )
    return (point, *_percentile_interval(replicates, confidence))


def _paired_tasks(x: Scores, y: Scores) -> list[tuple[np.ndarray, np.ndarray]]:
    x_tasks, y_tasks = _per_task(x, "x"), _per_task(y, "y")
    if len(x_tasks) != len(y_tasks):
        raise ValueError(
            f"x has {len(x_tasks)} tasks but y has {len(y_tasks)}: probability of improvement "
            "compares two methods on the same tasks"
        )
    if any(np.isnan(task).any() for task in (*x_tasks, *y_tasks)):
        raise ValueError("x and y must not contain NaN: a NaN run neither wins nor loses")
    return list(zip(x_tasks, y_tasks))


def _wins(x_task: np.ndarray, y_task: np.ndarray) -> np.ndarray:
    """``S(x_i, y_j)`` for every pair of runs: 1 if x is higher, 0.5 on a tie, 0 otherwise."""
    return (x_task[:, None] > y_task[None, :]) + 0.5 * (x_task[:, None] == y_task[None, :])


def probability_of_improvement(x: Scores, y: Scores) -> float:
    """Average probability that method X beats method Y on a task (rliable's definition).

    ``P(X > Y) = (1/M) sum_m P(X_m > Y_m)`` with ``P(X_m > Y_m) = (1/(N K)) sum_i sum_j
    S(x_mi, y_mj)``, ``S`` being 1 if ``x > y``, 0.5 on a tie and 0 otherwise: the
    Mann-Whitney U statistic of task ``m`` over ``N K``. Higher scores are better.

    Args:
        x, y: ``(n_runs, n_tasks)`` arrays or lists of per-task 1-D arrays; the run counts may
            differ, the task count must not.

    Raises:
        ValueError: if the task counts differ, or a score is NaN.
    """
    return float(np.mean([_wins(x_task, y_task).mean() for x_task, y_task in _paired_tasks(x, y)]))


def _run_counts(rng: np.random.Generator, n: int, reps: int) -> np.ndarray:
    """How often each of ``n`` runs is drawn in each of ``reps`` resamples with replacement."""
    return rng.multinomial(n, np.full(n, 1.0 / n), size=reps).astype(float)


def probability_of_improvement_ci(
    x: Scores, y: Scores, *, reps: int = 2000, confidence: float = 0.95, seed: int = 0
) -> Interval:
    """:func:`probability_of_improvement` with its stratified-bootstrap percentile interval.

    Each replicate resamples the runs of ``x`` and of ``y`` independently within each task
    (rliable's ``StratifiedIndependentBootstrap``). Returns ``(point, lower, upper)``.
    """
    pairs = _paired_tasks(x, y)
    _check_bootstrap(reps, confidence)
    rng = np.random.default_rng(seed)
    per_task = np.empty((len(pairs), reps))
    for m, (x_task, y_task) in enumerate(pairs):
        # A resample is fixed by how often it drew each run, so weighting the pairwise wins by
        # those counts gives its P(X_m > Y_m) without a reps x N x K array.
        x_counts = _run_counts(rng, x_task.size, reps)
        y_counts = _run_counts(rng, y_task.size, reps)
        weighted = ((x_counts @ _wins(x_task, y_task)) * y_counts).sum(axis=1)
        per_task[m] = weighted / (x_task.size * y_task.size)
    point = probability_of_improvement(x, y)
    return (point, *_percentile_interval(per_task.mean(axis=0), confidence))


def _placeable(intervals: Mapping[str, Interval]) -> list[str]:
    """Methods with a finite point and interval, after checking every interval is ordered."""
    for name, (_, lower, upper) in intervals.items():
        if lower > upper:
            raise ValueError(f"interval of {name!r} has lower bound {lower} > upper bound {upper}")
    return [name for name, bounds in intervals.items() if not np.isnan(bounds).any()]


def shared_ranks(intervals: Mapping[str, Interval]) -> dict[str, int]:
    """Rank methods (higher is better), letting methods whose intervals overlap share a rank.

    A method's rank is 1 plus the number of methods that are separated from it and better, i.e.
    whose interval lower bound is strictly above its upper bound. So A > B > C with A and C
    separated but B overlapping both ranks A 1, B 1, C 2; a method with a wide interval can
    share rank 1 even below others' point estimates. A method whose point or either bound is
    NaN cannot be placed and ranks last, at 1 + the number of placeable methods.

    Args:
        intervals: ``{method: (point, lower, upper)}``, e.g. from :func:`stratified_bootstrap_ci`.

    Returns:
        ``{method: rank}`` ordered by point estimate, best first (ties by name), NaN last.

    Raises:
        ValueError: if an interval has its lower bound above its upper bound.
    """
    placeable = _placeable(intervals)
    order = sorted(placeable, key=lambda name: (-intervals[name][0], name))
    ranks = {
        name: 1 + sum(intervals[other][1] > intervals[name][2] for other in placeable)
        for name in order
    }
    ranks.update({name: 1 + len(placeable) for name in sorted(set(intervals) - set(placeable))})
    return ranks


def separated_pairs(intervals: Mapping[str, Interval]) -> list[tuple[str, str]]:
    """Sorted ``(better, worse)`` pairs whose intervals do not overlap: better.lower > worse.upper.

    Methods with a NaN point or bound are in no pair.
    """
    placeable = _placeable(intervals)
    return sorted(
        (better, worse)
        for better in placeable
        for worse in placeable
        if intervals[better][1] > intervals[worse][2]
    )

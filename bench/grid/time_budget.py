"""The time budget of a grid run in parts (``roadmimic run --within MINUTES``): which run still
fits the time left. ``Estimates`` says how long a run is expected to take, from the finished
runs like it; ``feed`` hands the executor, whenever a worker is free, the first run expected to
end before the deadline, and leaves the rest for a later grid."""

from __future__ import annotations

import statistics
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from roadmimic.bench.runs import results
from roadmimic.core.userinput import InputError


def duration_keys(scenario: str, method: str, tier: str | None) -> tuple[tuple, ...]:
    """What a run's expected time is read from, in turn: runs of its scenario, method and tier;
    of its scenario and tier, any method (at one budget the simulator's steps dominate, and
    scenarios differ most); of its method and tier on any scenario."""
    return ("run", scenario, method, tier), ("scenario", scenario, tier), ("method", method, tier)


class Estimates:
    """How long a run is expected to take (training + evaluation), from the finished runs like
    it (``duration_keys``): the longest of them, for a margin. The runs on record were timed
    on whichever machine made them; this grid's own runs tell this machine's pace against them
    (the median over its runs of their time ÷ the median time on record of the same scenario,
    method and tier), which scales the record's times. The grid's own times count unscaled."""

    def __init__(self) -> None:
        self.on_record: dict[tuple, list[float]] = {}
        self.own: dict[tuple, list[float]] = {}
        self.paces: list[float] = []

    @staticmethod
    def _timed(result: dict[str, Any]) -> tuple[tuple[tuple, ...], float]:
        used, spec = result["resources"], result["spec"]
        return (duration_keys(spec["scenario"], spec["method"], spec.get("tier")),
                used.get("train_seconds", 0.0) + used.get("eval_seconds", 0.0))

    def record(self, result: dict[str, Any]) -> None:
        """A run finished before this grid (its time as its own machine measured it)."""
        keys, seconds = self._timed(result)
        for key in keys:
            self.on_record.setdefault(key, []).append(seconds)

    def finished(self, result: dict[str, Any]) -> None:
        """A run this grid made: its time, and this machine's pace against the record."""
        keys, seconds = self._timed(result)
        like = self.on_record.get(keys[0])
        if like and statistics.median(like) > 0:
            self.paces.append(seconds / statistics.median(like))
        for key in keys:
            self.own.setdefault(key, []).append(seconds)

    @property
    def pace(self) -> float:
        return statistics.median(self.paces) if self.paces else 1.0

    def seconds(self, task: dict) -> float:
        """The first of the task's keys that a finished run has (0 when none has: with nothing
        like it finished, a run is started); a run measured again from its kept policy, its
        earlier evaluation's time."""
        if "kept" in task:
            return task["kept"]["resources"].get("eval_seconds", 0.0) * self.pace
        spec = task["spec"]
        for key in duration_keys(spec["scenario"], spec["method"], spec.get("tier")):
            if key in self.own or key in self.on_record:
                return max(max(self.own.get(key, [0.0])),
                           max(self.on_record.get(key, [0.0])) * self.pace)
        return 0.0

    @classmethod
    def of(cls, runs: Path) -> Estimates:
        """From the finished runs in ``runs``."""
        estimates = cls()
        for path in sorted(runs.glob("*.json")):
            try:
                estimates.record(results.load_run(path))
            except InputError:
                continue  # not a run: nothing to learn from it (``finished`` makes it again)
        return estimates


def feed(tasks: list[dict], estimates: Estimates, deadline: float | None,
          left: list[dict]) -> Iterator[dict]:
    """``tasks`` in order, each chosen when a worker is free for it: before ``deadline``
    (``time.perf_counter``), the first expected to end by then (``Estimates``, which the
    grid's own runs add to), the others put in ``left`` once none fits."""
    pending = list(tasks)
    while pending:
        pick = pending[0]
        if deadline is not None:
            remaining = deadline - time.perf_counter()
            pick = next((t for t in pending if estimates.seconds(t) <= remaining), None)
            if pick is None:
                break
        pending.remove(pick)
        yield pick
    left.extend(pending)

"""``roadmimic leaderboard build``: RunResults → a board directory.

The numbers are ``bench.boards.scores``' (the definitions of every score), the pages
``bench.boards.pages``'. Here: reading the RunResults (each checked, bench/runs/results.py),
refusing runs that cannot share a board (two versions of a scenario, two evaluations, another
suite), and writing the board.

Output: ``README.md`` (ranked table), ``results.json`` (everything machine-readable), ``index.html``
and ``plots/``, ``runs/`` (the raw RunResults the board was built from) and ``submissions/`` (the
files of the submissions on it). The board directory is written under a temporary name and
swapped in whole (``core.outputs.replacing``), so it changes whole or not at all; ``update`` is the
one board update of ``roadmimic run`` and ``roadmimic submit``.
"""

from __future__ import annotations

import os
import shutil
import stat
from pathlib import Path
from typing import Any

from roadmimic.bench.boards.pages import render_html, render_plots, render_readme
from roadmimic.bench.boards.scores import (
    FAMILIES,
    LeaderboardError,
    by_tier,
    commits,
    cost,
    score_runs,
)
from roadmimic.bench.runs import results
from roadmimic.core import outputs
from roadmimic.core.userinput import InputError, Problem, read_yaml, to_json

BOARD_SCHEMA = 1
# the marker core.outputs knows a board by: a build replaces only a board
outputs.register_kind("board", "results.json", {"suite": None, "ranks": None, "methods": None})


def load_runs(directories: list[Path]) -> list[dict[str, Any]]:
    """Every RunResult in ``directories``, each checked; a later directory's run replaces an
    earlier one with the same run id."""
    runs: dict[str, dict[str, Any]] = {}
    for directory in directories:
        _not_linked(Path(directory), "runs")
        if not Path(directory).is_dir():
            raise LeaderboardError(Problem(f"{directory}: no such directory", "runs"))
        for path in sorted(Path(directory).glob("*.json")):
            _not_linked(path, "runs")
            data = results.load_run(path)
            data["_file"] = str(path)
            runs[data["run_id"]] = data
    if not runs:
        raise LeaderboardError(Problem(f"no RunResult files in "
                                       f"{', '.join(map(str, directories))}", "runs"))
    return list(runs.values())


def _not_linked(path: Path, field: str) -> None:
    """Refuse a symbolic link among a board's inputs: it would read, and copy into the board,
    whatever file or tree it points to."""
    if path.is_symlink():
        raise LeaderboardError(Problem(f"{path}: is a symbolic link; refusing to follow it "
                                       "(a board takes only the files themselves)", field))


def _submission_files(directory: Path) -> list[Path]:
    """The files of a board's ``submissions/``: regular files only, no link, no subdirectory
    (``LeaderboardError`` naming the first other entry)."""
    if not os.path.lexists(directory):
        return []
    _not_linked(directory, "submissions")
    if not directory.is_dir():
        raise LeaderboardError(Problem(f"{directory}: is not a directory", "submissions"))
    files = []
    for entry in sorted(directory.iterdir()):
        _not_linked(entry, "submissions")
        if not stat.S_ISREG(entry.lstat().st_mode):
            raise LeaderboardError(Problem(f"{entry}: is not a regular file; a board's "
                                           "submissions are files", "submissions"))
        files.append(entry)
    return files


# What a run's spec records of its suite's definition, and the runs that must agree on it: all of
# a board's, those of one scenario, of one budget tier, of one method.
_DEFINITION = (
    (("eval_episodes", "horizons", "demo_episodes", "demo_seed"), lambda s: ()),
    (("splits", "eval_seeds", "transfers"), lambda s: ("scenario", s["scenario"])),
    (("budget",), lambda s: ("tier", s.get("tier"))),
    (("settings",), lambda s: ("method", s["method"])),
)


def _one_definition(runs: list[dict[str, Any]], suite: str) -> None:
    """A board ranks the runs of one definition of its suite: runs whose specs record two
    (another split list, other evaluation seeds, episodes, horizons, budget or method settings:
    a suite file edited, or another file with the same name) are refused, naming the field."""
    first: dict[tuple[str, object], tuple[dict[str, Any], object]] = {}
    for r in sorted(runs, key=lambda r: r["_file"]):
        spec = r["spec"]
        for fields, group in _DEFINITION:
            for field in fields:
                value = spec.get(field)
                if field == "splits":
                    value = sorted(value)
                key = (field, group(spec))
                seen, recorded = first.setdefault(key, (r, value))
                if recorded != value:
                    raise LeaderboardError(Problem(
                        f"{r['_file']} and {seen['_file']} were made by two definitions of "
                        f"suite {suite} ({field}: {_short(value)} and {_short(recorded)}); a "
                        "board holds one: re-run the older runs, or give the other suite file "
                        "its own name", f"spec.{field}"))


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _one_version_per_scenario(runs: list[dict[str, Any]]) -> None:
    """A board compares methods on the same scenarios: runs of one scenario made from two
    versions of its file (two content hashes) are refused."""
    first: dict[str, dict[str, Any]] = {}
    for r in sorted(runs, key=lambda r: r["_file"]):
        seen = first.setdefault(r["scenario"]["name"], r)
        if seen["scenario"]["hash"] != r["scenario"]["hash"]:
            raise LeaderboardError(Problem(
                f"{r['_file']} ran {r['scenario']['name']} {r['scenario']['hash']}, "
                f"{seen['_file']} ran it {seen['scenario']['hash']}: the scenario changed "
                "between them; re-run the older runs", "scenario.hash"))


def _one_evaluation(runs: list[dict[str, Any]]) -> None:
    """A board's figures come from one evaluation: runs measured by two versions of it
    (``bench.scoring.evaluation.VERSION``; 1 when absent) are refused."""
    first: dict[str, Any] | None = None
    for r in sorted(runs, key=lambda r: r["_file"]):
        first = first or r
        if r.get("evaluation_version", 1) != first.get("evaluation_version", 1):
            raise LeaderboardError(Problem(
                f"{r['_file']} was measured by evaluation version "
                f"{r.get('evaluation_version', 1)}, {first['_file']} by "
                f"{first.get('evaluation_version', 1)}: their figures are computed otherwise; "
                "run the older ones again", "evaluation_version"))


def _submission_authors(directory: Path) -> dict[str, dict[str, Any]]:
    """Name -> {authors, agent} of the submission files on a board (read as data, by the strict
    reader; a file that does not read is left out: it was checked when it was submitted)."""
    out = {}
    for file in sorted(Path(directory).glob("*.yaml")):
        try:
            data, _ = read_yaml(file)
        except InputError:
            continue
        authors, agent = data.get("authors"), data.get("agent")
        if isinstance(authors, list) and isinstance(agent, dict):
            out[file.stem] = {"authors": [str(a) for a in authors][:20],
                              "agent": str(agent.get("method") or agent.get("entry_point"))}
    return out


def update(suite: str, board: Path, runs: Path, *,
           submission: tuple[str, Path] | None = None) -> dict[str, Any]:
    """The board after a grid: its own runs (submissions stay on it) and those in ``runs`` (a
    run with the same id replaces the board's), with ``submission`` (name, file) added."""
    dirs = [d for d in (Path(board) / "runs", Path(runs)) if d.is_dir()]
    return build(suite, dirs, board, submission=submission)


def build(suite: str, run_dirs: list[Path], out: Path, *, reps: int = 2000,
          submission: tuple[str, Path] | None = None,
          scenarios: list[str] | None = None) -> dict[str, Any]:
    """Write the board for ``suite`` from the RunResults in ``run_dirs`` into ``out`` (which may
    replace only a board), with ``submission`` (name, file) added to its submissions; only the
    runs on ``scenarios`` if given (a suite run in parts: the scenarios that are complete)."""
    out = Path(out)
    outputs.check_output(out, kind="board", force=True)
    runs = load_runs([Path(d) for d in run_dirs])
    left_out: list[str] = []
    if scenarios is not None:
        left_out = sorted({r["scenario"]["name"] for r in runs} - set(scenarios))
        runs = [r for r in runs if r["scenario"]["name"] in scenarios]
        if not runs:
            raise LeaderboardError(Problem(f"no runs on {', '.join(scenarios)} in "
                                           f"{', '.join(map(str, run_dirs))}", "runs"))
    other = sorted({r["suite"] for r in runs} - {suite})
    if other:
        raise LeaderboardError(Problem(f"results from another suite ({', '.join(other)}); "
                                       f"this board is {suite}", "runs"))
    _one_version_per_scenario(runs)
    _one_evaluation(runs)
    _one_definition(runs, suite)
    kept = _submission_files(out / "submissions")
    references = score_runs(runs)
    board, shown = by_tier(runs, reps)
    board["cost"] = cost(runs)
    board["left_out"] = left_out
    with outputs.replacing(out, directory=True) as tmp:
        (tmp / "runs").mkdir()
        for r in runs:  # never through a link (one swapped in since load_runs looked)
            outputs.copy_regular(Path(r["_file"]), tmp / "runs" / Path(r["_file"]).name)
        if kept:
            (tmp / "submissions").mkdir()
        for file in kept:
            outputs.copy_regular(file, tmp / "submissions" / file.name)
        if submission is not None:
            name, file = submission
            (tmp / "submissions").mkdir(exist_ok=True)
            shutil.copyfile(file, outputs.inside(tmp, "submissions", f"{name}.yaml"))
        plots = render_plots(board, shown, tmp / "plots")
        submitted = _submission_authors(tmp / "submissions")
        board_json = {"schema_version": BOARD_SCHEMA, "suite": suite, "commits": commits(runs),
                   "references": references, "families": FAMILIES, **board,
                   "runs": [{"run_id": r["run_id"], "scenario": r["scenario"],
                             "method": r["method"], "seed": r["seed"], "scores": r["scores"],
                             "file": f"runs/{Path(r['_file']).name}"} for r in runs]}
        (tmp / "results.json").write_text(to_json(board_json))
        (tmp / "README.md").write_text(render_readme(suite, board, shown, submitted))
        (tmp / "index.html").write_text(render_html(suite, board, shown, plots, submitted))
    return board_json

"""docs/metrics.md lists exactly the metrics ``roadmimic evaluate`` writes, each with a unit, a
direction and its family on the board, and the families it names are the board's."""

from __future__ import annotations

import re
from pathlib import Path

from roadmimic.agents.baselines import BASELINE_AGENTS
from roadmimic.bench.boards.scores import FAMILIES, family_metrics
from roadmimic.bench.scoring.evaluation import DEFAULT_HORIZONS, evaluate_policy
from roadmimic.bench.scoring.metrics import FEATURES
from roadmimic.envs import load_scenario

DOC = Path(__file__).resolve().parent.parent / "docs" / "metrics.md"


def _rows() -> dict[str, list[str]]:
    body = DOC.read_text().split("| metric | unit | better | family | what it is |", 1)[1]
    rows = {}
    for line in body.splitlines()[2:]:
        if not line.startswith("| `"):
            break
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", line.strip("|"))]
        rows[cells[0].strip("`")] = cells
    return rows


def _expand(key: str) -> list[str]:
    if "{h}" in key:
        return [key.replace("{h}", f"{h:g}") for h in DEFAULT_HORIZONS]
    if "{feature}" in key:
        return [key.replace("{feature}", f) for f in FEATURES]
    return [key]


def test_metrics_doc_lists_exactly_what_evaluate_writes(tmp_path):
    scenario = load_scenario("ring", timing={"horizon": 10})
    agent = BASELINE_AGENTS["random"](seed=0)
    written = set(evaluate_policy(agent, scenario, split="train", episodes=1, seed=3)["metrics"])
    rows = _rows()
    documented = {k for key in rows for k in _expand(key)}
    assert documented == written, (sorted(written - documented), sorted(documented - written))
    for key, cells in rows.items():
        assert len(cells) == 5 and all(cells[1:3]) and cells[4], key


def test_metrics_doc_families_are_the_boards():
    rows = _rows()
    families = {f: set(keys) for f, keys in family_metrics(
        {"position_rmse_8s": 1.0, "speed_rmse_8s": 1.0}).items()}
    assert set(families) == set(FAMILIES)
    for family, keys in families.items():
        for key in keys:
            doc_key = re.sub(r"_\d+s$", "_{h}s", key)
            assert rows[doc_key][3].startswith(family), (key, rows[doc_key][3])

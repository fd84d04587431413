"""A board's numbers: RunResults (already checked, ``bench.runs.results``) → normalised scores,
rankings and the validity checks; no files (``bench.boards.leaderboard`` reads and writes those,
``bench.boards.pages`` renders them).

Scores. Each metric of a run is normalised against fixed per-scenario references — the suite's
``expert`` runs score 1 and its ``random`` runs 0 on the same scenario and split (mean over their
seeds) — never against the range of whatever was submitted (``bench.boards.ranking.normalise``). A
family score is the mean of its normalised metrics, each floored at -1 (``SCORE_FLOOR``; those
the references cannot separate, e.g. off-road when neither leaves the road, are left out); the
**headline** is the mean of the five
family scores on the ``train`` split:

- ``covariate_shift``: expert disagreement on the learner's own states (``error_on_policy``: the
  share of steps whose action error is past the tolerances of ``metrics.action_mistakes``,
  |Δa| > 0.75 m/s², a lane mismatch or |Δδ| > 0.05 rad);
- ``compounding``: position and speed RMSE against the paired expert at the longest horizon the
  split reaches (finite for the run and both references);
- ``occupancy``: classifier two-sample AUC and MMD² of state features;
- ``realism``: the WOSAC-style realism meta-metric;
- ``safety``: collision, off-road and hard-brake rates, and progress relative to the expert.

``shift`` is the headline on the scenario's shift splits (mean over them); ``transfer`` the
headline on the suite's cross-simulator transfer splits (``bench.runs.suites``: trained on one
scenario, driven on another with the same spaces), kept apart from ``shift``. Aggregation follows
rliable: the interquartile mean over (scenario × seed) with stratified-bootstrap 95% CIs, and the
pairwise probability of improvement; methods whose headline CIs overlap share a rank.

Growth laws, raw (not normalised, they have no reference scale): per method and scenario the mean
over seeds, with a bootstrap 95% CI over seeds, of α (J(t) ∝ t^α, mistakes so far) and β
(RMSE(t) ∝ t^β, position error against the paired expert) on the ``train`` split.
"""

from __future__ import annotations

import math
from collections import defaultdict
from typing import Any

import numpy as np

from roadmimic.bench.boards import ranking
from roadmimic.bench.runs.suites import REFERENCE_METHODS, TRANSFER_PREFIX
from roadmimic.core.userinput import InputError, Problem

# A normalised metric is floored here: where the references nearly coincide (random on merge
# collides in 4% of vehicles, the expert never) one bad rate would otherwise score -14 and swamp
# the headline. -1 = "as far below random as random is below the expert".
SCORE_FLOOR = -1.0
FAMILIES = ("covariate_shift", "compounding", "occupancy", "realism", "safety")
# the train-split metrics the per-scenario table shows (mean over seeds)
PER_SCENARIO = ("error_on_policy", "error_expert_states", "shift_ratio", "accel_error_on_policy",
                "lane_error_on_policy", "steer_error_on_policy", "agreement_on_policy",
                "mistakes_alpha", "rmse_beta", "collision_rate", "off_road_rate", "progress",
                "c2st_auc", "realism_meta")


class LeaderboardError(InputError):
    """RunResults that cannot make a board; the message names the file."""


def family_metrics(metrics: dict[str, float], *references: dict[str, float]
                   ) -> dict[str, list[str]]:
    """Which metric keys make up each family. The compounding ones are at the longest horizon
    whose position RMSE is finite in ``metrics`` and in every one of ``references`` (a horizon
    longer than the split's episodes has no pairs)."""
    def reached(key: str) -> bool:
        return all(math.isfinite(m.get(key, math.nan)) for m in (metrics, *references))

    horizons = sorted(float(k.removeprefix("position_rmse_").removesuffix("s"))
                      for k in metrics if k.startswith("position_rmse_") and reached(k))
    longest = f"{horizons[-1]:g}s" if horizons else "none"
    return {
        "covariate_shift": ["error_on_policy"],
        "compounding": [f"position_rmse_{longest}", f"speed_rmse_{longest}"],
        "occupancy": ["c2st_auc", "mmd2"],
        "realism": ["realism_meta"],
        "safety": ["collision_rate", "off_road_rate", "hard_brake_rate", "progress"],
    }


def _references(runs: list[dict[str, Any]]) -> dict[tuple[str, str], dict[str, dict]]:
    """(scenario, split) → {"expert": mean metrics, "random": mean metrics}."""
    acc: dict[tuple[str, str, str], list[dict[str, float]]] = defaultdict(list)
    for r in runs:
        if r["method"] in REFERENCE_METHODS and not r.get("submission"):
            for split, s in r["splits"].items():
                acc[(r["scenario"]["name"], split, r["method"])].append(s["metrics"])
    refs: dict[tuple[str, str], dict[str, dict]] = defaultdict(dict)
    for (scenario, split, method), rows in acc.items():
        keys = sorted(set().union(*rows))  # sorted: the same file whatever the hash seed
        refs[(scenario, split)][method] = {
            k: finite_mean([row.get(k, math.nan) for row in rows]) for k in keys}
    return refs


def finite_mean(values: list[float]) -> float:
    finite = [v for v in values if isinstance(v, (int, float)) and math.isfinite(v)]
    return float(np.mean(finite)) if finite else math.nan


def _family_scores(metrics: dict[str, float], ref: dict[str, dict]) -> dict[str, Any]:
    """Normalised (and floored) metrics, their family means and the headline."""
    families = family_metrics(metrics, ref["expert"], ref["random"])
    per_metric = {}
    for k in dict.fromkeys(k for keys in families.values() for k in keys):
        if k in metrics and k in ref["expert"] and k in ref["random"]:
            v = ranking.normalise(metrics[k], expert=ref["expert"][k], reference=ref["random"][k])
            per_metric[k] = max(v, SCORE_FLOOR) if math.isfinite(v) else math.nan
    out: dict[str, Any] = {
        family: finite_mean([per_metric[k] for k in keys if k in per_metric])
        for family, keys in families.items()}
    out["headline"] = finite_mean(list(out.values()))
    out["metrics"] = per_metric
    return out


def score_runs(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Per run and split, the normalised family scores and headline."""
    refs = _references(runs)
    for r in runs:
        scenario = r["scenario"]["name"]
        r["scores"] = {}
        for split, s in r["splits"].items():
            ref = refs.get((scenario, split), {})
            if not all(m in ref for m in REFERENCE_METHODS):
                raise LeaderboardError(Problem(f"no expert and random runs for {scenario}/{split}"
                                               " to normalise against", where=r["_file"]))
            r["scores"][split] = _family_scores(s["metrics"], ref)
        own = [sp for sp in r["splits"] if sp != "train" and not sp.startswith(TRANSFER_PREFIX)]
        moved = [sp for sp in r["splits"] if sp.startswith(TRANSFER_PREFIX)]
        r["scores"]["shift"] = {"headline": finite_mean([r["scores"][sp]["headline"]
                                                          for sp in own])}
        r["scores"]["transfer"] = {"headline": finite_mean([r["scores"][sp]["headline"]
                                                             for sp in moved])}
    return {f"{k[0]}/{k[1]}": v for k, v in refs.items()}


def _per_task(runs: list[dict[str, Any]], scenarios: list[str], split: str, key: str,
              metric: bool = False) -> list[np.ndarray]:
    """Scores per scenario (the bootstrap's strata): a family/headline, or one ``metric``."""
    def score(r: dict[str, Any]) -> float:
        scores = r["scores"][split]
        return scores["metrics"].get(key, math.nan) if metric else scores[key]

    return [np.asarray([score(r) for r in runs if r["scenario"]["name"] == sc
                        and split in r["scores"]], dtype=float) for sc in scenarios]


def _splits(runs: list[dict[str, Any]], scenario: str) -> list[str]:
    names = {sp for r in runs if r["scenario"]["name"] == scenario for sp in r["splits"]}
    return sorted(names, key=lambda sp: (sp != "train", sp))


def _missing(runs: list[dict[str, Any]], scenarios: list[str]) -> list[str]:
    """What keeps a method off the ranking: a scenario without its runs, or seeds that one
    scenario has and another lacks (the IQM over scenario x seed would then weigh the scenarios
    unequally: a method short of seeds where every method scores high would rank lower)."""
    seeds = {sc: {r["seed"] for r in runs if r["scenario"]["name"] == sc} for sc in scenarios}
    everywhere = set().union(*seeds.values())
    return [sc if not have else f"{sc}: seed {', '.join(map(str, sorted(everywhere - have)))}"
            for sc, have in seeds.items() if have != everywhere]


def aggregate(runs: list[dict[str, Any]], *, reps: int = 2000, seed: int = 0) -> dict[str, Any]:
    """Per method: IQM + CI of headline, shift and each family; ranks; probability of
    improvement; resources; and the validity facts the board must show."""
    scenarios = sorted({r["scenario"]["name"] for r in runs})
    by_method: dict[str, list[dict]] = defaultdict(list)
    for r in runs:
        by_method[r["method"]].append(r)
    methods, incomplete = {}, {}
    for method, rs in sorted(by_method.items()):
        missing = _missing(rs, scenarios)
        if missing:
            incomplete[method] = missing
            continue
        entry: dict[str, Any] = {"runs": len(rs), "seeds": sorted({r["seed"] for r in rs})}
        for key in ("headline", *FAMILIES):
            entry[key] = ranking.stratified_bootstrap_ci(
                _per_task(rs, scenarios, "train", key), reps=reps, seed=seed)
        entry["metric_scores"] = {}
        for key in sorted({k for r in rs for k in r["scores"]["train"]["metrics"]}):
            tasks = [t[np.isfinite(t)] for t in _per_task(rs, scenarios, "train", key, True)]
            tasks = [t for t in tasks if len(t)]
            if tasks:
                entry["metric_scores"][key] = ranking.stratified_bootstrap_ci(
                    tasks, reps=reps, seed=seed)
        for key in ("shift", "transfer"):
            tasks = [t[np.isfinite(t)] for t in _per_task(rs, scenarios, key, "headline")]
            tasks = [t for t in tasks if len(t)]
            entry[key] = (ranking.stratified_bootstrap_ci(tasks, reps=reps, seed=seed)
                          if tasks else (math.nan,) * 3)
        res = [r["resources"] for r in rs]
        entry["resources"] = {k: float(np.mean([x.get(k, 0) or 0 for x in res]))
                              for k in ("demo_transitions", "env_steps", "expert_queries",
                                        "train_seconds", "eval_seconds")}
        entry["per_scenario"] = {
            sc: {k: finite_mean([r["splits"]["train"]["metrics"].get(k, math.nan) for r in rs
                                  if r["scenario"]["name"] == sc])
                 for k in PER_SCENARIO}
            for sc in scenarios}
        entry["seed_ci"] = _seed_cis(rs, scenarios, reps=reps, seed=seed)
        entry["growth"] = _growth(entry["seed_ci"])
        entry["per_split"] = {  # shift robustness: the headline on every split
            f"{sc}/{split}": finite_mean([r["scores"][split]["headline"] for r in rs
                                           if r["scenario"]["name"] == sc
                                           and split in r["scores"]])
            for sc in scenarios for split in _splits(rs, sc)}
        entry["submission"] = next((r.get("submission") for r in rs if r.get("submission")),
                                   None)
        methods[method] = entry
    ranks = ranking.shared_ranks({m: tuple(e["headline"]) for m, e in methods.items()})
    poi = {}
    for a in methods:
        for b in methods:
            if a != b:
                poi[f"{a}>{b}"] = ranking.probability_of_improvement(
                    _per_task(by_method[a], scenarios, "train", "headline"),
                    _per_task(by_method[b], scenarios, "train", "headline"))
    # shown by rank, then by point estimate within a shared rank
    order = sorted(ranks, key=lambda m: (ranks[m], -np.nan_to_num(methods[m]["headline"][0],
                                                                  nan=-np.inf)))
    return {"scenarios": scenarios, "methods": methods, "ranks": ranks,
            "order": order, "incomplete": incomplete,
            "separated_pairs": ranking.separated_pairs(
                {m: tuple(e["headline"]) for m, e in methods.items()}),
            "probability_of_improvement": poi, "validity": _validity(methods, ranks, scenarios)}


def tier_of(run: dict[str, Any]) -> str | None:
    return run["spec"].get("tier")


def by_tier(runs: list[dict[str, Any]], reps: int
             ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The board and the runs it shows. Without tiers, ``aggregate`` of every run. With tiers
    (``bench.runs.suites.Tier``), one ranking per tier — its runs and the untiered ones, which count
    in every tier — under ``tiers``; the largest tier's is the board's own, and
    ``sample_efficiency`` has each tiered method's headline per tier."""
    budgets: dict[str, dict[str, int]] = {}
    for r in runs:
        if tier_of(r) is not None:
            budgets.setdefault(tier_of(r), {k: r["spec"]["budget"][k] or 0
                                            for k in ("env_steps", "expert_queries")})
    if not budgets:
        return aggregate(runs, reps=reps), runs
    names = sorted(budgets, key=lambda t: (budgets[t]["env_steps"], t))
    boards = {t: aggregate([r for r in runs if tier_of(r) in (None, t)], reps=reps)
              for t in names}
    tiered = sorted({r["method"] for r in runs if tier_of(r) is not None})
    def most(m: str, t: str) -> float:  # the env steps of the method's largest run there
        return max(float(r["resources"].get("env_steps") or 0) for r in runs
                   if r["method"] == m and tier_of(r) == t)

    efficiency = {m: [{"tier": t, "env_steps": budgets[t]["env_steps"],
                       "env_steps_used": boards[t]["methods"][m]["resources"]["env_steps"],
                       "env_steps_most": most(m, t),
                       "headline": boards[t]["methods"][m]["headline"]}
                      for t in names if m in boards[t]["methods"]] for m in tiered}
    top = names[-1]
    board = {**boards[top], "tier": top, "sample_efficiency": efficiency,
             "tiers": {t: {**budgets[t], "board": boards[t]} for t in names}}
    return board, [r for r in runs if tier_of(r) in (None, top)]


VALIDITY_KEYS = ("error_on_policy", "collision_rate", "off_road_rate", "mistakes_alpha",
                 "rmse_beta")


def _seed_cis(runs: list[dict[str, Any]], scenarios: list[str], *, reps: int, seed: int
              ) -> dict[str, dict[str, tuple[float, float, float]]]:
    """Per scenario, the train-split figures the validity checks compare (``VALIDITY_KEYS``):
    the mean over seeds and its bootstrap 95% CI over seeds (NaN where no seed has a value,
    e.g. no α when J(t) = 0)."""
    def mean(tasks: list[np.ndarray]) -> float:
        return float(np.mean(tasks[0]))

    out = {}
    for sc in scenarios:
        out[sc] = {}
        for key in VALIDITY_KEYS:
            values = np.asarray([r["splits"]["train"]["metrics"].get(key, math.nan)
                                 for r in runs if r["scenario"]["name"] == sc], dtype=float)
            values = values[np.isfinite(values)]
            out[sc][key] = (ranking.stratified_bootstrap_ci([values], mean, reps=reps,
                                                            seed=seed)
                            if len(values) else (math.nan,) * 3)
    return out


def _growth(cis: dict[str, dict[str, tuple[float, float, float]]]
            ) -> dict[str, dict[str, tuple[float, float, float]]]:
    """Per scenario, α of J(t) and β of RMSE(t) with their CIs over seeds (``_seed_cis``)."""
    return {sc: {"alpha": c["mistakes_alpha"], "beta": c["rmse_beta"]} for sc, c in cis.items()}


def _validity(methods: dict[str, Any], ranks: dict[str, int], scenarios: list[str]
              ) -> dict[str, Any]:
    """What theory predicts the board should show, checked — reported, never tuned for
    (docs/architecture.md#validity-checks)."""
    out: dict[str, Any] = {}
    if "expert" in ranks and "random" in ranks:
        # first alone (no other method's CI reaches it); last = no method ranked below it
        out["expert_top"] = ranks["expert"] == 1 and list(ranks.values()).count(1) == 1
        out["random_bottom"] = ranks["random"] == max(ranks.values())
        out["ranked_below_random"] = [m for m in ranks if ranks[m] > ranks["random"]]
    if "bc" in methods and "dagger" in methods:
        out["bc_vs_dagger"] = {sc: {
            **_ordered(methods, sc, "error_on_policy", lower="dagger", than="bc",
                       name="dagger_error_below_bc"),
            **_ordered(methods, sc, "mistakes_alpha", lower="dagger", than="bc",
                       name="bc_alpha_above_dagger"),
            **_ordered(methods, sc, "rmse_beta", lower="dagger", than="bc",
                       name="bc_beta_above_dagger")} for sc in scenarios}
    if "bc" in methods and "gail" in methods:
        # Kuefler et al. 2017 and PS-GAIL (Bhattacharyya et al. 2018) on real highway traffic:
        # BC's cascading errors take it off the road and into other cars, GAIL's less often. A
        # vehicle that left the road collides no more, so one rate alone can flatter BC.
        out["gail_vs_bc"] = {sc: {
            **_ordered(methods, sc, "collision_rate", lower="gail", than="bc",
                       name="gail_collisions_below_bc"),
            **_ordered(methods, sc, "off_road_rate", lower="gail", than="bc",
                       name="gail_off_road_below_bc")} for sc in scenarios}
    return out


def _ordered(methods: dict[str, Any], sc: str, key: str, *, lower: str, than: str, name: str
             ) -> dict[str, Any]:
    """Whether ``lower``'s ``key`` is below ``than``'s on ``sc`` (the point estimates: the mean
    over seeds), and whether their CIs over seeds separate: ``{key: {method: value}, name:
    bool | None, name_separated: bool | None}``."""
    a, b = methods[lower]["seed_ci"][sc][key], methods[than]["seed_ci"][sc][key]
    separated = None
    if all(math.isfinite(v) for v in (*a, *b)):
        separated = a[2] < b[1] or b[2] < a[1]
    x, y = methods[lower]["per_scenario"][sc][key], methods[than]["per_scenario"][sc][key]
    return {key: {lower: x, than: y}, f"{key}_ci": {lower: list(a), than: list(b)},
            name: _less(x, y), f"{name}_separated": separated, f"{name}_equal": x == y}


def _less(a: float, b: float) -> bool | None:
    """``a < b``, or None when either is not a number (e.g. no α: no mistakes to grow)."""
    return a < b if math.isfinite(a) and math.isfinite(b) else None


def commits(runs: list[dict[str, Any]], short: bool = False) -> list[str]:
    """The commits the runs were made at; ``+changes`` marks a tree with uncommitted edits."""
    return sorted({r["provenance"].get("git_commit", "unknown")[:12 if short else None]
                   + ("+changes" if r["provenance"].get("git_dirty") else "") for r in runs})


def cost(runs: list[dict[str, Any]]) -> dict[str, float]:
    """What the board's runs cost: every run, every tier; a run's training and evaluation time,
    each on one core (the grid runs one run per core)."""
    seconds = sum((r["resources"].get("train_seconds") or 0.0)
                  + (r["resources"].get("eval_seconds") or 0.0) for r in runs)
    return {"runs": len(runs), "core_hours": seconds / 3600}

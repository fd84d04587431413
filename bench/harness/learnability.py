"""``roadmimic scenarios learnability``: how well can the expert be imitated from its observation?

For scenario authors. If the observation leaves out what the expert acts on (the leader in the
lane it is about to change into, how far the lane goes on, where it is heading), no learner can
copy it, however much data it gets, and every method on the board is capped by the scenario, not
by its own merit. This measures that cap: two learners of very different kinds are fitted on
growing amounts of expert demonstrations and scored on held-out expert states —

- ``bc``: a large behavioural-cloning network (``agents.bc.BC``, three hidden layers of 512,
  early stopping on held-out demonstration trajectories);
- ``knn``: k-nearest neighbours on standardised observations (``sklearn.neighbors``; a majority
  vote per discrete action component, the mean for continuous actions), which converges to the
  best any learner can do from the observation as the data grows (Cover & Hart 1967).

Each is scored per action component in physical units against the expert's unquantised command
(``envs.actions.command_errors``: |Δa| in m/s², lane mismatch, |Δδ| in rad), within the benchmark's
tolerances (``action_mistakes``) and in exact agreement of the quantised actions. The *ceiling* is
the better learner's share of held-out states within tolerance at the largest data size; where it
still grows with the data, more data helps, where it is flat, the observation is what limits it.
Where the expert can say (``Backend.expert_rules``: IDM, MOBIL and the defensive rules on
highway-env, SUMO's models, stops and lane-change rules), the remaining misses are attributed to
the rule that made the expert's command.

Everything is in memory and seeded: demonstrations from ``child_seed(seed, 0)``, held-out episodes
from ``child_seed(seed, 1)``, the learners from ``seed``.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from roadmimic import envs
from roadmimic.agents.api import Task
from roadmimic.agents.bc import BC
from roadmimic.agents.spaces import actions_agree
from roadmimic.core import seeding
from roadmimic.data.rollout import Rollouts, collect
from roadmimic.envs.actions import ACCEL_TOLERANCE, STEER_TOLERANCE, ActionCodec, action_mistakes

DEFAULT_EPISODES = (10, 40, 160)
LARGE_BC = {"hidden": (512, 512, 512), "epochs": 150, "patience": 10}
KNN_NEIGHBOURS = 5
TARGET = 0.95  # a ceiling below this share within tolerance calls for observation features


def _expert_rollouts(env: envs.RoadmimicEnv, episodes: int, seed: int,
                     rules: list[tuple[str, str]] | None = None) -> Rollouts:
    """The expert driving ``episodes`` episodes, labelling (and, with ``rules``, explaining)
    every state."""
    oracle = envs.expert_for(env)

    def drive(obs: dict[str, np.ndarray], labels: dict[str, np.ndarray]) -> dict[str, Any]:
        if rules is not None:
            why = oracle.rules(list(obs))
            rules.extend(why.get(a, ("unknown", "unknown")) for a in obs)
        return labels

    return collect(env, drive, episodes=episodes, seed=seed, oracle=oracle)


def _first_episodes(roll: Rollouts, n: int) -> np.ndarray:
    """Row indices of the first ``n`` episodes of a rollout."""
    episode = np.asarray([roll.keys[k][0] for k in roll.transitions.traj])
    return np.flatnonzero(episode < n)


def _knn_predict(x: np.ndarray, y: np.ndarray, query: np.ndarray, discrete: bool) -> np.ndarray:
    from sklearn.neighbors import KNeighborsClassifier, KNeighborsRegressor

    mean, std = x.mean(0), x.std(0)
    std[std < 1e-6] = 1.0
    xs, qs = (x - mean) / std, (query - mean) / std
    k = min(KNN_NEIGHBOURS, len(x))
    if not discrete:
        return KNeighborsRegressor(n_neighbors=k).fit(xs, y).predict(qs).astype(np.float32)
    columns = [KNeighborsClassifier(n_neighbors=k).fit(xs, y[:, c]).predict(qs)
               for c in range(y.shape[1])]
    return np.stack(columns, axis=1).astype(np.int64)


def _bc_predict(x: Any, space: Any, query: np.ndarray, seed: int) -> np.ndarray:
    task = Task(name="learnability", observation_space=space[0], action_space=space[1],
                seed=seed, demonstrations=x, needs=frozenset({"demonstrations"}))
    agent = BC(seed=seed, **LARGE_BC).train(task)
    obs = {str(i): o for i, o in enumerate(query)}
    actions = agent.act(obs)
    return np.stack([np.asarray(actions[str(i)]) for i in range(len(query))])


def score(predicted: np.ndarray, labels: np.ndarray, commands: np.ndarray | None,
          codec: ActionCodec, side_lanes: np.ndarray | None = None) -> dict[str, float]:
    """Per action component, in physical units and exact agreement (see module docstring);
    lane changes as the road allows them where ``side_lanes`` says (``envs.actions``)."""
    errors = codec.errors(predicted, labels, commands, side_lanes)
    wrong = action_mistakes(errors)
    out = {"within_tolerance": float(1.0 - wrong.mean()),
           "exact": float(actions_agree(predicted, labels, codec.space).mean()),
           "accel_error": float(errors["accel"].mean()),
           "accel_within": float((errors["accel"] <= ACCEL_TOLERANCE + 1e-9).mean())}
    if codec.mode == "accel_lane":
        bins = np.asarray(predicted)[:, 0].astype(int) - np.asarray(labels)[:, 0].astype(int)
        misses = bins != 0
        out.update(accel_exact=float(1.0 - misses.mean()),
                   one_bin_off=float((np.abs(bins[misses]) == 1).mean()) if misses.any()
                   else math.nan,
                   lane_exact=float(1.0 - errors["lane"].mean()))
    else:
        out.update(steer_error=float(errors["steer"].mean()),
                   steer_within=float((errors["steer"] <= STEER_TOLERANCE + 1e-9).mean()))
    return out


def attribute_misses(predicted: np.ndarray, labels: np.ndarray, commands: np.ndarray | None,
                     rules: Sequence[tuple[str, str]], codec: ActionCodec,
                     side_lanes: np.ndarray | None = None) -> dict[str, list[dict[str, Any]]]:
    """The misses past tolerance by the expert rule that made the command: acceleration misses
    by the acceleration rule, lane or steering misses by the lateral rule. Per rule: how many
    held-out states it decided, how many of those the learner missed, the miss rate and the
    rule's share of all misses of its kind, most misses first."""
    errors = codec.errors(predicted, labels, commands, side_lanes)
    accel_miss = errors["accel"] > ACCEL_TOLERANCE + 1e-9
    lateral_miss = (errors["lane"] > 0 if "lane" in errors
                    else errors["steer"] > STEER_TOLERANCE + 1e-9)
    out = {}
    for kind, miss, which in (("acceleration", accel_miss, 0), ("lateral", lateral_miss, 1)):
        decided = Counter(r[which] for r in rules)
        missed = Counter(r[which] for r, m in zip(rules, miss) if m)
        total = max(int(miss.sum()), 1)
        out[kind] = sorted(({"rule": rule, "states": n, "misses": missed[rule],
                             "miss_rate": missed[rule] / n, "share_of_misses": missed[rule] / total}
                            for rule, n in decided.items()),
                           key=lambda row: (-row["misses"], row["rule"]))
    return out


def learnability(name: str, *, episodes: Sequence[int] = DEFAULT_EPISODES, held_out: int = 20,
                 seed: int = 0, split: str = "train", options: Sequence[str] = (),
                 progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Ceilings of ``name``'s split on held-out expert states as the demonstrations grow (see the
    module docstring); a JSON-ready report. ``options`` switches opt-in observation blocks on
    (``observation.<option>: true``, ``envs.observation.OPTION_LAYOUT``) to measure what they add
    before writing them into the scenario."""
    say = progress or (lambda message: None)
    start = time.perf_counter()
    scenario = envs.load_scenario(name, **({"observation": {o: True for o in options}}
                                           if options else {}))
    sizes = sorted(set(int(n) for n in episodes))
    env = envs.make(scenario, split=split, seed=seed)
    try:
        codec = env.codec
        agent0 = env.possible_agents[0]
        spaces = (env.observation_space(agent0), env.action_space(agent0))
        say(f"{scenario.name}/{split}: {sizes[-1]} expert episodes of demonstrations")
        train = _expert_rollouts(env, sizes[-1], seeding.child_seed(seed, 0))
        say(f"{scenario.name}/{split}: {held_out} held-out expert episodes, with the expert's "
            "rules")
        rules: list[tuple[str, str]] = []
        held = _expert_rollouts(env, held_out, seeding.child_seed(seed, 1), rules)
    finally:
        env.close()
    query, labels, commands, sides = (held.transitions.obs, held.labels, held.commands,
                                      held.side_lanes)
    discrete = codec.mode == "accel_lane"
    rows, predictions = [], {}
    for n in sizes:
        index = _first_episodes(train, n)
        data = train.transitions.take(index)
        for learner in ("bc", "knn"):
            say(f"{scenario.name}/{split}: {learner} on {n} episodes ({len(index)} transitions)")
            if learner == "bc":
                predicted = _bc_predict(data, spaces, query, seed)
            else:
                predicted = _knn_predict(data.obs, np.asarray(data.actions), query, discrete)
            predictions[(learner, n)] = predicted
            rows.append({"learner": learner, "episodes": n, "transitions": int(len(index)),
                         **score(predicted, labels, commands, codec, sides)})
    largest = [r for r in rows if r["episodes"] == sizes[-1]]
    best = max(largest, key=lambda r: (r["within_tolerance"], r["learner"]))
    before = [r for r in rows if len(sizes) > 1 and r["episodes"] == sizes[-2]]
    previous = max((r["within_tolerance"] for r in before), default=math.nan)
    attribution = (attribute_misses(predictions[(best["learner"], sizes[-1])], labels, commands,
                                    rules, codec, sides) if rules and "unknown" not in rules[0]
                   else None)
    return {
        "scenario": scenario.name, "hash": scenario.hash, "split": split, "seed": seed,
        "observation_options": sorted(options),
        "backend": scenario.backend, "action_mode": codec.mode,
        "observation_size": int(spaces[0].shape[0]),
        "held_out": {"episodes": held_out, "states": int(len(query))},
        "tolerances": {"accel_m_s2": ACCEL_TOLERANCE, "steer_rad": STEER_TOLERANCE},
        "rows": rows,
        "ceiling": {"within_tolerance": best["within_tolerance"], "learner": best["learner"],
                    "episodes": sizes[-1], "exact": best["exact"],
                    "gain_from_last_quadrupling": best["within_tolerance"] - previous
                    if math.isfinite(previous) else math.nan,
                    "meets_target": best["within_tolerance"] >= TARGET, "target": TARGET},
        "misses_by_rule": attribution,
        "wall_seconds": time.perf_counter() - start,
    }


def render(report: dict[str, Any]) -> str:
    """The report as a short text table for a terminal."""
    discrete = report["action_mode"] == "accel_lane"
    lateral = ("lane exact", "lane_exact") if discrete else ("|Δδ| rad", "steer_error")
    options = ", ".join(report["observation_options"]) or "no options"
    head = (f"{report['scenario']}/{report['split']} ({report['backend']}, "
            f"{report['action_mode']}, observation {report['observation_size']} values, "
            f"{options}): "
            f"{report['held_out']['states']} held-out expert states from "
            f"{report['held_out']['episodes']} episodes; tolerance |Δa| <= "
            f"{report['tolerances']['accel_m_s2']:g} m/s²"
            + (", lane equal" if discrete else f", |Δδ| <= {report['tolerances']['steer_rad']:g}"
               " rad"))
    lines = [head, "", f"{'learner':8}{'episodes':>9}{'transitions':>12}{'within tol':>11}"
             f"{'exact':>8}{'|Δa| m/s²':>10}{'Δa within':>10}{lateral[0]:>12}"]
    for r in report["rows"]:
        lines.append(f"{r['learner']:8}{r['episodes']:>9}{r['transitions']:>12}"
                     f"{r['within_tolerance']:>11.3f}{r['exact']:>8.3f}{r['accel_error']:>10.3f}"
                     f"{r['accel_within']:>10.3f}{r[lateral[1]]:>12.3f}")
    c = report["ceiling"]
    lines += ["", f"ceiling: {c['within_tolerance']:.3f} within tolerance ({c['learner']}, "
              f"{c['episodes']} episodes; exact {c['exact']:.3f}); "
              f"{'meets' if c['meets_target'] else 'BELOW'} the {c['target']:.0%} target"
              + (f"; {c['gain_from_last_quadrupling']:+.3f} from the last step of data"
                 if math.isfinite(c["gain_from_last_quadrupling"]) else "")]
    if report["misses_by_rule"]:
        for kind, rules in report["misses_by_rule"].items():
            shown = [r for r in rules if r["misses"]][:6]
            if shown:
                lines.append(f"{kind} misses by expert rule: " + ", ".join(
                    f"{r['rule']} {r['share_of_misses']:.0%} (misses {r['miss_rate']:.1%} of "
                    f"its {r['states']} states)" for r in shown))
    return "\n".join(lines) + "\n"

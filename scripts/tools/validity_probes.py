"""The measurements behind the "why" of the standard board's validity checks
(leaderboards/README.md): each re-runs the train-split evaluation of board runs, with the run's
own episodes and seed. ``scripts/validity-probes`` runs it; see there for the probes."""

from __future__ import annotations

import argparse
import collections
import sys
from pathlib import Path
from typing import NoReturn

import numpy as np

from roadmimic import envs
from roadmimic.agents import load_agent
from roadmimic.bench.runs import results
from roadmimic.bench.scoring import metrics
from roadmimic.bench.scoring.evaluation import (
    ALPHA_MIN_SPAN,
    PairedRollouts,
    age_at,
    mistakes_by_trajectory,
    paired_rollouts,
    paired_tracks,
    split_metrics,
)
from roadmimic.core import seeding
from roadmimic.envs.actions import ACCEL_TOLERANCE

START_APART = 0.5  # [m] between a pair's first positions


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="scripts/validity-probes")
    parser.add_argument("probe", choices=["failures", "growth", "divergence"])
    parser.add_argument("runs", type=Path)
    parser.add_argument("run_ids", nargs="+")
    parser.add_argument("--edges", default="",
                        help="x [m] where the failures table splits the road")
    parser.add_argument("--at", default="1,16",
                        help="divergence: horizons [s] of the runs to show")
    parser.add_argument("--policies", type=Path, default=None,
                        help="the runs' policy directories (default: where the runs wrote them)")
    return parser


def refuse(message: str) -> NoReturn:
    """One line naming what is wrong, exit 2 (as the roadmimic commands do)."""
    print(f"scripts/validity-probes: {message}", file=sys.stderr)
    sys.exit(2)


def by_trajectory(traj: np.ndarray, values: np.ndarray) -> list[np.ndarray]:
    out: dict[int, list[float]] = {}
    for k, v in zip(traj, np.asarray(values, dtype=float)):
        out.setdefault(int(k), []).append(float(v))
    return [np.asarray(v) for v in out.values()]


def alpha(j: np.ndarray) -> float:
    return metrics.fit_power_law(np.arange(1, len(j) + 1), j, min_span=ALPHA_MIN_SPAN)[0]


class SlippingExpert:
    """The expert, except that at each agent-step, with probability ``rate`` and whatever the
    state, its acceleration slips up or down just past the tolerance: mistakes as frequent as a
    learner's, none of them more likely for the states that earlier ones led to."""

    def __init__(self, rate: float, seed: int):
        self.rate, self.rng = rate, np.random.default_rng(seed)

    def bind(self, env: envs.RoadmimicEnv) -> None:
        self.expert, self.codec = envs.expert_for(env), env.codec

    def reset(self) -> None:
        pass

    def slipped(self, accel: float) -> list[list[float]]:
        """The accelerations past the tolerance nearest ``accel``: [below, above], each [] if
        the range has none (accel_lane: its bins; accel_steer: 1 m/s2 away)."""
        if self.codec.mode == "accel_lane":
            v = self.codec.accel_values
            return [v[v < accel - ACCEL_TOLERANCE][-1:].tolist(),
                    v[v > accel + ACCEL_TOLERANCE][:1].tolist()]
        (lo, hi), d = self.codec.accel_range, ACCEL_TOLERANCE + 0.25
        return [[accel - d] if accel - d >= lo else [], [accel + d] if accel + d <= hi else []]

    def act(self, observations: dict) -> dict:
        actions = self.expert.label(list(observations))
        for agent in actions:
            if self.rng.random() < self.rate:
                accel, lateral = self.expert.last_commands[agent]
                below, above = self.slipped(accel)
                up = self.rng.random() < 0.5
                choice = (above or below) if up else (below or above)
                if choice:
                    actions[agent] = self.codec.encode((choice[0], lateral))
        return actions


def drive(scenario: envs.Scenario, agent, seed: int, episodes: int) -> PairedRollouts:
    """The run's train-split evaluation rollouts, ``agent`` driving (as ``roadmimic run``)."""
    env = envs.make(scenario, split="train", seed=seed)
    try:
        return paired_rollouts(env, agent, episodes=episodes, seed=seed)
    finally:
        env.close()


def main(argv: list[str] | None = None) -> None:
    """Run the probe the command line names (exit 2 with one line for a bad value)."""
    args = _parser().parse_args(argv)
    try:
        edges = sorted(float(x) for x in args.edges.split(",") if x.strip())
    except ValueError:
        refuse(f"--edges: not a list of numbers: {args.edges!r}")
    try:
        at = [float(h) for h in args.at.split(",")]
    except ValueError:
        refuse(f"--at: not a list of horizons [s]: {args.at!r}")

    groups: dict[tuple[str, str], list[dict[str, float]]] = {}  # (scenario, method[ tier]) -> runs
    for run_id in args.run_ids:
        try:
            run = results.load_run(args.runs / f"{run_id}.json")
            spec = run["spec"]
            seed, episodes = spec["eval_seeds"]["train"], spec["eval_episodes"]
            if args.probe == "divergence" and not set(at) <= set(spec["horizons"]):
                refuse(f"--at: {run_id} has the horizons "
                       + ", ".join(f"{h:g}" for h in spec["horizons"]))
            policy = Path(spec["policy_dir"])
            agent = load_agent(args.policies / policy.name if args.policies else policy)
        except (OSError, ValueError) as err:  # roadmimic's InputErrors are ValueErrors
            refuse(f"{run_id}: {err}")
        scenario = envs.load_scenario(spec["scenario"])
        pair = drive(scenario, agent, seed, episodes)
        learner, expert, codec = pair.learner, pair.expert, pair.codec
        if args.probe == "failures":
            last = {int(k): rec for k, rec in zip(learner.transitions.traj, learner.records)}
            ends, where = collections.Counter(learner.ends), collections.Counter()
            for k, end in enumerate(learner.ends):
                if end in ("collision", "off_road"):
                    where[(end, int(np.searchsorted(edges, last[k]["x"])))] += 1
            zones = [f"x < {edges[0]:g}"] if edges else ["anywhere"]
            zones += [f"{a:g}-{b:g}" for a, b in zip(edges, edges[1:])]
            zones += [f"x > {edges[-1]:g}"] if edges else []
            print(f"{run_id}: {len(learner.ends)} vehicles; "
                  + ", ".join(f"{e} {n}" for e, n in sorted(ends.items())))
            for (end, zone), n in sorted(where.items()):
                print(f"  {end} at {zones[zone]}: {n}")
            figures = {"vehicles": len(learner.ends),
                       **{e: ends[e] for e in ("collision", "off_road")},
                       **{f"{e} at {zones[z]}": n for (e, z), n in where.items()}}
        elif args.probe == "divergence":
            horizons = tuple(spec["horizons"])
            own, _ = split_metrics(pair, horizons=horizons, seed=seed)
            slipping = SlippingExpert(own["error_on_policy"], seeding.child_seed(seed, 0))
            control, _ = split_metrics(drive(scenario, slipping, seed, episodes), horizons=horizons,
                                       seed=seed)
            figures = {"beta": own["rmse_beta"], "beta control": control["rmse_beta"],
                       "error control": control["error_on_policy"]}
            tracks = paired_tracks(pair)
            # SUMO inserts a later car where the traffic lets it in (docs/metrics.md): pairs that
            # start apart diverge from their first record, not by the learner's compounding
            figures["started apart"] = sum(np.linalg.norm(a[0] - b[0]) > START_APART
                                           for a, _, b, _ in tracks)
            for h in at:
                age = age_at(h, pair.policy_step)
                d = np.sort([np.linalg.norm(a[age] - b[age]) for a, _, b, _ in tracks
                             if len(a) > age and len(b) > age])[::-1]
                half = int(np.searchsorted(np.cumsum(d ** 2), 0.5 * np.sum(d ** 2))) + 1
                figures.update({f"rmse {h:g}s": own[f"position_rmse_{h:g}s"],
                                f"median {h:g}s": float(np.median(d)), f"vehicles {h:g}s": len(d),
                                f"half of it {h:g}s": half})
            print(f"{run_id}: " + ", ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}"
                                            for k, v in figures.items()))
        else:
            own = mistakes_by_trajectory(learner, codec)  # failures absorbing, as on the board
            wrong = codec.mistakes(learner.transitions.actions, learner.labels, learner.commands,
                                   learner.side_lanes)
            raw = by_trajectory(learner.transitions.traj, wrong)
            off = codec.mistakes(pair.predicted, expert.transitions.actions, expert.commands,
                                 expert.side_lanes)
            control = by_trajectory(expert.transitions.traj, off)
            figures = {"alpha own": alpha(metrics.mistakes_so_far(own)),
                       "alpha own, failures not absorbing": alpha(metrics.mistakes_so_far(raw)),
                       "alpha expert's states": alpha(metrics.mistakes_so_far(control)),
                       "error own": float(np.mean(wrong)), "error expert's": float(np.mean(off))}
            print(f"{run_id}: " + ", ".join(f"{k} {v:.3f}" for k, v in figures.items()))
        tier = f" {spec['tier']}" if spec.get("tier") else ""
        groups.setdefault((spec["scenario"], f"{run['method']}{tier}"), []).append(figures)

    if len(args.run_ids) > 1:  # the figures over the runs given: sums of counts, means of the rest
        keys = list(dict.fromkeys(k for runs in groups.values() for f in runs for k in f))
        counts = args.probe == "failures"
        print(f"\n| scenario | method | runs | {' | '.join(keys)} |")
        print("|---|---|---|" + "---|" * len(keys))
        for (scenario, method), runs in groups.items():
            cells = [np.nansum([f.get(k, 0) for f in runs]) if counts
                     else np.nanmean([f.get(k, np.nan) for f in runs]) for k in keys]
            print(f"| {scenario} | {method} | {len(runs)} | "
                  + " | ".join(f"{c:.0f}" if counts else f"{c:.3f}" for c in cells) + " |")


if __name__ == "__main__":
    main()

"""``roadmimic demos generate|export|import|check``: expert demonstration datasets."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from roadmimic import envs
from roadmimic.bench.cli.common import (
    MAX_WORKERS,
    Output,
    command,
    emit,
    engine,
    episodes_option,
    force_option,
    group,
    json_option,
    out_option,
    scenario_option,
    seed_option,
    split_of,
    whole,
)
from roadmimic.core.userinput import Problem
from roadmimic.data import datasets
from roadmimic.data.drivers import DRIVERS


def add_parsers(top: Any) -> None:
    sub = group(top, "demos", help="expert demonstration datasets")
    for add in (add_generate, add_export, add_import, add_check):
        add(sub)


def add_generate(sub: Any) -> None:
    p = command(sub, "generate", cmd_generate,
                help="roll out the expert and write a dataset directory")
    scenario_option(p)
    episodes_option(p, required=True)
    seed_option(p, required=True)
    out_option(p, metavar="DIR")
    p.add_argument("--policy", default="expert", choices=sorted(DRIVERS),
                   help="who drives the controlled vehicles (default: the expert)")
    force_option(p, "dataset")
    p.add_argument("--workers", type=whole("--workers", 1, MAX_WORKERS), default=1,
                   help="sample episodes in this many processes (same dataset, byte for byte)")
    p.add_argument("--engine", choices=("fast", "stock"), default=None,
                   help="highway-env engine (default: the scenario's, fast)")
    json_option(p)


def cmd_generate(args: argparse.Namespace) -> Output:
    from tqdm import tqdm

    scenario = envs.load_scenario(args.name)
    split = split_of(scenario, args.split)

    def progress(it):
        return tqdm(it, desc=f"{scenario.name}/{split}", unit="episode", file=sys.stderr,
                    disable=None, total=args.episodes)

    result = datasets.generate(args.name, split=split, episodes=args.episodes, seed=args.seed,
                               out=Path(args.out), policy=args.policy, force=args.force,
                               progress=progress, workers=args.workers,
                               max_failure=datasets.EXPERT_FAILURE_LIMIT,
                               **engine(scenario, args.engine))
    return Output({"path": str(result.path), **result.metadata},
                  [_summary_line(result.path, result.metadata)])


def _summary_line(path: Path, meta: dict[str, Any]) -> str:
    c, s = meta["counts"], meta.get("summary", {})
    return (f"{path}: {meta['scenario']['name']}/{meta['split']} {meta['policy']}: "
            f"{c['episodes']} episodes, {c['transitions']} transitions, {c['agents']} agents, "
            f"collision rate {s.get('collision_rate', float('nan')):.3f}, "
            f"off-road rate {s.get('off_road_rate', float('nan')):.3f}, "
            f"mean speed {s.get('mean_speed', float('nan')):.2f} m/s")


def add_export(sub: Any) -> None:
    p = command(sub, "export", cmd_export, help="write a dataset in another library's format "
                "(Minari, imitation, highD tracks)")
    p.add_argument("dir", metavar="DIR")
    p.add_argument("--format", choices=("minari", "imitation", "highd"), default="minari",
                   help="minari: a Minari dataset; imitation: imitation's trajectory format "
                        "(imitation.data.serialize.load reads it); highd: every vehicle's "
                        "track as highD recordings (demos import reads them)")
    out_option(p, metavar="OUT_DIR")
    force_option(p, "export")
    json_option(p)


def cmd_export(args: argparse.Namespace) -> Output:
    from roadmimic.data import export

    done = export.export(Path(args.dir), Path(args.out), format=args.format, force=args.force)
    if args.format == "highd":
        return Output({"out": args.out, **done},
                      [f"{args.out}: {done['recordings']} highD recordings (NN_tracks.csv, "
                       f"NN_recordingMeta.csv), {done['vehicles']} vehicles; `roadmimic demos "
                       "import` reads them"])
    read = (f"MINARI_DATASETS_PATH={args.out} and minari.load_dataset({done['dataset_id']!r})"
            if args.format == "minari" else
            f"imitation.data.serialize.load_with_rewards({args.out!r})")
    return Output({"out": args.out, **done},
                  [f"{args.out}: {done['dataset_id']} as {args.format}, {done['episodes']} "
                   f"trajectories (one per agent trajectory), {done['steps']} steps; read it with "
                   f"{read}"])


def add_import(sub: Any) -> None:
    p = command(sub, "import", cmd_import, help="a dataset from highD-layout vehicle tracks, "
                "actions inferred from the kinematics")
    p.add_argument("tracks", nargs="+", metavar="NN_tracks.csv",
                   help="recordings, each with its NN_recordingMeta.csv beside it")
    p.add_argument("--scenario", required=True, metavar="NAME",
                   help="a straight highway-env scenario whose observations to build")
    p.add_argument("--split", default="train")
    out_option(p, metavar="OUT_DIR")
    force_option(p, "dataset")
    json_option(p)


def cmd_import(args: argparse.Namespace) -> Output:
    from roadmimic.data import tracks

    done = tracks.read([Path(f) for f in args.tracks], args.scenario, split=args.split,
                       out=Path(args.out), force=args.force)
    return Output({"out": args.out, **done},
                  [f"{args.out}: {args.scenario}/{args.split} from {done['episodes']} recordings, "
                   f"{done['transitions']} transitions of {done['agents']} vehicles (actions "
                   "inferred from the kinematics); "
                   f"{done['upper_carriageway_left_out']} vehicles driving in -x left out"])


def add_check(sub: Any) -> None:
    p = command(sub, "check", cmd_check,
                help="verify datasets (checksums, schema, counts, values)")
    p.add_argument("dirs", nargs="+", metavar="DIR")
    episodes_option(p, name="--relabel")
    json_option(p)


def cmd_check(args: argparse.Namespace) -> Output:
    problems: list[Problem] = []
    results, text = [], []
    for directory in args.dirs:
        try:
            meta = datasets.check(Path(directory))
            entry = {"path": directory, "ok": True, "counts": meta["counts"],
                     "summary": meta.get("summary", {})}
            if args.relabel:
                entry["relabel"] = datasets.relabel(Path(directory), episodes=args.relabel)
        except datasets.DatasetError as exc:
            problems.extend(exc.entries)
            continue
        results.append(entry)
        text.append(_summary_line(Path(directory), meta))
        if args.relabel:
            r = entry["relabel"]
            text.append(f"  relabel: {r['exact']:.4f} exact over {r['states']} states, "
                        f"max |diff| {r['max_abs_diff']:.2e}")
    if problems:
        emit(Output(results, text), args.json)  # the good ones, then one line per problem
        raise datasets.DatasetError(problems)
    return Output(results, text)

"""A board's pages, rendered from its numbers (``bench.boards.scores``): ``README.md`` and
``index.html`` (the same tables, ``_Table``, in Markdown and HTML) and ``plots/`` (matplotlib,
Agg): compounding-error curves, mistakes so far, per-family CIs, realism histograms,
probability of improvement and sample efficiency. Every number in the tables comes from
``bench.boards.scores``; only the plotted curves are averaged over seeds here.
"""

from __future__ import annotations

import dataclasses
import html
import math
import re
import textwrap
from pathlib import Path
from typing import Any

import numpy as np

from roadmimic.bench.boards.scores import FAMILIES, commits, finite_mean
from roadmimic.bench.runs.suites import TRANSFER_PREFIX

PANELS_PER_ROW = 6  # interval plots: panels per row, so that each stays readable


def _holds(value: bool | None, word: str) -> str:
    return "n/a" if value is None else (word if value else f"NOT {word}")


def _verdict(row: dict[str, Any], name: str, word: str) -> str:
    """``_holds``, and whether the seeds' CIs separate the two: an ordering inside the noise is
    not one the board can claim."""
    if row.get(f"{name}_equal"):
        return "equal"
    held = _holds(row[name], word)
    separated = row.get(f"{name}_separated")
    if row[name] is None or separated is None:
        return held
    return f"{held}, {'CIs separate' if separated else 'within the CIs'}"


def _fmt(ci: tuple[float, float, float] | list[float]) -> str:
    p, lo, hi = ci
    return "n/a" if not math.isfinite(p) else f"{p:.2f} [{lo:.2f}, {hi:.2f}]"


@dataclasses.dataclass
class _Table:
    """One table of the board, rendered the same into README.md and index.html."""

    title: str  # its section heading ("" for the ranked table, under the page title)
    intro: str  # the paragraph above it (plain text with `code`)
    header: list[str]
    rows: list[list[str]]


SHIFT_DEFINITION = (
    "**shift** is the headline on the scenario's shift splits: the policy trained on `train` "
    "driven, unchanged, in denser traffic, among other background drivers or for a longer "
    "horizon (the splits of each scenario file), scored against the expert and random on that "
    "split. A method that copies the expert only where it was shown scores lower on shift than "
    "on the headline.")
DEFINITIONS = (
    "Scores are normalised per scenario and split (expert = 1, random = 0; higher is better). "
    "**headline** is the mean of the five family scores on the `train` split: "
    "`covariate_shift` (expert disagreement on the learner's own states), `compounding` "
    "(position and speed error against the expert rolled out from the same state), "
    "`occupancy` (how distinguishable the learner's states are from the expert's), `realism` "
    "(likelihood of the expert's feature histograms under the learner's) and `safety` "
    "(collisions, off-road, hard braking, progress). " + SHIFT_DEFINITION + " Each cell is the "
    "interquartile mean over scenario × seed with a stratified-bootstrap 95% CI in brackets; "
    "methods whose headline CIs overlap share a rank. Resources are means per run.")


def _ranked(board: dict[str, Any], title: str, intro: str) -> _Table:
    """The ranked table of a board (or of one of its budget tiers)."""
    table = _Table(title, intro, ["rank", "method", "headline", "shift", *FAMILIES, "env steps",
                                  "expert queries", "demo transitions", "train s"], [])
    for m in board["order"]:
        e, r = board["methods"][m], board["methods"][m]["resources"]
        table.rows.append([str(board["ranks"][m]), m, _fmt(e["headline"]), _fmt(e["shift"]),
                           *(_fmt(e[f]) for f in FAMILIES), f"{r['env_steps']:,.0f}",
                           f"{r['expert_queries']:,.0f}", f"{r['demo_transitions']:,.0f}",
                           f"{r['train_seconds']:.0f}"])
    return table


def _tables(board: dict[str, Any], submissions: dict[str, dict[str, Any]]) -> list[_Table]:
    """The board's tables: ranked, per scenario, shift robustness, submissions."""
    intro = DEFINITIONS + (" " + _tier_sentence(board) if board.get("tiers") else "")
    ranked = _ranked(board, "", intro)
    per = _Table(
        "Per scenario (train split, mean over seeds)",
        "Raw figures, not normalised. Errors are mistake rates past tolerance (|Δa| > 0.75 "
        "m/s², a lane mismatch, |Δδ| > 0.05 rad; lower is better); |Δa| and |Δδ| are mean "
        "errors on the learner's own states, exact = exact agreement of the quantised actions "
        "there. shift ratio = error on own states ÷ error on expert states (1 = no covariate "
        "shift). α: J(t) ∝ t^α, β: position RMSE(t) ∝ t^β (1 = errors add up linearly, more = "
        "they compound), both with a 95% bootstrap CI over seeds. C2ST AUC: 0.5 = the learner's "
        "states cannot be told from the expert's; realism: 1 = the expert's own.",
        ["scenario", "method", "error on own states", "error on expert states", "shift ratio",
         "|Δa| own [m/s²]", "lane/|Δδ| own", "exact own", "α of J(t)", "β of RMSE(t)",
         "collisions", "off road", "progress", "C2ST AUC", "realism"], [])
    for sc in board["scenarios"]:
        for m in board["order"]:
            p = board["methods"][m]["per_scenario"][sc]
            g = board["methods"][m]["growth"][sc]
            lateral = (p["lane_error_on_policy"] if math.isfinite(p["lane_error_on_policy"])
                       else p["steer_error_on_policy"])
            per.rows.append([sc, m, f"{p['error_on_policy']:.3f}",
                             f"{p['error_expert_states']:.3f}", f"{p['shift_ratio']:.2f}",
                             f"{p['accel_error_on_policy']:.2f}", f"{lateral:.3f}",
                             f"{p['agreement_on_policy']:.3f}", _fmt(g["alpha"]),
                             _fmt(g["beta"]), f"{p['collision_rate']:.3f}",
                             f"{p['off_road_rate']:.3f}", f"{p['progress']:.2f}",
                             f"{p['c2st_auc']:.2f}", f"{p['realism_meta']:.3f}"])
    columns = list(next(iter(board["methods"].values()))["per_split"]) if board["methods"] else []
    shift = _Table(
        "Shift robustness (headline per split, mean over seeds)",
        SHIFT_DEFINITION + " Each column is one split, `scenario/split`; a column `a → b` is a "
        "transfer: the policy trained on scenario a driving scenario b on the other simulator "
        "(same observation and action spaces), scored against b's expert and random.",
        ["method", *(_split_title(c) for c in columns)],
        [[m, *(f"{board['methods'][m]['per_split'].get(c, math.nan):.2f}" for c in columns)]
         for m in board["order"]])
    tables = [ranked, per, shift]
    if submissions:
        tables.append(_Table(
            "Submissions", "Methods submitted with `roadmimic submit` (their files are in "
            "`submissions/`).", ["method", "authors", "agent", "rank"],
            [[name, ", ".join(info["authors"]), info["agent"],
              str(board["ranks"].get(name, "not ranked"))]
             for name, info in sorted(submissions.items())]))
    return tables


def _validity_lines(board: dict[str, Any]) -> list[str]:
    """The validity checks, one sentence each (markdown: **bold** marks the verdicts)."""
    v, lines = board["validity"], []
    if "expert_top" in v:
        below = v["ranked_below_random"]
        lines.append(f"expert ranks first, alone: **{'yes' if v['expert_top'] else 'no'}**; "
                     f"random ranks last: **{'yes' if v['random_bottom'] else 'no'}**"
                     + (f" (ranked below it: {', '.join(below)})" if below else ""))
    for sc, row in v.get("bc_vs_dagger", {}).items():
        e, a, b = row["error_on_policy"], row["mistakes_alpha"], row["rmse_beta"]
        lines.append(f"{sc}: DAgger's on-policy error {e['dagger']:.3f} vs BC's {e['bc']:.3f} "
                     f"({_verdict(row, 'dagger_error_below_bc', 'lower')}); BC's α "
                     f"{a['bc']:.2f} vs DAgger's {a['dagger']:.2f} "
                     f"({_verdict(row, 'bc_alpha_above_dagger', 'higher')}); BC's β "
                     f"{b['bc']:.2f} vs DAgger's {b['dagger']:.2f} "
                     f"({_verdict(row, 'bc_beta_above_dagger', 'higher')})")
    for sc, row in v.get("gail_vs_bc", {}).items():
        c, o = row["collision_rate"], row["off_road_rate"]
        lines.append(f"{sc}: GAIL's collision rate {c['gail']:.3f} vs BC's {c['bc']:.3f} "
                     f"({_verdict(row, 'gail_collisions_below_bc', 'lower')}); its off-road "
                     f"rate {o['gail']:.3f} vs BC's {o['bc']:.3f} "
                     f"({_verdict(row, 'gail_off_road_below_bc', 'lower')})")
    return lines


VALIDITY_INTRO = ("What theory predicts the board should show, checked and reported as measured "
                  "(never tuned for): the references at the ends, DAgger against BC on "
                  "on-policy error and on the growth of its mistakes (Ross et al. 2011), and "
                  "GAIL's collisions and departures from the road against BC's (on real "
                  "highway traffic, Kuefler et al. 2017 and PS-GAIL, Bhattacharyya et al. "
                  "2018, found GAIL doing both less often than BC, whose small errors "
                  "cascade). A vehicle that has left the road collides no more, so the two "
                  "rates are read together.")


def _md_table(table: _Table) -> list[str]:
    """A GitHub-flavoured Markdown table: as many separator cells as header cells, a pipe
    inside a cell escaped."""
    def row(cells: list[str]) -> str:
        assert len(cells) == len(table.header), (table.title, cells)
        return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"

    return [row(table.header), "|" + "---|" * len(table.header), *map(row, table.rows)]


def _coverage_notes(board: dict[str, Any]) -> list[str]:
    """What the ranking leaves out: scenarios left off the build, methods not ranked."""
    notes = []
    if board.get("left_out"):
        notes.append("Left out of this board (`leaderboard build --scenarios`), though runs "
                     "exist: " + ", ".join(board["left_out"]) + ".")
    if board["incomplete"]:
        notes.append("Not ranked (runs missing: a scenario, or a seed its other scenarios "
                     "have): " + ", ".join(f"{m} ({', '.join(s)})"
                                           for m, s in board["incomplete"].items()))
    return notes


def render_readme(suite: str, board: dict[str, Any], runs: list[dict[str, Any]],
                  submissions: dict[str, dict[str, Any]] | None = None) -> str:
    tables = _tables(board, submissions or {})
    lines = [f"# Leaderboard: `{suite}` suite", "",
             f"Built from {len(runs)} runs on {', '.join(board['scenarios'])} by commit(s) "
             f"{', '.join(commits(runs, short=True))}. {_cost_line(board)} The page with plots: "
             "[index.html](index.html); definitions: `bench/boards/scores.py`.", "",
             tables[0].intro, "", *_md_table(tables[0])]
    for note in _coverage_notes(board):
        lines += ["", note]
    pairs = board["separated_pairs"]
    lines += ["", "**Separated by the CIs** (better > worse): "
              + (", ".join(f"{a} > {b}" for a, b in pairs) if pairs else "none"), ""]
    for table in tables[1:]:
        lines += [f"## {table.title}", "", table.intro, "", *_md_table(table), ""]
    lines += ["## Validity checks (reported as measured)", "", VALIDITY_INTRO, "",
              *(f"- {line}" for line in _validity_lines(board))]
    lines += ["", "![headline and families](plots/families.png)", ""]
    for table in _tier_tables(board):
        lines += [f"## {table.title}", "", table.intro, "", *_md_table(table), ""]
    if board.get("sample_efficiency"):
        lines += ["![sample efficiency](plots/sample_efficiency.png)", ""]
    return "\n".join(lines) + "\n"


def _tier_sentence(board: dict[str, Any]) -> str:
    t = board["tiers"][board["tier"]]
    return (f"Ranked at budget tier **{board['tier']}**: methods that use the env (DAgger, the "
            f"RL-based methods) trained with at most {t['env_steps']:,} env agent-steps and "
            f"{t['expert_queries']:,} expert queries; the others do not depend on the tier and "
            "are the same runs in every tier. Methods are ranked within a tier, never across; "
            "the other tiers and the sample-efficiency curves follow the validity checks.")


def _tier_tables(board: dict[str, Any]) -> list[_Table]:
    """Every other tier's ranked table and the sample-efficiency table."""
    tables = [_ranked(t["board"], f"Tier {name} ({t['env_steps']:,} env agent-steps, "
                                  f"{t['expert_queries']:,} expert queries)",
                      "The ranking when the methods that use the env had this tier's budget.")
              for name, t in board.get("tiers", {}).items() if name != board["tier"]]
    if board.get("sample_efficiency"):
        tiers = list(board["tiers"])
        rows = []
        for m, points in board["sample_efficiency"].items():
            at = {p["tier"]: _fmt(p["headline"]) for p in points}
            rows.append([m, *(at.get(t, "—") for t in tiers)])
        unspent = _unspent(board)
        intro = ("Headline (IQM, 95% CI) of each method that uses the env, at each tier's budget "
                 "(higher is better)" + (f". {unspent}." if unspent else ":"))
        tables.append(_Table("Sample efficiency", intro, ["method", *tiers], rows))
    return tables


def _unspent(board: dict[str, Any]) -> str:
    """The sentence naming the methods each of whose runs at the largest tier used no more env
    steps than the smallest tier allows: their own settings end training first (DAgger's
    rounds), so a reader is not left to wonder why their figures do not move with the budget.
    A mean within that budget is not enough: the runs above it differ between the tiers."""
    tiers = list(board["tiers"])
    first, top = tiers[0], tiers[-1]
    budget = board["tiers"][first]["env_steps"]
    at_top = {m: p for m, points in board["sample_efficiency"].items()
              for p in points if p["tier"] == top and len(points) > 1}
    within = [m for m, p in at_top.items() if p["env_steps_most"] <= budget]
    if not within:
        return ""
    why = " (DAgger's rounds and episodes per round)" if "dagger" in within else ""
    named = ", ".join(f"{m} {at_top[m]['env_steps_used']:,.0f}" for m in within)
    return (f"Env agent-steps used per run at tier {top}, within tier {first}'s budget of "
            f"{budget:,}: {named}. These methods' own settings{why} end their "
            "training before the budget does, so their figures do not change with the tier")


def _split_title(column: str) -> str:
    """``ring/transfer:highway`` -> ``ring → highway``; other columns as they are."""
    scenario, _, split = column.partition("/")
    if split.startswith(TRANSFER_PREFIX):
        return f"{scenario} → {split.removeprefix(TRANSFER_PREFIX)}"
    return column


def render_plots(board: dict[str, Any], runs: list[dict[str, Any]], plots: Path) -> list[str]:
    """PNG figures (matplotlib, Agg); returns their file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plots.mkdir(parents=True, exist_ok=True)
    order, names = board["order"], []
    colours = {m: plt.cm.tab10(i % 10) for i, m in enumerate(order)}

    def interval_panels(intervals: dict[str, dict[str, Any]], keys: list[str], title: str,
                        name: str) -> None:
        """One panel per key, at most ``PANELS_PER_ROW`` to a row: each method's point and CI,
        with the references at 0 and 1."""
        cols = min(len(keys), PANELS_PER_ROW)
        rows = -(-len(keys) // cols)
        fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols + 1.2,
                                                      (0.32 * len(order) + 1.1) * rows + 0.6),
                                 sharey=True, squeeze=False)
        for ax in axes.flat[len(keys):]:
            ax.set_visible(False)
        for ax, key in zip(axes.flat, keys):
            for i, m in enumerate(order):
                p, lo, hi = intervals[m].get(key, (math.nan,) * 3)
                if math.isfinite(p):
                    ax.errorbar([p], [i], xerr=[[p - lo], [hi - p]], fmt="o", color=colours[m],
                                capsize=3)
            ax.axvline(0, color="grey", lw=0.5)
            ax.axvline(1, color="grey", lw=0.5, ls="--")
            ax.set_title(textwrap.fill(key.replace("_", " "), 22), fontsize=11)
            ax.tick_params(labelsize=9)
        axes[0][0].set_yticks(range(len(order)), order)
        axes[0][0].invert_yaxis()
        fig.suptitle(title, fontsize=12)
        fig.tight_layout()
        fig.savefig(plots / name, dpi=85)
        plt.close(fig)
        names.append(name)

    interval_panels({m: board["methods"][m] for m in order}, ["headline", "shift", *FAMILIES],
                    "IQM of normalised score (expert 1, random 0), 95% stratified-bootstrap CI",
                    "families.png")
    interval_panels({m: board["methods"][m]["metric_scores"] for m in order},
                    sorted({k for m in order for k in board["methods"][m]["metric_scores"]}),
                    "Each metric: IQM of its normalised score (floored at -1), 95% CI",
                    "metrics.png")

    scenarios = board["scenarios"]
    for kind, title in (("position_rmse", "position RMSE vs paired expert [m]"),
                        ("mistakes_so_far", "mistakes so far J(t)")):
        fig, axes = plt.subplots(1, len(scenarios), figsize=(4.2 * len(scenarios), 3.4),
                                 squeeze=False)
        for ax, sc in zip(axes[0], scenarios):
            for m in order:
                rs = [r for r in runs if r["method"] == m and r["scenario"]["name"] == sc]
                if not rs:
                    continue
                curves = [r["splits"]["train"]["curves"] for r in rs]
                if kind == "position_rmse":
                    x = curves[0]["horizons_s"]
                    y = [finite_mean(list(col)) for col in zip(*(c["position_rmse"]
                                                                   for c in curves))]
                else:
                    x = curves[0]["mistakes_so_far"]["t"]
                    n = min(len(c["mistakes_so_far"]["j"]) for c in curves)
                    x = x[:n]
                    y = np.mean([c["mistakes_so_far"]["j"][:n] for c in curves], axis=0)
                ax.plot(x, y, marker="o" if kind == "position_rmse" else None, ms=3,
                        label=m, color=colours[m])
            ax.set_title(sc)
            ax.set_xlabel("horizon [s]" if kind == "position_rmse" else "time since start [s]")
        axes[0][0].set_ylabel(title)
        axes[0][-1].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(plots / f"{kind}.png", dpi=90)
        plt.close(fig)
        names.append(f"{kind}.png")

    for sc in scenarios:
        rs = {m: [r for r in runs if r["method"] == m and r["scenario"]["name"] == sc]
              for m in order}
        first = next(v for v in rs.values() if v)
        features = list(first[0]["splits"]["train"]["curves"]["realism_histograms"])
        fig, axes = plt.subplots(2, (len(features) + 1) // 2, figsize=(14, 5.5))
        for ax, f in zip(axes.flat, features):
            shares = {}
            for m in order:
                if rs[m]:
                    hists = [r["splits"]["train"]["curves"]["realism_histograms"][f]
                             for r in rs[m]]
                    counts = np.sum([h["counts"] for h in hists], axis=0).astype(float)
                    shares[m] = counts / max(counts.sum(), 1)
            lo, hi = first[0]["splits"]["train"]["curves"]["realism_histograms"][f]["range"]
            edges = np.linspace(lo, hi, len(next(iter(shares.values()))) + 1)
            # the axis spans the bins any method reached (bench/scoring/realism.yaml's ranges are
            # wide enough for every scenario, e.g. 0-40 m/s for speeds of 0-8 on the ring)
            used = np.flatnonzero(np.any([v > 0 for v in shares.values()], axis=0))
            a, b = (used[0], used[-1] + 1) if len(used) else (0, len(edges) - 1)
            for m, share in shares.items():
                ax.stairs(share[a:b], edges[a:b + 1], label=m, color=colours[m],
                          lw=2.2 if m == "expert" else 1.0)
            ax.set_title(f.replace("_", " "), fontsize=10)
        axes.flat[0].legend(fontsize=6)
        fig.suptitle(f"{sc}: feature histograms (train split), the realism likelihood's input")
        fig.tight_layout()
        fig.savefig(plots / f"realism_{sc}.png", dpi=80)
        plt.close(fig)
        names.append(f"realism_{sc}.png")

    poi = board["probability_of_improvement"]
    if len(order) > 1:
        mat = np.array([[poi.get(f"{a}>{b}", 0.5) for b in order] for a in order])
        fig, ax = plt.subplots(figsize=(1 + 0.6 * len(order), 0.8 + 0.6 * len(order)))
        im = ax.imshow(mat, vmin=0, vmax=1, cmap="RdBu")
        ax.set_xticks(range(len(order)), order, rotation=60, ha="right", fontsize=8)
        ax.set_yticks(range(len(order)), order, fontsize=8)
        ax.set_title("P(row > column), headline", fontsize=9)
        fig.colorbar(im, ax=ax)
        fig.tight_layout()
        fig.savefig(plots / "probability_of_improvement.png", dpi=90)
        plt.close(fig)
        names.append("probability_of_improvement.png")

    if board.get("sample_efficiency"):
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        for i, (m, points) in enumerate(board["sample_efficiency"].items()):
            x = [p["env_steps"] for p in points]
            y, lo, hi = (np.asarray([p["headline"][k] for p in points]) for k in range(3))
            ax.errorbar(x, y, yerr=[y - lo, hi - y], marker="o", capsize=3, label=m,
                        color=plt.cm.tab10(i % 10))
        for m in ("constant_velocity", "bc"):  # untiered references, the same in every tier
            if m in board["methods"]:
                ax.axhline(board["methods"][m]["headline"][0], ls=":", color="grey", lw=1)
                ax.annotate(m, (ax.get_xlim()[0], board["methods"][m]["headline"][0]),
                            fontsize=7, color="grey", va="bottom")
        ax.set_xscale("log")
        ax.set_xlabel("budget: env agent-steps (tier)")
        ax.set_ylabel("headline (IQM, 95% CI)")
        ax.axhline(0, color="grey", lw=0.5)
        ax.axhline(1, color="grey", lw=0.5, ls="--")
        ax.legend(fontsize=7)
        ax.set_title("Sample efficiency: headline against the tier's env budget", fontsize=9)
        fig.tight_layout()
        fig.savefig(plots / "sample_efficiency.png", dpi=90)
        plt.close(fig)
        names.append("sample_efficiency.png")
    return names


CAPTIONS = {
    "families.png": "The headline, shift and each metric family per method: interquartile mean "
                    "of the normalised score (expert = 1, dashed line; random = 0, solid line) "
                    "with its stratified-bootstrap 95% CI. Higher is better.",
    "metrics.png": "Every metric's own normalised score per method (IQM with 95% CI, floored "
                   "at -1): which metrics make up each family's score. Higher is better.",
    "position_rmse.png": "Compounding error: position RMSE [m] against the expert rolled out "
                         "from the same initial state, by horizon (train split, mean over "
                         "seeds). Lower is better; a curve bending upward compounds.",
    "mistakes_so_far.png": "Mistakes so far J(t): steps whose action is past the tolerances, "
                           "counted from the start of the episode (train split, mean over "
                           "seeds). Lower is better; α of the per-scenario table is its growth.",
    "sample_efficiency.png": "Sample efficiency: each env-using method's headline (IQM, 95% "
                             "CI) against its tier's env budget, the untiered learners dotted. "
                             "Higher and further left is better.",
    "probability_of_improvement.png": "Probability of improvement P(row > column) of the "
                                      "headline over scenario × seed (rliable): 0.5 is no "
                                      "difference, blue favours the row.",
}


def _caption(plot: str) -> str:
    if plot.startswith("realism_"):
        sc = plot.removeprefix("realism_").removesuffix(".png")
        return (f"{sc}: histograms of the features the realism likelihood scores (train split, "
                "all seeds; the expert's in bold). Closer to the expert is better; each axis "
                "spans the bins any method reached.")
    return CAPTIONS.get(plot, plot)


def _html_cell(text: str, tag: str = "td") -> str:
    """A cell; a value with its CI on two lines, so that the table fits the page."""
    esc = html.escape
    value, sep, ci = text.partition(" [")
    if sep and ci.endswith("]"):
        return f"<{tag}>{esc(value)}<br><small>[{esc(ci)}</small></{tag}>"
    return f"<{tag}>{esc(text)}</{tag}>"


def _html_table(table: _Table, ident: str) -> str:
    head = "".join(f"<th>{html.escape(h.replace('_', ' '))}</th>" for h in table.header)
    rows = "\n".join("<tr>" + "".join(map(_html_cell, row)) + "</tr>" for row in table.rows)
    return (f'<table id="{ident}"><thead><tr>{head}</tr></thead><tbody>\n{rows}\n'
            "</tbody></table>")


def _html_text(text: str) -> str:
    """Escaped text with `code` and **bold** of the README's sentences."""
    out = html.escape(text)
    out = re.sub(r"`([^`]+)`", r"<code>\1</code>", out)
    return re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", out)


def render_html(suite: str, board: dict[str, Any], runs: list[dict[str, Any]],
                plots: list[str], submissions: dict[str, dict[str, Any]] | None = None) -> str:
    esc = html.escape
    tables = _tables(board, submissions or {})
    ids = ["board", "per-scenario", "shift", "submissions"]
    sections = [f"<p>{_html_text(tables[0].intro)}</p>", _html_table(tables[0], ids[0]),
                *(f"<p>{_html_text(note)}</p>" for note in _coverage_notes(board))]
    for ident, table in zip(ids[1:], tables[1:]):
        sections += [f'<h2 id="h-{ident}">{esc(table.title)}</h2>',
                     f"<p>{_html_text(table.intro)}</p>", _html_table(table, ident)]
    sections += ['<h2 id="h-validity">Validity checks (reported as measured)</h2>',
                 f"<p>{_html_text(VALIDITY_INTRO)}</p>",
                 "<ul>" + "".join(f"<li>{_html_text(line)}</li>"
                                  for line in _validity_lines(board)) + "</ul>"]
    for i, table in enumerate(_tier_tables(board)):
        sections += [f'<h2 id="h-tier-{i}">{esc(table.title)}</h2>',
                     f"<p>{_html_text(table.intro)}</p>", _html_table(table, f"tier-{i}")]
    sections += ['<h2 id="h-figures">Figures</h2>']
    sections += [f'<figure><img src="plots/{esc(p)}" alt="{esc(_caption(p))}">'
                 f"<figcaption>{esc(_caption(p))}</figcaption></figure>" for p in plots]
    made_by = ", ".join(esc(c) for c in commits(runs, short=True))
    body = "\n".join(sections)
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<title>roadmimic leaderboard: {esc(suite)}</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1360px;
        padding: 0 1em; line-height: 1.4; }}
table {{ border-collapse: collapse; font-size: 13px; margin: 0.5em 0 1.5em; }}
td, th {{ border: 1px solid #ccc; padding: 3px 6px; white-space: nowrap; text-align: right; }}
th {{ background: #f3f3f3; white-space: normal; text-align: center; max-width: 9em; }}
td:nth-child(-n+2) {{ text-align: left; }} small {{ color: #555; }}
img {{ max-width: 100%; }} figure {{ margin: 1.5em 0; }}
figcaption {{ max-width: 70em; color: #333; }}
</style></head><body>
<h1>roadmimic leaderboard: <code>{esc(suite)}</code></h1>
<p>{len(runs)} runs on {esc(", ".join(board["scenarios"]))}; commit(s) {made_by}.
{esc(_cost_line(board))}</p>
{body}
</body></html>
"""


def _cost_line(board: dict[str, Any]) -> str:
    cost = board.get("cost")
    if not cost:
        return ""
    return (f"All {cost['runs']} runs of every tier took {cost['core_hours']:.1f} core-hours "
            "(each run's training and evaluation, on one core).")

"""docs/architecture.md is kept true by the code that cites it: every cited section exists, every
cited code name exists, the file-format tables list exactly the fields of the schemas, and the
documented limits are the code's."""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import inspect
import re
from pathlib import Path

import pytest

from roadmimic.agents.api import POLICY_FILE
from roadmimic.bench import cli
from roadmimic.bench.grid.sandbox import DEFAULT_LIMITS
from roadmimic.bench.grid.submissions import SUBMISSION
from roadmimic.bench.runs.results import RUN_RESULT
from roadmimic.bench.runs.suites import SUITE
from roadmimic.core import userinput
from roadmimic.data.datasets import METADATA

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
CITATION = re.compile(r"docs/([\w-]+\.md)(?:#([\w-]+))?")


def _slug(heading: str) -> str:
    """The anchor GitHub gives a heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    return {_slug(m) for m in re.findall(r"(?m)^#+ (.+)$", page.read_text())}


def test_every_cited_section_exists():
    cited = []
    for folder in ("core", "envs", "data", "agents", "bench"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            for page, anchor in CITATION.findall(path.read_text()):
                cited.append((path, page, anchor))
    assert len(cited) >= 10
    missing = [f"{path.relative_to(ROOT)}: docs/{page}#{anchor}" for path, page, anchor in cited
               if not (DOCS / page).is_file() or (anchor and anchor not in _anchors(DOCS / page))]
    assert not missing, "citations of sections that do not exist:\n" + "\n".join(missing)


# a code name in backticks: ``bench.boards.scores.by_tier``, `agents.api.Task`, `roadmimic.envs.make`
NAME = re.compile(r"`((?:roadmimic\.)?(?:core|envs|data|agents|bench)(?:\.[A-Za-z_]\w*)+)(?:\(\))?`")
PATH = re.compile(
    r"`((?:core|envs|data|agents|bench|scripts|tests|docs)/[\w./-]+\.\w+)(?:#[\w-]+)?`")


def _instance_attribute(cls: type, attr: str) -> bool:
    """A dataclass field of ``cls``, or an attribute its methods assign (``self.attr = ...``)."""
    if dataclasses.is_dataclass(cls):
        return attr in cls.__dataclass_fields__
    return re.search(rf"self\.{attr}\s*(:[^=\n]+)?=(?!=)", inspect.getsource(cls)) is not None


def _exists(name: str) -> bool:
    """Whether ``name`` is a module, or an attribute of one: a class's own attribute, a
    dataclass field or an attribute its methods set (``self.x = ...``)."""
    parts = name.removeprefix("roadmimic.").split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module("roadmimic." + ".".join(parts[:i]))
        except ImportError:
            continue
        for attr in parts[i:]:
            if hasattr(obj, attr):
                obj = getattr(obj, attr)
            elif inspect.isclass(obj) and _instance_attribute(obj, attr):
                return attr == parts[-1]
            else:
                return False
        return True
    return False


def test_every_cited_code_name_and_file_exists():
    """A module, function or file the docs and docstrings name is one the code has, so that a
    rename or a split (e.g. bench/boards/leaderboard.py into scores, pages and the build) cannot leave
    the design pointing at nothing."""
    sources = [*DOCS.glob("*.md"), ROOT / "README.md", *(ROOT / "leaderboards").rglob("README.md"),
               *(ROOT / "envs").rglob("*.md"), *(ROOT / "scripts").iterdir(),
               *(p for folder in ("envs", "agents", "bench") for p in (ROOT / folder).rglob("*.py"))]
    leaderboards = ROOT / "leaderboards"
    names, files = [], []
    for path in sources:
        if not path.is_file() or (path.is_relative_to(leaderboards) and path.parent != leaderboards
                                  and path.parent.name != "in-progress"):
            continue  # a board's own README is generated: it cites what built it
        text = path.read_text(errors="replace")
        names += [(path, n) for n in NAME.findall(text)]
        files += [(path, f) for f in PATH.findall(text)]
    assert len(names) >= 100 and len(files) >= 20
    missing = [f"{p.relative_to(ROOT)}: {n}" for p, n in names if not _exists(n)]
    missing += [f"{p.relative_to(ROOT)}: {f}" for p, f in files if not (ROOT / f).exists()]
    assert not missing, "names and files cited that do not exist:\n" + "\n".join(missing)


def test_no_docstring_cites_a_design_page_outside_the_repository():
    stale = [str(p.relative_to(ROOT)) for folder in ("envs", "agents", "bench")
             for p in (ROOT / folder).rglob("*.py") if "DESIGN" in p.read_text()]
    assert not stale


def _table_fields(section: str) -> list[str]:
    """The first-column field names of the table under heading ``section``."""
    text = (DOCS / "architecture.md").read_text()
    body = text.split(f"\n### {section}\n", 1)[1].split("\n#", 1)[0]
    return re.findall(r"(?m)^\| `(\w+)` \|", body)


@pytest.mark.parametrize("section, schema", [
    ("Suites", SUITE), ("Submissions", SUBMISSION), ("Dataset directory", METADATA),
    ("Policy directory", POLICY_FILE), ("RunResult", RUN_RESULT)])
def test_file_format_tables_list_exactly_the_schema_fields(section, schema):
    assert _table_fields(section) == list(schema)


def test_documented_limits_are_the_code_limits():
    text = (DOCS / "architecture.md").read_text()
    assert f"| wall clock per job | {DEFAULT_LIMITS.seconds:g} s |" in text
    assert f"| memory (address space) per job | {DEFAULT_LIMITS.memory / 2**30:g} GiB |" in text
    assert f"at most {userinput.MAX_FILE_BYTES // 1_000_000} MB" in text
    assert f"at most {userinput.MAX_NODES:,} values" in text
    assert f"{userinput.MAX_DEPTH}\n  levels of nesting" in text or \
        f"{userinput.MAX_DEPTH} levels of nesting" in text


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    actions = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(actions[0].choices) if actions else {}


def test_the_cli_line_lists_every_command():
    # the "Interfaces" section's CLI sentence names each command as `cmd` or `cmd a|b|c`
    text = (DOCS / "architecture.md").read_text()
    body = text.split("\nCLI (`roadmimic`, `bench/cli/`):", 1)[1].split("Every command", 1)[0]
    listed = {}
    for item in re.findall(r"`([^`]+)`", " ".join(body.split())):
        command, _, actions = item.partition(" ")
        listed[command] = sorted(actions.split("|")) if actions else []
    wanted = {name: sorted(_subcommands(sub)) for name, sub in
              _subcommands(cli.build_parser()).items()}
    assert listed == wanted

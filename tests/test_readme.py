"""Every code block of the READMEs runs or is checked, as written.

- ``python`` blocks run verbatim from a directory that has its own ``envs/`` and ``agents/``
  packages (a researcher's repository often does): ours are imported as roadmimic.*;
- ``yaml`` blocks are read as what they document (a scenario, a submission) and must be valid;
- ``bash`` blocks: every ``roadmimic`` command parses with the CLI's own parser, every script
  named exists, and the commands of the "Using it" block run verbatim, in order, except those in
  ``LONG`` (minutes of work, measured by their own tests).

Blocks without a language are diagrams. A block of another language fails the coverage test, so
a new kind of block cannot slip through unchecked.
"""

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from roadmimic.bench.cli import build_parser
from roadmimic.bench.grid.submissions import load_submission
from roadmimic.envs import load_scenario

ROOT = Path(__file__).resolve().parent.parent
READMES = sorted(p for p in ROOT.glob("**/README.md")
                 if not any(part.startswith(".") for part in p.relative_to(ROOT).parts)
                 and "leaderboards/quick" not in p.as_posix()) + sorted(ROOT.glob("docs/*.md"))
DECOY = 'raise ImportError("the user\'s own {name} package was imported instead of roadmimic\'s")\n'
BIN = Path(sys.executable).parent
OWN_TESTS = {ROOT / "docs" / "writing-an-agent.md"}  # run whole by tests/test_agent_guide.py
LONG = {  # README commands that are minutes of work: checked by the parser, run by their tests
    "scripts/bench", "scripts/test", "roadmimic scenarios learnability", "scripts/agents-figures",
    "roadmimic run", "roadmimic perf grid", "roadmimic perf train", "roadmimic submit",
    "roadmimic verify", "roadmimic leaderboard build", "roadmimic perf peer",
}


SUMO_TOOLS = ("netgenerate", "netconvert")


def blocks(readme: Path) -> list[tuple[str, str]]:
    """(language, code) of every fenced block."""
    return re.findall(r"(?m)^```(\w*)\n(.*?)^```", readme.read_text(), re.S)


def python_blocks(readme: Path) -> list[str]:
    return [code for lang, code in blocks(readme) if lang == "python"]


def commands(code: str) -> list[str]:
    """The command lines of a bash block: continuations joined, comments dropped."""
    out = []
    for line in code.replace("\\\n", " ").splitlines():
        line = re.sub(r"\s+#.*$", "", line).strip()
        if line and not line.startswith("#"):
            out.append(line)
    return out


def _long(command: str) -> bool:
    return any(command == c or command.startswith(c + " ") for c in LONG)


def test_every_readme_block_is_of_a_checked_kind():
    assert len(READMES) >= 4, READMES
    for readme in READMES:
        for lang, _ in blocks(readme):
            assert lang in ("", "python", "yaml", "bash"), f"{readme}: a {lang} block"


def test_readme_yaml_blocks_are_valid_files(tmp_path):
    checked = 0
    for readme in READMES:
        for lang, code in blocks(readme):
            if lang != "yaml":
                continue
            if "\nbackend:" in code and re.search(r"(?m)^name:", code):  # a scenario
                name = re.search(r"(?m)^name: (\S+)", code).group(1)
                if "net_file:" in code:  # an own network: made by the README's own command
                    _run_sumo_tools(readme, tmp_path)
                file = tmp_path / f"{name}.yaml"
                file.write_text(code)
                load_scenario(file)
            elif "\nagent:" in code:  # a submission
                file = tmp_path / "submission.yaml"
                file.write_text(code)
                load_submission(file)
            else:
                pytest.fail(f"{readme}: a yaml block of unknown kind:\n{code}")
            checked += 1
    assert checked >= 2


def _run_sumo_tools(readme: Path, cwd: Path) -> None:
    for lang, code in blocks(readme):
        for command in commands(code) if lang == "bash" else []:
            argv = shlex.split(command)
            if argv[0] in SUMO_TOOLS:
                subprocess.run([str(BIN / argv[0]), *argv[1:]], cwd=cwd, check=True,
                               capture_output=True)


def test_own_network_example_runs_verbatim(tmp_path):
    readme = ROOT / "envs" / "scenarios" / "README.md"
    section = readme.read_text().split("## Your own SUMO network", 1)[1].split("\n## ", 1)[0]
    code = re.search(r"```bash\n(.*?)```", section, re.S).group(1)
    example = re.search(r"```yaml\n(.*?)```", section, re.S).group(1)
    (tmp_path / "my_loop.yaml").write_text(example)
    for command in commands(code):
        argv = shlex.split(command)
        done = subprocess.run([str(BIN / argv[0]), *argv[1:]], cwd=tmp_path, text=True,
                              capture_output=True, timeout=600,
                              env={**_env(), "ROADMIMIC_CACHE": str(tmp_path / "cache")})
        assert done.returncode == 0, f"{command!r} failed:\n{done.stderr[-3000:]}"
    assert "collision rate 0.000" in done.stdout  # the expert drives the own network


def test_readme_commands_parse_and_scripts_exist():
    parser = build_parser()
    seen = 0
    for readme in READMES:
        for lang, code in blocks(readme):
            if lang != "bash":
                continue
            for command in commands(code):
                argv = shlex.split(command)
                if argv[0] == "roadmimic":
                    try:
                        parser.parse_args(argv[1:])
                    except Exception as exc:  # noqa: BLE001 - any refusal is the failure
                        pytest.fail(f"{readme}: {command!r} does not parse: {exc}")
                elif argv[0].startswith("scripts/"):
                    assert os.access(ROOT / argv[0], os.X_OK), f"{readme}: {argv[0]}"
                elif argv[0] in SUMO_TOOLS:  # eclipse-sumo's, installed beside roadmimic
                    assert (BIN / argv[0]).is_file(), f"{readme}: {argv[0]}"
                elif command != "source .venv/bin/activate":
                    pytest.fail(f"{readme}: {command!r} is neither roadmimic nor a script")
                seen += 1
    assert seen >= 20


@pytest.fixture
def user_dir(tmp_path):
    """A user's directory with decoy packages and the data the README's snippets load, made by
    the README's own command. One per test: the two tests that use it take a minute each, so
    they run on two xdist workers at once (a module's fixture would tie them to one)."""
    tmp = tmp_path / "user"
    tmp.mkdir()
    for name in ("envs", "agents", "bench"):
        (tmp / name).mkdir()
        (tmp / name / "__init__.py").write_text(DECOY.format(name=name))
    subprocess.run([str(BIN / "roadmimic"), "demos", "generate", "ring", "--episodes", "20",
                    "--seed", "0", "--out", "data/ring"], cwd=tmp, check=True,
                   capture_output=True)
    return tmp


def _env() -> dict[str, str]:
    # one torch thread, as the CLI uses: on a machine shared with other test workers, idle
    # OpenMP threads spinning for work would oversubscribe the cores many times over
    return {**os.environ, "OMP_NUM_THREADS": "1", "PATH": f"{BIN}:{os.environ['PATH']}"}


@pytest.mark.slow
def test_readme_python_runs_verbatim_beside_user_packages(user_dir):
    found = [(readme, code) for readme in READMES if readme not in OWN_TESTS
             for code in python_blocks(readme)]
    assert found, "no python block in the READMEs"
    for i, (readme, code) in enumerate(found):
        script = user_dir / f"readme_block_{i}.py"  # run as a file: its folder is sys.path[0]
        script.write_text(code)
        done = subprocess.run([sys.executable, str(script)], cwd=user_dir, capture_output=True,
                              text=True, timeout=600, env=_env())
        assert done.returncode == 0, f"{readme} python block {i} failed:\n{done.stderr[-3000:]}"
    assert (user_dir / "policies" / "ring-dagger" / "config.json").is_file()


@pytest.mark.slow
def test_readme_using_it_commands_run_verbatim(user_dir):
    readme = (ROOT / "README.md").read_text()
    using = readme.split("## Using it", 1)[1]
    code = re.search(r"```bash\n(.*?)```", using, re.S).group(1)
    # the scenario file the validate line names: the worked example of the scenario format
    example = next(c for lang, c in blocks(ROOT / "envs" / "scenarios" / "README.md")
                   if lang == "yaml")
    (user_dir / "my_scenario.yaml").write_text(example)
    ran = 0
    for command in commands(code):
        if _long(command) or command.startswith("source "):
            continue
        argv = shlex.split(command)
        if argv[0] == "roadmimic" and argv[1:3] == ["demos", "generate"]:
            argv.append("--force")  # the fixture made it already, with this very command
        done = subprocess.run(argv, cwd=user_dir, capture_output=True, text=True, timeout=600,
                              env=_env())
        assert done.returncode == 0, f"README: {command!r} failed:\n{done.stderr[-3000:]}"
        ran += 1
    assert ran >= 9
    assert (user_dir / "results" / "ring-bc.json").is_file()
    assert (user_dir / "roundabout.gif").is_file()

"""docs/writing-an-agent.md runs as written: its modules are written to a user's directory, its
commands run there verbatim (train and evaluate of a k-NN agent and of a wrapped SB3 policy, each
named by entry point), its check script passes the conformance check; and an entry-point policy
is never evaluated with code the command line did not name."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys

import pytest

from tests.test_readme import BIN, ROOT, _env, blocks, commands

GUIDE = ROOT / "docs" / "writing-an-agent.md"


def _run(argv: list[str], cwd) -> subprocess.CompletedProcess:
    return subprocess.run(argv, cwd=cwd, capture_output=True, text=True, timeout=600,
                          env=_env())


@pytest.fixture(scope="module")
def user_dir(tmp_path_factory):
    """The guide, block by block, in a fresh directory."""
    tmp = tmp_path_factory.mktemp("agent_guide")
    found = blocks(GUIDE)
    assert [lang for lang, _ in found] == ["python", "bash", "python", "python", "bash"]
    for lang, code in found:
        if lang == "python":
            name = re.match(r"# (\w+\.py)\n", code).group(1)
            (tmp / name).write_text(code)
            done = _run([sys.executable, name], tmp)
            assert done.returncode == 0, f"{name} failed:\n{done.stderr[-3000:]}"
        else:
            for command in commands(code):
                done = _run(shlex.split(command), tmp)
                assert done.returncode == 0, f"{command!r} failed:\n{done.stderr[-3000:]}"
    return tmp


@pytest.mark.slow
def test_the_guide_runs_as_written(user_dir):
    for method in ("knn", "sb3"):
        assert (user_dir / "policies" / f"ring-{method}" / "weights.safetensors").is_file()
        metrics = json.loads((user_dir / "results" / f"ring-{method}.json").read_text())["metrics"]
        # both examples drive the ring as the guide says: no crash, and around it
        assert metrics["collision_rate"] == 0.0 and metrics["progress"] >= 0.9, (method, metrics)


@pytest.mark.slow
def test_preview_of_a_trained_policy_of_ones_own_agent(user_dir):
    done = _run([str(BIN / "roadmimic"), "scenarios", "preview", "ring", "--policy",
                 "policies/ring-knn", "--agent", "my_agent:KNN", "--out", "knn.gif",
                 "--steps", "3"], user_dir)
    assert done.returncode == 0, done.stderr
    assert "(4 frames, knn from policies/ring-knn driving)" in done.stdout
    assert (user_dir / "knn.gif").read_bytes()[:6] == b"GIF89a"


@pytest.mark.slow
def test_methods_show_reads_the_settings_of_ones_own_agent(user_dir):
    done = _run([str(BIN / "roadmimic"), "methods", "show", "my_agent:KNN"], user_dir)
    assert done.returncode == 0, done.stderr
    assert "k                      integer  5              neighbours that vote" in done.stdout


@pytest.mark.slow
@pytest.mark.parametrize("argv, needle", [
    (["evaluate", "policies/ring-knn", "ring", "--episodes", "1", "--seed", "5", "--out",
      "x.json"], "policies/ring-knn/config.json: method: unknown method 'knn': for a policy of "
                 "your own agent, name the code that runs it, --agent module:Class"),
    (["evaluate", "policies/ring-knn", "ring", "--agent", "sb3_agent:SB3Clone", "--episodes", "1",
      "--seed", "5", "--out", "x.json"], "not 'sb3_clone' (SB3Clone)"),
    (["evaluate", "policies/ring-knn", "ring", "--agent", "knn", "--episodes", "1", "--seed",
      "5", "--out", "x.json"], "--agent: expected your agent as module:Class"),
    (["scenarios", "preview", "ring", "--policy", "policies/ring-knn", "--out", "x.gif"],
     "unknown method 'knn': for a policy of your own agent, name the code that runs it, "
     "--agent module:Class"),
    (["scenarios", "preview", "ring", "--agent", "my_agent:KNN", "--out", "x.gif"],
     "--agent: is the code of a --policy; give the policy too"),
    (["scenarios", "preview", "merge", "--policy", "policies/ring-knn", "--agent",
      "my_agent:KNN", "--out", "x.gif"], "--policy policies/ring-knn: policy acts in"),
    (["train", "os:path", "ring", "--demos", "data/ring", "--out", "p", "--seed", "0"],
     "path is not an agents.Agent subclass"),
    (["train", "no_such_module:X", "ring", "--demos", "data/ring", "--out", "p", "--seed", "0"],
     "cannot import no_such_module"),
    (["train", "knn", "ring", "--demos", "data/ring", "--out", "p", "--seed", "0"],
     "or your own agent as module:Class, see docs/writing-an-agent.md"),
    (["train", "my_agent:KNN", "ring", "--demos", "data/ring", "--out", "p", "--seed", "0",
      "--set", "k=0.5"], "--set k: expected an integer"),
])
def test_entry_point_mistakes_exit_2_with_one_line(user_dir, argv, needle):
    done = _run([str(BIN / "roadmimic"), *argv], user_dir)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1 and needle in lines[0], done.stderr
    assert not any((user_dir / name).exists() for name in ("x.json", "x.gif", "p"))

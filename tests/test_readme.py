"""The README's Python code runs as written, from a directory that has its own ``envs/`` and
``agents/`` packages (a researcher's repository often does): ours are imported as roadmimic.*."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DECOY = 'raise ImportError("the user\'s own {name} package was imported instead of roadmimic\'s")\n'


def python_blocks(readme: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", readme.read_text(), re.S)


@pytest.mark.slow
def test_readme_python_runs_verbatim_beside_user_packages(tmp_path):
    for name in ("envs", "agents", "bench"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text(DECOY.format(name=name))
    roadmimic = Path(sys.executable).with_name("roadmimic")
    # the data the snippet loads, made by the README's own command
    subprocess.run([str(roadmimic), "demos", "generate", "ring", "--episodes", "20", "--seed",
                    "0", "--out", "data/ring"], cwd=tmp_path, check=True, capture_output=True)
    blocks = python_blocks(ROOT / "README.md")
    assert blocks, "README.md has no python block"
    for i, code in enumerate(blocks):
        script = tmp_path / f"readme_block_{i}.py"  # run as a file: its folder is sys.path[0]
        script.write_text(code)
        # one torch thread, as the CLI uses: on a machine shared with other test workers, idle
        # OpenMP threads spinning for work would oversubscribe the cores many times over
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        done = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True,
                              text=True, timeout=600, env=env)
        assert done.returncode == 0, f"README python block {i} failed:\n{done.stderr[-3000:]}"
    assert (tmp_path / "policies" / "ring-dagger" / "config.json").is_file()

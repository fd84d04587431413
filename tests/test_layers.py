"""The layers point down: core -> envs -> data (demonstrations) -> agents -> bench.

Each package imports only from those below it, and so do the rooms of ``bench`` (scoring -> runs ->
boards -> grid -> harness -> cli); importing a layer loads nothing above it; every import of the
project's own code goes through the ``roadmimic`` name (a user's own ``envs/`` or ``agents/``
folder cannot shadow it).
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
# the layers and bench's rooms, lowest first: each may import itself and those before it
ORDER = ["roadmimic.core", "roadmimic.envs", "roadmimic.data", "roadmimic.agents",
         "roadmimic.bench.scoring", "roadmimic.bench.runs", "roadmimic.bench.boards",
         "roadmimic.bench.grid", "roadmimic.bench.harness", "roadmimic.bench"]
ALLOWED = {layer: set(ORDER[:i + 1]) for i, layer in enumerate(ORDER)}
FOLDERS = {layer.removeprefix("roadmimic.").replace(".", "/"): layer for layer in ORDER}


def _layer_of(module: str) -> str | None:
    """The layer a ``roadmimic...`` module name belongs to (the longest matching package)."""
    best = None
    for layer in ALLOWED:
        if (module == layer or module.startswith(layer + ".")) and (
                best is None or len(layer) > len(best)):
            best = layer
    return best


def _imports(tree: ast.AST) -> list[tuple[int, str]]:
    """(line, absolute module) of every import, ``from roadmimic import envs`` as roadmimic.envs."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module == "roadmimic":
                out += [(node.lineno, f"roadmimic.{a.name}") for a in node.names]
            else:
                out += [(node.lineno, f"{node.module}.{a.name}") for a in node.names]
    return out


def _files():
    for folder, layer in FOLDERS.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            # bench/grid/* belongs to bench.grid, not to bench
            owner = max((f for f in FOLDERS if path.relative_to(ROOT).as_posix().startswith(
                f + "/")), key=len)
            if owner == folder:
                yield path, layer


def test_the_layers_point_down():
    upward = []
    for path, layer in _files():
        for line, module in _imports(ast.parse(path.read_text())):
            target = _layer_of(module)
            if target is not None and target not in ALLOWED[layer]:
                upward.append(f"{path.relative_to(ROOT)}:{line} ({layer}) imports {module}")
    assert not upward, "imports that climb the layers:\n" + "\n".join(upward)


@pytest.mark.parametrize("folder", ["core", "envs", "data", "agents", "bench", "tests", "scripts"])
def test_own_code_is_imported_only_as_roadmimic(folder):
    bare = []
    for path in sorted((ROOT / folder).rglob("*.py")):
        tree = ast.parse(path.read_text())
        for line, module in _imports(tree):
            if module.split(".")[0] in ("core", "envs", "data", "agents", "bench"):
                bare.append(f"{path.relative_to(ROOT)}:{line} imports {module}")
        # a relative import would pass the layer check unseen (_imports reads absolute ones)
        bare += [f"{path.relative_to(ROOT)}:{node.lineno} imports relatively"
                 for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.level]
    assert not bare, "\n".join(bare)


def test_the_check_sees_an_upward_import(tmp_path):
    """The layer rule itself: an agents module importing bench is found, and so is a board
    module importing the grid."""
    tree = ast.parse("from roadmimic.bench import cli\nfrom roadmimic import envs\n"
                     "from roadmimic.bench.grid import runner\n")
    layers = [_layer_of(m) for _, m in _imports(tree)]
    assert layers == ["roadmimic.bench", "roadmimic.envs", "roadmimic.bench.grid"]
    assert "roadmimic.bench" not in ALLOWED["roadmimic.agents"]
    assert "roadmimic.bench.grid" not in ALLOWED["roadmimic.bench.boards"]


# argv: the layer, then ORDER; prints every loaded module of a layer above it
_LOADED_ABOVE = """
import importlib, pkgutil, sys
layer, order = sys.argv[1], sys.argv[2:]
pkg = importlib.import_module(layer)
for info in pkgutil.walk_packages(pkg.__path__, layer + "."):
    importlib.import_module(info.name)

def layer_of(module):
    owners = [x for x in order if module == x or module.startswith(x + ".")]
    return max(owners, key=len) if owners else None

above = set(order[order.index(layer) + 1:])
parents = {layer.rsplit(".", i)[0] for i in range(1, layer.count(".") + 1)}
print("\\n".join(sorted(m for m in sys.modules if layer_of(m) in above and m not in parents)))
"""


@pytest.mark.parametrize("layer", ORDER[:-1])
def test_importing_a_layer_loads_nothing_above_it(layer):
    """What the import statements cannot show: an import made at run time, or a package
    ``__init__`` that pulls in another layer. Each layer is imported alone, in a fresh process,
    and the modules it loaded are checked against the layers above it."""
    done = subprocess.run([sys.executable, "-c", _LOADED_ABOVE, layer, *ORDER],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-2000:]
    assert not done.stdout.strip(), f"importing {layer} loads: {done.stdout.split()}"


def test_the_commands_that_never_train_load_neither_torch_nor_the_methods(tmp_path):
    """`roadmimic scenarios ...` and `roadmimic demos ...` answer without torch's seconds of
    import, and so does every process that makes demonstrations in parallel. A method name
    still resolves through ``roadmimic.agents``, which loads the methods on first use."""
    script = """
import sys
from roadmimic.bench import cli
assert cli.main(["scenarios", "list", "--json"]) == 0
assert cli.main(["scenarios", "validate", sys.argv[1]]) == 0
assert cli.main(["demos", "generate", "ring", "--episodes", "1", "--seed", "0", "--out", "d"]) == 0
assert cli.main(["demos", "check", "d"]) == 0
heavy = sorted(m for m in ("torch", "stable_baselines3", "roadmimic.agents.bc") if m in sys.modules)
assert not heavy, heavy
from roadmimic import agents
assert agents.METHODS["bc"] is agents.BC and "torch" in sys.modules
assert all(getattr(agents, name) is not None for name in agents.__all__)  # each name has a home
"""
    done = subprocess.run([sys.executable, "-c", script, str(ROOT / "envs/scenarios/ring.yaml")],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]

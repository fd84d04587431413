"""Runs made on this machine reproduce on CPUs of another maker (core/numerics.py).

qemu-user runs the same Python under an emulated CPU whose CPUID names another maker and model:
MKL, OpenBLAS and torch choose their kernels by it as they would on that CPU, so the libraries'
dispatch differs as between real Intel and AMD machines. qemu computes the approximate
instructions (``rsqrtps``, ``rcpps``) exactly, where each real CPU rounds them its own way: a
kernel whose result depends on them differs between this machine and the emulated one, which
is how MKL's square root under Adam was found (``agents.nets.adam``), but how real Intel
hardware rounds them is not seen here. qemu's TCG has no AVX-512, so the AVX-512 machines'
kernels are not covered either. The weights check is the sensitive one: a run's one-episode
metrics did not tell the old Adam's last bits apart. Marked ``emulated`` (minutes each, needs
qemu-user 8 or newer: Debian bookworm's 7.2 crashes in numpy's AVX2 argsort; bookworm-backports
has 10.0): ``scripts/test -m emulated``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from roadmimic.core import numerics

pytestmark = pytest.mark.emulated

INTEL, AMD = "Haswell", "EPYC-Rome"  # qemu's CPU models: GenuineIntel and AuthenticAMD, AVX2


@pytest.fixture(scope="module")
def qemu() -> str:
    path = shutil.which("qemu-x86_64")
    if path is None:
        pytest.fail("needs qemu-user (qemu-x86_64) 8 or newer: apt-get install qemu-user")
    version = re.search(r"version (\d+)", subprocess.run([path, "--version"], text=True,
                                                         capture_output=True).stdout)
    if not version or int(version[1]) < 8:
        pytest.fail(f"needs qemu-user 8 or newer, {path} is older (bookworm-backports has 10)")
    return path


def _run(cmd: list[str], cpu: str | None, qemu: str, codes=(0,), **env: str) -> str:
    """``cmd`` here (cpu None) or under qemu's emulated ``cpu``; the kernel settings that are
    not in ``env`` are left to roadmimic's pin."""
    clean = {k: v for k, v in os.environ.items() if k not in numerics.SETTINGS}
    prefix = [] if cpu is None else [qemu, "-cpu", cpu]
    out = subprocess.run(prefix + cmd, capture_output=True, text=True, timeout=3600,
                         env={**clean, **env})
    assert out.returncode in codes, out.stderr[-2000:]
    return out.stdout


# a training step's numerics: MKL's GEMM (forward, backward), torch's vectorised tanh, the
# methods' Adam, numpy's BLAS; prints the platform and a hash of the weights
TRAIN_STEP = """
import hashlib, json, numpy as np, torch
from roadmimic.agents import nets
from roadmimic.core import numerics
torch.set_num_threads(1)  # as every roadmimic command
torch.manual_seed(0)
net = torch.nn.Sequential(torch.nn.Linear(66, 256), torch.nn.Tanh(), torch.nn.Linear(256, 256),
                          torch.nn.Tanh(), torch.nn.Linear(256, 5))
opt = nets.adam(net.parameters(), lr=1e-3)
x = torch.randn(512, 66)
for _ in range(3):
    opt.zero_grad(); net(x).square().mean().backward(); opt.step()
rng = np.random.default_rng(0)
dots = [float(np.dot(a, b)) for a, b in zip(rng.standard_normal((64, 2)), rng.standard_normal((64, 2)))]
digest = hashlib.sha256(b"".join(p.detach().numpy().tobytes() for p in net.parameters())
                        + np.array(dots).tobytes()).hexdigest()
print(json.dumps({"platform": numerics.platform(), "digest": digest}))
"""


def test_a_training_step_rounds_alike_on_intel_and_amd_only_when_pinned(qemu):
    def step(cpu, **env):
        return json.loads(_run([sys.executable, "-c", TRAIN_STEP], cpu, qemu, **env))

    here, intel, amd = step(None), step(INTEL), step(AMD)
    assert here["platform"] == intel["platform"] == amd["platform"] == numerics.PINNED
    assert here["digest"] == intel["digest"] == amd["digest"]
    # the control: with MKL's own dispatch (a setting the pin would have made), the two makers'
    # CPUs give other bits, so the equality above is the pin's doing and the check can tell
    own = {"MKL_CBWR": "AUTO"}
    assert step(INTEL, **own)["digest"] != step(AMD, **own)["digest"]


# every trained method, a little, on highway; prints the sha256 of each one's saved weights
METHODS = """
import hashlib, json, sys, tempfile
from pathlib import Path
import torch
from roadmimic import agents
from roadmimic.data import datasets
from roadmimic.agents.tasks import scenario_task
torch.set_num_threads(1)
demos = datasets.load(Path(sys.argv[1]))
small = {"bc": {"epochs": 2}, "dagger": {"epochs": 2, "rounds": 2, "episodes_per_round": 1}}
digests = {}
for method in sys.argv[2].split(","):
    task = scenario_task("highway", demonstrations=demos, seed=0,  # one PPO rollout and update
                         budget=agents.Budget(env_steps=8192, expert_queries=2000))
    agent = agents.make_agent(method, seed=0, **small.get(method, {})).train(task)
    with tempfile.TemporaryDirectory() as scratch:
        saved = agent.save(Path(scratch) / "policy")
        digests[method] = hashlib.sha256((saved / "weights.safetensors").read_bytes()).hexdigest()
print(json.dumps(digests))
"""
TRAINED = "bc,dagger,apprenticeship,maxent,airl,gail,gaifo"


def test_every_method_trains_the_same_weights_on_an_emulated_intel_cpu(qemu, tmp_path):
    from roadmimic.data import datasets

    demos = tmp_path / "demos"
    datasets.generate("highway", split="train", episodes=1, seed=0, out=demos)
    train = [sys.executable, "-c", METHODS, str(demos), TRAINED]
    here = json.loads(_run(train, None, qemu))
    assert json.loads(_run(train, INTEL, qemu)) == here


SUITE = """
name: cross-cpu
version: 1
description: a run to verify under an emulated CPU (highway, bc and gail, tiny budgets)
scenarios:
  - {name: highway, splits: [train]}
methods: [expert, random, bc, gail]
seeds: 1
demonstrations: {episodes: 2, seed: 0}
evaluation: {episodes: 1, seed: 1000, horizons: [1, 2, 4]}
budget: {env_steps: 4096, expert_queries: 0}
settings:
  bc: {epochs: 5}
"""


def test_runs_made_here_reproduce_on_an_emulated_intel_cpu(qemu, tmp_path):
    """The whole of a run: the demonstrations (highway-env's numpy), a network's training (BC)
    and an RL training (GAIL's PPO and discriminator), the closed-loop evaluation."""
    cli = shutil.which("roadmimic", path=str(Path(sys.executable).parent)) or "roadmimic"
    suite = tmp_path / "cross-cpu.yaml"
    suite.write_text(SUITE)
    _run([cli, "run", "--suite", str(suite), "--workers", "1", "--out", str(tmp_path / "out"),
          "--no-board"], None, qemu)
    made = tmp_path / "made"
    made.mkdir()
    for run in ("highway__bc__s0", "highway__gail__s0"):  # the ones that train
        shutil.copy(tmp_path / "out" / "runs" / f"{run}.json", made)
    answer = json.loads(_run([sys.executable, cli, "verify", str(made), "--sample", "2",
                              "--json"], INTEL, qemu, codes=(0, 1)))
    assert [r["reproduced"] for r in answer["runs"]] == [True, True], answer

"""The numeric platform is the same on every x86-64 machine (core/numerics.py): every package of
roadmimic pins the libraries' kernel choice before numpy and torch load."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys

import pytest

from roadmimic.core import numerics

READ = "import json, {module}; from roadmimic.core import numerics; " \
       "print(json.dumps(numerics.platform()))"


def _platform_in_a_new_process(module: str, **env: str) -> dict:
    clean = {k: v for k, v in os.environ.items() if k not in numerics.SETTINGS}
    out = subprocess.run([sys.executable, "-c", READ.format(module=module)], check=True,
                         capture_output=True, text=True, env={**clean, **env}, timeout=120)
    return json.loads(out.stdout)


@pytest.mark.skipif(platform.machine() != "x86_64", reason="the pinned kernels are x86-64's")
@pytest.mark.parametrize("module", ["roadmimic.envs", "roadmimic.agents", "roadmimic.bench.cli"])
def test_importing_any_package_pins_the_platform_before_numpy_and_torch_load(module):
    assert _platform_in_a_new_process(module) == numerics.PINNED


# the order imports start in: numerics must run (and pin) before numpy or torch is first asked for
ORDER = """
import sys
asked = []
class Record:
    def find_spec(self, name, path=None, target=None):
        asked.append(name)
sys.meta_path.insert(0, Record())
import {module}
import numpy, torch  # a package may load them lazily: then the pin is already done
first = {{name: asked.index(name) for name in ("numpy", "torch")}}
print(asked.index("roadmimic.core.numerics") < min(first.values()))
"""


@pytest.mark.parametrize("module", ["roadmimic.envs", "roadmimic.agents", "roadmimic.bench.cli"])
def test_the_pin_comes_before_numpy_and_torch_are_imported(module):
    # on a machine whose default kernels are the pinned ones, the platform alone cannot tell
    out = subprocess.run([sys.executable, "-c", ORDER.format(module=module)], check=True,
                         capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "True"


@pytest.mark.skipif(platform.machine() != "x86_64", reason="the pinned kernels are x86-64's")
def test_a_users_own_kernel_setting_is_kept_and_recorded():
    made = _platform_in_a_new_process("roadmimic.agents", MKL_CBWR="AUTO",
                                      OPENBLAS_CORETYPE="Nehalem")
    assert made["mkl_cbwr"] == "AUTO" and made["openblas_core"] == "Nehalem"
    assert made != numerics.PINNED


def test_training_leaves_nothing_in_the_temporary_directory(tmp_path):
    """torch makes its compiler's cache directory when an optimiser is built, unless told
    where (``numerics.pin``)."""
    clean = {k: v for k, v in os.environ.items() if k != "TORCHINDUCTOR_CACHE_DIR"}
    build = ("import roadmimic.agents, torch; "
             "torch.optim.Adam(torch.nn.Linear(3, 2).parameters())")
    subprocess.run([sys.executable, "-c", build], check=True, timeout=120,
                   env={**clean, "TMPDIR": str(tmp_path)})
    assert list(tmp_path.iterdir()) == []


def test_every_method_optimises_with_adams_fused_kernel():
    """torch's other Adam kernels take their square root from MKL's vector library, which rounds
    otherwise on Intel's and AMD's CPUs (``nets.adam``; tests/test_cross_cpu.py measures it under
    emulated CPUs); so no method builds an optimiser of its own."""
    import inspect
    import re
    from pathlib import Path

    import torch

    from roadmimic.agents import nets

    sources = Path(inspect.getfile(nets)).parent.rglob("*.py")
    own = [f"{p.name}:{n}" for p in sources if p.name != "nets.py"
           for n, line in enumerate(p.read_text().splitlines(), 1)
           if re.search(r"\boptim\.\w+\(", line)]
    assert own == []
    assert nets.adam([torch.zeros(1, requires_grad=True)]).defaults["fused"] is True


def test_numpy_counts_as_avx512_only_when_it_dispatches_to_an_avx512_target():
    # as numpy reports them on an AVX-512 machine (AMD EPYC, 2026-12-21): with the pin, the
    # targets are off while the CPU's single AVX-512 features stay reported
    targets = ["X86_V3", "X86_V4", "AVX512_ICL", "AVX512_SPR"]
    pinned = {"X86_V3": True, "AVX512F": True, "AVX512BW": True, "X86_V4": False,
              "AVX512_ICL": False, "AVX512_SPR": False}
    assert not numerics._dispatches_avx512(pinned, targets)
    assert numerics._dispatches_avx512({**pinned, "X86_V4": True}, targets)
    assert not numerics._dispatches_avx512({"X86_V3": True}, ["X86_V3"])  # an AVX2 machine


def _has_avx512() -> bool:
    import numpy as np
    return bool(np._core._multiarray_umath.__cpu_features__.get("AVX512F"))


@pytest.mark.skipif(platform.machine() != "x86_64" or not _has_avx512(),
                    reason="needs a CPU with AVX-512")
def test_on_an_avx512_machine_numpys_wide_loops_are_what_the_pin_turns_off():
    assert _platform_in_a_new_process("roadmimic.envs", NPY_DISABLE_CPU_FEATURES="")[
        "numpy_avx512"]
    assert not _platform_in_a_new_process("roadmimic.envs")["numpy_avx512"]

"""One numeric platform on every x86-64 machine, so that a run made on one reproduces on another.

numpy, OpenBLAS and torch pick their kernels for the CPU they run on, and the kernels round
differently: whether OpenBLAS's ``ddot`` fuses its multiply-adds depends on the kernel, which
moves highway-env's vehicles by the last bit and changes the demonstrations themselves; torch's
vectorised kernels and MKL's GEMM differ between CPU families, and PPO amplifies the last bit
into another policy (docs/architecture.md#determinism-across-machines has the measurements).
Each library has a switch that fixes its kernel choice, read when the library loads. ``pin`` sets
them, unless the user's environment already has, on import of this module, which every
``roadmimic`` package imports first; processes it spawns inherit them. ``platform`` reads back
what is in effect: a RunResult's provenance records it, and a run made on another platform is
made again (``bench.grid.resume.finished``).

The kernels: AVX2's everywhere (every x86-64 server CPU since 2013 has it), MKL's
"compatible" path (the one MKL keeps bitwise alike on non-Intel CPUs), numpy's dispatch without
its AVX-512 targets. Not covered: other architectures (ARM's kernels are its own).
"""

from __future__ import annotations

import functools
import os
import platform as _platform
import tempfile
from typing import Any

SETTINGS = {
    "OPENBLAS_CORETYPE": "Haswell",  # OpenBLAS's AVX2 kernels (numpy's BLAS)
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",  # numpy's AVX-512 loops
    "ATEN_CPU_CAPABILITY": "avx2",  # torch's vectorised kernels
    "MKL_CBWR": "COMPATIBLE",  # MKL's GEMM (torch's matmul) on any CPU
    "ONEDNN_MAX_CPU_ISA": "AVX2",  # oneDNN's, where torch uses it
}
# what ``platform`` reads under SETTINGS on x86-64
PINNED = {"machine": "x86_64", "openblas_core": "Haswell", "torch_capability": "AVX2",
          "mkl_cbwr": "COMPATIBLE", "numpy_avx512": False}


def pin() -> None:
    """Set every library's kernel switch that the environment does not set already. Effective
    for a library not yet loaded in this process, and for every process started from it.

    Also, as a switch read when torch loads its compiler (every optimiser does): torch's cache
    directory is the temporary directory itself, which exists, so torch makes no
    ``torchinductor_<user>`` there (roadmimic never compiles, so nothing is written in it)."""
    os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", tempfile.gettempdir())
    if _platform.machine() in ("x86_64", "AMD64"):
        for name, value in SETTINGS.items():
            os.environ.setdefault(name, value)


@functools.cache
def platform() -> dict[str, Any]:
    """The numeric platform in effect in this process (libraries it has not loaded are loaded;
    once loaded, a library keeps its kernels)."""
    import numpy as np
    import threadpoolctl
    import torch

    blas = [i for i in threadpoolctl.threadpool_info() if i.get("internal_api") == "openblas"
            and "numpy" in i.get("filepath", "")]
    umath = np._core._multiarray_umath
    wide = _dispatches_avx512(getattr(umath, "__cpu_features__", {}),
                              getattr(umath, "__cpu_dispatch__", []))
    return {"machine": _platform.machine(),
            "openblas_core": blas[0].get("architecture") if blas else None,
            "torch_capability": torch.backends.cpu.get_cpu_capability(),
            "mkl_cbwr": os.environ.get("MKL_CBWR"), "numpy_avx512": wide}


def _dispatches_avx512(features: dict[str, bool], targets: list[str]) -> bool:
    """Whether numpy dispatches to an AVX-512 loop: one of its AVX-512 targets is enabled.
    ``NPY_DISABLE_CPU_FEATURES`` turns off the targets (``X86_V4``, ``AVX512_ICL``...), while the
    CPU's single features (``AVX512F``...) stay reported as the hardware has them."""
    return any(features.get(t, False) for t in targets if t.startswith(("AVX512", "X86_V4")))


pin()

"""What a RunResult records of where it was made: the git commit (and whether the tree had
changes), package versions, the numeric platform and the dataset it learnt from."""

from __future__ import annotations

import importlib.metadata as importlib_metadata
import platform
import subprocess
from pathlib import Path
from typing import Any

from roadmimic.core import numerics
from roadmimic.data import datasets

# beside the simulators datasets record: what training and scoring depend on
TRAINING_PACKAGES = ("torch", "stable-baselines3", "scikit-learn", "scipy", "safetensors")
REPO = Path(__file__).resolve().parents[2]


def provenance(demos: Path | None = None) -> dict[str, Any]:
    """Git commit (and whether the tree had changes), package versions, the numeric platform,
    dataset checksums."""
    def git(*args: str) -> str:
        try:
            return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True,
                                  timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    commit = git("rev-parse", "HEAD") or "unknown"
    dirty = bool(git("status", "--porcelain", "--untracked-files=no")) if commit != "unknown" \
        else None
    packages = datasets.package_versions()
    for name in TRAINING_PACKAGES:
        try:
            packages[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            packages[name] = "not installed"
    out: dict[str, Any] = {"git_commit": commit, "git_dirty": dirty, "packages": packages,
                           "python": platform.python_version(), "numerics": numerics.platform()}
    if demos is not None:
        meta = datasets.read_metadata(demos)
        out["dataset_sha256"] = {name: f["sha256"] for name, f in meta["files"].items()}
        out["dataset_seeds"] = {"seed": meta["seed"], "episode_seeds": meta["episode_seeds"]}
    return out

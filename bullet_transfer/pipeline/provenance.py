"""What produced an artifact: seed, config hash, package versions and git commit."""

from __future__ import annotations

import platform
import subprocess
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import Any

from bullet_transfer.config import Config

PACKAGES = ("bullet-transfer", "pybullet", "torch", "gymnasium", "numpy", "matplotlib")


@lru_cache(maxsize=1)
def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


@lru_cache(maxsize=1)
def git_commit() -> str:
    repo = Path(__file__).resolve().parents[2]
    try:
        proc = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"
    if proc.returncode != 0:
        return "unknown"
    dirty = subprocess.run(["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True, timeout=5).stdout.strip()
    return proc.stdout.strip() + ("-dirty" if dirty else "")


@lru_cache(maxsize=1)
def cpu_model() -> str:
    """The CPU's model name. Part of provenance because torch's CPU kernels round differently
    on different CPU types, so one seed's numbers are reproducible per CPU type (seen: 1.48M
    pretraining env steps on an Intel Xeon, 1.69M on an AMD EPYC, same seed and config)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def provenance(cfg: Config, seed: int | None = None) -> dict[str, Any]:
    return {"config_name": cfg.name, "config_hash": cfg.hash(), "seed": seed,
            "packages": package_versions(), "git_commit": git_commit(), "platform": platform.platform(),
            "cpu": cpu_model()}

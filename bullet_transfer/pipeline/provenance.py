"""What produced an artifact: seed, config hash, package versions and the git checkout."""

from __future__ import annotations

import os
import platform
import subprocess
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import Any

from bullet_transfer.config import Config
from bullet_transfer.pipeline.layout import LAYOUT_VERSION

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


# The installed package's folder: in an editable install (or a run from the source tree) a
# git checkout; after a plain ``pip install .`` site-packages, which is none.
PACKAGE_DIR = Path(__file__).resolve().parents[1]
NO_CHECKOUT = "no git checkout (neither the working directory nor the package folder is in one)"


def _git(folder: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", "-C", str(folder), *args], capture_output=True, text=True, timeout=5)


@lru_cache(maxsize=8)
def _git_state(cwd: str, package_dir: str) -> tuple[tuple[str, Any], ...]:
    try:
        for where, folder in (("working directory", Path(cwd)), ("package directory", Path(package_dir))):
            head = _git(folder, "rev-parse", "HEAD")
            if head.returncode == 0 and head.stdout.strip():
                dirty = _git(folder, "status", "--porcelain", "--untracked-files=no")
                return (("git_commit", head.stdout.strip()),
                        ("git_dirty", bool(dirty.stdout.strip()) if dirty.returncode == 0 else None),
                        ("git_source", where))
    except FileNotFoundError:
        return ("git_commit", None), ("git_dirty", None), ("git_note", "git is not installed")
    except (OSError, subprocess.TimeoutExpired) as exc:
        return ("git_commit", None), ("git_dirty", None), ("git_note", f"git failed: {type(exc).__name__}")
    return ("git_commit", None), ("git_dirty", None), ("git_note", NO_CHECKOUT)


def git_state() -> dict[str, Any]:
    """The git checkout the command runs from: the current working directory's, else the
    package folder's (an editable install). ``git_commit`` (HEAD), ``git_dirty`` (tracked
    files modified) and ``git_source`` (which of the two); with neither a checkout,
    ``git_commit`` and ``git_dirty`` are None and ``git_note`` says why."""
    return dict(_git_state(os.getcwd(), str(PACKAGE_DIR)))


def git_commit() -> str:
    """One line for people: the commit with ``-dirty`` when modified, or why there is none."""
    return describe_git(git_state())


def describe_git(prov: Any) -> str:
    """A provenance's git fields as one line (older records held one string)."""
    if not isinstance(prov, dict):
        return "unknown"
    commit = prov.get("git_commit")
    if not commit:
        return str(prov.get("git_note") or "unknown")
    return f"{commit}{'-dirty' if prov.get('git_dirty') else ''}"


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


def provenance(cfg: Config, seed: int | None = None, stage: str | None = None) -> dict[str, Any]:
    """What produced an artifact (``stage`` and the layout version only for a stage's artifacts;
    checked on read by pipeline/validate.py)."""
    where = {} if stage is None else {"stage": stage, "layout_version": LAYOUT_VERSION}
    return {"config_name": cfg.name, "config_hash": cfg.hash(), "seed": seed, **where,
            "packages": package_versions(), **git_state(), "platform": platform.platform(),
            "cpu": cpu_model()}

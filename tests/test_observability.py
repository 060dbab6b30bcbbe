"""What a user watches and records: provenance's git checkout, TensorBoard event files, live
per-seed progress with several workers, and the report's profile x task matrix (issue #17)."""

from __future__ import annotations

import subprocess

import pytest

from bullet_transfer.config import load_config
from bullet_transfer.pipeline import provenance as P


# --------------------------------------------------------------------------- provenance
def _git(path, *args):
    subprocess.run(["git", "-C", str(path), *args], check=True, capture_output=True)


def test_provenance_records_the_checkout_the_command_runs_from(tmp_path, monkeypatch):
    repo = tmp_path / "checkout"
    repo.mkdir()
    _git(repo, "init", "-q")
    (repo / "f.txt").write_text("a\n")
    _git(repo, "add", "f.txt")
    _git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "one")
    head = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    monkeypatch.setattr(P, "PACKAGE_DIR", tmp_path / "site-packages")  # as after a plain pip install .
    monkeypatch.chdir(repo)
    prov = P.provenance(load_config("smoke"), seed=0)
    assert (prov["git_commit"], prov["git_dirty"], prov["git_source"]) == (head, False, "working directory")
    assert "git_note" not in prov
    (repo / "f.txt").write_text("b\n")
    P._git_state.cache_clear()
    assert P.git_state()["git_dirty"] is True and P.git_commit() == f"{head}-dirty"


def test_provenance_says_plainly_when_there_is_no_checkout(tmp_path, monkeypatch):
    monkeypatch.setattr(P, "PACKAGE_DIR", tmp_path / "site-packages")
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path))
    monkeypatch.chdir(tmp_path)
    prov = P.provenance(load_config("smoke"), seed=0)
    assert prov["git_commit"] is None and prov["git_dirty"] is None
    assert prov["git_note"] == "not run from a git checkout"
    assert P.git_commit() == "not run from a git checkout"
    assert P.describe_git({"git_commit": "abc"}) == "abc" and P.describe_git(None) == "unknown"

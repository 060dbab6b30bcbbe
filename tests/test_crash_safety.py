"""Crash safety: a real ``bullet-transfer run`` SIGKILLed at several stages, then rerun, ends
with the numbers of an uninterrupted run; every artifact a kill leaves behind is complete;
a non-finite value in training stops it with NonFiniteError and leaves the last good checkpoint.

(SIGKILL in the middle of pretraining alone, via ``bullet-transfer pretrain --resume``, is
covered by tests/test_pipeline.py.)"""

from __future__ import annotations

import csv
import dataclasses
import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
import yaml

from bullet_transfer.config import load_config, with_overrides
from bullet_transfer.adapt.estimator import load_estimator
from bullet_transfer.learn.checkpoint import load_embedding, load_payload

CLI = [sys.executable, "-m", "bullet_transfer.cli"]
EPISODES = "evaluation.episodes_per_cell=8"
TIMING_COLUMNS = {"wall_seconds", "sim_seconds", "update_seconds"}


def _run_cmd(out: Path) -> list[str]:
    return [*CLI, "run", "smoke", "--out", str(out), "--quiet", "--set", EPISODES]


@pytest.fixture(scope="module")
def reference(shared_smoke_run) -> Path:
    """The uninterrupted run of _run_cmd's settings (tests/conftest.py runs it once per session)."""
    expected = with_overrides(load_config("smoke"), {"evaluation.episodes_per_cell": 8}).hash()
    assert json.loads((shared_smoke_run / "run.json").read_text())["config_hash"] == expected, EPISODES
    return shared_smoke_run


# ----------------------------------------------------------------------------- what is compared
def _metrics(run: Path) -> list[dict[str, str]]:
    with open(run / "seed_0" / "metrics.csv", newline="") as fh:
        return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in csv.DictReader(fh)]


def _results(run: Path) -> dict:
    summary = json.loads((run / "seed_0" / "evaluation" / "summary.json").read_text())
    transfer = json.loads((run / "seed_0" / "transfer" / "new" / "result.json").read_text())
    return {"pretrain_success": summary["pretrain_success"],
            "transfer_new_success": summary["transfer_new_success"],
            "env_steps": transfer["env_steps"], "z_e": transfer["z_e"]}


# ----------------------------------------------------------------------------- artifact integrity
STRAY_PREFIXES = (".lock", ".write-test.")


def _check_complete(path: Path) -> None:
    """Raise if ``path`` is a truncated / half-written artifact."""
    suffix = path.suffix
    if suffix == ".json":
        json.loads(path.read_text())
    elif suffix == ".npz":
        with np.load(path) as z:
            assert z.files
            for k in z.files:
                z[k]
    elif path.name == "checkpoint.pt":
        payload = load_payload(path)
        assert payload["iteration"] >= 1
    elif path.name == "embedding.pt":
        load_embedding(path)
    elif path.name == "estimator.pt":
        load_estimator(path)
    elif suffix == ".csv":
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
        assert rows and rows[0], "empty csv"
        assert all(len(r) == len(rows[0]) for r in rows), "ragged csv (cut mid-row?)"
        assert path.read_bytes().endswith(b"\n")
    elif suffix == ".yaml":
        assert isinstance(yaml.safe_load(path.read_text()), dict)
    elif suffix == ".png":
        data = path.read_bytes()
        assert data.startswith(b"\x89PNG\r\n\x1a\n") and data.endswith(b"IEND\xaeB`\x82")
    elif suffix == ".gif":  # the rollout animation: header, trailer, and every frame decodes
        from PIL import Image, ImageSequence

        data = path.read_bytes()
        assert data.startswith(b"GIF89a") and data.endswith(b";")
        with Image.open(path) as im:
            assert all(frame.load() is not None for frame in ImageSequence.Iterator(im))
    elif suffix == ".html":
        assert path.read_text().rstrip().endswith("</html>")
    else:
        raise AssertionError(f"unexpected artifact {path}: add a completeness check for it")


def _check_folder(run: Path) -> list[str]:
    """Every artifact (figures/.hashes.json included) is complete; only the lock and
    ``.*.tmp`` files are skipped."""
    seen = []
    for path in sorted(p for p in run.rglob("*") if p.is_file()):
        if path.name.startswith(".") and (path.name.endswith(".tmp") or path.name.startswith(STRAY_PREFIXES)):
            continue  # the lock, and temporary files a kill mid-write leaves (never read)
        _check_complete(path)
        seen.append(str(path.relative_to(run)))
    return seen


# ----------------------------------------------------------------------------- kill and rerun
KILL_POINTS = {
    # name: (file whose appearance triggers the kill, stage being killed)
    "pretraining": ("seed_0/checkpoint.pt", "pretrain"),
    "after-estimator": ("seed_0/estimator.pt", "estimator/transfer"),
    "after-transfer": ("seed_0/transfer/new/result.json", "transfer/evaluate"),
    "after-evaluation": ("seed_0/evaluation/cells.npz", "evaluate/identify"),
    "report": ("figures/<first figure of the reference run>", "report"),
}


def _kill_when(out: Path, trigger: str, timeout: float = 120.0) -> None:
    proc = subprocess.Popen(_run_cmd(out), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    target = out / trigger
    deadline = time.time() + timeout
    try:
        while not target.exists():
            if proc.poll() is not None:
                raise AssertionError(f"run ended (rc {proc.returncode}) before {trigger} appeared: "
                                     f"{proc.stderr.read().decode()[-2000:]}")
            assert time.time() < deadline, f"{trigger} never appeared"
            time.sleep(0.002)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
    # -9: really killed. 0 would mean the run had already finished, and the test proves nothing.
    assert proc.returncode == -signal.SIGKILL, proc.returncode


@pytest.fixture(scope="module")
def figure_name(reference) -> str:
    """A figure the report draws (the trigger of the 'report' kill point)."""
    pngs = sorted(p.name for p in (reference / "figures").glob("*.png"))
    assert pngs
    return pngs[0]


@pytest.fixture(scope="module")
def killed_at_every_point(tmp_path_factory, figure_name) -> tuple[Path, dict[str, tuple[str, list[str]]], Any]:
    """One folder SIGKILLed at each kill point in stage order, each kill in a rerun of what the
    previous kill left (the first in a fresh run), with stray temporary files planted before
    every rerun, then rerun to the end. Every kill is of a real run at its stage, and the last
    rerun must still end with the numbers of an uninterrupted run: one chain of runs serves
    every point (a run from scratch per point repeated the stages before it, 5 times).
    Returns (folder, {point: (trigger, the files the kill left)}, the last rerun)."""
    out = tmp_path_factory.mktemp("killed") / "run"
    left = {}
    for point, (trigger, _stage) in KILL_POINTS.items():
        if point == "report":
            trigger = f"figures/{figure_name}"
        assert not (out / trigger).exists(), f"{trigger} was there before the run killed at {point}"
        _kill_when(out, trigger)
        left[point] = (trigger, _check_folder(out))
        # Stray temporary files (as a kill mid-write leaves them) must never be read on the rerun.
        for victim in ("seed_0/checkpoint.pt", trigger):
            p = out / victim
            (p.parent / f".{p.name}.deadbeef.tmp").write_bytes(b"\x00garbage, half a file")
    last = subprocess.run(_run_cmd(out), capture_output=True, text=True, timeout=300)
    return out, left, last


@pytest.mark.parametrize("point", list(KILL_POINTS))
def test_sigkill_then_rerun_matches_uninterrupted_run(reference, killed_at_every_point, point):
    out, left, last = killed_at_every_point
    trigger, files = left[point]
    assert trigger in files  # the kill came after its stage wrote the trigger, and left it whole
    assert last.returncode == 0, last.stderr
    _check_folder(out)
    assert _metrics(out) == _metrics(reference)
    assert _results(out) == _results(reference)
    assert (out / "index.html").exists()
    stages = json.loads((out / "run.json").read_text())["stages"]
    assert set(stages) == set(json.loads((reference / "run.json").read_text())["stages"])


def test_reference_folder_is_complete(reference):
    left = _check_folder(reference)
    assert "seed_0/checkpoint.pt" in left and "index.html" in left
    assert load_payload(reference / "seed_0" / "checkpoint.pt")["finished"] is True


# ----------------------------------------------------------------------------- numerical guard
@pytest.fixture
def smoke():
    return with_overrides(load_config("smoke"), {"learner.max_env_steps": 768 * 6})


@pytest.mark.parametrize("net", ["policy", "critic"])
def test_nan_weight_raises_non_finite_error_naming_the_iteration(smoke, net):
    from bullet_transfer.learn.ppo import NonFiniteError, Trainer
    from bullet_transfer.core.seeds import seed_everything

    trainer = Trainer(smoke, 0, seed_everything(0, smoke.learner.torch_threads))
    try:
        trainer.iterate()
        with torch.no_grad():
            next(getattr(trainer.model, net).parameters()).view(-1)[0] = float("nan")
        with pytest.raises(NonFiniteError, match="iteration 2"):
            trainer.iterate()
    finally:
        trainer.close()


def test_non_finite_reward_stops_pretraining_and_keeps_last_good_checkpoint(tmp_path, smoke, monkeypatch):
    from bullet_transfer.learn import ppo
    from bullet_transfer.pipeline.pretrain import pretrain_run

    real, calls = ppo.run_episodes, []

    def poisoned(*args, **kwargs):
        ro = real(*args, **kwargs)
        calls.append(1)
        if len(calls) == 3:  # the rollout of iteration 3
            rewards = ro.rewards.clone()
            rewards[0, 0] = float("nan")
            ro = dataclasses.replace(ro, rewards=rewards)
        return ro

    monkeypatch.setattr(ppo, "run_episodes", poisoned)
    with pytest.raises(ppo.NonFiniteError, match=r"iteration 3: reward is not finite"):
        pretrain_run(smoke, tmp_path, seed=0, progress=False)
    payload = load_payload(tmp_path / "checkpoint.pt")
    assert payload["iteration"] == 2 and payload["finished"] is False
    assert all(torch.isfinite(v).all() for v in payload["model"].values())
    with open(tmp_path / "metrics.csv", newline="") as fh:
        assert [int(r["iteration"]) for r in csv.DictReader(fh)] == [1, 2]
    _check_folder(tmp_path)


def _descendants(pid: int) -> list[int]:
    """Children, theirs and so on: the pool's workers are the fork server's children."""
    kids = []
    try:
        for task in Path(f"/proc/{pid}/task").iterdir():
            kids += [int(k) for k in (task / "children").read_text().split()]
    except FileNotFoundError:  # it exited while being read
        pass
    return kids + [d for k in kids for d in _descendants(k)]


def _alive(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False
    return "\nState:\tZ" not in status  # a zombie waiting to be reaped has stopped running


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="needs /proc and PR_SET_PDEATHSIG")
def test_sigkilled_parallel_run_leaves_no_worker_behind_and_reruns(tmp_path, reference):
    out = tmp_path / "run"
    cmd = [*_run_cmd(out), "--seeds", "0,1", "--workers", "2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (out / "seed_0" / "checkpoint.pt").exists():
        assert proc.poll() is None and time.time() < deadline, proc.stderr.read() if proc.poll() else "timeout"
        time.sleep(0.05)
    workers = [k for k in _descendants(proc.pid) if "python" in Path(f"/proc/{k}/cmdline").read_text()]
    assert len(workers) >= 2, "the run should have started worker processes"
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(timeout=30) == -9
    deadline = time.time() + 10
    while any(_alive(w) for w in workers) and time.time() < deadline:
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers), "a worker outlived the killed run"
    rerun = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    assert _metrics(out) == _metrics(reference)  # seed 0, as one uninterrupted single-seed run
    _check_folder(out)

"""Simulation workers: physics workers (sim/parallel.py), evaluation workers
(learn/eval_workers.py) and stages aside (run/overlap.py). The same numbers with or without
them, clear errors, no process left behind."""

from __future__ import annotations

import hashlib
import json
import os
import signal

import numpy as np
import pytest

from bullet_transfer.cli import main
from bullet_transfer.config import load_config
from bullet_transfer.core.seeds import seed_everything
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.core.processes import helper_running, stop_helper
from bullet_transfer.learn import eval_workers
from bullet_transfer.learn.evaluate import evaluate_cells
from bullet_transfer.learn.latents import cell_latents
from bullet_transfer.learn.ppo import Trainer, pretraining_model
from bullet_transfer.pipeline.stages import Stage
from bullet_transfer.run.overlap import can_overlap
from bullet_transfer.run.runner import Runner
from bullet_transfer.sim import parallel


@pytest.fixture
def workers():
    """Physics and evaluation workers on for one test; off afterwards."""
    def use(n: int) -> None:
        parallel.set_physics_workers(n)
        eval_workers.set_eval_workers(min(n, 1))
    yield use
    parallel.set_physics_workers(0)
    eval_workers.set_eval_workers(0)


def _episodes(cfg, profiles, n_steps=45, seed=3) -> str:
    """A digest of every obs, reward and info of ``n_steps`` random steps with resets."""
    batch = NavBatch(cfg, profiles, rng=np.random.default_rng(seed))
    h = hashlib.sha256()
    try:
        actions = np.random.default_rng(seed + 1).uniform(-1.2, 1.2, (n_steps, len(profiles), 2))
        h.update(batch.reset(np.arange(len(profiles)) % len(cfg.tasks)).tobytes())
        for t in range(n_steps):
            if t == 20:  # a partial reset: only some clients' robots restart
                h.update(batch.reset(np.zeros(10, dtype=np.int64), slots=np.arange(0, 200, 20)).tobytes())
            obs, reward, _, info = batch.step(actions[t])
            h.update(obs.tobytes() + reward.tobytes())
            for key in sorted(info):
                h.update(np.asarray(info[key]).tobytes())
    finally:
        batch.close()
    return h.hexdigest()


def test_mixed_drive_batch_is_bit_identical_with_workers(workers):
    cfg = load_config("mixed")
    profiles = [cfg.pretrain_profiles[i % len(cfg.pretrain_profiles)] for i in range(200)]
    here = _episodes(cfg, profiles)
    for n in (1, 2):
        workers(n)
        batch = NavBatch(cfg, profiles)
        assert batch._remote_parts, "expected some clients in workers"
        batch.close()
        assert _episodes(cfg, profiles) == here, f"{n} physics workers changed the rollout"


def test_training_and_evaluation_are_bit_identical_with_workers(workers):
    cfg = load_config("paper")

    def digest() -> str:
        trainer = Trainer(cfg, 0, seed_everything(0, 1))
        try:
            rows = [trainer.iterate() for _ in range(2)]
            rates = trainer.evaluate(20, seed=5)
            params = b"".join(p.detach().numpy().tobytes() for p in trainer.model.parameters())
            return hashlib.sha256(params + rates.tobytes() + repr([r["train_success_mean"] for r in rows]).encode()
                                  ).hexdigest()
        finally:
            trainer.close()

    here = digest()
    workers(1)
    eval_workers.prewarm()  # up: the worker takes even this small evaluation's jobs
    assert eval_workers.split(4, env_steps=1) == [1, 3]
    assert digest() == here


def test_evaluation_jobs_in_the_worker_equal_those_run_here(workers):
    cfg = load_config("paper")
    model = pretraining_model(cfg)
    latents = cell_latents(model, len(cfg.pretrain.tasks))
    args = (model, cfg, list(cfg.pretrain.tasks), list(cfg.pretrain_profiles), latents, 12, 7)
    here = evaluate_cells(*args, keep_paths=2)
    workers(1)
    eval_workers.prewarm()
    there = evaluate_cells(*args, keep_paths=2)
    assert np.array_equal(here.success, there.success) and np.array_equal(here.final_distance, there.final_distance)
    assert here.true_paths.keys() == there.true_paths.keys()
    assert all(np.array_equal(here.true_paths[k], there.true_paths[k]) for k in here.true_paths)
    assert all(np.array_equal(here.observed_paths[k], there.observed_paths[k]) for k in here.observed_paths)


def test_small_evaluations_do_not_start_the_worker(workers):
    stop_helper()
    workers(1)
    assert eval_workers.split(4, env_steps=1_000) == []        # not worth the imports
    assert eval_workers.split(4, env_steps=400_000) == [1, 3]  # this process keeps 0 and 2
    assert eval_workers.split(1, env_steps=400_000) == []
    assert not helper_running()


def test_placement_keeps_clients_here_without_workers_and_shares_them_with():
    assert parallel.place_worlds(4) == [None] * 4  # the default: no workers
    try:
        parallel.set_physics_workers(1)
        assert parallel.place_worlds(1) == [None]       # one client: nothing to share
        assert parallel.place_worlds(4) == [None, 0, None, 0]  # dealt in turn: each drive's clients split
        assert parallel.place_worlds(7).count(None) == 4
        parallel.set_physics_workers(3)
        assert parallel.place_worlds(2) == [None, 0]    # never more workers than clients - 1
    finally:
        parallel.set_physics_workers(0)
    with pytest.raises(ValueError, match="physics workers must be >= 0"):
        parallel.set_physics_workers(-1)


def test_a_worker_error_is_raised_here_with_its_message(workers):
    workers(1)
    with pytest.raises(parallel.PhysicsWorkerError, match="unknown drive 'hovercraft'"):
        parallel.RemoteGroup(0, [dict(drive="hovercraft", n=2, timestep=0.1, substeps=1, solver_iterations=10)])
    # the worker survives a failed request and serves the next one
    group = parallel.RemoteGroup(0, [dict(drive="holonomic", n=2, timestep=0.1, substeps=1, solver_iterations=10)])
    group.submit(np.ones((2, 2)))
    assert group.collect().shape == (2, 3)
    group.close()
    group.close()  # idempotent


def test_a_killed_worker_is_an_error_not_a_hang(workers):
    cfg = load_config("paper")
    workers(1)
    batch = NavBatch(cfg, [cfg.pretrain_profiles[0]] * 256, rng=np.random.default_rng(0))
    batch.reset(np.zeros(256, dtype=np.int64))
    batch.step(np.zeros((256, 2)))
    group, _ = batch._remote_parts[0]
    os.kill(group._worker.process.pid, signal.SIGKILL)
    group._worker.process.join(timeout=10)
    with pytest.raises(parallel.PhysicsWorkerError, match="physics worker physics-0 (died|is gone)"):
        batch.step(np.zeros((256, 2)))
    batch.close()
    parallel.shutdown()  # the dead worker is replaced on next use
    workers(1)
    assert _episodes(cfg, [cfg.pretrain_profiles[0]] * 200, n_steps=3)


def _stage(name, after=None, seed=0):
    return Stage(name, lambda: [], lambda: None, seed=seed, after=after)


def test_overlap_needs_two_stages_that_do_not_read_each_other():
    chain = [_stage("p", ()), _stage("e", ("p",)), _stage("t", ("p", "e")), _stage("i", ("p", "e", "t"))]
    assert not can_overlap(chain)
    paper = [_stage("p", ()), _stage("e", ("p",)), _stage("t", ("p",)), _stage("v", ("p", "t")),
             _stage("i", ("p", "e", "v")), _stage("report", None, seed=None)]
    assert can_overlap(paper)
    assert not can_overlap([_stage("a"), _stage("b")])  # no 'after': each reads every earlier one


def test_stages_aside_give_the_numbers_of_a_run_in_one_process(tmp_path, monkeypatch, workers):
    """The smoke run with its estimator aside, beside the transfer and the evaluation."""
    from bullet_transfer.run import runner

    plain = Runner(load_config("smoke"), tmp_path / "plain", progress=False).run()
    workers(1)
    monkeypatch.setattr(runner, "ASIDE_MIN_BUDGET", 0)
    seen = []
    monkeypatch.setattr(runner.AsideLane, "submit", _recording(runner.AsideLane.submit, seen))
    aside = Runner(load_config("smoke"), tmp_path / "aside", progress=False).run()
    assert seen == ["seed_0/estimator"]
    assert aside["stages"].keys() == plain["stages"].keys()
    summary = lambda run: _numbers(json.loads((tmp_path / run / "summary.json").read_text()))  # noqa: E731
    assert summary("aside") == summary("plain")


def _recording(submit, seen):
    def record(self, stage):
        seen.append(stage.name)
        return submit(self, stage)
    return record


def _numbers(d):
    if isinstance(d, dict):
        return {k: _numbers(v) for k, v in d.items()
                if "second" not in k and "wall" not in k and k not in ("provenance", "links", "generated_at")}
    return [_numbers(x) for x in d] if isinstance(d, list) else d


def test_a_stage_failing_aside_fails_the_run_and_is_not_recorded(tmp_path, monkeypatch, workers):
    from bullet_transfer.run import runner

    workers(1)
    monkeypatch.setattr(runner, "ASIDE_MIN_BUDGET", 0)
    monkeypatch.setattr(runner, "_run_seed_stages", _failing_stage)
    with pytest.raises(RuntimeError, match="estimator broke"):
        Runner(load_config("smoke"), tmp_path / "r", progress=False).run()
    record = json.loads((tmp_path / "r" / "run.json").read_text())
    assert "seed_0/estimator" not in record["stages"] and "seed_0/pretrain" in record["stages"]


def _failing_stage(*args, **kwargs):
    raise RuntimeError("estimator broke")


def test_cli_refuses_a_negative_worker_count(capsys, monkeypatch, tmp_path):
    assert main(["pretrain", "smoke", "--out", str(tmp_path / "r"), "--sim-workers", "-1"]) == 2
    assert "--sim-workers -1: must be at least 0" in capsys.readouterr().err
    monkeypatch.setenv("BULLET_TRANSFER_SIM_WORKERS", "two")
    assert main(["pretrain", "smoke", "--out", str(tmp_path / "r")]) == 2
    assert "BULLET_TRANSFER_SIM_WORKERS='two'" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()

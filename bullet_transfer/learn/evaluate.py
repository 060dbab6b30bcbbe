"""Evaluation of a policy on (task, hardware) cells: mean latents, deterministic actions.

Returns per-episode success and final distance for every cell, plus a few true/observed
trajectories per cell for the report. Randomness (sensor noise) comes from a generator seeded
per (seed, hardware), so an evaluation is a deterministic function of its arguments.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from bullet_transfer.config import Config, HardwareProfile
from bullet_transfer.core import seeds
from bullet_transfer.envs.correction import ObservationCorrection
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.learn import eval_workers
from bullet_transfer.learn.networks import ModelSpec, SkillModel
from bullet_transfer.learn.rollout import run_episodes
from bullet_transfer.sim.parallel import physics_workers


@dataclass
class CellResults:
    tasks: list[int]                  # config task indices (rows)
    hardware: list[str]               # profile names (columns)
    success: np.ndarray               # (T, E, episodes) bool
    final_distance: np.ndarray        # (T, E, episodes)
    true_paths: dict[tuple[int, str], np.ndarray] = field(default_factory=dict)      # (k, T+1, 2)
    observed_paths: dict[tuple[int, str], np.ndarray] = field(default_factory=dict)  # (k, T+1, 2)

    @property
    def success_rate(self) -> np.ndarray:
        return self.success.mean(-1)


class BatchPool:
    """Reuses loaded PyBullet bodies across evaluations (loading is the slow part)."""

    def __init__(self, cfg: Config):
        self.cfg = cfg
        self._batches: dict[tuple, NavBatch] = {}

    def get(self, profile: HardwareProfile, n: int) -> NavBatch:
        # One loaded body per drive type and URDF, and per physics placement (an evaluation
        # whose other profiles run in an evaluation worker keeps its physics here).
        key = (profile.drive, profile.body, n, physics_workers())
        if key not in self._batches:
            self._batches[key] = NavBatch(self.cfg, [profile] * n)
        batch = self._batches[key]
        batch.set_profiles(range(n), [profile] * n)
        return batch

    def close(self) -> None:
        for b in self._batches.values():
            b.close()
        self._batches.clear()


@dataclass(frozen=True)
class ProfileJob:
    """The episodes of one profile in an evaluation: ``episodes`` per task of ``tasks``, with
    latents ``latents[i]`` (numpy, float32) for task i; sensor noise from ``stream``. Jobs are
    independent of each other, so they may run in any process (learn/eval_workers.py)."""

    tasks: tuple[int, ...]
    profile: HardwareProfile
    latents: np.ndarray               # (len(tasks), z_dim)
    episodes: int
    stream: list[int]                 # seed of the profile's noise generator
    keep_paths: int = 0
    correction: ObservationCorrection | None = None   # the new robot's (transfer.adapter)


@dataclass
class ProfileResult:
    success: np.ndarray               # (len(tasks), episodes) bool
    final_distance: np.ndarray        # (len(tasks), episodes)
    true_paths: dict[int, np.ndarray]      # config task index -> (k, T+1, 2)
    observed_paths: dict[int, np.ndarray]


def evaluate_profile(model: SkillModel, cfg: Config, job: ProfileJob, pool: BatchPool) -> ProfileResult:
    """Run one job: all (task, episode) pairs in chunks of at most ``evaluation.max_batch``."""
    T, episodes = len(job.tasks), job.episodes
    success = np.zeros((T, episodes), dtype=bool)
    dist = np.zeros((T, episodes))
    res = ProfileResult(success, dist, {}, {})
    latents = torch.from_numpy(job.latents)
    pairs = np.repeat(np.arange(T), episodes)
    chunk = min(len(pairs), cfg.evaluation.max_batch)
    batch = pool.get(job.profile, chunk)
    for start in range(0, len(pairs), chunk):
        sel = pairs[start:start + chunk]
        k = len(sel)
        # Pad a short last chunk by repeating pairs; only the first k are recorded.
        padded = np.resize(sel, chunk)
        ro = run_episodes(model, batch, np.asarray(job.tasks)[padded], latents[padded], deterministic=True,
                          seed=job.stream if start == 0 else None, correction=job.correction)
        ep = np.arange(start, start + k) % episodes
        success[sel, ep] = ro.success[:k]
        dist[sel, ep] = ro.final_distance[:k]
        for ti in np.unique(sel):
            key = int(job.tasks[ti])
            idx = np.flatnonzero(sel == ti)
            have = len(res.true_paths.get(key, ()))
            take = idx[:max(0, job.keep_paths - have)]
            if len(take):
                new_true = ro.true_xy[:, take].transpose(1, 0, 2)
                new_obs = ro.observed_xy[:, take].transpose(1, 0, 2)
                res.true_paths[key] = np.concatenate([res.true_paths.get(key, new_true[:0]), new_true])
                res.observed_paths[key] = np.concatenate([res.observed_paths.get(key, new_obs[:0]), new_obs])
    return res


def evaluate_jobs(model: SkillModel, cfg: Config, jobs: Sequence[ProfileJob],
                  pool: BatchPool | None = None) -> list[ProfileResult]:
    """Every job's result, in order; with evaluation workers (learn/eval_workers.py) some jobs
    run there while this process runs the rest (same numbers either way)."""
    own_pool = pool is None
    pool = pool or BatchPool(cfg)
    try:
        remote, pending = eval_workers.submit(_run_in_worker, model, cfg, jobs)
        with eval_workers.local_lane(pending is not None):
            out = {i: evaluate_profile(model, cfg, jobs[i], pool) for i in range(len(jobs)) if i not in remote}
        if pending is not None:
            out.update(zip(remote, pending.result()))
        return [out[i] for i in range(len(jobs))]
    finally:
        if own_pool:
            pool.close()


_worker_pools: dict[str, BatchPool] = {}  # in an evaluation worker: config hash -> its bodies


def _run_in_worker(cfg: Config, spec: ModelSpec, weights: dict[str, np.ndarray],
                   jobs: Sequence[ProfileJob]) -> list[ProfileResult]:
    """An evaluation worker's task (learn/eval_workers.py): the model rebuilt from its weights,
    the jobs run on bodies kept loaded between calls for the same config."""
    model = SkillModel(spec)
    model.load_state_dict({k: torch.from_numpy(v) for k, v in weights.items()})
    model.requires_grad_(False)
    if cfg.hash() not in _worker_pools:
        for old in _worker_pools.values():
            old.close()
        _worker_pools.clear()
        _worker_pools[cfg.hash()] = BatchPool(cfg)
    return [evaluate_profile(model, cfg, job, _worker_pools[cfg.hash()]) for job in jobs]


def evaluate_cells(model: SkillModel, cfg: Config, tasks: Sequence[int], profiles: Sequence[HardwareProfile],
                   latents: torch.Tensor, episodes: int, seed: int, keep_paths: int = 0,
                   pool: BatchPool | None = None, correction: ObservationCorrection | None = None) -> CellResults:
    """Run ``episodes`` per cell; ``latents[i, j]`` is the full z for (tasks[i], profiles[j]).
    Episodes are stepped ``cfg.evaluation.max_batch`` at a time; profile j's noise comes from
    the stream ``seeds.profile_stream(seed, j)``. ``correction``: a new robot's (transfer.adapter),
    applied to every profile of this call; its offset is one (2,) for all slots."""
    if correction is not None and correction.offset is not None:  # numpy: a job may be pickled to a worker
        correction = correction.with_offset(torch.as_tensor(correction.offset).detach().numpy().reshape(2))
    jobs = [ProfileJob(tuple(int(t) for t in tasks), prof, latents[:, j].detach().numpy(), episodes,
                       seeds.profile_stream(seed, j), keep_paths, correction)
            for j, prof in enumerate(profiles)]
    results = evaluate_jobs(model, cfg, jobs, pool)
    res = CellResults(list(tasks), [p.name for p in profiles], np.stack([r.success for r in results], 1),
                      np.stack([r.final_distance for r in results], 1))
    for prof, r in zip(profiles, results):
        for t, paths in r.true_paths.items():
            res.true_paths[(t, prof.name)] = paths
            res.observed_paths[(t, prof.name)] = r.observed_paths[t]
    return res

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
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.learn.networks import SkillModel
from bullet_transfer.learn.reading import ReadingCorrection
from bullet_transfer.learn.rollout import run_episodes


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
        key = (profile.drive, profile.body, n)  # one loaded body per drive type and URDF
        if key not in self._batches:
            self._batches[key] = NavBatch(self.cfg, [profile] * n)
        batch = self._batches[key]
        batch.set_profiles(range(n), [profile] * n)
        return batch

    def close(self) -> None:
        for b in self._batches.values():
            b.close()
        self._batches.clear()


def evaluate_cells(model: SkillModel, cfg: Config, tasks: Sequence[int], profiles: Sequence[HardwareProfile],
                   latents: torch.Tensor, episodes: int, seed: int, keep_paths: int = 0,
                   pool: BatchPool | None = None, reading_offset: torch.Tensor | None = None,
                   reading_correction: ReadingCorrection | None = None) -> CellResults:
    """Run ``episodes`` per cell; ``latents[i, j]`` is the full z for (tasks[i], profiles[j]).
    Episodes are stepped ``cfg.evaluation.max_batch`` at a time; profile j's noise comes from
    the stream ``seeds.profile_stream(seed, j)``. ``reading_offset`` (2,): the calibration of a
    new robot (transfer.adapter), applied to every profile of this call, as is ``reading_correction``."""
    own_pool = pool is None
    pool = pool or BatchPool(cfg)
    T, E = len(tasks), len(profiles)
    success = np.zeros((T, E, episodes), dtype=bool)
    dist = np.zeros((T, E, episodes))
    res = CellResults(list(tasks), [p.name for p in profiles], success, dist)
    # All (task, episode) pairs of one profile, in chunks of at most max_slots episodes.
    pairs = np.repeat(np.arange(T), episodes)
    chunk = min(len(pairs), cfg.evaluation.max_batch)
    try:
        for j, prof in enumerate(profiles):
            batch = pool.get(prof, chunk)
            for start in range(0, len(pairs), chunk):
                sel = pairs[start:start + chunk]
                k = len(sel)
                # Pad a short last chunk by repeating pairs; only the first k are recorded.
                padded = np.resize(sel, chunk)
                z = latents[padded, j]
                ro = run_episodes(model, batch, np.asarray(tasks)[padded], z, deterministic=True,
                                  seed=seeds.profile_stream(seed, j) if start == 0 else None,
                                  reading_offset=None if reading_offset is None else reading_offset.expand(chunk, 2),
                                  reading_correction=reading_correction)
                ep = np.arange(start, start + k) % episodes
                success[sel, j, ep] = ro.success[:k]
                dist[sel, j, ep] = ro.final_distance[:k]
                for ti in np.unique(sel):
                    key = (int(tasks[ti]), prof.name)
                    idx = np.flatnonzero(sel == ti)
                    have = len(res.true_paths.get(key, ()))
                    take = idx[:max(0, keep_paths - have)]
                    if len(take):
                        new_true = ro.true_xy[:, take].transpose(1, 0, 2)
                        new_obs = ro.observed_xy[:, take].transpose(1, 0, 2)
                        res.true_paths[key] = np.concatenate([res.true_paths.get(key, new_true[:0]), new_true])
                        res.observed_paths[key] = np.concatenate([res.observed_paths.get(key, new_obs[:0]), new_obs])
    finally:
        if own_pool:
            pool.close()
    return res

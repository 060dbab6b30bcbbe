"""The batch one pretraining iteration rolls out: which grid cell each episode slot holds, its
embedding ids and one-hots, and the PyBullet batch with one robot per slot (learn/ppo.py's
Trainer and the lagged rollouts of learn/lagged.py build the same one)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from bullet_transfer.config import Config, HardwareProfile
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.learn.latents import embedding_ids
from bullet_transfer.learn.networks import ModelSpec

__all__ = ["TrainingGrid", "grid_slots"]


def grid_slots(n_tasks: int, n_hw: int, episodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Slot -> (task index, hardware index), every cell the same number of times."""
    cells = n_tasks * n_hw
    per_cell = max(1, -(-episodes // cells))
    slot = np.arange(cells * per_cell)
    return (slot // n_hw) % n_tasks, slot % n_hw


@dataclass
class TrainingGrid:
    """The batch one iteration rolls out: each slot's grid cell, embedding ids and one-hots,
    and the PyBullet env holding one robot per slot."""

    grid_task: torch.Tensor   # (B,) position of the slot's task in the grid
    grid_hw: torch.Tensor     # (B,) position of the slot's hardware in the grid
    task_idx: torch.Tensor    # (B,) task embedding id
    hw_idx: torch.Tensor      # (B,) hardware embedding id
    cell: torch.Tensor        # (B,) cell number, task-major
    env_task_ids: np.ndarray  # (B,) config task index handed to the env
    task_onehot: torch.Tensor
    hw_onehot: torch.Tensor
    batch: NavBatch

    @classmethod
    def build(cls, cfg: Config, spec: ModelSpec, rng: np.random.Generator, grid_task: np.ndarray,
              grid_hw: np.ndarray, cell: np.ndarray, profiles: Sequence[HardwareProfile]) -> "TrainingGrid":
        """Slots at grid positions (``grid_task``, ``grid_hw``), grouped by ``cell`` for the
        per-cell normalisations, robots ``profiles`` (one per slot)."""
        gt, gh = torch.from_numpy(np.asarray(grid_task)), torch.from_numpy(np.asarray(grid_hw))
        task_idx, hw_idx = embedding_ids(spec, gt, gh)
        return cls(gt, gh, task_idx, hw_idx, torch.from_numpy(np.asarray(cell)),
                   np.array(cfg.pretrain.tasks)[np.asarray(grid_task)],
                   nn.functional.one_hot(gt, spec.grid_tasks).float(),
                   nn.functional.one_hot(gh, spec.grid_hardware).float(),
                   NavBatch(cfg, list(profiles), rng=rng))

    @classmethod
    def pretraining(cls, cfg: Config, spec: ModelSpec, rng: np.random.Generator) -> "TrainingGrid":
        """The config's whole grid, balanced: ``learner.episodes_per_iter`` slots or a few more."""
        n_hw = len(cfg.pretrain.hardware)
        tasks, hws = grid_slots(len(cfg.pretrain.tasks), n_hw, cfg.learner.episodes_per_iter)
        return cls.build(cfg, spec, rng, tasks, hws, tasks * n_hw + hws, [cfg.pretrain_profiles[h] for h in hws])

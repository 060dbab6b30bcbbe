"""The metrics row of one training iteration (a line of metrics.csv) and its column names.

Column names are built here only; the report reads them back through the same functions.
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np
import torch


# Columns every pretraining row has (the stopping rule adds the EVAL_* ones when it evaluates).
ENV_STEPS = "env_steps"
TRAIN_SUCCESS_MEAN = "train_success_mean"
EVAL_SUCCESS_MIN = "eval_success_min"    # worst cell of the stopping rule's screen
EVAL_SUCCESS_MEAN = "eval_success_mean"


def train_success_column(task_pos: int, hw_pos: int) -> str:
    """Training success of grid cell (task position, hardware position)."""
    return f"train_success_t{task_pos}_h{hw_pos}"


def embedding_columns(kind: str, index: int, dim: int) -> tuple[str, str]:
    """(mean, std) columns of dimension ``dim`` of embedding id ``index``; kind: task | hw."""
    return f"{kind}{index}_mean{dim}", f"{kind}{index}_std{dim}"


# TensorBoard namespaces of the columns (pipeline/tensorboard.py writes a row under these tags).
TRAIN_COLUMNS = ("iteration", "wall_seconds", "sim_seconds", "update_seconds")
_TRAIN_SUCCESS = re.compile(r"train_success_(t\d+_h\d+|mean)$")
_EMBEDDING = re.compile(r"(task|hw)(\d+)_(mean|std)(\d+)$")


def tensorboard_tag(column: str) -> str | None:
    """The namespaced TensorBoard tag of a metrics.csv column: ``train/`` (counters, timing,
    training success per cell), ``eval/`` (the stopping rule's columns), ``embedding/`` (every
    embedding's mean and std per dimension), ``losses/`` (the update's statistics). None for
    the env-step counter, which is every scalar's step."""
    if column == ENV_STEPS:
        return None
    if column in TRAIN_COLUMNS:
        return f"train/{column}"
    if m := _TRAIN_SUCCESS.match(column):
        return f"train/success_{m.group(1)}"
    if column == "solved" or column.startswith("eval_"):
        return f"eval/{column.removeprefix('eval_')}"
    if m := _EMBEDDING.match(column):
        kind, index, stat, dim = m.groups()
        return f"embedding/{kind}{index}/{stat}{dim}"
    return f"losses/{column}"


def iteration_row(trainer: Any, ro: Any, stats: dict[str, Any], sim: float, update: float) -> dict[str, Any]:
    """Counters, timing, training success per cell, the update's statistics and every
    embedding's mean and std after ``trainer``'s latest iteration (rollout ``ro``)."""
    m, cell = trainer.model, trainer.grid.cell
    row: dict[str, Any] = {"iteration": trainer.iteration, ENV_STEPS: trainer.env_steps,
                           "wall_seconds": round(trainer.wall_seconds, 3), "sim_seconds": round(sim, 3),
                           "update_seconds": round(update, 3)}
    succ = torch.from_numpy(ro.success.astype(np.float32))
    for c in range(int(cell.max()) + 1):
        t, h = divmod(c, m.spec.grid_hardware)
        row[train_success_column(t, h)] = round(float(succ[cell == c].mean()), 4)
    row[TRAIN_SUCCESS_MEAN] = round(float(succ.mean()), 4)
    row.update({k: round(v, 6) for k, v in stats.items()})
    for name, emb in (("task", m.task_embedding), ("hw", m.hw_embedding)):
        for i in range(emb.mean.shape[0]):
            for d in range(emb.mean.shape[1]):
                mean_col, std_col = embedding_columns(name, i, d)
                row[mean_col] = round(emb.mean[i, d].item(), 5)
                row[std_col] = round(emb.log_std[i, d].exp().item(), 5)
    return row

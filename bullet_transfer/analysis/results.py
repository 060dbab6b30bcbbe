"""Typed results of a run, as :func:`bullet_transfer.analysis.aggregate.aggregate_run` returns them.

Matrices are nested lists of floats (rows: tasks of the pretraining grid, columns: hardware),
not arrays, so that ``summary.json`` is written from these objects as they are. ``to_dict``
gives the layout the aggregate had before these types existed; ``summary.json``'s
``transfer`` and ``claims`` entries are exactly that layout.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

__all__ = ["CellMatrix", "Claim", "EmbeddingSeparation", "FinalDistance", "PretrainSection", "RunResults",
           "ScoreAggregate", "TransferSection"]

Matrix = list[list[float]]


@dataclass(frozen=True)
class CellMatrix:
    """Success rate per cell with its bootstrap CI: three (tasks, hardware) matrices."""

    rate: Matrix
    low: Matrix
    high: Matrix

    def cell(self, task_pos: int, hw_pos: int) -> tuple[float, float, float]:
        """(rate, low, high) of one cell."""
        return self.rate[task_pos][hw_pos], self.low[task_pos][hw_pos], self.high[task_pos][hw_pos]


@dataclass(frozen=True)
class Claim:
    """One of the paper's claims checked on this run. ``low``/``high``: the value's CI, None
    where the value is a minimum or a count with no interval."""

    claim: str
    value: float
    low: float | None
    high: float | None
    passed: bool
    detail: str


@dataclass(frozen=True)
class EmbeddingSeparation:
    """Smallest separation margin over pairs of ids, per embedding, of one seed."""

    task: float
    hw: float


@dataclass(frozen=True)
class FinalDistance:
    """Distance to the goal at the end of an episode, over seeds and episodes, per cell."""

    mean: Matrix
    median: Matrix
    p90: Matrix


@dataclass(frozen=True)
class ScoreAggregate:
    """Mean and IQM over the (seeds x cells) score matrix, with stratified-bootstrap CIs."""

    mean: float
    mean_low: float
    mean_high: float
    iqm: float
    iqm_low: float
    iqm_high: float


@dataclass(frozen=True)
class PretrainSection:
    """Success on the pretraining grid."""

    success: CellMatrix
    per_seed: list[Matrix]                  # (seeds, tasks, hardware) success rate
    final_distance: FinalDistance
    aggregate: ScoreAggregate

    def to_dict(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self.success), "per_seed": self.per_seed,
                "final_distance": dataclasses.asdict(self.final_distance),
                "aggregate": dataclasses.asdict(self.aggregate)}


@dataclass(frozen=True)
class TransferSection:
    """Success per task under one transferred profile (a single hardware column)."""

    hardware: str
    trained_task: int
    success: CellMatrix                     # (tasks, 1)
    per_seed: Matrix                        # (seeds, tasks)
    final_distance_mean: list[float]        # per task
    env_steps: list[int]                    # per seed: the transfer's cost
    distance_to_pretrained: list[dict[str, float]]  # per seed: z_e to each pretrained profile
    nearest: list[str]                      # per seed: the pretrained profile z_e is nearest to

    def to_dict(self) -> dict[str, Any]:
        """The flat layout of summary.json's ``transfer`` entry."""
        return {"hardware": self.hardware, "trained_task": self.trained_task, **dataclasses.asdict(self.success),
                "per_seed": self.per_seed, "final_distance_mean": self.final_distance_mean,
                "env_steps": self.env_steps, "distance_to_pretrained": self.distance_to_pretrained,
                "nearest": self.nearest}


@dataclass(frozen=True)
class RunResults:
    """Everything measured over the seeds of a run, and the claims checked on it."""

    config: str
    config_hash: str
    seeds: list[int]
    target: float                           # the config's success target
    tasks: list[str]                        # task names, in pretraining-grid order
    pretrain_hardware: list[str]
    pretrain: PretrainSection
    embedding_separation: list[EmbeddingSeparation]  # per seed
    transfer: TransferSection | None        # the config's transfer target (None: not evaluated)
    transfer_extra: list[TransferSection] = field(default_factory=list)  # transfer.also_hardware
    drive_cluster_margin: list[float] | None = None  # per seed; None: one drive type only
    drive_linear_gap: list[float] | None = None      # per seed; None: one drive type only
    claims: list[Claim] = field(default_factory=list)
    identification: list[Any] = field(default_factory=list)  # analysis.identification.IdentificationResult

    def to_dict(self) -> dict[str, Any]:
        """The aggregate as nested dicts; optional sections are left out, not None."""
        out: dict[str, Any] = {"config": self.config, "config_hash": self.config_hash, "seeds": self.seeds,
                               "target": self.target, "tasks": self.tasks,
                               "pretrain_hardware": self.pretrain_hardware, "pretrain": self.pretrain.to_dict(),
                               "embedding_separation": [dataclasses.asdict(m) for m in self.embedding_separation]}
        if self.transfer is not None:
            out["transfer"] = self.transfer.to_dict()
        if self.transfer_extra:
            out["transfer_extra"] = [s.to_dict() for s in self.transfer_extra]
        if self.drive_cluster_margin is not None:
            out["drive_cluster_margin"] = self.drive_cluster_margin
        if self.drive_linear_gap is not None:
            out["drive_linear_gap"] = self.drive_linear_gap
        out["claims"] = [dataclasses.asdict(c) for c in self.claims]
        if self.identification:
            out["identification"] = identification_section(self.identification)
        return out


def identification_section(results: list[Any]) -> dict[str, dict[str, Any]]:
    """summary.json's ``identification``: per new hardware and method, success per task with its
    95% CI, the episodes behind it and the env steps spent on the new robot per seed."""
    out: dict[str, dict[str, Any]] = {}
    for r in results:
        out.setdefault(r.hardware, {})[r.method] = {"tasks": r.tasks, "success": r.success, "low": r.low,
                                                    "high": r.high, "episodes": r.episodes,
                                                    "env_steps": r.env_steps}
    return out

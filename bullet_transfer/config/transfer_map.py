"""The transfer map's settings (pipeline/transfer_map.py): a grid of unseen sensor biases."""

from __future__ import annotations

from dataclasses import dataclass, field

from .identification import _rng


@dataclass(frozen=True)
class TransferMapConfig:
    """A grid of unseen sensor biases mu in [low, high]^2 (step apart): transfer on the
    transfer task at every point, zero-shot on the others."""

    low: float = field(default=-0.5, metadata=_rng(-20.0, 20.0))
    """Smallest bias per axis."""
    high: float = field(default=1.5, metadata=_rng(-20.0, 20.0))
    """Largest bias per axis."""
    step: float = field(default=0.25, metadata=_rng(0.01, 20.0))
    """Spacing of the grid."""
    episodes: int = field(default=100, metadata=_rng(1, 100_000))
    """Evaluation episodes per task and point."""
    compare_paper_mode: bool = True
    """With transfer.adapter other than none, also map the paper's p_rho-only transfer."""
    compare_finetune: bool = False
    """Also map the fine-tune-everything baseline (every network trained on the transfer task at
    each point, within transfer.max_env_steps): the costliest map, so off by default."""

    def axis(self) -> list[float]:
        n = int(round((self.high - self.low) / self.step)) + 1
        return [round(self.low + i * self.step, 10) for i in range(max(n, 1))]

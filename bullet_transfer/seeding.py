"""One place that seeds everything a run draws from: python, numpy, torch and the envs."""

from __future__ import annotations

import random

import numpy as np
import torch


def seed_everything(seed: int, torch_threads: int = 1) -> np.random.Generator:
    """Seed python, numpy and torch; return the numpy Generator the envs draw from.

    Torch is limited to ``torch_threads`` threads: results on the CPU are then bit-identical
    for a seed (and parallel workers do not oversubscribe the cores).
    """
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    torch.set_num_threads(torch_threads)
    torch.use_deterministic_algorithms(True)
    return np.random.default_rng(seed)

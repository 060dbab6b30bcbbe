"""Every random stream of a run, derived from the run's seed in this one place.

A stage never invents a seed of its own: it asks for its named stream here. The formulas are
part of the numbers a seed gives (changing one moves every result that draws from it), so
they are kept exactly as the runs recorded in benchmarks/RESULTS.md used them; baselines
call the same functions, which keeps them comparable with the method episode by episode.
The streams are disjoint for the seeds a config allows.
"""

from __future__ import annotations

import random

import numpy as np
import torch

# Final evaluation (pipeline): seed * _EVAL + offset; offsets below _EVAL never collide.
_EVAL = 7919
# Stopping-rule evaluations during pretraining: seed * _STOP + iteration.
_STOP = 100_003
# Per-point streams (a subset of grid cells, a point of the transfer map): seed * _POINT + k.
_POINT = 1000
CEM_CURVE_OFFSET = 100  # identification curve points of CEM come after q pooling's


def seed_everything(seed: int, torch_threads: int = 1) -> np.random.Generator:
    """Seed python, numpy and torch for a stage; return the numpy Generator its envs draw from.

    Torch is limited to ``torch_threads`` threads: results on the CPU are then bit-identical
    for a seed (and parallel workers do not oversubscribe the cores).
    """
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    torch.set_num_threads(torch_threads)
    _deterministic_algorithms()
    return np.random.default_rng(seed)


def _deterministic_algorithms() -> None:
    """``torch.use_deterministic_algorithms(True)`` without its import of torch._inductor (to set
    the compiler's flag; nothing here compiles), which took 1.9-2.1 s of every process's start:
    the same C++ switch, so the same kernels and numbers."""
    set_flag = getattr(torch._C, "_set_deterministic_algorithms", None)
    if set_flag is None:  # a torch without the private switch: the public call
        torch.use_deterministic_algorithms(True)
    else:
        set_flag(True, warn_only=False)


# ----------------------------------------------------------------------------- evaluation
def profile_stream(seed: int, profile_index: int) -> list[int]:
    """Sensor noise of one profile's episodes within an evaluation of ``seed``."""
    return [seed, profile_index]


def pretrain_cells_eval(seed: int) -> int:
    """Final evaluation of the pretraining cells (also the fine-tune baseline's)."""
    return seed * _EVAL + 1


def new_hardware_eval(seed: int) -> int:
    """Final evaluation of every task under a new profile (also the baselines')."""
    return seed * _EVAL + 2


def identification_eval(seed: int, point: int) -> int:
    """Scoring the ``point``-th estimate of an identification curve."""
    return seed * _EVAL + 3 + point


# ----------------------------------------------------------------------------- pretraining
def stopping_screen(seed: int, iteration: int) -> int:
    """The stopping rule's screen at ``iteration``; its confirmation uses the next integer."""
    return seed * _STOP + iteration


def lagged_rollouts(seed: int) -> int:
    """The torch stream (latents and actions) of a lagged pretraining's rollouts (learn/lagged.py),
    apart from the update's, so that the numbers do not depend on where the rollout runs."""
    return seed * _STOP + _STOP - 1  # above every iteration's screen of this seed


def cell_subset(seed: int, profile_index: int) -> int:
    """An evaluation of some cells of one profile (the stopping rule's confirmation)."""
    return seed * _POINT + profile_index


# ----------------------------------------------------------------------------- new hardware
def transfer_rollouts(seed: int) -> list[int]:
    """Sensor noise of the transfer episodes on the new robot."""
    return [seed, 1]


def inference_probes(seed: int) -> list[int]:
    """Sensor noise of the q-pooling probe episodes."""
    return [seed, 2]


def cem_candidates(seed: int) -> list[int]:
    """CEM's candidate draws."""
    return [seed, 3]


def cem_rollouts(seed: int) -> list[int]:
    """Sensor noise of CEM's scoring episodes."""
    return [seed, 4]


def transfer_map_point(seed: int, point: int) -> int:
    """Transfer and evaluation at the ``point``-th bias of the transfer map."""
    return seed * _POINT + point


# ----------------------------------------------------------------------------- statistics
BOOTSTRAP_SEED = 0  # every CI of a report: one generator, drawn in a fixed order


# ----------------------------------------------------------------------------- SB3 baseline
def sb3_streams(seed: int) -> tuple[int, int, int]:
    """(sensor noise, task draws, evaluation) of the from-scratch SB3 baseline."""
    return seed, seed + 1, seed + 7


# ----------------------------------------------------------------------------- online identification
def estimator_profiles(seed: int) -> list[int]:
    """Jitter of the pretrained sensors and the acting latents while the estimator trains."""
    return [seed, 16]


def estimator_rollouts(seed: int) -> list[int]:
    """Sensor noise of the estimator's training episodes."""
    return [seed, 17]


def online_rollouts(seed: int) -> list[int]:
    """Sensor noise of the online-identification episodes on a new robot."""
    return [seed, 18]


def shortcut_rollouts(seed: int) -> list[int]:
    """Tasks and sensor noise of the no-shortcut test (acting with another profile's z_e)."""
    return [seed, 19]


# ----------------------------------------------------------------------------- report
def rollout_animation(seed: int) -> list[int]:
    """Sensor noise of the episodes the report's rollout animation shows."""
    return [seed, 20]

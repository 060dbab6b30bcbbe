"""Aggregate statistics with confidence intervals, after rliable (Agarwal et al. 2021).

Implemented in plain numpy so the project does not depend on rliable/scipy/arch:

* ``iqm``: interquartile mean, same semantics as ``scipy.stats.trim_mean(x, 0.25)``
  (rliable's IQM), i.e. drop ``int(0.25 * n)`` values from each end of the sorted data.
* ``stratified_bootstrap_ci``: rliable's stratified bootstrap -- runs are resampled with
  replacement *within each task column*, so tasks are never mixed -- with a percentile
  interval; ``success_rate_ci`` is the same for 0/1 outcomes, scored in blocks.
* ``wilson_interval``: closed-form Wilson score interval for a binomial rate.
"""

from __future__ import annotations

from statistics import NormalDist
from typing import Callable

import numpy as np

__all__ = [
    "iqm",
    "stratified_bootstrap_ci",
    "success_rate_ci",
    "aggregate",
    "wilson_interval",
]


# ----------------------------------------------------------------------------- validation
def _as_finite_array(x, name: str, ndim: int | None = None) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if ndim is not None and arr.ndim != ndim:
        raise ValueError(f"{name} must be {ndim}-D, got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name} is empty (shape {arr.shape})")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


def _check_reps_conf(reps: int, confidence: float) -> None:
    if int(reps) != reps or reps < 1:
        raise ValueError(f"reps must be a positive integer, got {reps!r}")
    if not (0.0 < confidence < 1.0):
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")


def _check_rng(rng) -> np.random.Generator:
    # An explicit Generator is required so that every CI in a report is reproducible.
    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator (e.g. np.random.default_rng(0))")
    return rng


def _percentile_interval(samples: np.ndarray, confidence: float) -> tuple[float, float]:
    alpha = 1.0 - confidence
    lo, hi = np.percentile(samples, [100 * alpha / 2, 100 * (1 - alpha / 2)])
    return float(lo), float(hi)


# ----------------------------------------------------------------------------- statistics
def iqm(x, axis: int | None = None):
    """Interquartile mean: mean of the middle 50% (``scipy.stats.trim_mean(x, 0.25)``).

    With ``axis=None`` the data is flattened (rliable's aggregate IQM over runs x tasks).
    ``int(0.25 * n)`` sorted values are cut from each end; e.g. ``iqm(1..8) == 4.5``.
    """
    arr = _as_finite_array(x, "x")
    if axis is None:
        arr = arr.ravel()
        axis = 0
    arr = np.sort(arr, axis=axis)
    n = arr.shape[axis]
    cut = int(0.25 * n)
    middle = np.take(arr, np.arange(cut, n - cut), axis=axis)
    out = middle.mean(axis=axis)
    return float(out) if np.ndim(out) == 0 else out


def stratified_bootstrap_ci(
    scores,
    statistic: Callable[[np.ndarray], float],
    reps: int = 2000,
    confidence: float = 0.95,
    rng: np.random.Generator | None = None,
) -> tuple[float, float, float]:
    """Point estimate and percentile CI of ``statistic`` over a (n_runs, n_tasks) matrix.

    Each bootstrap replicate draws n_runs run indices with replacement independently for
    every task column (stratified by task, as in rliable), then applies ``statistic`` to
    the resampled (n_runs, n_tasks) matrix.
    """
    arr = _as_finite_array(scores, "scores", ndim=2)
    _check_reps_conf(reps, confidence)
    rng = _check_rng(rng)
    n_runs, n_tasks = arr.shape
    point = float(statistic(arr))
    cols = np.arange(n_tasks)[None, :]
    samples = np.empty(int(reps))
    for i in range(int(reps)):
        idx = rng.integers(0, n_runs, size=(n_runs, n_tasks))
        samples[i] = statistic(arr[idx, cols])
    low, high = _percentile_interval(samples, confidence)
    return point, low, high


# success_rate_ci scores its replicates in blocks of about this many drawn indices (16 MB).
_BLOCK_ELEMENTS = 2_000_000


def success_rate_ci(
    successes,
    reps: int = 2000,
    confidence: float = 0.95,
    rng: np.random.Generator | None = None,
) -> tuple[float, float, float]:
    """``stratified_bootstrap_ci(successes, np.mean, ...)`` for 0/1 outcomes, bit for bit, without
    a Python loop per replicate: a block of replicates takes the same draws from ``rng`` as the
    replicates one after another, and a sum of 0/1 values is exact in any order, so each mean is
    the same float. Scores other than 0 and 1 go to :func:`stratified_bootstrap_ci`."""
    arr = _as_finite_array(successes, "successes", ndim=2)
    if not np.isin(arr, (0.0, 1.0)).all():
        return stratified_bootstrap_ci(arr, np.mean, reps=reps, confidence=confidence, rng=rng)
    _check_reps_conf(reps, confidence)
    rng = _check_rng(rng)
    n_runs, n_tasks = arr.shape
    point = float(np.mean(arr))
    cols = np.arange(n_tasks)[None, None, :]
    samples = np.empty(int(reps))
    block = max(1, _BLOCK_ELEMENTS // arr.size)
    for start in range(0, int(reps), block):
        k = min(block, int(reps) - start)
        idx = rng.integers(0, n_runs, size=(k, n_runs, n_tasks))
        samples[start:start + k] = arr[idx, cols].mean(axis=(1, 2))
    low, high = _percentile_interval(samples, confidence)
    return point, low, high


def aggregate(
    scores,
    reps: int = 2000,
    rng: np.random.Generator | None = None,
    confidence: float = 0.95,
) -> dict[str, float]:
    """Mean and IQM of a (n_runs, n_tasks) score matrix with stratified-bootstrap CIs."""
    rng = _check_rng(rng)
    out: dict[str, float] = {}
    for name, fn in (("mean", lambda s: float(np.mean(s))), ("iqm", iqm)):
        p, lo, hi = stratified_bootstrap_ci(scores, fn, reps=reps, confidence=confidence, rng=rng)
        out[name], out[f"{name}_low"], out[f"{name}_high"] = p, lo, hi
    return out


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial success rate (e.g. 8/10 -> (0.4902, 0.9433))."""
    if not (0.0 < confidence < 1.0):
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    if n is None or not np.isfinite(n) or int(n) != n or n <= 0:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    if successes is None or not np.isfinite(successes) or not (0 <= successes <= n):
        raise ValueError(f"successes must be in [0, n={n}], got {successes!r}")
    z = NormalDist().inv_cdf(0.5 + confidence / 2)
    p = successes / n
    denom = 1.0 + z * z / n
    center = (p + z * z / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    low, high = center - half, center + half
    # At p = 0 or 1 the bound is exactly 0 or 1 analytically; avoid round-off residue.
    if successes == 0:
        low = 0.0
    if successes == n:
        high = 1.0
    return float(min(max(0.0, low), 1.0)), float(min(max(0.0, high), 1.0))

"""Statistics of analysis/stats.py: IQM, the stratified bootstrap, aggregate scores, Wilson intervals."""

import numpy as np
import pytest

from bullet_transfer.core.stats import (
    aggregate,
    iqm,
    stratified_bootstrap_ci,
    wilson_interval,
)


def _trim_mean_reference(x, prop=0.25):
    """scipy.stats.trim_mean definition written out with sorted values."""
    s = sorted(np.ravel(x).tolist())
    cut = int(prop * len(s))
    mid = s[cut : len(s) - cut]
    return sum(mid) / len(mid)


def test_iqm_known_values():
    assert iqm(np.arange(1, 9)) == pytest.approx(4.5)  # mean of 3,4,5,6
    assert iqm([5.0]) == 5.0
    assert iqm([1.0, 2.0, 3.0]) == pytest.approx(2.0)  # int(0.75) = 0: nothing trimmed
    assert iqm([1.0, 2.0, 3.0, 100.0]) == pytest.approx(2.5)  # one cut from each end


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 7, 8, 9, 10, 13, 100])
def test_iqm_matches_trim_mean_definition(n):
    x = np.random.default_rng(n).normal(size=n)
    assert iqm(x) == pytest.approx(_trim_mean_reference(x))
    assert iqm(x[::-1]) == pytest.approx(iqm(x))  # order does not matter


def test_iqm_axis_and_flatten():
    rng = np.random.default_rng(0)
    m = rng.normal(size=(12, 3))
    per_col = iqm(m, axis=0)
    assert per_col.shape == (3,)
    for j in range(3):
        assert per_col[j] == pytest.approx(_trim_mean_reference(m[:, j]))
    assert iqm(m) == pytest.approx(_trim_mean_reference(m))


@pytest.mark.parametrize("bad", [[], np.array([1.0, np.nan]), np.array([np.inf, 1.0])])
def test_validation_iqm(bad):
    with pytest.raises(ValueError):
        iqm(bad)


def test_validation_others():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="2-D"):
        stratified_bootstrap_ci(np.ones(5), np.mean, reps=10, rng=rng)
    with pytest.raises(ValueError, match="empty"):
        stratified_bootstrap_ci(np.ones((0, 3)), np.mean, reps=10, rng=rng)
    with pytest.raises(ValueError, match="NaN"):
        stratified_bootstrap_ci(np.array([[1.0, np.nan]]), np.mean, reps=10, rng=rng)
    with pytest.raises(ValueError, match="reps"):
        stratified_bootstrap_ci(np.ones((3, 2)), np.mean, reps=0, rng=rng)
    with pytest.raises(ValueError, match="confidence"):
        stratified_bootstrap_ci(np.ones((3, 2)), np.mean, reps=10, confidence=1.5, rng=rng)
    with pytest.raises(ValueError, match="rng"):
        stratified_bootstrap_ci(np.ones((3, 2)), np.mean, reps=10, rng=None)
    with pytest.raises(ValueError, match="NaN"):
        aggregate(np.full((3, 2), np.nan), reps=10, rng=rng)
    with pytest.raises(ValueError):
        wilson_interval(3, 0)
    with pytest.raises(ValueError):
        wilson_interval(11, 10)
    with pytest.raises(ValueError):
        wilson_interval(float("nan"), 10)


def test_constant_data_zero_width():
    rng = np.random.default_rng(1)
    scores = np.full((10, 4), 0.7)
    res = aggregate(scores, reps=200, rng=rng)
    for k in ("mean", "mean_low", "mean_high", "iqm", "iqm_low", "iqm_high"):
        assert res[k] == pytest.approx(0.7)


def test_stratified_never_mixes_tasks():
    # Each task column is a distinct constant; any mixing of tasks would perturb per-task means.
    consts = np.array([0.1, 0.4, 0.9, 2.5])
    scores = np.tile(consts, (6, 1))
    rng = np.random.default_rng(2)
    for j, c in enumerate(consts):
        p, lo, hi = stratified_bootstrap_ci(scores, lambda s, j=j: s[:, j].mean(), reps=300, rng=rng)
        assert (p, lo, hi) == pytest.approx((c, c, c))
    # Column means of every replicate are exactly the constants -> zero-width CI of their spread.
    p, lo, hi = stratified_bootstrap_ci(
        scores, lambda s: float(np.abs(s.mean(axis=0) - consts).max()), reps=300, rng=rng
    )
    assert (p, lo, hi) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


def test_stratified_resamples_within_columns():
    # Per-task columns with distinct value sets: every resampled value stays in its own column's set.
    scores = np.array([[0.0, 10.0], [1.0, 11.0], [2.0, 12.0]])
    seen = []

    def stat(s):
        seen.append(s.copy())
        return float(s.mean())

    stratified_bootstrap_ci(scores, stat, reps=50, rng=np.random.default_rng(3))
    for s in seen[1:]:
        assert s.shape == scores.shape
        assert set(s[:, 0]) <= {0.0, 1.0, 2.0}
        assert set(s[:, 1]) <= {10.0, 11.0, 12.0}


def test_stratified_mean_matches_normal_theory():
    rng = np.random.default_rng(6)
    scores = rng.normal(0.5, 1.0, size=(400, 4))
    p, lo, hi = stratified_bootstrap_ci(scores, np.mean, reps=1000, rng=np.random.default_rng(7))
    # Stratified: var(mean) = sum_j var_j / n_runs / n_tasks^2.
    se = np.sqrt((scores.var(axis=0, ddof=1) / 400).sum()) / 4
    assert (hi - lo) / 2 == pytest.approx(1.96 * se, rel=0.08)


def test_determinism_for_seed():
    scores = np.random.default_rng(9).uniform(size=(10, 4))
    a = aggregate(scores, reps=300, rng=np.random.default_rng(123))
    b = aggregate(scores, reps=300, rng=np.random.default_rng(123))
    assert a == b


def test_aggregate_keys_and_order():
    scores = np.random.default_rng(10).uniform(size=(8, 4))
    res = aggregate(scores, reps=300, rng=np.random.default_rng(0))
    assert set(res) == {"mean", "mean_low", "mean_high", "iqm", "iqm_low", "iqm_high"}
    assert res["mean"] == pytest.approx(scores.mean())
    assert res["iqm"] == pytest.approx(_trim_mean_reference(scores))
    assert res["mean_low"] <= res["mean"] <= res["mean_high"]
    assert res["iqm_low"] <= res["iqm_high"]


def test_wilson_known_values():
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-4)
    assert hi == pytest.approx(0.9433, abs=1e-4)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = wilson_interval(10, 10)
    assert hi == 1.0 and lo == pytest.approx(0.7225, abs=1e-4)
    lo90, hi90 = wilson_interval(8, 10, confidence=0.90)
    assert 0.4902 < lo90 < hi90 < 0.9433


@pytest.mark.parametrize("shape, reps, block", [((500, 1), 2000, None), ((37, 5), 300, 100), ((1, 3), 50, 7),
                                                ((8, 2), 101, 1)])
def test_success_rate_ci_is_the_bootstrap_of_the_mean_bit_for_bit(shape, reps, block, monkeypatch):
    """Scored in blocks of replicates (``block`` indices forces many), with the draws and the
    generator's state after it of the per-replicate loop."""
    from bullet_transfer.core import stats

    if block is not None:
        monkeypatch.setattr(stats, "_BLOCK_ELEMENTS", block)
    successes = (np.random.default_rng(1).random(shape) < 0.8).astype(float)
    a, b = np.random.default_rng(7), np.random.default_rng(7)
    fast = stats.success_rate_ci(successes, reps=reps, rng=a)
    assert fast == stats.stratified_bootstrap_ci(successes, np.mean, reps=reps, rng=b)
    assert a.random() == b.random()
    scores = successes * 0.5  # not 0/1: the general bootstrap
    a, b = np.random.default_rng(7), np.random.default_rng(7)
    assert stats.success_rate_ci(scores, reps=reps, rng=a) == stats.stratified_bootstrap_ci(scores, np.mean,
                                                                                            reps=reps, rng=b)

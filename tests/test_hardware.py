"""Sensor models: statistics of the noise and the defining behaviour of each fault."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bullet_transfer.config import HardwareProfile, SensorConfig
from bullet_transfer.envs.sensors import SensorArray, covariance_factor

N_READINGS = 20_000


def _profile(drive="holonomic", **sensor) -> HardwareProfile:
    return HardwareProfile(name="p", drive=drive, sensor=SensorConfig(**sensor))


def _readings(profile: HardwareProfile, true_pose: np.ndarray, steps: int, seed=0, n=1) -> np.ndarray:
    arr = SensorArray([profile] * n)
    rng = np.random.default_rng(seed)
    poses = np.broadcast_to(true_pose, (n, 3)).copy()
    arr.reset(np.arange(n), poses, rng)
    return np.stack([arr.read(poses, rng) for _ in range(steps)])  # (steps, n, 3)


def test_bias_and_full_covariance_match_config():
    cov = np.array([[0.5, 0.2], [0.2, 0.3]])
    prof = _profile(bias=(0.75, -0.25), covariance=tuple(map(tuple, cov)))
    true = np.array([1.0, 2.0, 0.0])
    r = _readings(prof, true, 200, n=100).reshape(-1, 3)  # 20,000 readings
    err = r[:, :2] - true[:2]
    # Standard error of the mean is sqrt(0.5 / 20000) = 0.005: 5 sigma tolerance.
    np.testing.assert_allclose(err.mean(axis=0), [0.75, -0.25], atol=0.025)
    # Sample covariance of 20k draws: relative error of a variance ~ sqrt(2/n) = 1%.
    np.testing.assert_allclose(np.cov(err.T), cov, atol=0.03)


def test_paper_noise_is_isotropic_half_variance():
    prof = _profile(bias=(1.0, 1.0))
    r = _readings(prof, np.zeros(3), N_READINGS).reshape(-1, 3)
    np.testing.assert_allclose(np.cov(r[:, :2].T), 0.5 * np.eye(2), atol=0.03)
    assert np.all(r[:, 2] == 0.0)  # holonomic: constant heading


def test_singular_covariance_is_allowed():
    cov = np.array([[1.0, 1.0], [1.0, 1.0]])
    L = covariance_factor(cov)
    np.testing.assert_allclose(L @ L.T, cov, atol=1e-12)


def test_heading_bias_and_noise_for_differential():
    prof = _profile("differential", covariance=((0.0, 0.0), (0.0, 0.0)), heading_bias=0.1, heading_std=0.05)
    r = _readings(prof, np.array([0.0, 0.0, 0.5]), N_READINGS).reshape(-1, 3)
    assert abs(r[:, 2].mean() - 0.6) < 0.003
    assert abs(r[:, 2].std() - 0.05) < 0.003


def test_scale_error_scales_true_position():
    prof = _profile(covariance=((0.0, 0.0), (0.0, 0.0)), scale_error=0.1)
    r = _readings(prof, np.array([2.0, -1.0, 0.0]), 3)
    np.testing.assert_allclose(r[-1, 0, :2], [2.2, -1.1])


def test_drift_is_a_random_walk():
    prof = _profile(covariance=((0.0, 0.0), (0.0, 0.0)), drift_std=0.1)
    r = _readings(prof, np.zeros(3), 100, n=2000)  # (100 steps, 2000 robots, 3)
    # Var of a random walk after k steps is k * drift_std^2: grows linearly.
    var10, var100 = r[9, :, 0].var(), r[99, :, 0].var()
    assert var10 == pytest.approx(10 * 0.01, rel=0.15)
    assert var100 == pytest.approx(100 * 0.01, rel=0.15)


def test_dropout_repeats_previous_reading_at_rate_p():
    prof = _profile(dropout=0.3)
    r = _readings(prof, np.zeros(3), N_READINGS)[:, 0, :2]
    repeats = np.all(r[1:] == r[:-1], axis=1)
    assert repeats.mean() == pytest.approx(0.3, abs=0.015)
    clean = _readings(_profile(), np.zeros(3), 1000)[:, 0, :2]
    assert not np.any(np.all(clean[1:] == clean[:-1], axis=1))


def test_latency_delays_readings_by_k_steps():
    k = 3
    noiseless = dict(covariance=((0.0, 0.0), (0.0, 0.0)))
    arr = SensorArray([_profile(latency=k, **noiseless), _profile(**noiseless)])
    rng = np.random.default_rng(0)
    arr.reset(np.arange(2), np.zeros((2, 3)), rng)
    out = []
    for step in range(1, 10):
        pose = np.array([[step, 0.0, 0.0]] * 2)
        out.append(arr.read(pose, rng))
    out = np.array(out)
    np.testing.assert_allclose(out[:, 1, 0], np.arange(1, 10))  # no latency: immediate
    # Delayed slot: first reading (0) until k steps have passed, then step - k.
    np.testing.assert_allclose(out[:, 0, 0], [0, 0, 0, 1, 2, 3, 4, 5, 6])


def test_readings_are_reproducible_from_the_generator():
    prof = _profile(bias=(1.0, 0.0), dropout=0.2, drift_std=0.01)
    a = _readings(prof, np.ones(3), 50, seed=7)
    b = _readings(prof, np.ones(3), 50, seed=7)
    c = _readings(prof, np.ones(3), 50, seed=8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_set_profile_grows_latency_buffer():
    arr = SensorArray([_profile()])
    arr.set_profile(0, dataclasses.replace(_profile(), sensor=SensorConfig(latency=5)))
    assert arr.history.shape[1] == 6

"""A differential robot's position read against a shadow of its body (adapt/shadow_odometry.py,
``identification.descriptor.odometry: shadow``), on real PyBullet bodies, with nothing trained on
the robot."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from bullet_transfer.adapt.drive_fit import DriveFit
from bullet_transfer.adapt.estimator import BiasToLatent, GaussianPosterior, centroid_prior, new_estimator
from bullet_transfer.adapt.online import DescriptorIdentifier, run_online
from bullet_transfer.adapt.shadow_odometry import ShadowOdometry, speed_ratio, steered
from bullet_transfer.config import ConfigError, load_config, with_overrides
from bullet_transfer.envs.correction import CommandOdometry
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.learn.ppo import pretraining_model


def _diff(cfg, gain: float = 1.0, bias=(0.3, -0.2)):
    base = cfg.profile("diff_new")
    return dataclasses.replace(base, name="probe", sensor=dataclasses.replace(base.sensor, bias=bias),
                               actuator=dataclasses.replace(base.actuator, gain=gain))


def _drive(batch: NavBatch, odometries, steps: int) -> None:
    rng = np.random.default_rng(0)
    for _ in range(steps):
        action = rng.uniform(-1.0, 1.0, (batch.n, 2))
        batch.step(action)
        for odometry in odometries:
            odometry.step(action, batch.reading[:, 2])


def test_a_spec_sheet_robot_is_where_its_shadow_is_to_the_bit():
    """Random commands: each differential robot's shadow is exactly where the robot is, while the
    command odometry drifts; a holonomic slot keeps the command odometry."""
    cfg = load_config("mixed")
    profiles = [_diff(cfg)] * 6 + [cfg.profile("holo_new")] * 2
    batch = NavBatch(cfg, profiles, rng=np.random.default_rng(1))
    shadow, command = ShadowOdometry(batch, 5.0), CommandOdometry(batch, 5.0)
    try:
        batch.reset(np.zeros(len(profiles), dtype=int))
        for odometry in (shadow, command):
            odometry.start(batch.reading[:, 2])
        _drive(batch, (shadow, command), 25)
        diff = ~batch.holonomic
        np.testing.assert_array_equal(shadow.xy[diff], batch.true_pose[diff, :2])
        np.testing.assert_array_equal(shadow.xy[~diff], command.xy[~diff])
        assert np.linalg.norm(command.xy[diff] - batch.true_pose[diff, :2], axis=1).max() > 0.01
        assert np.linalg.norm(batch.true_pose[diff, :2], axis=1).min() > 0.2  # they drove
    finally:
        shadow.close()
        batch.close()
    shadow.close()  # idempotent


def test_the_bias_posterior_is_the_exact_gaussian_product_of_the_residuals():
    """run_online with the shadow: a differential slot's residuals are reading - true position
    (the bias plus one noise draw each), and its posterior is the prior times one Gaussian factor
    per reading with the pretrained noise std: the closed form, to float precision."""
    cfg = load_config("mixed")
    torch.manual_seed(0)
    model = pretraining_model(cfg)
    est = new_estimator(cfg.estimator, model.spec.position_scale)
    pretrained = list(cfg.pretrain_profiles)
    n = 8
    batch = NavBatch(cfg, [_diff(cfg)] * n, rng=np.random.default_rng(2))
    odometry = ShadowOdometry(batch, cfg.estimator.diff_accel_limit)
    true_xy, readings = [], []
    real_step = batch.step

    def recording_step(action):
        out = real_step(action)
        true_xy.append(batch.true_pose[:, :2].copy())
        readings.append(batch.reading[:, :2].copy())
        return out

    batch.step = recording_step
    prior = centroid_prior(pretrained, ["differential"] * n, cfg.estimator.prior_std_scale)
    try:
        ro = run_online(model, batch, np.zeros(n, dtype=int), model.task_embedding.mean.detach()[[0] * n], est,
                        BiasToLatent(model, pretrained), prior, cfg.estimator.diff_accel_limit, odometry=odometry)
    finally:
        odometry.close()
        batch.close()
    residual = ro.features[1:, :, :2].double() * model.spec.position_scale
    np.testing.assert_allclose(residual.numpy(), np.stack(readings) - np.stack(true_xy), atol=1e-5)
    var = torch.tensor([0.5, 0.5], dtype=torch.float64)  # mixed's differential sensors: covariance 0.5 I
    all_r = ro.features[:, :, :2].double() * model.spec.position_scale
    p0 = prior.precision.double()
    precision = p0 + all_r.shape[0] / var
    mean = (prior.eta.double() + all_r.sum(0) / var) / precision
    torch.testing.assert_close(ro.posterior.precision.double(), precision, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(ro.posterior.mean.double(), mean, rtol=1e-4, atol=1e-5)
    # ... which is near the true bias after 41 readings (std 0.71 / sqrt(41) = 0.11 per axis).
    assert np.abs(ro.posterior.mean.numpy() - [0.3, -0.2]).max() < 4 * 0.11


def test_with_the_drive_fit_the_path_follows_a_weaker_drive():
    """A gain-0.7 robot: the spec-sheet shadow overstates its path; with the drive fit its
    candidates' posterior-weighted path is far closer to where it is."""
    cfg = load_config("mixed")
    n = 8
    batch = NavBatch(cfg, [_diff(cfg, gain=0.7)] * n, rng=np.random.default_rng(4))
    fit = DriveFit(batch, [0.5, 0.6, 0.7, 0.85, 1.0, 1.2, 1.4], heading_std=0.05)
    fitted, spec = ShadowOdometry(batch, 5.0, fit), ShadowOdometry(batch, 5.0)
    try:
        assert fitted.shadow is None  # the fit's shadows serve
        batch.reset(np.zeros(n, dtype=int))
        for odometry in (fitted, spec):
            odometry.start(batch.reading[:, 2])
        _drive(batch, (fitted, spec), 25)
        err_fitted = np.linalg.norm(fitted.xy - batch.true_pose[:, :2], axis=1)
        err_spec = np.linalg.norm(spec.xy - batch.true_pose[:, :2], axis=1)
    finally:
        for closing in (fitted, spec, fit, batch):
            closing.close()
    assert err_spec.mean() > 0.3, err_spec
    assert err_fitted.mean() < 0.25 * err_spec.mean(), (err_fitted, err_spec)


def test_the_odometry_setting_is_a_checked_field_hashed_only_when_shadow():
    cfg = with_overrides(load_config("mixed"), {"identification.methods": ["online", "descriptor"]})
    assert "odometry" not in cfg.to_dict()["identification"]["descriptor"]  # every earlier hash stays
    assert not DescriptorIdentifier().modes(cfg)["shadow_odometry"]
    shadow = with_overrides(cfg, {"identification.descriptor.odometry": "shadow"})
    assert shadow.to_dict()["identification"]["descriptor"]["odometry"] == "shadow" and shadow.hash() != cfg.hash()
    assert DescriptorIdentifier().modes(shadow)["shadow_odometry"]
    with pytest.raises(ConfigError, match=r"identification\.descriptor\.odometry.*command"):
        with_overrides(cfg, {"identification.descriptor.odometry": "gps"})


def test_a_posterior_rebuilt_twice_is_the_same():
    """``rebuild`` takes every reading again from the prior: calling it again after the same
    reading changes nothing (no factor is counted twice)."""
    cfg = load_config("mixed")
    torch.manual_seed(0)
    model = pretraining_model(cfg)
    est = new_estimator(cfg.estimator, model.spec.position_scale)
    n = 4
    batch = NavBatch(cfg, [_diff(cfg)] * n, rng=np.random.default_rng(5))
    odometry = ShadowOdometry(batch, 5.0)
    prior = GaussianPosterior.from_moments(torch.zeros(n, 2), torch.ones(n, 2))
    try:
        batch.reset(np.zeros(n, dtype=int))
        odometry.start(batch.reading[:, 2])
        _drive(batch, (odometry,), 3)
        features = torch.zeros(4, n, 4)
        posterior = prior.clone()
        odometry.rebuild(posterior, prior, features, 3, est)
        once = posterior.clone()
        odometry.rebuild(posterior, prior, features, 3, est)
    finally:
        odometry.close()
        batch.close()
    torch.testing.assert_close(posterior.precision, once.precision, rtol=0, atol=0)
    torch.testing.assert_close(posterior.eta, once.eta, rtol=0, atol=0)
    torch.testing.assert_close(once.precision, prior.precision + 4 / 0.5)


def test_the_turn_and_speed_corrections_recover_a_turned_and_scaled_path():
    """Synthetic: the robot turns 1.2 times as far as its shadow and drives 0.8 times as fast.
    ``steered`` recovers the turn correction from the headings alone, and ``speed_ratio`` the
    speed from the positions, with the bias unknown."""
    rng = np.random.default_rng(0)
    T, n, c, s, bias, heading_bias = 41, 16, 0.2, 0.8, np.array([0.4, -0.3]), 0.1
    shadow_heading = np.concatenate([np.zeros((1, n)), np.cumsum(rng.uniform(-0.1, 0.3, (T - 1, n)), 0)])
    mid = 0.5 * (shadow_heading[1:] + shadow_heading[:-1])

    def walk(angle, speed):
        steps = speed * 0.25 * np.stack([np.cos(angle), np.sin(angle)], -1)
        return np.concatenate([np.zeros((1, n, 2)), np.cumsum(steps, 0)])

    shadow_path, truth = walk(mid, 1.0), walk((1 + c) * mid, s)
    seen_heading = (1 + c) * shadow_heading + heading_bias + rng.normal(0, 0.01, (T, n))
    steered_path, fitted_c = steered(shadow_path, shadow_heading, seen_heading, 0.01, 1.0)
    np.testing.assert_allclose(fitted_c, c, atol=0.01)
    assert np.abs(steered_path * s - truth).max() < 0.1 < np.abs(shadow_path * s - truth).max()
    seen = truth + bias + rng.normal(0, 0.05, (T, n, 2))
    ratio = speed_ratio(seen, steered_path, np.array([0.05 ** 2] * 2), np.full((n, 2), 1e-6), np.zeros((n, 2)), 1.0)
    np.testing.assert_allclose(ratio, s, atol=0.03)
    # As an average with s = 1: a path this far off its shadows' keeps the fitted ratio, while a
    # robot at its shadows' speed keeps s near 1 (the free fit moves it by its noise).
    noise = np.array([0.05 ** 2] * 2)
    flat, zero = np.full((n, 2), 1e-6), np.zeros((n, 2))
    np.testing.assert_allclose(speed_ratio(seen, steered_path, noise, flat, zero, 1.0, same_prior=0.9), s, atol=0.03)
    at_speed = steered_path + bias + rng.normal(0, 0.3, (T, n, 2))
    free = speed_ratio(at_speed, steered_path, np.array([0.3 ** 2] * 2), flat, zero, 0.15)
    averaged = speed_ratio(at_speed, steered_path, np.array([0.3 ** 2] * 2), flat, zero, 0.15, same_prior=0.9)
    assert np.abs(averaged - 1).mean() < 0.5 * np.abs(free - 1).mean(), (averaged, free)
    # a prior std near 0 holds the ratio at 1: the correction is off
    np.testing.assert_allclose(speed_ratio(seen, steered_path, np.array([0.05 ** 2] * 2), np.full((n, 2), 1e-6),
                                           np.zeros((n, 2)), 1e-6), 1.0, atol=1e-6)


@pytest.mark.parametrize("axis", ["speed", "turn"])
def test_a_drive_off_its_shadow_in_speed_or_turn_is_followed_with_the_corrections(axis):
    """Real bodies whose speed (or turn rate) is weaker than their spec sheet's by 0-60 % per
    episode, the other axis exact: the shadow's path, corrected, is far closer to where the robot is."""
    cfg = load_config("mixed")
    n = 8
    base = _diff(cfg)
    sensor = dataclasses.replace(base.sensor, covariance=((0.01, 0.0), (0.0, 0.01)))
    actuator = dataclasses.replace(base.actuator, **{f"{axis}_jitter": 0.6})
    batch = NavBatch(cfg, [dataclasses.replace(base, sensor=sensor, actuator=actuator)] * n, rng=np.random.default_rng(6))
    plain, corrected = ShadowOdometry(batch, 5.0), ShadowOdometry(batch, 5.0, turn_std=0.5, speed_std=0.5)
    prior = GaussianPosterior.from_moments(torch.zeros(n, 2), torch.ones(n, 2))
    rng = np.random.default_rng(7)
    try:
        batch.reset(np.zeros(n, dtype=int))
        for odometry in (plain, corrected):
            odometry.start(batch.reading[:, 2])
        for _ in range(25):
            action = np.column_stack([rng.uniform(0.3, 1.0, n), rng.uniform(-1.0, 1.0, n)])
            batch.step(action)
            for odometry in (plain, corrected):
                odometry.step(action, batch.reading[:, 2])
        truth = batch.true_pose[:, :2]
        err_plain = np.linalg.norm(plain.path(25, prior)[-1] - truth, axis=1)
        err_corrected = np.linalg.norm(corrected.path(25, prior)[-1] - truth, axis=1)
    finally:
        for closing in (plain, corrected, batch):
            closing.close()
    assert err_plain.mean() > 0.3, err_plain
    assert err_corrected.mean() < 0.4 * err_plain.mean(), (err_corrected, err_plain)  # measured 0.20 (speed), 0.30 (turn)


def test_the_corrections_are_checked_fields_hashed_only_when_on():
    cfg = with_overrides(load_config("mixed"), {"identification.methods": ["online", "descriptor"],
                                                "identification.descriptor.odometry": "shadow"})
    descriptor = cfg.to_dict()["identification"]["descriptor"]
    assert "shadow_turn_std" not in descriptor and "shadow_speed_std" not in descriptor  # earlier hashes stay
    on = with_overrides(cfg, {"identification.descriptor.shadow_speed_std": 0.15})
    assert on.to_dict()["identification"]["descriptor"]["shadow_speed_std"] == 0.15 and on.hash() != cfg.hash()
    assert DescriptorIdentifier().modes(on)["shadow_speed_std"] == 0.15
    assert "shadow_speed_same_prior" not in on.to_dict()["identification"]["descriptor"]
    averaged = with_overrides(on, {"identification.descriptor.shadow_speed_same_prior": 0.8})
    assert averaged.to_dict()["identification"]["descriptor"]["shadow_speed_same_prior"] == 0.8
    assert averaged.hash() != on.hash()
    ratio_off = with_overrides(cfg, {"identification.descriptor.shadow_speed_same_prior": 0.8})
    assert ratio_off.hash() == cfg.hash()  # without the ratio it changes nothing
    with pytest.raises(ConfigError, match=r"identification\.descriptor\.shadow_speed_same_prior"):
        with_overrides(cfg, {"identification.descriptor.shadow_speed_same_prior": 1.0})
    command = with_overrides(on, {"identification.descriptor.odometry": "command"})
    assert "shadow_speed_std" not in command.to_dict()["identification"]["descriptor"]  # unused there
    with pytest.raises(ConfigError, match=r"identification\.descriptor\.shadow_turn_std"):
        with_overrides(cfg, {"identification.descriptor.shadow_turn_std": -1.0})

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
from bullet_transfer.adapt.shadow_odometry import ShadowOdometry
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

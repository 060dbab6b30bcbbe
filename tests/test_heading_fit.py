"""The descriptor's heading bias read along the path (adapt/heading_fit.py,
``identification.descriptor.heading: path``), on real PyBullet bodies, with nothing trained on
the robot and no step stood still."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from bullet_transfer.adapt.drive_fit import DriveFit
from bullet_transfer.adapt.estimator import BiasToLatent, centroid_prior, new_estimator
from bullet_transfer.adapt.heading_fit import PathHeading
from bullet_transfer.adapt.online import DescriptorIdentifier, run_online
from bullet_transfer.config import ConfigError, load_config, with_overrides
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.learn.ppo import pretraining_model


def _diff(cfg, heading_bias: float, gain: float = 1.0):
    base = cfg.profile("diff_new")
    return dataclasses.replace(base, name="probe", sensor=dataclasses.replace(base.sensor, heading_bias=heading_bias),
                               actuator=dataclasses.replace(base.actuator, gain=gain))


def _drive(batch: NavBatch, path: PathHeading, steps: int, fit: DriveFit | None = None) -> list:
    """Random commands for ``steps`` steps; the estimate (mean, stderr) after each."""
    rng = np.random.default_rng(0)
    out = []
    for _ in range(steps):
        action = rng.uniform(-1.0, 1.0, (batch.n, 2))
        batch.step(action)
        if fit is not None:
            fit.step(action, batch)
        path.step(0, action, batch)
        out.append(path.estimate())
    return out


@pytest.mark.parametrize("heading_bias", [0.0, 0.1, -0.3])
def test_the_heading_bias_is_read_along_a_driven_path_to_its_standard_error(heading_bias):
    """Random commands from the start: the shadow turns exactly as the robot does, so the
    estimate after t steps is within 4 standard errors (0.05 / sqrt(t + 1)) of the true bias,
    and it is applied (or, for an unbiased robot, mostly not)."""
    cfg = load_config("mixed")
    n = 32
    batch = NavBatch(cfg, [_diff(cfg, heading_bias)] * n, rng=np.random.default_rng(3))
    path = PathHeading(batch, heading_std=0.05, z=2.0, prior_weight=10.0)
    try:
        batch.reset(np.zeros(n, dtype=int))
        path.start(batch, 0.0)
        history = _drive(batch, path, 30)
        replayed = np.abs(path.shadow.true_pose[:, 2] - batch.true_pose[:, 2]).max()
        moved = np.linalg.norm(batch.true_pose[:, :2], axis=1).min()
        applied = path.bias()
    finally:
        path.close()
        batch.close()
    assert replayed < 1e-9 and moved > 0.1, (replayed, moved)
    for t, (mean, stderr) in enumerate(history):
        np.testing.assert_allclose(stderr, 0.05 / np.sqrt(t + 2), rtol=0.5)
        assert np.all(np.abs(mean - heading_bias) < 4 * 0.05 / np.sqrt(t + 2)), (t, mean)
    if heading_bias:
        np.testing.assert_allclose(applied, history[-1][0])  # every robot's estimate is applied
    else:
        assert np.mean(applied != 0.0) <= 0.15 and np.all(np.abs(applied) < 0.04), applied


def test_with_the_drive_fit_its_most_likely_shadow_is_the_reference():
    """A gain-1.4 robot: the spec-sheet shadow would turn too slowly, but the drive fit's shadows
    include 1.4, and the estimate follows the candidate the posterior puts most weight on."""
    cfg = load_config("mixed")
    n = 16
    batch = NavBatch(cfg, [_diff(cfg, 0.2, gain=1.4)] * n, rng=np.random.default_rng(4))
    fit = DriveFit(batch, (0.7, 1.0, 1.4), heading_std=0.05)
    path = PathHeading(batch, heading_std=0.05, z=2.0, prior_weight=10.0, drive_fit=fit)
    try:
        assert path.shadow is None  # the fit's shadows serve
        batch.reset(np.zeros(n, dtype=int))
        fit.start(batch)
        path.start(batch, 0.0)
        mean, _ = _drive(batch, path, 25, fit)[-1]
        best = fit.gains[np.argmax(fit.posterior(), 1)]
    finally:
        path.close()
        fit.close()
        batch.close()
    assert np.all(best == 1.4), best
    assert np.all(np.abs(mean - 0.2) < 4 * 0.05 / np.sqrt(26)), mean


def test_the_rollout_reads_it_at_every_step_stands_never_and_trains_nothing():
    """run_online with a PathHeading: no action is held at 0, the rollout reports each robot's
    estimate, and no parameter of the model or the estimator moves (bit for bit)."""
    cfg = load_config("mixed")
    torch.manual_seed(0)
    model = pretraining_model(cfg)
    est = new_estimator(cfg.estimator, model.spec.position_scale)
    before = [v.clone() for v in [*model.state_dict().values(), *est.state_dict().values()]]
    profiles = [_diff(cfg, -0.3)] * 6 + [cfg.profile("holo_new")] * 2
    n = len(profiles)
    batch = NavBatch(cfg, profiles, rng=np.random.default_rng(1))
    path = PathHeading(batch, heading_std=0.05, z=2.0, prior_weight=10.0)
    sent = []
    real_step = batch.step
    batch.step = lambda action: (sent.append(np.abs(action).sum(1)), real_step(action))[1]
    pretrained = list(cfg.pretrain_profiles)
    try:
        ro = run_online(model, batch, np.zeros(n, dtype=int), model.task_embedding.mean.detach()[[0] * n], est,
                        BiasToLatent(model, pretrained),
                        centroid_prior(pretrained, [p.drive for p in profiles], cfg.estimator.prior_std_scale),
                        cfg.estimator.diff_accel_limit, calibrate=True, path_heading=path)
    finally:
        path.close()
        batch.close()
    assert len(sent) == cfg.episode_length and np.all(np.array(sent)[0] > 0)  # nobody stood
    assert np.all(np.abs(ro.heading_bias[:6] + 0.3) < 4 * 0.05 / np.sqrt(cfg.episode_length + 1)), ro.heading_bias
    assert np.all(ro.heading_bias[6:] == 0.0)  # holonomic robots read no heading
    after = [*model.state_dict().values(), *est.state_dict().values()]
    assert all(torch.equal(a, b) for a, b in zip(before, after))


def test_the_heading_setting_is_a_checked_field_hashed_only_when_path():
    cfg = with_overrides(load_config("mixed"), {"identification.methods": ["online", "descriptor"]})
    assert "heading" not in cfg.to_dict()["identification"]["descriptor"]  # standing: every earlier hash stays
    path = with_overrides(cfg, {"identification.descriptor.heading": "path"})
    assert path.to_dict()["identification"]["descriptor"]["heading"] == "path" and path.hash() != cfg.hash()
    modes = DescriptorIdentifier().modes(path)
    assert modes["heading_path"] and not modes["heading_from_start"]
    with pytest.raises(ConfigError, match=r"identification\.descriptor\.heading.*standing"):
        with_overrides(cfg, {"identification.descriptor.heading": "walking"})


def test_a_robot_that_does_not_turn_as_its_spec_sheet_falls_back_to_its_readings_before_turning():
    """A gain-0.7 drive, no drive fit: the spec-sheet shadow turns much faster than the robot, so
    its offsets drift as it turns. The drive check catches the robots whose offsets drifted, and
    their estimate is the readings taken before the shadow turned (within 4 of their standard
    errors of the bias); the others drifted too little to matter; a robot with the spec-sheet
    drive is never caught."""
    cfg = load_config("mixed")
    n = 32
    batch = NavBatch(cfg, [_diff(cfg, 0.15, gain=0.7)] * n + [_diff(cfg, 0.15)] * n, rng=np.random.default_rng(3))
    path = PathHeading(batch, heading_std=0.05, z=2.0, prior_weight=10.0, lost_z=4.0)
    try:
        batch.reset(np.zeros(2 * n, dtype=int))
        path.start(batch, 0.0)
        mean, _ = _drive(batch, path, 40)[-1]
    finally:
        path.close()
        batch.close()
    caught, err = path.lost[:n], np.abs(mean - 0.15)
    assert caught.mean() > 0.3 and not path.lost[n:].any(), path.lost
    assert np.all(err[:n][caught] < 4 * 0.05 / np.sqrt(path.still_n[:n][caught])), (err, path.still_n)
    assert np.all(err[:n][~caught] < 0.05), err
    assert np.all(err[n:] < 4 * 0.05 / np.sqrt(41)), err


def test_the_refit_reads_every_offset_against_the_gain_the_fit_leads_with_now():
    """drive.heading_refit: a gain-0.7 robot's first steps lead with a wrong gain (the prior is
    the pretrained 1.0). Summed as they come, those steps' offsets stay in the estimate; refitted,
    the estimate is the one of every reading against the shadow of the gain leading now."""
    cfg = load_config("mixed")
    n, bias = 24, 0.2
    errors = {}
    for refit in (False, True):
        batch = NavBatch(cfg, [_diff(cfg, bias, gain=0.7)] * n, rng=np.random.default_rng(4))
        fit = DriveFit(batch, (0.5, 0.7, 1.0, 1.4), heading_std=0.05)
        path = PathHeading(batch, heading_std=0.05, z=2.0, prior_weight=10.0, drive_fit=fit, refit=refit)
        try:
            batch.reset(np.zeros(n, dtype=int))
            fit.start(batch)
            path.start(batch, 0.0)
            estimates = _drive(batch, path, 12, fit)
            if refit:  # the last estimate: every reading's offset against the leading candidate's shadow
                lead = np.argmax(fit.posterior(), 1)
                e = np.stack(path.offsets)[:, np.arange(n), lead]
                assert len(e) == 13 and np.allclose(estimates[-1][0], e.mean(0), atol=1e-9)
        finally:
            path.close()
            fit.close()
            batch.close()
        errors[refit] = np.mean([np.abs(mean - bias).mean() for mean, _ in estimates[3:]])
    assert errors[True] < errors[False], errors


def test_the_heading_refit_is_hashed_only_when_on():
    on = load_config("husky_grid")  # ships with the refit on
    assert on.to_dict()["identification"]["descriptor"]["drive"]["heading_refit"] is True
    off = with_overrides(on, {"identification.descriptor.drive.heading_refit": False})
    assert off.hash() == "2cc0100eb594e136"  # off: the hash husky_grid had before the setting
    assert "heading_refit" not in off.to_dict()["identification"]["descriptor"]["drive"]
    assert on.hash() != off.hash()  # husky_grid runs the descriptor: its settings are in the hash

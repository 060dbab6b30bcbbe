"""The descriptor's drive fit (adapt/drive_fit.py, identification.descriptor.drive): a
differential robot's drive gain read off its headings by shadow copies of its body, on real
PyBullet bodies; the odometry at the fitted gain, never the configured one; a stronger drive's
commands scaled down to the pretrained drive."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from torch.optim.optimizer import register_optimizer_step_post_hook

from bullet_transfer.adapt.drive_fit import DriveFit, ReplayableOdometry, fit_settings, pretrained_scale, spec_scale
from bullet_transfer.adapt.estimator import BiasToLatent, centroid_prior, new_estimator
from bullet_transfer.adapt.online import DescriptorIdentifier, evaluate_online, run_online
from bullet_transfer.config import ConfigError, load_config, with_overrides
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.learn.ppo import pretraining_model

GAINS = (0.5, 0.7, 1.0, 1.4, 2.0)


def _diff(cfg, gain: float = 1.0, max_speed: float | None = None):
    base = cfg.profile("diff_new")
    actuator = dataclasses.replace(base.actuator, gain=gain, max_speed=max_speed or base.actuator.max_speed)
    return dataclasses.replace(base, name="probe", actuator=actuator)


def _drive(batch: NavBatch, fit: DriveFit, steps: int, seed: int = 1) -> np.ndarray:
    """Random commands held for 4 steps, as sent (compensated) to the robots; the fit follows."""
    rng = np.random.default_rng(seed)
    batch.reset(np.zeros(batch.n, dtype=int))
    fit.start(batch)
    action = np.zeros((batch.n, 2))
    for t in range(steps):
        if t % 4 == 0:
            action = rng.uniform(-1, 1, (batch.n, 2))
        sent = fit.compensate(action)
        batch.step(sent)
        fit.step(sent, batch)
    return sent


def _rollouts(profiles, rng_seed: int, gains_per_run, tamper=None):
    """One online rollout of an untrained mixed-grid model per entry of ``gains_per_run`` (None:
    no drive fit), each on a fresh batch of ``profiles`` (``tamper(batch)`` first, if given)."""
    cfg = load_config("mixed")
    torch.manual_seed(0)
    model = pretraining_model(cfg)
    est = new_estimator(cfg.estimator, model.spec.position_scale)
    pretrained, n = list(cfg.pretrain_profiles), len(profiles)
    tasks = np.arange(n) % 4
    outs = []
    for gains in gains_per_run:
        batch = NavBatch(cfg, profiles, rng=np.random.default_rng(rng_seed))
        if tamper is not None:
            tamper(batch)
        fit = None if gains is None else DriveFit(batch, gains, 0.05)
        try:
            outs.append(run_online(model, batch, tasks, model.task_embedding.mean.detach()[tasks], est,
                                   BiasToLatent(model, pretrained),
                                   centroid_prior(pretrained, [p.drive for p in profiles], cfg.estimator.prior_std_scale),
                                   cfg.estimator.diff_accel_limit, drive_fit=fit))
        finally:
            if fit is not None:
                fit.close()
            batch.close()
    return outs


@pytest.mark.parametrize("gain", [0.7, 1.0, 1.4])
def test_the_fit_finds_the_drive_gain_and_its_shadow_replays_the_robot(gain):
    cfg = load_config("mixed")
    batch = NavBatch(cfg, [_diff(cfg, gain)] * 8 + [cfg.profile("holo_new")], rng=np.random.default_rng(3))
    fit = DriveFit(batch, GAINS, heading_std=0.05)
    try:
        _drive(batch, fit, 20)
        np.testing.assert_array_equal(fit.slots, np.arange(8))  # the holonomic slot is not fitted
        np.testing.assert_allclose(fit.gain(), gain, atol=0.05)
        # The shadow of the robot's own gain has moved exactly as the robot did.
        k = GAINS.index(gain)
        shadow_xy = fit.shadow.true_pose[:, :2].reshape(8, len(GAINS), 2)[:, k]
        np.testing.assert_allclose(shadow_xy, batch.true_pose[:8, :2], atol=1e-6)
    finally:
        fit.close()
        batch.close()


def test_a_stronger_drive_is_sent_commands_scaled_to_the_pretrained_one_and_a_weaker_one_is_not():
    cfg = load_config("mixed")
    profiles = [_diff(cfg, 1.4)] * 4 + [_diff(cfg, 0.7)] * 4 + [cfg.profile("holo_new")]
    batch = NavBatch(cfg, profiles, rng=np.random.default_rng(4))
    fit = DriveFit(batch, GAINS, heading_std=0.05)
    try:
        _drive(batch, fit, 20)
        np.testing.assert_allclose(fit.compensation()[:4], 1 / 1.4, atol=0.03)
        np.testing.assert_array_equal(fit.compensation()[4:], 1.0)  # never scaled up
        action = np.full((9, 2), 0.9)
        sent = fit.compensate(action)
        np.testing.assert_allclose(sent[:4], 0.9 / 1.4, atol=0.03)
        np.testing.assert_array_equal(sent[4:], action[4:])  # the weaker robots and the holonomic one
    finally:
        fit.close()
        batch.close()


def test_with_compensate_up_a_weaker_drive_is_sent_scaled_up_commands_clipped_at_the_limit():
    cfg = load_config("mixed")
    profiles = [_diff(cfg, 1.4)] * 4 + [_diff(cfg, 0.7)] * 4 + [cfg.profile("holo_new")]
    batch = NavBatch(cfg, profiles, rng=np.random.default_rng(4))
    fit = DriveFit(batch, GAINS, heading_std=0.05, compensate_up=True)
    try:
        _drive(batch, fit, 20)
        np.testing.assert_allclose(fit.compensation()[:4], 1 / 1.4, atol=0.03)  # down as without it
        np.testing.assert_allclose(fit.compensation()[4:], 1 / 0.7, atol=0.03)
        action = np.tile([[0.9, 0.5]], (9, 1))
        sent = fit.compensate(action)
        np.testing.assert_allclose(sent[:4], action[:4] / 1.4, atol=0.03)
        np.testing.assert_array_equal(sent[4:8, 0], 1.0)  # 0.9 / 0.7 is past the limit the policy saturates at
        np.testing.assert_allclose(sent[4:8, 1], 0.5 / 0.7, atol=0.03)
        np.testing.assert_array_equal(sent[8], action[8])  # holonomic: not fitted
    finally:
        fit.close()
        batch.close()


@pytest.mark.parametrize("carry_over", [False, True])
def test_a_carried_over_episode_starts_from_the_first_ones_gain_posterior_only_with_carry_over(carry_over):
    cfg = load_config("mixed")
    batch = NavBatch(cfg, [_diff(cfg, 0.7)] * 3, rng=np.random.default_rng(5))
    fit = DriveFit(batch, GAINS, heading_std=0.05, carry_over=carry_over)
    try:
        _drive(batch, fit, 20)
        np.testing.assert_allclose(fit.gain(), 0.7, atol=0.05)
        first = fit.posterior()
        fit.carry(first)
        batch.reset(np.zeros(3, dtype=int))
        fit.start(batch)  # nothing read yet in this episode
        if carry_over:
            np.testing.assert_allclose(fit.posterior(), first, rtol=1e-9, atol=1e-12)
        else:
            np.testing.assert_allclose(fit.gain(), np.full(3, fit.gain()[0]))  # the prior, every slot alike
            assert np.all(fit.gain() > 0.95)
        fit.start(batch)  # what carry left is used once: a later episode starts from the prior
        assert np.all(fit.gain() > 0.95)
    finally:
        fit.close()
        batch.close()


def test_the_episode_mean_reference_is_the_drive_the_pretrainings_draws_average_per_body():
    """husky_grid: diff0-2 are weakened by a uniform 0-35 % per episode and axis, so the policy
    knows 0.825 of their spec sheet; the Husky robots have no draw, so their reference stays."""
    cfg = load_config("husky_grid")
    diff_slow, husky_new = cfg.profile("diff_slow"), cfg.profile("husky_new")
    np.testing.assert_allclose(pretrained_scale(cfg.pretrain_profiles, diff_slow), [2.5, 4.0])
    np.testing.assert_allclose(pretrained_scale(cfg.pretrain_profiles, diff_slow, episode_mean=True),
                               [2.5 * 0.825, 4.0 * 0.825])
    for mean in (False, True):
        np.testing.assert_allclose(pretrained_scale(cfg.pretrain_profiles, husky_new, episode_mean=mean),
                                   spec_scale(husky_new))
    batch = NavBatch(cfg, [diff_slow] * 2, rng=np.random.default_rng(0))
    try:
        with pytest.raises(ValueError, match="reference must be"):
            DriveFit(batch, GAINS, 0.05, reference="jittered")
        fit = DriveFit(batch, GAINS, 0.05, reference="episode_mean")
        try:
            np.testing.assert_allclose(fit.reference, [[2.5 * 0.825, 4.0 * 0.825]] * 2)
        finally:
            fit.close()
    finally:
        batch.close()


def test_the_latent_reference_scales_commands_only_to_the_drive_z_e_carries():
    """``reference: latent``: the acting z_e carries the fitted top speed (BiasToLatent's drive
    column) within the pretrained robots' range, so a drive inside it is sent its commands as they
    are, and only a turn rate off the pretrained ratio, or a drive outside the range, is scaled."""
    cfg = load_config("husky_grid")  # diff0-2 at a mean 2.5 x 0.825 m/s, the Huskies at 2.5 m/s
    diff = cfg.profile("diff_weak")
    probes = [diff, cfg.profile("diff_slow"), dataclasses.replace(diff, actuator=dataclasses.replace(diff.actuator, gain=1.4))]
    batch = NavBatch(cfg, probes, rng=np.random.default_rng(0))
    try:
        fit = DriveFit(batch, GAINS, 0.05, reference="latent", compensate_up=True)
        try:
            assert fit.speed_range == pytest.approx((2.5 * 0.825, 2.5))
            factor = fit.compensation_for(np.array([0.9, 1.0, 1.4]))
            np.testing.assert_allclose(factor[0], [1.0, 1.0])  # 2.25 m/s: inside, sent as it is
            np.testing.assert_allclose(factor[1], [2.5 * 0.825 / 1.8, 2.5 * 0.825 * 1.6 / 4.0])  # below: up to it
            np.testing.assert_allclose(factor[2], [2.5 / 3.5, 2.5 / 3.5])  # above: down to the fastest
            batch.reset(np.zeros(3, dtype=int))
            fit.start(batch)
            np.testing.assert_allclose(fit.slot_levels(3), np.log(fit.spec[:, 0] * fit.acting_gain()))
        finally:
            fit.close()
        plain = DriveFit(batch, GAINS, 0.05, reference="episode_mean")
        try:
            assert np.isnan(plain.slot_levels(3)).all()  # the map's mean level: no drive in z_e
        finally:
            plain.close()
    finally:
        batch.close()


def test_the_pretrained_drive_is_the_same_drive_and_bodys_and_the_spec_sheet_has_no_gain():
    cfg = load_config("mixed")
    np.testing.assert_allclose(pretrained_scale(cfg.pretrain_profiles, _diff(cfg, 1.4)), [2.5, 4.0])
    np.testing.assert_allclose(spec_scale(_diff(cfg, 1.4, max_speed=2.0)), [2.0, 4.0])
    paper = load_config("paper")
    with pytest.raises(ValueError, match="no pretrained differential robot"):
        pretrained_scale(paper.pretrain_profiles, _diff(cfg))


def test_the_replayed_odometry_is_the_live_one_at_the_same_drive():
    cfg = load_config("mixed")
    batch = NavBatch(cfg, [_diff(cfg)] * 3 + [cfg.profile("holo_new")], rng=np.random.default_rng(6))
    try:
        batch.reset(np.zeros(4, dtype=int))
        odo = ReplayableOdometry(batch, 5.0)
        odo.start(batch.reading[:, 2])
        live = [odo.xy.copy()]
        rng = np.random.default_rng(0)
        for t in range(6):
            if t == 2:
                odo.reheading(batch.reading[:, 2] - 0.1)
            action = rng.uniform(-1, 1, (4, 2))
            batch.step(action)
            live.append(odo.step(action, batch.reading[:, 2]).copy())
        again = odo.replayed(odo.scale)
        assert len(again) == len(live)
        for a, b in zip(again, live):
            np.testing.assert_array_equal(a, b)
        slower = odo.replayed(odo.scale * 0.5)
        assert np.abs(slower[-1]).sum() < np.abs(live[-1]).sum()
    finally:
        batch.close()


def test_with_the_fit_nothing_reads_the_robots_configured_drive():
    """The configured gain is what the fit identifies: with it on, a batch whose configured
    drive (nominal_scale, the command odometry's default) is garbage runs bit for bit as one
    whose is right; without the fit, the odometry reads it and the run differs."""
    cfg = load_config("mixed")

    def garbage(batch):
        batch.nominal_scale *= 7.0  # command_scale, the physics, is untouched

    robots = [_diff(cfg, 1.4)] * 4
    right_fit, right_plain = _rollouts(robots, 2, [GAINS, None])
    wrong_fit, wrong_plain = _rollouts(robots, 2, [GAINS, None], tamper=garbage)
    torch.testing.assert_close(right_fit.estimate, wrong_fit.estimate, rtol=0, atol=0)
    assert np.isfinite(right_fit.drive_gain).all() and right_plain.drive_gain is None
    assert not torch.equal(right_plain.estimate, wrong_plain.estimate)


def test_the_descriptor_with_the_fit_trains_nothing_on_the_robot_bit_for_bit():
    cfg = with_overrides(load_config("mixed"), {"identification.descriptor.drive.gains": list(GAINS)})
    modes = DescriptorIdentifier().modes(cfg)
    assert modes["drive"].gains == GAINS
    torch.manual_seed(0)
    model = pretraining_model(cfg)
    estimator = new_estimator(cfg.estimator, model.spec.position_scale)
    before = {k: v.clone() for k, v in [*model.state_dict().items(), *(("est." + k, v) for k, v in estimator.state_dict().items())]}
    steps = []
    handle = register_optimizer_step_post_hook(lambda *_: steps.append(1))
    try:
        res = evaluate_online(model, cfg, estimator, _diff(cfg, 1.4), 4, seed=0, **modes)
    finally:
        handle.remove()
    after = dict([*model.state_dict().items(), *(("est." + k, v) for k, v in estimator.state_dict().items())])
    assert steps == [] and all(torch.equal(before[k], after[k]) for k in before)
    assert res.first.shape == (4, 4) and res.carried.shape == (4, 4)
    assert res.drive_gain.shape == (4, 4) and np.all((res.drive_gain >= 0.5) & (res.drive_gain <= 2.0))


def test_a_drive_fit_built_from_a_callable_stands_in_for_the_configs_and_is_closed():
    """descriptor_helpers builds ``drive_fit`` given as a callable on the batch: the config's own
    fit built that way runs bit for bit as the config's; a subclass with all its posterior on one
    gain is what the shadows, the compensation and the reported gain then read; each is closed."""
    cfg = with_overrides(load_config("mixed"), {"identification.descriptor.drive.gains": [0.7, 1.0, 1.4]})
    modes, drive = DescriptorIdentifier().modes(cfg), cfg.identification.descriptor.drive
    built: list[DriveFit] = []

    class AtGain(DriveFit):
        def posterior(self):
            return np.tile(self.gains == 1.4, (len(self.slots), 1)).astype(float)

    def factory(kind):
        def build(batch):
            built.append(kind(batch, *fit_settings(drive, cfg.pretrain_profiles)))
            return built[-1]
        return build

    torch.manual_seed(0)
    model = pretraining_model(cfg)
    estimator = new_estimator(cfg.estimator, model.spec.position_scale)

    def run(**extra):
        return evaluate_online(model, cfg, estimator, _diff(cfg, 0.7), 2, seed=0, carry=False, **{**modes, **extra})

    plain, same, at = run(), run(drive_fit=factory(DriveFit)), run(drive_fit=factory(AtGain))
    np.testing.assert_array_equal(same.first, plain.first)
    np.testing.assert_array_equal(same.drive_gain, plain.drive_gain)
    assert np.all(plain.drive_gain < 1.3)  # the gain-0.7 robot's own fit
    np.testing.assert_array_equal(at.drive_gain, 1.4)
    assert [type(f) for f in built] == [DriveFit, AtGain] and all(f.shadow._closed for f in built)


def test_evaluate_online_starts_only_the_carried_over_episodes_from_the_warm_episodes_fit(monkeypatch):
    """The warm episode, then per task a first episode (from the prior) and a carried-over one:
    with carry_over only the carried ones start at the warm episode's gain, and the first
    episodes are bit for bit those without it."""
    starts: list[np.ndarray] = []
    start = DriveFit.start

    def recording(self, batch):
        start(self, batch)
        starts.append(self.gain().copy())  # before the episode's first reading

    monkeypatch.setattr(DriveFit, "start", recording)
    results = {}
    for carry_over in (False, True):
        cfg = with_overrides(load_config("mixed"), {"identification.descriptor.drive.gains": [0.7, 1.0, 1.4],
                                                    "identification.descriptor.drive.carry_over": carry_over})
        torch.manual_seed(0)
        model = pretraining_model(cfg)
        estimator = new_estimator(cfg.estimator, model.spec.position_scale)
        starts.clear()
        res = evaluate_online(model, cfg, estimator, _diff(cfg, 0.7), 2, seed=0, **DescriptorIdentifier().modes(cfg))
        results[carry_over] = (res, [g.copy() for g in starts])
    (plain, plain_starts), (carried, carried_starts) = results[False], results[True]
    np.testing.assert_array_equal(carried.first, plain.first)
    np.testing.assert_array_equal(carried.drive_gain, plain.drive_gain)
    assert len(carried_starts) == 1 + 2 * 4  # warm, then first and carried-over per task
    prior_start = plain_starts[0]
    for g in plain_starts + carried_starts[:1] + carried_starts[1::2]:  # the warm and first episodes: the prior
        np.testing.assert_allclose(g, prior_start)
    for g in carried_starts[2::2]:  # the carried-over episodes: where the warm episode ended
        np.testing.assert_allclose(g, carried_starts[2])
        assert not np.allclose(g, prior_start)


def test_the_drive_fits_settings_are_checked_config_fields_hashed_only_with_gains():
    used = with_overrides(load_config("mixed"), {"identification.methods": ["online", "descriptor"]})
    assert "drive" not in used.to_dict()["identification"]["descriptor"]  # the hash before the fit
    assert with_overrides(used, {"identification.descriptor.drive.gains": []}).hash() == used.hash()
    assert with_overrides(used, {"identification.descriptor.drive.prior_std": 0.5}).hash() == used.hash()
    fitted = with_overrides(used, {"identification.descriptor.drive.gains": [0.7, 1.0, 1.4]})
    assert fitted.hash() != used.hash()
    assert fitted.to_dict()["identification"]["descriptor"]["drive"]["gains"] == (0.7, 1.0, 1.4)
    assert with_overrides(fitted, {"identification.descriptor.drive.compensation_quantile": 0.4}).hash() != fitted.hash()
    with pytest.raises(ConfigError, match=r"identification\.descriptor\.drive\.gains\[1\].*0\.05"):
        with_overrides(used, {"identification.descriptor.drive.gains": [1.0, 0.0]})
    with pytest.raises(ConfigError, match=r"compensation_quantile.*0\.99"):
        with_overrides(used, {"identification.descriptor.drive.compensation_quantile": 1.0})
    drive = fitted.to_dict()["identification"]["descriptor"]["drive"]
    assert not {"reference", "compensate_up", "carry_over"} & set(drive)  # the hash of every fit before them
    for key, value in (("reference", "episode_mean"), ("compensate_up", True), ("carry_over", True)):
        changed = with_overrides(fitted, {f"identification.descriptor.drive.{key}": value})
        assert changed.hash() != fitted.hash()
        assert changed.to_dict()["identification"]["descriptor"]["drive"][key] == value
        assert with_overrides(used, {f"identification.descriptor.drive.{key}": value}).hash() == used.hash()
    with pytest.raises(ConfigError, match=r"identification\.descriptor\.drive\.reference.*episode_mean"):
        with_overrides(fitted, {"identification.descriptor.drive.reference": "jittered"})


def test_a_fit_with_the_one_pretrained_gain_is_the_rollout_without_a_fit():
    """Candidates [1.0] on robots of the pretrained drive: nothing to compensate and the odometry
    at its own drive, so the rebuilt posterior (every residual again at every step) is the
    product the plain rollout takes one reading at a time."""
    cfg = load_config("mixed")
    plain, fitted = _rollouts([_diff(cfg)] * 4 + [cfg.profile("holo_new")] * 2, 7, [None, (1.0,)])
    torch.testing.assert_close(plain.features, fitted.features, rtol=0, atol=1e-6)
    torch.testing.assert_close(plain.estimate, fitted.estimate, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(plain.success, fitted.success)
    np.testing.assert_array_equal(fitted.drive_gain[:4], 1.0)
    assert np.isnan(fitted.drive_gain[4:]).all()

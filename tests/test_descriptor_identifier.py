"""The ``descriptor`` identifier (adapt/online.py): online identification that also reads a
differential robot's heading bias while it stands at the start, on real PyBullet bodies, with
nothing trained on the robot; the ``online`` identifier's defaults are unchanged by it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from torch.optim.optimizer import register_optimizer_step_post_hook

from bullet_transfer.adapt.estimator import BiasToLatent, centroid_prior, new_estimator
from bullet_transfer.adapt.online import DescriptorIdentifier, OnlineIdentifier, evaluate_online, run_online
from bullet_transfer.adapt.sensor_fit import heading_bias_at_start
from bullet_transfer.config import load_config
from bullet_transfer.config.identification import DriveFitConfig
from bullet_transfer.envs.correction import CorrectionFilter, ObservationCorrection
from bullet_transfer.envs.nav_batch import FRAME, NavBatch
from bullet_transfer.learn.ppo import pretraining_model


def _diff(cfg, heading_bias: float):
    base = cfg.profile("diff_new")
    return dataclasses.replace(base, name="probe", sensor=dataclasses.replace(base.sensor, heading_bias=heading_bias))


def test_heading_bias_at_start_is_the_circular_mean_where_significant():
    stood = np.array([True, True, True, False])
    standing = np.array([[0.31, np.pi - 0.01, 0.01, 0.0],
                         [0.29, -np.pi + 0.03, -0.01, 0.0],
                         [0.30, np.pi - 0.02, 0.02, 0.0]])
    got = heading_bias_at_start(standing, stood, noise_std=0.05, z=3.0)
    # slot 0: clearly biased; slot 1: the mean across the +-pi seam; slot 2: within 3 standard
    # errors (0.087) of 0, so left alone; slot 3: did not stand (a holonomic robot reads no heading).
    np.testing.assert_allclose(got, [0.30, np.pi, 0.0, 0.0], atol=0.011)
    assert got[2] == 0.0 and got[3] == 0.0
    # Without heading noise in pretraining every nonzero mean counts; one reading is (B,).
    np.testing.assert_allclose(heading_bias_at_start(np.array([0.01, 0.2]), np.array([True, True])), [0.01, 0.2])


def test_a_per_slot_heading_bias_rotates_each_slot_by_its_own_angle():
    cfg = load_config("mixed")
    batch = NavBatch(cfg, [_diff(cfg, 0.0)] * 3, rng=np.random.default_rng(0))
    try:
        batch.reset(np.zeros(3, dtype=int))
        angles = np.array([0.0, 0.2, -0.4])
        view = CorrectionFilter(ObservationCorrection(heading_bias=angles), batch)
        view.start(batch)
        raw = torch.from_numpy(batch.observation()).double()
        seen = view.apply(raw.clone())
        before = torch.atan2(raw[:, 3::FRAME][:, :batch.window], raw[:, 2::FRAME][:, :batch.window])
        after = torch.atan2(seen[:, 3::FRAME][:, :batch.window], seen[:, 2::FRAME][:, :batch.window])
        want = torch.atan2(torch.sin(before - torch.tensor(angles)[:, None]), torch.cos(before - torch.tensor(angles)[:, None]))
        torch.testing.assert_close(after, want)
        assert not ObservationCorrection(heading_bias=angles).is_identity
        assert ObservationCorrection(heading_bias=np.zeros(3)).is_identity
    finally:
        batch.close()


@pytest.mark.parametrize("heading_bias", [-0.3, 0.15])
def test_a_standing_differential_robot_reads_its_heading_bias(heading_bias):
    """Real differential bodies: the 3 standing readings (heading noise 0.05) give each robot's
    bias within 4 standard errors, and the robots do not move while they stand."""
    cfg = load_config("mixed")
    batch = NavBatch(cfg, [_diff(cfg, heading_bias)] * 32, rng=np.random.default_rng(5))
    try:
        batch.reset(np.zeros(32, dtype=int))
        standing = [batch.reading[:, 2].copy()]
        for _ in range(2):
            batch.step(np.zeros((32, 2)))
            standing.append(batch.reading[:, 2].copy())
        moved = np.linalg.norm(batch.true_pose[:, :2], axis=1).max()
        got = heading_bias_at_start(np.stack(standing), ~batch.holonomic, 0.05, 3.0)
    finally:
        batch.close()
    assert moved < 1e-3, moved
    assert np.all(np.abs(got - heading_bias) < 4 * 0.05 / np.sqrt(3)), got


def _online_run(identifier_options: dict, heading_bias: float, episodes: int = 6):
    cfg = load_config("mixed")
    torch.manual_seed(0)
    model = pretraining_model(cfg)
    estimator = new_estimator(cfg.estimator, model.spec.position_scale)
    before = {k: v.clone() for k, v in [*model.state_dict().items(),
                                        *(("est." + k, v) for k, v in estimator.state_dict().items())]}
    steps = []
    handle = register_optimizer_step_post_hook(lambda *_: steps.append(1))
    try:
        res = evaluate_online(model, cfg, estimator, _diff(cfg, heading_bias), episodes, seed=0, carry=False,
                              calibrate=True, **identifier_options)
    finally:
        handle.remove()
    after = {k: v for k, v in [*model.state_dict().items(), *(("est." + k, v) for k, v in estimator.state_dict().items())]}
    return res, before, after, steps


@pytest.mark.parametrize("odometry", ["command", "shadow"])
def test_the_descriptor_trains_nothing_on_the_robot_bit_for_bit(odometry):
    from bullet_transfer.config import with_overrides

    modes = DescriptorIdentifier().modes(with_overrides(load_config("mixed"), {"identification.descriptor.odometry": odometry}))
    assert modes["shadow_odometry"] == (odometry == "shadow")
    res, before, after, steps = _online_run({k: v for k, v in modes.items() if k != "calibrate"}, heading_bias=-0.3)
    assert steps == [], "an optimizer stepped during online identification"
    assert before.keys() == after.keys() and all(torch.equal(before[k], after[k]) for k in before)
    assert res.first.shape == (4, 6) and res.first_env_steps == load_config("mixed").episode_length


def test_the_standing_steps_are_part_of_the_first_episode_and_only_a_robot_reading_a_bias_stands():
    """With ``stand_z`` 1, a differential robot stands for the 2 steps exactly when its first
    heading reading is more than 1 pretrained heading-noise std (0.05) from 0; a holonomic
    robot never stands; the episode is still ``episode_length`` env steps."""
    cfg = load_config("mixed")
    torch.manual_seed(0)
    model = pretraining_model(cfg)
    est = new_estimator(cfg.estimator, model.spec.position_scale)
    profiles = [_diff(cfg, 0.2), *[_diff(cfg, 0.0)] * 6, cfg.profile("holo_new")]
    n = len(profiles)
    batch = NavBatch(cfg, profiles, rng=np.random.default_rng(1))
    pretrained = list(cfg.pretrain_profiles)
    moves, first = [], []
    real_step, real_reset = batch.step, batch.reset

    def recording_step(action):
        moves.append(np.abs(action).sum(1))
        return real_step(action)

    def recording_reset(*args, **kwargs):
        obs = real_reset(*args, **kwargs)
        first.append(batch.reading[:, 2].copy())
        return obs

    batch.step, batch.reset = recording_step, recording_reset
    try:
        z_task = model.task_embedding.mean.detach()[[0] * n]
        ro = run_online(model, batch, np.zeros(n, dtype=int), z_task, est, BiasToLatent(model, pretrained),
                        centroid_prior(pretrained, [p.drive for p in profiles], cfg.estimator.prior_std_scale),
                        cfg.estimator.diff_accel_limit, heading_from_start=True, stand_steps=2, stand_z=1.0)
    finally:
        batch.close()
    moves = np.array(moves)
    assert ro.env_steps == n * cfg.episode_length and len(moves) == cfg.episode_length
    should_stand = np.array([p.drive == "differential" for p in profiles]) & (np.abs(first[0]) > 0.05)
    stood = np.all(moves[:2] == 0.0, axis=0)
    np.testing.assert_array_equal(stood, should_stand)
    assert stood[0] and not stood[-1] and not stood[1:-1].all()  # the biased one stood; not every unbiased one


def test_the_descriptors_settings_are_config_fields_hashed_only_where_it_runs():
    from bullet_transfer.config import with_overrides

    cfg = load_config("mixed")
    assert DescriptorIdentifier().modes(cfg) == {"calibrate": True, "heading_from_start": True, "heading_path": False,
                                                 "stand_steps": 2,
                                                 "stand_z": 1.0, "heading_z": 3.0, "noise_prior_weight": 10.0,
                                                 "noise_differential": False,
                                                 "drive": DriveFitConfig(), "shadow_odometry": False,
                                                 "shadow_turn_std": 0.0, "shadow_speed_std": 0.0,
                                                 "shadow_speed_same_prior": 0.0, "anchor": "hull",
                                                 "anchor_margin": 0.0, "body_fitted": False,
                                                 "body_latent": "posterior", "body_compensation": "likeliest"}
    assert OnlineIdentifier().modes(cfg) == {"calibrate": False}  # mixed's adapter is the paper's p_rho
    # Unused, the settings are not part of the experiment: every earlier config keeps its hash.
    assert "descriptor" not in cfg.to_dict()["identification"]
    changed = with_overrides(cfg, {"identification.descriptor.stand_z": 2.0})
    assert changed.hash() == cfg.hash()
    used = with_overrides(cfg, {"identification.methods": ["online", "descriptor"]})
    assert used.to_dict()["identification"]["descriptor"]["stand_steps"] == 2
    assert with_overrides(used, {"identification.descriptor.stand_z": 2.0}).hash() != used.hash()
    # The anchor's settings are left out while ``hull``; ``profile`` enters the hash with its margin.
    assert "anchor" not in used.to_dict()["identification"]["descriptor"]
    assert with_overrides(used, {"identification.descriptor.anchor_margin": 5.0}).hash() == used.hash()
    anchored = with_overrides(used, {"identification.descriptor.anchor": "profile"})
    assert anchored.to_dict()["identification"]["descriptor"]["anchor_margin"] == 0.0
    assert anchored.hash() != used.hash()
    assert DescriptorIdentifier().modes(anchored)["anchor"] == "profile"
    # The body is left out while ``declared``; ``fitted`` enters the hash and needs the drive fit.
    assert "body" not in used.to_dict()["identification"]["descriptor"]
    fitted = with_overrides(used, {"identification.descriptor.drive.gains": [0.7, 1.0],
                                   "identification.descriptor.body": "fitted"})
    assert fitted.to_dict()["identification"]["descriptor"]["body"] == "fitted"
    assert fitted.hash() != with_overrides(fitted, {"identification.descriptor.body": "declared"}).hash()
    assert DescriptorIdentifier().modes(fitted)["body_fitted"] is True
    # A bad value names the key and the range (or what it needs).
    from bullet_transfer.config import ConfigError
    with pytest.raises(ConfigError, match=r"identification\.descriptor\.stand_steps.*10"):
        with_overrides(cfg, {"identification.descriptor.stand_steps": 11})
    with pytest.raises(ConfigError, match=r"identification\.descriptor\.body.*drive\.gains"):
        with_overrides(used, {"identification.descriptor.body": "fitted"})
    with pytest.raises(ConfigError, match=r"identification\.descriptor\.body.*declared"):
        with_overrides(used, {"identification.descriptor.body": "guessed"})


def test_a_holonomic_robot_is_identified_exactly_as_by_online():
    """No heading to read, so nothing stands and nothing turns: the descriptor's rollout of
    holonomic robots is the calibrated online rollout, estimate for estimate."""
    cfg = load_config("mixed")
    torch.manual_seed(0)
    model = pretraining_model(cfg)
    est = new_estimator(cfg.estimator, model.spec.position_scale)
    pretrained = list(cfg.pretrain_profiles)
    outs = []
    for mode in ({}, {"heading_from_start": True, "stand_steps": 2}):
        batch = NavBatch(cfg, [cfg.profile("holo_new")] * 4, rng=np.random.default_rng(2))
        try:
            outs.append(run_online(model, batch, np.arange(4) % 4, model.task_embedding.mean.detach()[np.arange(4) % 4],
                                   est, BiasToLatent(model, pretrained),
                                   centroid_prior(pretrained, ["holonomic"] * 4, cfg.estimator.prior_std_scale),
                                   cfg.estimator.diff_accel_limit, calibrate=True, **mode))
        finally:
            batch.close()
    torch.testing.assert_close(outs[0].estimate, outs[1].estimate, rtol=0, atol=0)
    torch.testing.assert_close(outs[0].features, outs[1].features, rtol=0, atol=0)


def test_the_profile_anchor_acts_only_with_pretrained_means_and_takes_off_the_rest():
    """``anchor: profile``: at every step each robot acts with the z_e mean of a pretrained profile
    of its own drive, the one nearest its bias estimate at that step; ``hull`` acts with the map's
    z_e, which is none of the means here."""
    cfg = load_config("mixed")
    torch.manual_seed(0)
    model = pretraining_model(cfg)
    est = new_estimator(cfg.estimator, model.spec.position_scale)
    pretrained = list(cfg.pretrain_profiles)
    profiles = [cfg.profile("diff_new"), cfg.profile("holo_new")] * 2
    means = model.hw_embedding.mean.detach()[:len(pretrained)]
    rollouts = {}
    for anchor in ("profile", "hull"):
        batch = NavBatch(cfg, profiles, rng=np.random.default_rng(4))
        try:
            rollouts[anchor] = run_online(model, batch, np.arange(4) % 4, model.task_embedding.mean.detach()[np.arange(4) % 4],
                                          est, BiasToLatent(model, pretrained),
                                          centroid_prior(pretrained, [p.drive for p in profiles], cfg.estimator.prior_std_scale),
                                          cfg.estimator.diff_accel_limit, calibrate=True, anchor=anchor)
        finally:
            batch.close()
    for anchor, ro in rollouts.items():
        for slot, robot in enumerate(profiles):
            own = means[[j for j, q in enumerate(pretrained) if q.drive == robot.drive]]
            is_mean = (ro.estimate[:, slot, None, :] == own[None]).all(-1).any(-1)
            assert bool(is_mean.all()) == (anchor == "profile"), (anchor, robot.name)
    # The last step's z_e: the mean of the profile nearest the final bias estimate.
    ro, to_latent = rollouts["profile"], BiasToLatent(model, pretrained)
    for slot, robot in enumerate(profiles):
        _, z, _ = to_latent.nearest_profile(ro.posterior.mean[slot:slot + 1], robot.drive, robot.body)
        assert torch.equal(z[0], ro.estimate[-1, slot])


def test_running_noise_starts_at_the_pretrained_covariance_and_converges_to_the_robots():
    from bullet_transfer.adapt.sensor_fit import RunningNoise

    TC = load_config("paper").transfer  # tolerance 0.25, largest gain 2
    assert (TC.noise_tolerance, TC.noise_max_gain) == (0.25, 2.0)

    pre = np.tile(np.diag([0.5, 0.5]), (2, 1, 1))
    rn = RunningNoise(pre, prior_weight=10.0)
    rn.add(np.array([[3.0, -1.0], [0.0, 0.0]]))  # one reading: no spread yet
    np.testing.assert_allclose(rn.covariance, pre)
    np.testing.assert_allclose(rn.gains(TC), np.tile(np.eye(2), (2, 1, 1)))
    rng = np.random.default_rng(0)
    true = np.array([[1.0, 0.0], [0.0, 1.0]])
    for _ in range(4000):  # slot 0: noisier than pretrained, around a bias; slot 1: as pretrained
        rn.add(np.stack([np.array([3.0, -1.0]) + rng.multivariate_normal([0, 0], true),
                         rng.multivariate_normal([0, 0], pre[1])]))
    np.testing.assert_allclose(rn.covariance[0], true, atol=0.06)
    gains = rn.gains(TC)
    np.testing.assert_allclose(gains[0], np.sqrt(0.5) * np.eye(2), atol=0.03)  # K S K^T = S_pre
    np.testing.assert_allclose(gains[1], np.eye(2))


def test_a_retuned_filter_applies_each_slots_own_gain():
    cfg = load_config("paper")
    batch = NavBatch(cfg, [cfg.profile("sensor4")] * 2, rng=np.random.default_rng(0))
    try:
        view = CorrectionFilter(ObservationCorrection(gain=np.eye(2), bias=np.zeros(2)), batch)
        batch.reset(np.zeros(2, dtype=int))
        view.start(batch)
        gains = np.stack([0.5 * np.eye(2), np.array([[1.0, 0.2], [0.0, 0.8]])])
        bias = np.array([[0.1, 0.2], [0.3, -0.1]])
        view.retune(gains, bias)
        action = np.full((2, 2), 0.3)
        batch.step(action)
        view.step(action, batch)
        innovation = batch.reading[:, :2] - view.odometry.xy - bias
        want = np.stack([(gains[i] - np.eye(2)) @ innovation[i] for i in range(2)])
        np.testing.assert_allclose(view.history[:, -1].numpy(), want, atol=1e-12)
        untracked = CorrectionFilter(ObservationCorrection(), batch)
        with pytest.raises(ValueError, match="made with a gain"):
            untracked.retune(gains, bias)
    finally:
        batch.close()


def test_a_run_with_the_descriptor_reports_it_beside_online(tmp_path):
    """The user's path: a run that lists it gets its first-episode and carried-over rows in
    summary.json and the report, and its settings in the stored config."""
    import json

    import yaml

    from bullet_transfer.cli import main

    out = tmp_path / "run"
    assert main(["run", "smoke", "--out", str(out), "--quiet", "--set", "identification.methods=[online, descriptor]",
                 "--set", "evaluation.episodes_per_cell=8", "--set", "identification.online_episodes=8"]) == 0
    rows = json.loads((out / "summary.json").read_text())["identification"]["new"]
    assert {"online", "online_carried", "descriptor", "descriptor_carried"} <= set(rows)
    assert rows["descriptor"]["episodes"] == 8 and rows["descriptor"]["env_steps"] == [12]
    # Each identifier's claims are its own: online's keep their text, the descriptor's name it.
    claims = [c["claim"] for c in json.loads((out / "summary.json").read_text())["claims"]]
    assert len(claims) == len(set(claims))
    online = [c for c in claims if c.startswith("online identification: task ")]
    descriptor = [c for c in claims if c.startswith("online identification by descriptor: task ")]
    assert len(online) == len(descriptor) == 2 * len(load_config("smoke").pretrain.tasks)  # first and carried over
    stored = yaml.safe_load((out / "config.yaml").read_text().split("\n", 1)[1])
    assert stored["identification"]["descriptor"]["stand_steps"] == 2
    assert "descriptor" in (out / "index.html").read_text()

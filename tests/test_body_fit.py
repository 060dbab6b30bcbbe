"""The descriptor's body read as a class among the pretrained bodies (identification.descriptor.body:
fitted): the drive fit over (body, gain) pairs, and the acting z_e from its posterior over bodies."""

from __future__ import annotations

import dataclasses
import types

import numpy as np
import pytest
import torch

from bullet_transfer.adapt.base import AdaptContext
from bullet_transfer.adapt.drive_fit import DriveFit, pretrained_bodies
from bullet_transfer.adapt.estimator import ActingLatent, BiasToLatent, new_estimator
from bullet_transfer.adapt.online import DescriptorIdentifier, evaluate_online
from bullet_transfer.config import load_config, with_overrides
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.learn.ppo import pretraining_model

GAINS = (0.7, 1.0, 1.4)


def _drive(batch: NavBatch, fits: list[DriveFit], steps: int, seed: int = 1) -> None:
    """Random commands held for 4 steps, compensated by the first fit; every fit follows them."""
    rng = np.random.default_rng(seed)
    batch.reset(np.zeros(batch.n, dtype=int))
    for fit in fits:
        fit.start(batch)
    action = np.zeros((batch.n, 2))
    for t in range(steps):
        if t % 4 == 0:
            action = rng.uniform(-1, 1, (batch.n, 2))
        sent = fits[0].compensate(action)
        batch.step(sent)
        for fit in fits:
            fit.step(sent, batch)


def _robots(cfg):
    """Four robots of each pretrained body of husky_grid (the shipped one, Husky) at the new sensor."""
    return [cfg.profile("diff_weak")] * 4 + [cfg.profile("husky_new")] * 4


def test_the_fit_reads_each_robots_body_and_never_its_declared_one():
    cfg = load_config("husky_grid")
    bodies = pretrained_bodies(cfg.pretrain_profiles)
    assert len(bodies) == 2 and bodies[0] is None  # the shipped body first, as the grid lists it
    robots = _robots(cfg)
    batch = NavBatch(cfg, robots, rng=np.random.default_rng(3))
    # The same robots with every declared body swapped: a fit that read it would differ.
    swapped = types.SimpleNamespace(holonomic=batch.holonomic, cfg=batch.cfg, tasks=batch.tasks, profiles=[
        dataclasses.replace(p, body=bodies[1] if p.body is None else None) for p in robots])
    fit, blind = DriveFit(batch, GAINS, 0.05, bodies=bodies), DriveFit(swapped, GAINS, 0.05, bodies=bodies)
    try:
        _drive(batch, [fit, blind], 20)
        own = np.array([bodies.index(p.body) for p in robots])
        np.testing.assert_array_equal(fit.body_posterior().argmax(1), own)
        np.testing.assert_allclose(fit.body_posterior().sum(1), 1.0)
        np.testing.assert_allclose(fit.gain()[:4], 0.7, atol=0.1)  # diff_weak's drive, with its body
        np.testing.assert_array_equal(fit.posterior(), blind.posterior())
        np.testing.assert_array_equal(fit.compensation(), blind.compensation())
    finally:
        fit.close()
        blind.close()
        batch.close()


def test_with_the_declared_body_its_one_candidate_the_fit_is_the_plain_fit_bit_for_bit():
    cfg = load_config("husky_grid")
    batch = NavBatch(cfg, [cfg.profile("diff_weak")] * 4, rng=np.random.default_rng(5))
    plain, one = DriveFit(batch, GAINS, 0.05, compensate_up=True), DriveFit(batch, GAINS, 0.05, compensate_up=True,
                                                                            bodies=[None])
    try:
        _drive(batch, [plain, one], 12)
        np.testing.assert_array_equal(plain.posterior(), one.posterior())
        np.testing.assert_array_equal(plain.compensation(), one.compensation())
        np.testing.assert_array_equal(plain.gain(), one.gain())
        np.testing.assert_allclose(one.body_posterior(), 1.0)
        with pytest.raises(ValueError, match="at least one candidate body"):
            DriveFit(batch, GAINS, 0.05, bodies=[])
    finally:
        plain.close()
        one.close()
        batch.close()


def test_the_acting_z_e_takes_each_bodys_intercept_by_its_posterior():
    cfg = load_config("husky_grid")
    torch.manual_seed(0)
    model = pretraining_model(cfg)
    to_latent = BiasToLatent(model, list(cfg.pretrain_profiles))
    bodies = pretrained_bodies(cfg.pretrain_profiles)
    robots = _robots(cfg)
    mean = torch.tensor([[0.5, 0.5]] * len(robots))
    declared, _ = ActingLatent(to_latent, robots)(mean)
    weights = np.zeros((len(robots), 2))
    fit = types.SimpleNamespace(bodies=bodies, slots=np.arange(len(robots)), body_posterior=lambda: weights)
    weights[:] = [[1.0, 0.0]] * 4 + [[0.0, 1.0]] * 4  # every robot's own body, certainly
    torch.testing.assert_close(ActingLatent(to_latent, robots, drive_fit=fit)(mean)[0], declared)
    weights[:] = 0.5  # no evidence yet: halfway between the two bodies' intercepts
    z, _ = ActingLatent(to_latent, robots, drive_fit=fit)(mean)
    torch.testing.assert_close(z, (declared[:1] + declared[-1:]).expand_as(z) / 2)
    # The profile anchor: the most likely body's nearest profile.
    weights[:] = [[0.0, 1.0]] * 4 + [[1.0, 0.0]] * 4
    swapped, _ = ActingLatent(to_latent, robots[4:] + robots[:4], "profile")(mean)
    torch.testing.assert_close(ActingLatent(to_latent, robots, "profile", drive_fit=fit)(mean)[0], swapped)


def test_body_latent_likeliest_acts_with_the_most_likely_bodys_intercept_alone():
    cfg = load_config("husky_grid")
    torch.manual_seed(0)
    to_latent = BiasToLatent(pretraining_model(cfg), list(cfg.pretrain_profiles))
    bodies, robots = pretrained_bodies(cfg.pretrain_profiles), _robots(cfg)
    mean = torch.tensor([[0.5, 0.5]] * len(robots))
    declared, _ = ActingLatent(to_latent, robots)(mean)
    swapped, _ = ActingLatent(to_latent, robots[4:] + robots[:4])(mean)
    # Each robot leans 0.6 to the other body than its own: the likeliest is the other one's, whole.
    weights = np.array([[0.4, 0.6]] * 4 + [[0.6, 0.4]] * 4)
    fit = types.SimpleNamespace(bodies=bodies, slots=np.arange(len(robots)), body_posterior=lambda: weights)
    likeliest, _ = ActingLatent(to_latent, robots, drive_fit=fit, body_latent="likeliest")(mean)
    torch.testing.assert_close(likeliest, swapped)
    blended, _ = ActingLatent(to_latent, robots, drive_fit=fit)(mean)
    torch.testing.assert_close(blended, 0.4 * declared + 0.6 * swapped)
    with pytest.raises(ValueError, match="body_latent"):
        ActingLatent(to_latent, robots, body_latent="mean")
    # In the hash only while on, and only with the body fitted.
    fitted = with_overrides(cfg, {"identification.descriptor.body": "fitted"})
    on = with_overrides(fitted, {"identification.descriptor.body_latent": "likeliest"})
    assert "body_latent" not in fitted.to_dict()["identification"]["descriptor"]
    assert on.to_dict()["identification"]["descriptor"]["body_latent"] == "likeliest" and on.hash() != fitted.hash()
    # With the body declared it has no effect, like anchor_margin under the hull anchor: left out.
    assert with_overrides(cfg, {"identification.descriptor.body_latent": "likeliest"}).hash() == cfg.hash()


def test_body_compensation_posterior_scales_to_each_bodys_drive_by_its_posterior():
    cfg = load_config("husky_grid")
    bodies = pretrained_bodies(cfg.pretrain_profiles)
    batch = NavBatch(cfg, [cfg.profile("diff_weak")] * 2, rng=np.random.default_rng(7))
    likeliest = DriveFit(batch, GAINS, 0.05, compensate_up=True, bodies=bodies)
    blended = DriveFit(batch, GAINS, 0.05, compensate_up=True, bodies=bodies, body_compensation="posterior")
    try:
        gain = np.array([0.7, 1.4])
        certain = np.array([[1.0, 0.0], [0.0, 1.0]])
        np.testing.assert_array_equal(blended._factor(gain, certain), likeliest._factor(gain, certain))
        # At 0.7 : 0.3 the likeliest body's drive alone, or 70 % of it and 30 % of the other's.
        odds = np.array([[0.7, 0.3], [0.3, 0.7]])
        own, other = likeliest._factor(gain, certain), likeliest._factor(gain, certain[::-1])
        np.testing.assert_array_equal(likeliest._factor(gain, odds), own)
        np.testing.assert_allclose(blended._factor(gain, odds), 0.7 * own + 0.3 * other)
        with pytest.raises(ValueError, match="body_compensation"):
            DriveFit(batch, GAINS, 0.05, bodies=bodies, body_compensation="mean")
    finally:
        likeliest.close()
        blended.close()
        batch.close()
    fitted = with_overrides(cfg, {"identification.descriptor.body": "fitted"})
    on = with_overrides(fitted, {"identification.descriptor.body_compensation": "posterior"})
    assert "body_compensation" not in fitted.to_dict()["identification"]["descriptor"] and on.hash() != fitted.hash()
    assert with_overrides(cfg, {"identification.descriptor.body_compensation": "posterior"}).hash() == cfg.hash()


def test_a_descriptor_with_the_body_fitted_records_the_bodies_it_read_and_trains_nothing():
    cfg = with_overrides(load_config("husky_grid"), {"identification.methods": ["online", "descriptor"],
                                                     "identification.descriptor.body": "fitted",
                                                     "identification.descriptor.drive.gains": [0.7, 1.0],
                                                     "identification.online_episodes": 3})
    torch.manual_seed(0)
    model = pretraining_model(cfg)
    estimator = new_estimator(cfg.estimator, model.spec.position_scale)
    before = [v.clone() for v in [*model.state_dict().values(), *estimator.state_dict().values()]]
    ctx = AdaptContext(model, cfg, cfg.profile("husky_new"), cfg.transfer.task, 0, estimator_loader=lambda: estimator)
    # What the run's identification file records: the share of first episodes reading each body.
    shares = DescriptorIdentifier().identify(ctx).details["body"]
    assert set(shares) == {"default", "husky/husky.urdf"} and sum(shares.values()) == pytest.approx(1.0)
    after = [*model.state_dict().values(), *estimator.state_dict().values()]
    assert all(torch.equal(a, b) for a, b in zip(before, after))
    declared = with_overrides(cfg, {"identification.descriptor.body": "declared"})
    res = evaluate_online(model, declared, estimator, cfg.profile("husky_new"), 1, seed=0, carry=False,
                          **DescriptorIdentifier().modes(declared))
    assert res.bodies is None and res.body_posterior is None and res.drive_gain is not None

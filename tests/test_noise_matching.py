"""Noise matching (adapt/sensor_fit.py, applied by envs/correction.py): the gain makes a noisier sensor look pretrained to the
policy, on real PyBullet bodies, and leaves a pretrained-like sensor untouched."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from bullet_transfer.config import load_config
from bullet_transfer.envs.nav_batch import FRAME, NavBatch
from bullet_transfer.adapt.sensor_fit import noise_gain, pretrained_covariance, residual_covariance
from bullet_transfer.envs.correction import CorrectionFilter, ObservationCorrection

PRE = np.diag([0.5, 0.5])


def _profile(cfg, drive: str, bias, cov):
    base = next(p for p in cfg.hardware if p.drive == drive) if any(p.drive == drive for p in cfg.hardware) \
        else dataclasses.replace(cfg.hardware[0], drive=drive)
    return dataclasses.replace(base, name="probe", sensor=dataclasses.replace(base.sensor, bias=tuple(bias),
                                                                              covariance=cov))


def test_gain_matches_the_pretrained_covariance_exactly():
    for new in (np.diag([1.0, 1.0]), np.array([[0.5, 0.3], [0.3, 0.5]]), np.diag([0.2, 2.0])):
        k = noise_gain(new, PRE, tolerance=0.25)
        assert k is not None
        np.testing.assert_allclose(k @ new @ k.T, PRE, atol=1e-9)


def test_a_much_quieter_axis_is_not_amplified():
    """0.1 against 0.5 would need a gain of 2.24 > transfer.noise_max_gain (2): that axis passes
    unchanged, the noisier one is matched."""
    k = noise_gain(np.diag([0.1, 2.0]), PRE, tolerance=0.25)
    np.testing.assert_allclose(k @ np.diag([0.1, 2.0]) @ k.T, np.diag([0.1, 0.5]), atol=1e-9)
    k = noise_gain(np.diag([0.1, 2.0]), PRE, tolerance=0.25, max_gain=3.0)  # allowed: matched exactly
    np.testing.assert_allclose(k @ np.diag([0.1, 2.0]) @ k.T, PRE, atol=1e-9)


def test_no_gain_within_the_tolerance():
    assert noise_gain(np.diag([0.55, 0.46]), PRE, tolerance=0.25) is None
    assert noise_gain(np.diag([0.7, 0.5]), PRE, tolerance=0.25) is not None
    assert noise_gain(np.diag([5.0, 5.0]), PRE, tolerance=1e6) is None  # off


def test_residual_covariance_removes_each_episode_mean():
    rng = np.random.default_rng(0)
    L = np.linalg.cholesky(np.array([[1.0, 0.3], [0.3, 0.5]]))
    res = rng.standard_normal((41, 200, 2)) @ L.T + rng.uniform(-3, 3, (1, 200, 2))  # per-episode biases
    np.testing.assert_allclose(residual_covariance(res), L @ L.T, atol=0.05)


def test_pretrained_covariance_is_the_mean_of_the_same_drive():
    cfg = load_config("paper")
    np.testing.assert_allclose(pretrained_covariance(cfg.pretrain_profiles, "holonomic"), PRE)


@pytest.mark.parametrize("drive", ["holonomic", "differential"])
def test_filtered_readings_have_the_pretrained_noise(drive):
    """Random actions on real bodies, a sensor with covariance 1.0 I and bias (1.5, -0.5): the
    newest frame the policy would see, minus the true position, has mean = bias and covariance
    = 0.5 I (holonomic: odometry exact; differential: within its odometry error)."""
    cfg = load_config("mixed" if drive == "differential" else "paper")
    bias, new = (1.5, -0.5), ((1.0, 0.0), (0.0, 1.0))
    profile = _profile(cfg, drive, bias, new)
    k = noise_gain(np.asarray(new), PRE, 0.25)
    batch = NavBatch(cfg, [profile] * 64, rng=np.random.default_rng(1))
    rng = np.random.default_rng(2)
    try:
        filt = CorrectionFilter(ObservationCorrection(gain=k, bias=np.asarray(bias), diff_accel_limit=5.0), batch)
        obs = torch.from_numpy(batch.reset(np.zeros(64, dtype=int)))
        filt.start(batch)
        newest = FRAME * (batch.window - 1)
        errors = []
        for t in range(30):
            action = rng.uniform(-1, 1, (64, 2))
            obs = torch.from_numpy(batch.step(action)[0]).double()
            filt.step(action, batch)
            filt.apply(obs)
            errors.append(obs[:, newest:newest + 2].numpy() - batch.true_pose[:, :2])
            # older frames carry their own step's correction: the oldest equals what the newest was
    finally:
        batch.close()
    err = np.concatenate(errors)
    np.testing.assert_allclose(err.mean(0), bias, atol=0.1)
    tol = 0.08 if drive == "holonomic" else 0.15
    np.testing.assert_allclose(np.cov(err.T), PRE, atol=tol)


def test_window_frames_keep_their_own_corrections():
    """The frame that was newest k steps ago is the oldest frame now, with the same value."""
    cfg = load_config("paper")
    profile = _profile(cfg, "holonomic", (0.3, 0.2), ((1.0, 0.0), (0.0, 1.0)))
    batch = NavBatch(cfg, [profile] * 4, rng=np.random.default_rng(3))
    try:
        filt = CorrectionFilter(ObservationCorrection(gain=noise_gain(np.eye(2), PRE, 0.25), bias=np.array([0.3, 0.2]),
                                                    diff_accel_limit=5.0), batch)
        batch.reset(np.zeros(4, dtype=int))
        filt.start(batch)
        w, seen = batch.window, []
        for _ in range(w + 2):
            a = np.full((4, 2), 0.5)
            obs = torch.from_numpy(batch.step(a)[0]).double()
            filt.step(a, batch)
            filt.apply(obs)
            seen.append(obs)
        newest, oldest = FRAME * (w - 1), 0
        torch.testing.assert_close(seen[-1][:, oldest:oldest + 2], seen[-w][:, newest:newest + 2])
    finally:
        batch.close()


def test_heading_bias_is_read_from_standing_robots():
    """Real differential bodies with a 0.15 rad heading bias: the first readings (every episode
    starts at heading 0) give it within 0.02; an unbiased sensor gives exactly 0."""
    from bullet_transfer.adapt.sensor_fit import heading_bias_estimate
    cfg = load_config("mixed")
    for true_bias, expect in ((0.15, 0.15), (0.0, 0.0)):
        base = next(p for p in cfg.hardware if p.drive == "differential")
        prof = dataclasses.replace(base, sensor=dataclasses.replace(base.sensor, heading_bias=true_bias))
        batch = NavBatch(cfg, [prof] * 64, rng=np.random.default_rng(4))
        try:
            batch.reset(np.zeros(64, dtype=int))
            est = heading_bias_estimate(batch.reading[:, 2])
        finally:
            batch.close()
        assert abs(est - expect) < 0.02 and (expect != 0.0 or est == 0.0), est


def test_rotate_headings_subtracts_the_angle_from_every_frame():
    from bullet_transfer.envs.correction import rotate_headings
    h = torch.tensor([[0.3, 1.0, -2.0], [0.0, 0.5, 3.0]], dtype=torch.float64)  # (B, window)
    obs = torch.zeros(2, FRAME * 3 + 1, dtype=torch.float64)
    obs[:, 2::FRAME][:, :3], obs[:, 3::FRAME][:, :3] = torch.cos(h), torch.sin(h)
    rotate_headings(obs, torch.tensor([0.1, -0.2]), 3)
    want = h - torch.tensor([[0.1], [-0.2]], dtype=torch.float64)
    torch.testing.assert_close(torch.atan2(obs[:, 3::FRAME][:, :3], obs[:, 2::FRAME][:, :3]),
                               torch.atan2(torch.sin(want), torch.cos(want)))


def test_pretrained_range_is_the_convex_hull():
    """The mixed grid's three differential sensors span a triangle: (0.8, 0.8) is outside it
    and goes to the nearest point of its hypotenuse; a grid of four corners keeps the box."""
    import torch as _t

    from bullet_transfer.adapt.estimator import _fills_box, convex_hull, nearest_in_hull
    tri = convex_hull(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]))
    np.testing.assert_allclose(nearest_in_hull(np.array([0.8, 0.8]), tri), [0.5, 0.5])
    np.testing.assert_allclose(nearest_in_hull(np.array([-0.4, 0.3]), tri), [0.0, 0.3])
    np.testing.assert_allclose(nearest_in_hull(np.array([2.0, -1.0]), tri), [1.0, 0.0])
    np.testing.assert_allclose(nearest_in_hull(np.array([0.2, 0.3]), tri), [0.2, 0.3])
    seg = convex_hull(np.array([[0.0, 0.0], [1.0, 1.0]]))
    np.testing.assert_allclose(nearest_in_hull(np.array([1.0, 0.0]), seg), [0.5, 0.5])
    assert _fills_box(_t.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]))
    assert not _fills_box(_t.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]))


def test_a_calibration_run_goes_through_to_the_report(tmp_path):
    """transfer.adapter: calibration end to end on the smoke config: every artifact it writes
    (history.csv included) passes the checks on read, and the report is built; the noise-matched
    new robot's correction is stored and re-read by the evaluation."""
    import csv
    import json

    from bullet_transfer.config import with_overrides
    from bullet_transfer.run.runner import Runner
    base = load_config("smoke")
    data = base.to_dict()
    new = next(h for h in data["hardware"] if h["name"] == base.transfer.hardware)
    noisy = {**new, "name": "noisy", "sensor": {**new["sensor"], "covariance": [[0.2, 0.0], [0.0, 0.2]]}}
    data["hardware"] = list(data["hardware"]) + [noisy]
    data["transfer"]["also_hardware"] = ["noisy"]
    from bullet_transfer.config import config_from_dict
    cfg = with_overrides(config_from_dict(data, "smoke + calibration"),
                         {"transfer.adapter": "calibration", "evaluation.episodes_per_cell": 8})
    Runner(cfg, tmp_path, seeds=(0,), progress=False).run()
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert {r["hardware"] for r in summary["cells"] if r["stage"] == "transfer"} == {base.transfer.hardware, "noisy"}
    with open(tmp_path / "seed_0" / "transfer" / "noisy" / "history.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["iteration"] for r in rows] == [str(i) for i in range(1, len(rows) + 1)] and len(rows) >= 2
    result = json.loads((tmp_path / "seed_0" / "transfer" / "noisy" / "result.json").read_text())
    est = np.asarray(result["noise_covariance_estimate"])  # 4x the pretrained sensors' 0.05 I
    assert np.all(np.linalg.eigvalsh(est) > 0.12) and result["reading_correction"] is not None
    gain = np.asarray(result["reading_correction"]["gain"])
    np.testing.assert_allclose(gain @ est @ gain.T, np.diag([0.05, 0.05]), atol=1e-6)
    assert (tmp_path / "index.html").is_file()

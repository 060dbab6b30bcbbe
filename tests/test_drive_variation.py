"""Grids that vary the drive (configs/husky_grid.yaml): the per-episode weakening of
ActuatorConfig's speed_jitter / turn_jitter (a battery or payload that changes between runs),
and the bias -> z_e map with one intercept per body (learn/estimator.BiasToLatent)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from bullet_transfer.cli import main
from bullet_transfer.config import load_config
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.adapt.estimator import BiasToLatent
from bullet_transfer.envs.correction import CommandOdometry

ROOT = Path(__file__).resolve().parents[1]


def _mixed():
    return load_config(ROOT / "configs" / "mixed.yaml")


def _with_actuator(profile, **kw):
    return dataclasses.replace(profile, actuator=dataclasses.replace(profile.actuator, **kw))


def _drive(batch: NavBatch, action, steps: int = 10) -> np.ndarray:
    batch.reset(np.zeros(batch.n, dtype=np.int64))
    for _ in range(steps):
        batch.step(np.tile(action, (batch.n, 1)))
    return batch.true_pose.copy()


def test_without_jitter_the_drive_is_nominal_and_no_number_is_drawn():
    cfg = _mixed()
    profiles = [cfg.profile("diff0"), cfg.profile("holo0")]
    a, b = NavBatch(cfg, profiles, rng=np.random.default_rng(3)), NavBatch(cfg, profiles, rng=np.random.default_rng(3))
    try:
        assert not a.jittered
        a.reset([0, 1])
        assert np.array_equal(a.command_scale, a.nominal_scale)
        b.reset([0, 1])
        # The generators are in the same state: a reset without jitter draws nothing extra
        # (configs without it keep their recorded numbers; tests/pinned_numbers.json).
        assert a.np_random.random() == b.np_random.random()
    finally:
        a.close()
        b.close()


def test_jitter_weakens_each_episode_within_its_range_and_follows_the_seed():
    cfg = _mixed()
    diff = _with_actuator(cfg.profile("diff0"), speed_jitter=0.4, turn_jitter=0.2)
    holo = _with_actuator(cfg.profile("holo0"), speed_jitter=0.3, turn_jitter=0.9)
    batch = NavBatch(cfg, [diff] * 8 + [holo] * 8, rng=np.random.default_rng(0))
    try:
        scales = []
        for _ in range(3):
            batch.reset(np.zeros(16, dtype=np.int64))
            scales.append(batch.command_scale.copy())
        ratio = np.stack(scales) / batch.nominal_scale  # (episodes, slots, 2)
        assert np.all(ratio <= 1.0)
        assert np.all(ratio[:, :8, 0] >= 0.6) and np.all(ratio[:, :8, 1] >= 0.8)
        assert np.all(ratio[:, 8:] >= 0.7)
        assert np.array_equal(ratio[:, 8:, 0], ratio[:, 8:, 1])  # a holonomic robot: one speed draw
        assert not np.allclose(ratio[:, :8, 0], ratio[:, :8, 1])  # differential: independent draws
        assert len(np.unique(ratio[:, :8, 0])) == 24  # a new draw per slot and episode
        # Only the reset slots get a new drive; the others keep theirs.
        before = batch.command_scale.copy()
        batch.reset([0], slots=[3])
        changed = np.flatnonzero((batch.command_scale != before).any(axis=1))
        assert changed.tolist() == [3]
        again = NavBatch(cfg, [diff] * 8 + [holo] * 8, rng=np.random.default_rng(0))
        try:
            again.reset(np.zeros(16, dtype=np.int64))
            assert np.array_equal(again.command_scale, scales[0])
        finally:
            again.close()
    finally:
        batch.close()


def test_a_jittered_robot_drives_and_turns_less_than_the_nominal_one():
    cfg = _mixed()
    nominal = cfg.profile("diff0")
    weak = _with_actuator(nominal, speed_jitter=0.6, turn_jitter=0.6)
    batch = NavBatch(cfg, [nominal] * 4 + [weak] * 4, rng=np.random.default_rng(1))
    try:
        pose = _drive(batch, [1.0, 0.0])
        dist = np.hypot(pose[:, 0], pose[:, 1])
        factor = batch.command_scale[4:, 0] / batch.nominal_scale[4:, 0]
        assert dist[4:].max() < dist[:4].min()
        # Distance follows the drawn speed (the same physics, a scaled command).
        assert np.allclose(dist[4:] / dist[:4].mean(), factor, atol=0.08)
        pose = _drive(batch, [0.0, 0.3], steps=5)
        turned = np.abs(pose[:, 2])
        assert turned[4:].max() < turned[:4].min()
    finally:
        batch.close()


def test_odometry_knows_only_the_nominal_drive():
    cfg = _mixed()
    weak = _with_actuator(cfg.profile("diff0"), speed_jitter=0.5, turn_jitter=0.5)
    batch = NavBatch(cfg, [weak] * 4, rng=np.random.default_rng(2))
    try:
        batch.reset(np.zeros(4, dtype=np.int64))
        assert not np.array_equal(batch.command_scale, batch.nominal_scale)
        odo = CommandOdometry(batch, diff_accel_limit=5.0)
        assert np.array_equal(odo.scale, batch.nominal_scale)  # the episode's draw stays hidden
    finally:
        batch.close()


@pytest.mark.parametrize(("value", "says"), [("-0.1", "0.95"), ("0.96", "0.95"), (".nan", "finite")])
def test_a_jitter_out_of_range_is_one_line_naming_file_key_and_range(tmp_path, capsys, value, says):
    text = (ROOT / "configs" / "smoke.yaml").read_text()
    shifted = "sensor: {bias: [0.6, 0.0]"
    bad = text.replace(shifted, f"actuator: {{speed_jitter: {value}}}, {shifted}", 1)
    assert bad != text
    (tmp_path / "bad.yaml").write_text(bad)
    out = tmp_path / "out"
    code = main(["pretrain", str(tmp_path / "bad.yaml"), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "Traceback" not in err
    assert "bad.yaml" in err and "actuator.speed_jitter" in err and says in err
    assert not out.exists()


def _embedding_model(means) -> SimpleNamespace:
    """What BiasToLatent reads of a model: the pretrained hardware means."""
    return SimpleNamespace(hw_embedding=SimpleNamespace(mean=torch.tensor(np.asarray(means), dtype=torch.float32)))


def _sensor(profile, bias):
    return dataclasses.replace(profile, sensor=dataclasses.replace(profile.sensor, bias=bias))


def test_one_body_per_drive_is_the_single_affine_fit():
    cfg = _mixed()
    pre = list(cfg.pretrain_profiles)
    rng = np.random.default_rng(0)
    means = rng.normal(size=(len(pre), 3))
    to_latent = BiasToLatent(_embedding_model(means), pre)
    for drive in ("holonomic", "differential"):
        idx = [j for j, p in enumerate(pre) if p.drive == drive]
        design = np.column_stack([[pre[j].sensor.bias for j in idx], np.ones(len(idx))])
        w = np.linalg.lstsq(design, means[idx].astype(np.float32).astype(np.float64), rcond=None)[0]
        bias = torch.tensor([[0.3, 0.2]])
        expect = (np.array([[0.3, 0.2]], dtype=np.float32).astype(np.float64) @ w[:2] + w[2]).astype(np.float32)
        assert torch.equal(to_latent(bias, drive), to_latent(bias, drive, pre[idx[0]].body))
        assert np.allclose(to_latent(bias, drive).numpy(), expect, atol=1e-6)


def test_a_body_gets_its_own_intercept_and_shares_the_bias_slope():
    cfg = load_config(ROOT / "configs" / "husky.yaml")
    diff, husky = cfg.profile("diff0"), cfg.profile("husky")
    assert diff.body != husky.body
    slope = np.array([[0.8, -0.3, 0.1], [0.2, 0.5, -0.4]])
    b_diff, b_husky = np.array([0.1, 0.2, 0.3]), np.array([-0.5, 0.4, 0.0])
    grid = [(diff, (0.0, 0.0)), (diff, (1.0, 0.0)), (diff, (0.0, 1.0)), (husky, (0.0, 0.0)), (husky, (1.0, 0.0))]
    pre = [_sensor(p, b) for p, b in grid]
    means = [np.array(b) @ slope + (b_husky if p is husky else b_diff) for p, b in grid]
    to_latent = BiasToLatent(_embedding_model(means), pre)
    # Husky's sensor it never pretrained with: predicted from how the shipped robot's z_e moves.
    z = to_latent(torch.tensor([[0.0, 1.0]]), "differential", husky.body)
    assert np.allclose(z.numpy(), slope[1] + b_husky, atol=1e-5)
    assert np.allclose(to_latent(torch.tensor([[0.5, 0.5]]), "differential", diff.body).numpy(),
                       0.5 * slope.sum(0) + b_diff, atol=1e-5)
    # A body no pretrained robot has: the mean of the intercepts.
    other = dataclasses.replace(husky.body, track=1.0)
    assert np.allclose(to_latent(torch.tensor([[0.0, 0.0]]), "differential", other).numpy(),
                       0.5 * (b_diff + b_husky), atol=1e-5)


def test_the_nearest_profile_anchor_is_a_pretrained_profiles_own_bias_and_mean():
    """``identification.descriptor.anchor: profile``: a bias estimate is anchored at the nearest
    pretrained profile of its drive, on its body where one has it, with that profile's z_e mean
    exactly (not the affine map's value there)."""
    cfg = load_config(ROOT / "configs" / "husky.yaml")
    diff, husky = cfg.profile("diff0"), cfg.profile("husky")
    grid = [(diff, (0.0, 0.0)), (diff, (1.0, 0.0)), (diff, (0.0, 1.0)), (husky, (0.0, 0.0)), (husky, (1.0, 0.0))]
    pre = [_sensor(p, b) for p, b in grid]
    means = np.random.default_rng(3).normal(size=(len(pre), 3))  # far from affine in the bias
    to_latent = BiasToLatent(_embedding_model(means), pre)
    bias = torch.tensor([[0.1, 0.8], [0.9, -0.4], [-2.0, -1.0]])
    point, z, index = to_latent.nearest_profile(bias, "differential", diff.body)
    assert point.tolist() == [[0.0, 1.0], [1.0, 0.0], [0.0, 0.0]] and index.tolist() == [2, 1, 0]
    assert torch.equal(z, torch.tensor(means[[2, 1, 0]], dtype=torch.float32))
    # Husky's profiles only, though (0, 1) is the nearest bias of the drive.
    point, z, _ = to_latent.nearest_profile(bias[:1], "differential", husky.body)
    assert point.tolist() == [[0.0, 0.0]] and torch.equal(z, torch.tensor(means[[3]], dtype=torch.float32))
    # A body none of them has: every profile of the drive.
    other = dataclasses.replace(husky.body, track=1.0)
    assert to_latent.nearest_profile(bias[:1], "differential", other)[0].tolist() == [[0.0, 1.0]]
    # Held: a slot keeps its profile until another is nearer by more than the margin.
    near_both = torch.tensor([[0.45, 0.55], [0.2, 0.9]])  # 0.07 and 0.78 nearer (0, 1) than (1, 0)
    held = torch.tensor([1, 1])
    assert to_latent.nearest_profile(near_both, "differential", diff.body, held, 0.2)[2].tolist() == [1, 2]
    assert to_latent.nearest_profile(near_both, "differential", diff.body, held, 0.0)[2].tolist() == [2, 2]
    assert to_latent.nearest_profile(near_both, "differential", diff.body, torch.tensor([-1, -1]), 0.2)[2].tolist() == [2, 2]


def test_the_husky_grid_config_varies_drives_and_holds_three_new_pairs():
    cfg, old = load_config(ROOT / "configs" / "husky_grid.yaml"), load_config(ROOT / "configs" / "husky.yaml")
    pre = list(cfg.pretrain_profiles)
    assert {p.drive for p in pre} == {"differential"} and len({p.body for p in pre}) == 2
    shipped = [p for p in pre if p.body is None]
    assert all((p.actuator.speed_jitter, p.actuator.turn_jitter) == (0.35, 0.35) for p in shipped)
    assert all(p.actuator.speed_jitter == 0.0 for p in pre if p.body is not None)
    husky, weak, slow = (cfg.profile(n) for n in cfg.new_hardware)
    assert husky.body == old.profile("husky").body and husky.sensor.bias == (0.5, 0.5)
    assert {p.sensor.bias for p in pre if p.body == husky.body} == {p.sensor.bias for p in shipped}
    assert husky.sensor.bias not in {p.sensor.bias for p in pre}  # a sensor no robot pretrained with
    # The actuator variants lie inside the weakening the grid saw: 1 - 0.35 <= 0.7, 1.8 / 2.5.
    assert (weak.actuator.gain, slow.actuator.max_speed / slow.actuator.max_turn_rate) == (0.7, 1.8 / 4.0)
    assert 1 - 0.35 <= weak.actuator.gain and 1 - 0.35 <= slow.actuator.max_speed / 2.5
    assert cfg.transfer.adapter == "calibration" and cfg.tasks == old.tasks


def test_the_expected_nearest_profile_prefers_the_same_body_among_equal_sensors():
    from bullet_transfer.analysis.claims import expected_nearest

    cfg = load_config(ROOT / "configs" / "husky_grid.yaml")
    # diff_weak has diff0's and husky0's sensor: the same body decides. husky_new's (0.5, 0.5) is
    # as far from (0, 0), (1, 0) and (0, 1): no prediction.
    assert [expected_nearest(cfg, n) for n in cfg.new_hardware] == [None, "diff0", "diff0"]
    cross = dataclasses.replace(cfg, hardware=tuple(dataclasses.replace(p, sensor=dataclasses.replace(
        p.sensor, bias=(0.2, 0.9))) if p.name == "husky_new" else p for p in cfg.hardware))
    assert expected_nearest(cross, "husky_new") == "husky2"  # diff2 is as close: Husky's own decides
    assert expected_nearest(load_config("paper"), "sensor4") == "sensor3"
    assert expected_nearest(load_config("mixed"), "diff_new") is None  # equidistant: no prediction


def test_sensor_separation_leaves_out_pairs_of_bodies_with_one_sensor():
    from bullet_transfer.analysis.claims import separation_margins

    cfg = load_config(ROOT / "configs" / "husky_grid.yaml")
    pre = list(cfg.pretrain_profiles)  # diff0-2, then husky0-2 with the same three sensors
    means = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.01, 0.0], [1.0, 0.02], [0.0, 1.02]])
    emb = SimpleNamespace(mean=means, log_std=torch.full((6, 2), -3.0))
    model = SimpleNamespace(task_embedding=emb, hw_embedding=emb)
    gap = 1.0 - 2 * np.linalg.norm(np.exp([-3.0, -3.0]))  # the closest pair of different sensors
    assert separation_margins(model)["hw"] < 0  # every pair: diff0 and husky0 overlap
    assert np.isclose(separation_margins(model, pre)["hw"], gap - 0.01, atol=1e-4)  # husky0 vs diff1


def test_simulation_batches_load_no_visual_shapes_and_drive_the_same():
    """Husky's visual meshes cost ~7.5 MB per robot; a simulation batch leaves them out (a
    rendered one keeps them) and every pose and reading stays bit-identical."""
    cfg = load_config(ROOT / "configs" / "husky_grid.yaml")
    profiles = [cfg.profile(n) for n in ("husky_new", "diff_weak", "diff0")]
    runs = []
    for visual in (True, False):
        batch = NavBatch(cfg, profiles, rng=np.random.default_rng(5), visual_shapes=visual)
        try:
            world, _ = batch.worlds[0]
            meshes = [shape[4] for shape in world.client.getVisualShapeData(world.robots[0].body) if shape[4]]
            assert world.drive == "differential" and (len(meshes) > 0) == visual  # Husky's .dae meshes
            rng = np.random.default_rng(1)
            batch.reset([1, 2, 3])
            steps = [batch.step(rng.uniform(-1, 1, (3, 2))) for _ in range(15)]
            runs.append(np.concatenate([np.concatenate([obs.ravel(), info["true_position"].ravel()])
                                        for obs, _, _, info in steps]))
        finally:
            batch.close()
    assert np.array_equal(runs[0], runs[1])


def test_with_the_drive_column_a_grid_that_varies_the_drive_gives_z_e_its_drive():
    """``identification.descriptor.drive.reference: latent``: where the pretrained robots of a drive
    differ in their drive (drive_fit.drive_level, the log of the mean top speed), BiasToLatent fits
    z_e = W bias + w_level level + b_body; the level is clipped to the pretrained range, and none
    (or NaN) is their mean. Without the column (the default) it is exactly the map without it."""
    from bullet_transfer.adapt.drive_fit import drive_level

    cfg = load_config(ROOT / "configs" / "husky.yaml")
    diff, husky = cfg.profile("diff0"), cfg.profile("husky")
    slope, w_level = np.array([[0.8, -0.3, 0.1], [0.2, 0.5, -0.4]]), np.array([0.6, -0.2, 0.3])
    b_diff, b_husky = np.array([0.1, 0.2, 0.3]), np.array([-0.5, 0.4, 0.0])
    weak = _with_actuator(diff, gain=0.6, speed_jitter=0.1)
    corners = [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)]
    grid = [(p, b) for p in (diff, weak) for b in corners] + [(husky, (0.0, 0.0)), (husky, (1.0, 0.0))]
    pre = [_sensor(p, b) for p, b in grid]
    means = [np.array(b) @ slope + drive_level(p) * w_level + (b_husky if p is husky else b_diff) for p, b in grid]
    to_latent = BiasToLatent(_embedding_model(means), pre, drive_column=True)
    levels = [drive_level(p) for p in pre]
    assert to_latent.level_bounds("differential") == pytest.approx((min(levels), max(levels)))
    bias = torch.tensor([[0.5, 0.5]])
    at = np.log(diff.actuator.max_speed * 0.8)
    expect = 0.5 * slope.sum(0) + at * w_level + b_diff
    assert np.allclose(to_latent(bias, "differential", diff.body, torch.tensor([at])).numpy(), expect, atol=1e-4)
    # Beyond the pretrained drives: clipped to the nearest; none or NaN: the pretrained robots' mean.
    fast = to_latent(bias, "differential", diff.body, torch.tensor([np.log(50.0)]))
    assert np.allclose(fast.numpy(), 0.5 * slope.sum(0) + max(levels) * w_level + b_diff, atol=1e-4)
    mean = 0.5 * slope.sum(0) + np.mean(levels) * w_level + b_diff
    assert np.allclose(to_latent(bias, "differential", diff.body).numpy(), mean, atol=1e-4)
    assert torch.equal(to_latent(bias, "differential", diff.body, torch.tensor([float("nan")])),
                       to_latent(bias, "differential", diff.body))
    # Off by default: the map without the column, bit for bit, and no drive it carries.
    plain, without = BiasToLatent(_embedding_model(means), pre), BiasToLatent(_embedding_model(means), pre, drive_column=False)
    assert plain.level_bounds("differential") is None
    assert torch.equal(plain(bias, "differential", diff.body, torch.tensor([at])), without(bias, "differential", diff.body))

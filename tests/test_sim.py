"""Tests for the physics layer (bullet_transfer.sim). Whole file runs in a few seconds."""

from __future__ import annotations

import gc
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pybullet
import pytest

from bullet_transfer.config import PhysicsConfig
from bullet_transfer.sim import BatchedWorld, DifferentialRobot, HolonomicRobot, urdf_path
from bullet_transfer.sim.robots import joint_name_map
from bullet_transfer.sim.client import direct_client

REPO = Path(__file__).resolve().parents[1]


PHYSICS = PhysicsConfig()  # the config's defaults: the one home of the physics settings


def world(drive: str, n: int) -> BatchedWorld:
    return BatchedWorld(drive, n, timestep=PHYSICS.timestep(drive), substeps=PHYSICS.substeps(drive),
                        solver_iterations=PHYSICS.solver_iterations)


def wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def run_const(world, cmd, k):
    c = np.tile(np.asarray(cmd, dtype=np.float64), (world.n, 1))
    for _ in range(k):
        world.apply_commands(c)
        world.step()
    return world.poses()


# --------------------------------------------------------------------------- URDFs
def test_urdfs_load_without_warnings():
    code = textwrap.dedent(
        f"""
        import sys
        sys.path.insert(0, {str(REPO)!r})
        import pybullet as p
        from bullet_transfer.sim.robots import urdf_path
        cid = p.connect(p.DIRECT)
        h = p.loadURDF(urdf_path("holonomic.urdf"), useFixedBase=True, physicsClientId=cid)
        d = p.loadURDF(urdf_path("differential.urdf"), flags=p.URDF_USE_IMPLICIT_CYLINDER, physicsClientId=cid)
        d2 = p.loadURDF(urdf_path("differential.urdf"), physicsClientId=cid)
        assert h >= 0 and d >= 0 and d2 >= 0
        print("LOADED", p.getNumJoints(h, physicsClientId=cid), p.getNumJoints(d, physicsClientId=cid))
        p.disconnect(cid)
        """
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out
    assert "LOADED 3 3" in out
    low = out.lower()
    assert "warning" not in low and "b3warning" not in low and "error" not in low, out
    assert "no inertial data" not in low, out


def test_urdf_path_resolves():
    for name in ("holonomic.urdf", "differential.urdf"):
        assert Path(urdf_path(name)).is_file()
    with pytest.raises(FileNotFoundError):
        urdf_path("nope.urdf")


def test_joint_name_maps():
    c = direct_client()
    try:
        h = HolonomicRobot(c)
        d = DifferentialRobot(c)
        assert {"x_joint", "y_joint", "yaw_joint"} <= set(h.joints)
        assert {"left_wheel_joint", "right_wheel_joint", "caster_joint"} <= set(d.joints)
        assert joint_name_map(c, d.body) == d.joints
        assert d.joints["left_wheel_joint"] == d.left_joint
        assert h.drive == "holonomic" and d.drive == "differential"
        # geometry read from the body matches the URDF
        assert d.wheel_radius == pytest.approx(0.1)
        assert d.track_width == pytest.approx(0.4)
        assert d.rest_height == pytest.approx(0.1)
    finally:
        c.disconnect()


# --------------------------------------------------------------------------- holonomic
@pytest.mark.parametrize("cmd", [(3.0, -2.0), (-1.0, 0.5), (6.0, 0.0)])
def test_holonomic_constant_velocity(cmd):
    w = world("holonomic", 2)
    try:
        w.reset(np.arange(2), np.array([[0.0, 0.0, 0.0], [1.0, -2.0, 0.0]]))
        k = 10
        p = run_const(w, cmd, k)
        expected = np.array(cmd) * k * w.control_dt
        for i, start in enumerate([(0.0, 0.0), (1.0, -2.0)]):
            disp = p[i, :2] - np.array(start)
            assert np.linalg.norm(disp - expected) <= 0.05 * np.linalg.norm(expected)
            assert abs(p[i, 2]) < 1e-6  # yaw held
    finally:
        w.close()


def test_holonomic_reaches_speed_in_one_step():
    w = world("holonomic", 1)
    try:
        p = run_const(w, (6.0, 0.0), 1)
        assert p[0, 0] == pytest.approx(6.0 * w.control_dt, rel=0.05)
    finally:
        w.close()


# --------------------------------------------------------------------------- differential
@pytest.fixture(scope="module")
def diff_world():
    w = world("differential", 2)
    yield w
    w.close()


@pytest.mark.parametrize("yaw0", [0.0, math.pi / 2])
def test_differential_straight_along_heading(diff_world, yaw0):
    w = diff_world
    v, k = 1.0, 20
    w.reset(np.arange(2), np.array([[0.0, 0.0, yaw0], [2.0, 1.0, yaw0]]))
    p = run_const(w, (v, 0.0), k)
    heading = np.array([math.cos(yaw0), math.sin(yaw0)])
    for i, start in enumerate([(0.0, 0.0), (2.0, 1.0)]):
        disp = p[i, :2] - np.array(start)
        along = float(disp @ heading)
        across = float(abs(disp[0] * heading[1] - disp[1] * heading[0]))
        # measured: ~1.9 m of 2.0 m (friction-limited start-up), lateral drift < 1 cm
        assert along == pytest.approx(v * k * w.control_dt, rel=0.10)
        assert across < 0.05
        assert abs(wrap(p[i, 2] - yaw0)) < 0.05


def test_differential_turns_counter_clockwise(diff_world):
    w = diff_world
    w.reset(np.arange(2), np.zeros((2, 3)))
    p = run_const(w, (0.0, 1.0), 5)
    # ~0.5 rad expected; measured ~0.45 (spin-up)
    assert 0.3 < p[0, 2] < 0.6
    w.reset(np.arange(2), np.zeros((2, 3)))
    p = run_const(w, (0.5, -1.0), 5)
    assert p[0, 2] < -0.3


def test_differential_wheel_speeds_match_kinematics(diff_world):
    w = diff_world
    w.reset(np.arange(2), np.zeros((2, 3)))
    v, om = 0.8, 0.6
    run_const(w, (v, om), 10)
    r = w.robots[0]
    wl = w.client.getJointState(r.body, r.joints["left_wheel_joint"])[1]
    wr = w.client.getJointState(r.body, r.joints["right_wheel_joint"])[1]
    el = (v - om * r.track_width / 2) / r.wheel_radius
    er = (v + om * r.track_width / 2) / r.wheel_radius
    assert r.wheel_speeds(v, om) == pytest.approx((el, er))
    assert wl == pytest.approx(el, rel=0.02)
    assert wr == pytest.approx(er, rel=0.02)


def test_reset_sets_pose_exactly():
    for drive in ("holonomic", "differential"):
        w = world(drive, 3)
        try:
            poses = np.array([[1.0, 2.0, 0.3], [-1.0, 0.5, -2.0], [0.0, 0.0, math.pi / 2]])
            w.reset(np.array([2, 0, 1]), poses)
            got = w.poses()
            np.testing.assert_allclose(got[[2, 0, 1]], poses, atol=1e-9)
        finally:
            w.close()


# --------------------------------------------------------------------------- stability
@pytest.mark.parametrize("drive", ["holonomic", "differential"])
def test_stability_random_commands(drive):
    rng = np.random.default_rng(1234)
    n = 4
    w = world(drive, n)
    try:
        hi = np.array([5.0, 5.0]) if drive == "holonomic" else np.array([5.0, 3.0])
        max_rp = 0.0
        max_dz = 0.0
        for _ in range(400):
            w.apply_commands(rng.uniform(-hi, hi, size=(n, 2)))
            w.step()
            p = w.poses()
            assert np.all(np.isfinite(p))
            if drive == "differential":
                for r in w.robots:
                    pos, (roll, pitch, _) = r.base_state()
                    max_rp = max(max_rp, abs(roll), abs(pitch))
                    max_dz = max(max_dz, abs(pos[2] - r.rest_height))
        if drive == "differential":
            # measured with the default PhysicsConfig: |roll|,|pitch| < 0.04 rad, |dz| < 2 mm
            assert max_rp < 0.15, max_rp
            assert max_dz < 0.02, max_dz
        else:
            assert np.all(np.abs(p[:, 2]) < 1e-6)
    finally:
        w.close()


# --------------------------------------------------------------------------- determinism
@pytest.mark.parametrize("drive", ["holonomic", "differential"])
def test_determinism(drive):
    rng = np.random.default_rng(7)
    cmds = rng.uniform(-3, 3, size=(60, 3, 2))
    worlds = [world(drive, 3), world(drive, 3)]
    try:
        out = []
        for w in worlds:
            w.reset(np.arange(3), np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [-1.0, 0.0, -2.0]]))
            traj = []
            for c in cmds:
                w.apply_commands(c)
                w.step()
                traj.append(w.poses())
            out.append(np.array(traj))
        assert np.array_equal(out[0], out[1])
    finally:
        for w in worlds:
            w.close()


def _physics_world(drive: str, n: int) -> BatchedWorld:
    """A world as the envs build them: without visual shapes, so closing it keeps it."""
    return BatchedWorld(drive, n, timestep=PHYSICS.timestep(drive), substeps=PHYSICS.substeps(drive),
                        solver_iterations=PHYSICS.solver_iterations, visual_shapes=False)


def _random_episode(w: BatchedWorld, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    w.reset(np.arange(w.n), rng.uniform(-2, 2, size=(w.n, 3)))
    traj = []
    for _ in range(40):
        w.apply_commands(rng.uniform(-3, 3, size=(w.n, 2)))
        w.step()
        traj.append(w.poses())
    return np.array(traj)


@pytest.mark.parametrize("drive", ["holonomic", "differential"])
def test_a_kept_world_gives_the_trajectories_of_a_new_one_bit_for_bit(drive):
    from bullet_transfer.sim import world_pool

    def disconnect(parts):
        parts[0].disconnect()

    fresh = []
    for seed in range(3):  # each in a new client: nothing kept when it is built
        world_pool.clear(disconnect)
        w = _physics_world(drive, 4)
        fresh.append(_random_episode(w, seed))
        w.close()
    world_pool.clear(disconnect)
    w = _physics_world(drive, 4)
    _random_episode(w, 99)  # the kept world has a history of its own
    w.close()
    assert world_pool.kept_robots() == 4
    for seed in range(3):
        reused = _physics_world(drive, 4)
        assert world_pool.kept_robots() == 0, "the closed world was not taken over"
        assert np.allclose(reused.poses(), 0.0, atol=1e-9)  # reset like a new world: at the origin
        assert np.array_equal(_random_episode(reused, seed), fresh[seed]), seed
        reused.close()


def test_the_pool_keeps_only_finite_physics_worlds_and_bounds_its_size():
    from bullet_transfer.sim import world_pool

    freed = []
    world_pool.clear(lambda parts: parts[0].disconnect())
    world("holonomic", 2).close()  # visual shapes: rendering tints them, never kept
    assert world_pool.kept_robots() == 0
    w = _physics_world("holonomic", 2)
    w.reset(np.arange(2), np.array([[np.nan, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    w.close()  # a non-finite pose: disconnected
    assert world_pool.kept_robots() == 0
    w = _physics_world("holonomic", 3)
    del w  # never closed: garbage collection disconnects it (it may run inside the pool's lock)
    gc.collect()
    assert world_pool.kept_robots() == 0
    worlds = [_physics_world("holonomic", k) for k in range(1, world_pool.MAX_WORLDS + 2)]
    for w in worlds:
        w.close()
    assert world_pool.kept_robots() == sum(range(2, world_pool.MAX_WORLDS + 2))  # the oldest went first
    clients = [w.client for w in worlds[1:]]
    assert world_pool.clear(lambda parts: freed.append(parts[0])) == world_pool.MAX_WORLDS
    assert freed == clients and world_pool.kept_robots() == 0
    for c in freed:
        c.disconnect()


# --------------------------------------------------------------------------- misc
def test_close_idempotent():
    w = world("differential", 2)
    assert not w.closed
    w.close()
    assert w.closed
    w.close()
    w.__del__()
    with world("holonomic", 1) as w2:
        pass
    assert w2.closed


def test_world_defaults_and_validation():
    for drive, (dt, sub) in {"holonomic": (0.1, 1), "differential": (0.05, 2)}.items():
        w = world(drive, 1)
        try:
            assert w.timestep == dt and w.substeps == sub
            assert w.control_dt == pytest.approx(0.1)
            assert w.poses().shape == (1, 3) and w.poses().dtype == np.float64
        finally:
            w.close()
    w = BatchedWorld("holonomic", 2, timestep=0.05, substeps=2, solver_iterations=5)
    try:
        assert w.control_dt == pytest.approx(0.1)
        with pytest.raises(ValueError):
            w.apply_commands(np.zeros((3, 2)))
    finally:
        w.close()
    with pytest.raises(ValueError):
        BatchedWorld("tank", 1, timestep=0.1, substeps=1, solver_iterations=10)


def test_robot_robot_collisions_off():
    # two differential robots at the same spot do not push each other
    w = world("differential", 2)
    try:
        p = run_const(w, (0.0, 0.0), 10)
        np.testing.assert_allclose(p, 0.0, atol=1e-3)
        pts = w.client.getContactPoints(w.robots[0].body, w.robots[1].body)
        assert len(pts) == 0
    finally:
        w.close()

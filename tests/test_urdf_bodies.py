"""Robots from URDF (issue #17): a hardware profile's ``body``.

The matrix: each body (the two shipped ones, given explicitly, and pybullet_data's four-wheel
skid-steer Husky) loads in a NavBatch, drives forward and turns as commanded; five broken
profiles each end in one clear line and exit status 2 through the CLI.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from bullet_transfer.config import BodyConfig, ConfigError, config_from_dict, load_config, sim_body
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.sim import DEFAULT_BODIES, BatchedWorld

ROOT = Path(__file__).resolve().parents[1]
SMOKE = yaml.safe_load((ROOT / "configs" / "smoke.yaml").read_text())
CLI = [sys.executable, "-m", "bullet_transfer.cli"]

HUSKY = {"urdf": "husky/husky.urdf", "casters": [],
         "left_wheels": ["front_left_wheel", "rear_left_wheel"],
         "right_wheels": ["front_right_wheel", "rear_right_wheel"],
         # the URDF's wheel joints have no effort limit; a skid steer turns as if its track
         # were wider than the geometric 0.571 m (its wheels scrub sideways): 1.75 m measured
         # (at 0.571 it turns 0.1-0.45 of the commanded angle, at 1.4 0.7-0.85; README)
         "wheel_torque": 40.0, "track": 1.75}
BODIES = {
    "holonomic": ("holonomic", {"urdf": "holonomic.urdf"}),
    "differential": ("differential", {"urdf": "differential.urdf"}),
    "husky": ("differential", HUSKY),
}


def _config(drive: str, body: dict | None, tmp: Path | None = None, **extra):
    """The smoke config whose transfer profile ``new`` has this drive and body."""
    data = copy.deepcopy(SMOKE)
    new = data["hardware"][2]
    new.update(drive=drive, **extra)
    if body is not None:
        new["body"] = body
    if tmp is None:
        return config_from_dict(data)
    path = tmp / "bad.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


# --------------------------------------------------------------------------- the mechanism
def test_shipped_bodies_are_entries_of_the_mechanism():
    for drive, urdf in (("holonomic", "holonomic.urdf"), ("differential", "differential.urdf")):
        assert sim_body(drive, BodyConfig(urdf=urdf)) == DEFAULT_BODIES[drive]
        assert sim_body(drive, None) is DEFAULT_BODIES[drive]
    # the friction values that were module constants: ground 1.0, wheels 1.0, caster 0.03
    d = DEFAULT_BODIES["differential"]
    assert (d.ground_friction, d.wheel_friction, d.caster_friction) == (1.0, 1.0, 0.03)


def test_a_profile_without_body_keeps_its_config_dict_and_hash():
    cfg = config_from_dict(copy.deepcopy(SMOKE))
    assert all("body" not in hw for hw in cfg.to_dict()["hardware"])
    with_body = _config("holonomic", {"urdf": "holonomic.urdf"})
    assert with_body.hash() != cfg.hash()  # naming a body is part of the experiment
    assert with_body.to_dict()["hardware"][2]["body"]["urdf"] == "holonomic.urdf"
    # round trip (workers, checkpoints): the dict rebuilds the same config
    assert config_from_dict(with_body.to_dict(), "stored config").hash() == with_body.hash()


def test_a_urdf_beside_the_config_is_recorded_by_its_absolute_path(tmp_path):
    (tmp_path / "robots").mkdir()
    (tmp_path / "robots" / "mine.urdf").write_text((ROOT / "urdf" / "differential.urdf").read_text())
    path = _config("differential", {"urdf": "robots/mine.urdf"}, tmp_path)
    cfg = load_config(path)
    urdf = cfg.profile("new").body.urdf
    assert Path(urdf).is_absolute() and Path(urdf) == (tmp_path / "robots" / "mine.urdf").resolve()
    again = config_from_dict(cfg.to_dict(), "stored config")  # found without the config's folder
    assert again.hash() == cfg.hash()


# --------------------------------------------------------------------------- the test matrix
def _drive(batch: NavBatch, action, steps: int) -> dict:
    batch.reset(np.zeros(batch.n, dtype=np.int64))
    a = np.tile(np.asarray(action, dtype=np.float64), (batch.n, 1))
    for _ in range(steps):
        _, _, _, info = batch.step(a)
    return info


@pytest.mark.parametrize("name", sorted(BODIES))
def test_body_drives_forward_and_turns_as_commanded(name):
    drive, body = BODIES[name]
    cfg = _config(drive, body)
    profile = cfg.profile("new")
    batch = NavBatch(cfg, [profile] * 2)
    try:
        [(world, _)] = batch.worlds
        assert world.body == sim_body(drive, profile.body)
        dt = cfg.physics.control_dt
        speed = profile.actuator.max_speed * profile.actuator.gain
        if drive == "holonomic":  # 1 m/s along x, then along -y; the heading stays 0
            for action, direction in (((1.0 / speed, 0.0), (1.0, 0.0)), ((0.0, -1.0 / speed), (0.0, -1.0))):
                info = _drive(batch, action, 20)
                np.testing.assert_allclose(info["true_position"], np.tile(2.0 * np.array(direction), (2, 1)),
                                           atol=0.02)
                np.testing.assert_allclose(info["true_heading"], 0.0, atol=1e-6)
            return
        turn = profile.actuator.max_turn_rate * profile.actuator.gain
        info = _drive(batch, (1.0 / speed, 0.0), 20)  # 1 m/s for 2 s along the heading (x)
        along, across = info["true_position"][:, 0], info["true_position"][:, 1]
        np.testing.assert_allclose(along, 20 * dt, rtol=0.10)  # friction-limited start-up
        assert np.all(np.abs(across) < 0.05) and np.all(np.abs(info["true_heading"]) < 0.05)
        # 1 rad/s in place: the shipped robot ~0.45 rad after 0.5 s; the skid steer 2 rad in 2 s
        # within 15% (spin-up included)
        steps, lo, hi = (5, 0.3, 0.6) if name == "differential" else (20, 0.85 * 2.0, 1.15 * 2.0)
        for sign in (1.0, -1.0):
            info = _drive(batch, (0.0, sign / turn), steps)
            yaw = sign * info["true_heading"]
            assert np.all((lo < yaw) & (yaw < hi)), (name, sign, info["true_heading"])
            for robot in world.robots:  # it stays level
                _, (roll, pitch, _) = robot.base_state()
                assert abs(roll) < 0.05 and abs(pitch) < 0.05, (name, roll, pitch)
    finally:
        batch.close()


def test_skid_steer_drives_every_wheel_of_a_side_alike():
    body = sim_body("differential", _config("differential", HUSKY).profile("new").body)
    w = BatchedWorld("differential", 1, timestep=0.05, substeps=2, solver_iterations=10, body=body)
    try:
        r = w.robots[0]
        assert r.sides == (2, 2) and r.wheel_radius == pytest.approx(0.17775)
        assert r.track_width == pytest.approx(1.75) and r.max_torque == [40.0] * 4
        names = HUSKY["left_wheels"] + HUSKY["right_wheels"]
        for cmd in ((1.0, 0.0), (0.0, 1.0)):  # straight: every wheel at v / r; turning: left back, right on
            for _ in range(10):
                w.apply_commands(np.array([cmd]))
                w.step()
            speeds = {n: w.client.getJointState(r.body, r.joints[n])[1] for n in names}
            left, right = r.wheel_speeds(*cmd)
            if cmd[1] == 0.0:
                for n, v in speeds.items():
                    assert v == pytest.approx(1.0 / r.wheel_radius, rel=0.05), speeds
            else:  # the wheels scrub: they follow their targets only roughly
                assert all(speeds[n] < 0 for n in HUSKY["left_wheels"]) and left < 0, speeds
                assert all(speeds[n] > 0 for n in HUSKY["right_wheels"]) and right > 0, speeds
        # measured: its rest height puts the wheels on the ground (the root link is base_footprint)
        assert r.rest_height == pytest.approx(0.0, abs=1e-4)
    finally:
        w.close()


def _husky_world(track: float | None = None) -> BatchedWorld:
    body = sim_body("differential", _config("differential", HUSKY).profile("new").body)
    if track is not None:
        body = dataclasses.replace(body, track=track)
    phys = config_from_dict(copy.deepcopy(SMOKE)).physics
    return BatchedWorld("differential", 1, timestep=phys.timestep("differential"),
                        substeps=phys.substeps("differential"), solver_iterations=phys.solver_iterations, body=body)


def _husky_run(world: BatchedWorld, v: float, omega: float, steps: int = 20):
    """Drive from rest at the origin, heading 0: (distance, unwrapped yaw, max |roll|, |pitch|)."""
    world.reset([0], np.zeros((1, 3)))
    yaw, prev, tilt = 0.0, 0.0, 0.0
    for _ in range(steps):
        world.apply_commands(np.array([[v, omega]]))
        world.step()
        x, y, h = world.poses()[0]
        yaw += (h - prev + math.pi) % (2 * math.pi) - math.pi
        prev = h
        _, (roll, pitch, _) = world.robots[0].base_state()
        tilt = max(tilt, abs(roll), abs(pitch))
    return math.hypot(x, y), yaw, tilt


def test_husky_drives_and_turns_as_commanded_over_its_range():
    """2 s from rest: straight at v within 10% of v t; in place at omega (wheel speeds from
    the body's track) within 15% of omega t, over the rates a policy commands (max_turn_rate 4)."""
    w = _husky_world()
    try:
        t = 20 * w.control_dt
        for v in (1.0, 2.5, -1.0):
            dist, yaw, tilt = _husky_run(w, v, 0.0)
            assert dist == pytest.approx(abs(v) * t, rel=0.10) and abs(yaw) < 0.05, (v, dist, yaw)
            assert tilt < (0.05 if abs(v) <= 1.0 else 0.12), (v, tilt)  # a 0-to-2.5 m/s step pitches it
        for omega in (1.0, -1.0, 2.0, -4.0, 4.0):
            dist, yaw, tilt = _husky_run(w, 0.0, omega)
            assert yaw == pytest.approx(omega * t, rel=0.15), (omega, yaw)
            assert dist < 0.5 and tilt < 0.05, (omega, dist, tilt)  # turns about a point near its middle
    finally:
        w.close()


def test_husky_at_the_old_effective_track_turns_too_little():
    """The kinematic check can fail: at the old effective track (1.4 m) the turn falls short."""
    w = _husky_world(track=1.4)
    try:
        _, yaw, _ = _husky_run(w, 0.0, 1.0)
        assert yaw < 0.85 * 2.0, yaw
    finally:
        w.close()


def test_a_slot_keeps_its_body():
    cfg = _config("differential", HUSKY)
    batch = NavBatch(cfg, [cfg.profile("new")])
    try:
        plain = copy.deepcopy(SMOKE["hardware"][2])
        other = config_from_dict({**copy.deepcopy(SMOKE), "hardware": [
            *SMOKE["hardware"][:2], {**plain, "drive": "differential"}]}).profile("new")
        with pytest.raises(ValueError, match="another body"):
            batch.set_profile(0, other)
    finally:
        batch.close()


# --------------------------------------------------------------------------- broken profiles
def _revolute_wheels(tmp: Path) -> str:
    text = (ROOT / "urdf" / "differential.urdf").read_text()
    text = text.replace('<joint name="left_wheel_joint" type="continuous">',
                        '<joint name="left_wheel_joint" type="revolute">')
    (tmp / "revolute.urdf").write_text(text.replace('<limit effort="3" velocity="60"/>',
                                                    '<limit lower="-1" upper="1" effort="3" velocity="60"/>'))
    return "revolute.urdf"


def _not_xml(tmp: Path) -> str:
    (tmp / "garbage.urdf").write_text("this is not <xml at all\n")
    return "garbage.urdf"


_CYL = '<cylinder radius="0.1" length="0.04"/>'


def _edited(shipped: str, *pairs: tuple[str, str], name: str = "edited.urdf", encoding: str = "utf-8"):
    """A body whose URDF is a shipped one with ``pairs`` (old, new) replaced (each must occur)."""
    def make(tmp: Path) -> dict:
        text = (ROOT / "urdf" / shipped).read_text()
        for old, new in pairs:
            assert old in text, old
            text = text.replace(old, new)
        (tmp / name).write_text(text, encoding=encoding)
        return {"urdf": name}
    return make


def _many_links(tmp: Path) -> dict:
    text = (ROOT / "urdf" / "differential.urdf").read_text()
    extra = "".join(f'<link name="l{i}"/><joint name="j{i}" type="fixed"><parent link="chassis"/>'
                    f'<child link="l{i}"/></joint>' for i in range(5000))
    (tmp / "many.urdf").write_text(text.replace("</robot>", extra + "</robot>"))
    return {"urdf": "many.urdf"}


# A URDF that passes the XML check but that PyBullet cannot load, or physically meaningless
# bodies (issue 30): refused while the config is read, one line naming the profile and file.
HOSTILE = {
    "mesh outside": (_edited("differential.urdf", (_CYL, '<mesh filename="%s/etc/passwd"/>' % "/".join([".."] * 30))),
                     ["hardware[2].body.urdf", "'new'", "edited.urdf: PyBullet cannot load it"]),
    "dev zero mesh": (_edited("differential.urdf", (_CYL, '<mesh filename="/dev/zero"/>')),
                      ["'/dev/zero' is not a regular file"]),
    "missing child link": (_edited("differential.urdf", ('<child link="left_wheel"/>', '<child link="nowhere"/>')),
                           ["child link 'nowhere' does not exist"]),
    "UTF-16 file": (_edited("differential.urdf", ('<?xml version="1.0"?>', '<?xml version="1.0" encoding="UTF-16"?>'),
                            encoding="utf-16"), ["hardware[2].body.urdf", "'new'"]),
    "5000 fixed links": (_many_links, ["5004 links; at most 256"]),
    "NaN mass": (_edited("differential.urdf", ('<mass value="6.0"/>', '<mass value="nan"/>')),
                 ["<mass value='nan'> must be 1 finite number"]),
    "inf mass": (_edited("differential.urdf", ('<mass value="6.0"/>', '<mass value="inf"/>')), ["finite number"]),
    "negative mass": (_edited("differential.urdf", ('<mass value="6.0"/>', '<mass value="-10"/>')),
                      ["link mass -10 is out of range"]),
    "huge mass": (_edited("differential.urdf", ('<mass value="6.0"/>', '<mass value="1e300"/>')),
                  ["link mass 1e+300 is out of range"]),
    "NaN joint origin": (_edited("differential.urdf", ('<origin xyz="0 0.2 0" rpy="0 0 0"/>',
                                                       '<origin xyz="nan 0.2 0" rpy="0 0 0"/>')), ["finite number"]),
    "wheel cylinder radius 0": (_edited("differential.urdf", (_CYL, '<cylinder radius="0" length="0.04"/>')),
                                ["<cylinder radius> [0.0] must be > 0"]),
    "wheel radius NaN": (_edited("differential.urdf", (_CYL, '<cylinder radius="nan" length="0.04"/>')),
                         ["finite number"]),
    "wheel radius -0.1": (_edited("differential.urdf", (_CYL, '<cylinder radius="-0.1" length="0.04"/>')),
                          ["must be > 0"]),
    "wheel radius inf": (_edited("differential.urdf", (_CYL, '<cylinder radius="inf" length="0.04"/>')),
                         ["finite number"]),
    "effort 0": (_edited("differential.urdf", ('effort="3"', 'effort="0"')), ["has no effort limit"]),
    "effort NaN": (_edited("differential.urdf", ('effort="3"', 'effort="nan"')), ["finite number"]),
    "effort inf": (_edited("differential.urdf", ('effort="3"', 'effort="inf"')), ["finite number"]),
    "zero joint axis": (_edited("differential.urdf", ('<axis xyz="0 1 0"/>', '<axis xyz="0 0 0"/>')),
                        ["its axis is zero"]),
    "two root links": (_edited("differential.urdf", ("</robot>", '<link name="extra"/></robot>')),
                       ["exactly one root link", "'extra'"]),
    "NaN inertia": (_edited("differential.urdf", ('ixx="0.05"', 'ixx="nan"')), ["finite number"]),
    "negative inertia": (_edited("differential.urdf", ('ixx="0.05"', 'ixx="-0.05"')), ["inertia ixx=-0.05"]),
    "measured track 0": (_edited("differential.urdf", ('<origin xyz="0 0.2 0" rpy="0 0 0"/>', '<origin xyz="0 0 0" rpy="0 0 0"/>'),
                                 ('<origin xyz="0 -0.2 0" rpy="0 0 0"/>', '<origin xyz="0 0 0" rpy="0 0 0"/>')),
                         ["track 0 m is out of range", "set body.track"]),
}

BROKEN = {  # name: (body, words the one line must hold)
    "missing file": (lambda tmp: {"urdf": "robots/missing.urdf"},
                     ["hardware[2].body.urdf", "'new'", "robots/missing.urdf", "not found"]),
    "unknown joint": (lambda tmp: {"urdf": "differential.urdf", "left_wheels": ["left_whel_joint"]},
                      ["hardware[2].body.left_wheels[0]", "'new'", "'left_whel_joint'", "not in differential.urdf"]),
    "revolute wheel": (lambda tmp: {"urdf": _revolute_wheels(tmp)},
                       ["hardware[2].body.left_wheels[0]", "'new'", "'left_wheel_joint'", "is revolute",
                        "needs continuous"]),
    "zero wheel radius": (lambda tmp: {"urdf": "differential.urdf", "wheel_radius": 0.0},
                          ["hardware[2].body.wheel_radius", "out of range"]),
    "not XML": (lambda tmp: {"urdf": _not_xml(tmp)},
                ["hardware[2].body.urdf", "'new'", "garbage.urdf", "not valid XML"]),
}


BROKEN.update(HOSTILE)


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_broken_profile_is_one_clear_line_and_exit_2(case, tmp_path):
    make, words = BROKEN[case]
    bad = _config("differential", make(tmp_path), tmp_path)
    with pytest.raises(ConfigError) as err:
        load_config(bad)
    assert str(bad) in str(err.value) and all(w in str(err.value) for w in words), str(err.value)
    out = tmp_path / "run"
    proc = subprocess.run([*CLI, "pretrain", str(bad), "--out", str(out)], capture_output=True, text=True,
                          timeout=120, cwd=tmp_path)
    lines = [ln for ln in proc.stderr.splitlines() if not ln.startswith("pybullet build time")]
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and len(lines) == 1, proc.stderr
    assert lines[0].startswith("bullet-transfer: error: ") and all(w in lines[0] for w in words), lines[0]
    assert not out.exists()


def test_a_wheel_joint_without_effort_needs_a_wheel_torque():
    body = {k: v for k, v in HUSKY.items() if k != "wheel_torque"}
    with pytest.raises(ConfigError, match=r"'front_left_wheel' has no effort limit .*wheel_torque"):
        _config("differential", body)


def test_the_readme_snippet_loads():
    readme = (ROOT / "README.md").read_text()
    block = next(b for b in readme.split("```yaml")[1:] if "husky/husky.urdf" in b).split("```")[0]
    [profile] = yaml.safe_load(block)["hardware"]
    data = copy.deepcopy(SMOKE)
    data["hardware"][2] = {**profile, "name": "new"}
    body = config_from_dict(data).profile("new").body
    assert body == BodyConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in HUSKY.items()})


def test_a_holonomic_joint_along_the_wrong_axis_is_refused(tmp_path):
    body = _edited("holonomic.urdf", ('<axis xyz="1 0 0"/>', '<axis xyz="0 0 1"/>'))(tmp_path)
    (tmp_path / "c.yaml").write_text("")  # the URDF is found beside the config file
    with pytest.raises(ConfigError, match=r"'new'.*planar joint x moves the body by .* it must move it along world x"):
        load_config(_config("holonomic", body, tmp_path))


def test_holonomic_joint_types_are_checked():
    with pytest.raises(ConfigError, match=r"planar_joints\[0\].*'yaw_joint'.*is continuous; this role needs prismatic"):
        _config("holonomic", {"urdf": "holonomic.urdf", "planar_joints": ["yaw_joint", "y_joint", "x_joint"]})
    assert math.isclose(_config("holonomic", {"urdf": "holonomic.urdf", "scale": 2.0}).profile("new").body.scale, 2.0)


def test_the_husky_config_holds_the_mixed_grid_and_three_new_robots():
    cfg, grid = load_config(ROOT / "configs" / "husky.yaml"), load_config(ROOT / "configs" / "mixed_extended.yaml")
    assert (cfg.tasks, cfg.pretrain, cfg.learner, cfg.physics) == (grid.tasks, grid.pretrain, grid.learner, grid.physics)
    assert [cfg.profile(n) for n in cfg.pretrain.hardware] == [grid.profile(n) for n in grid.pretrain.hardware]
    new = [cfg.transfer.hardware, *cfg.transfer.also_hardware]
    assert new == ["husky", "diff_weak", "diff_slow"] and not set(new) & set(cfg.pretrain.hardware)
    husky, weak, slow = (cfg.profile(n) for n in new)
    assert husky.drive == "differential"
    assert husky.body == BodyConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in HUSKY.items()})
    assert husky.sensor == cfg.profile("diff0").sensor  # only the hardware is new
    assert (weak.body, weak.actuator.gain, weak.actuator.max_speed) == (None, 0.7, 2.5)
    assert (slow.body, slow.actuator.gain, slow.actuator.max_speed) == (None, 1.0, 1.8)


def test_importer_warnings_are_printed_once_per_urdf_not_once_per_robot():
    """Husky's URDF has 6 links without inertia; PyBullet's C importer prints a warning for each
    on every load. A batch of robots shows them for its first robot only (sim/client.load_urdf)."""
    code = ("from bullet_transfer.config import load_config\n"
            "from bullet_transfer.envs.nav_batch import NavBatch\n"
            "cfg = load_config('configs/husky.yaml')\n"
            "NavBatch(cfg, [cfg.profile('husky')] * 3).close()\n"
            "print('loaded')\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 0, proc.stderr
    assert "loaded" in proc.stdout
    warnings = (proc.stdout + proc.stderr).count("No inertial data for link")
    assert 0 < warnings <= 6, f"{warnings} importer warnings for 3 robots"

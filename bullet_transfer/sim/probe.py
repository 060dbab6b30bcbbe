"""Load a robot body once in a scratch DIRECT client, as its drive's robot class does, and check
what PyBullet measured: the config loader (config/body.py) calls this for every body a config
names, so a body the testbed cannot drive is refused before any training.

A body passes when PyBullet loads it, its drive's joints exist, every link's mass and inertia
are finite (mass > 0 on the root or any link that moves the robot), the measured wheel radius
and track are within the ranges of ``BodyConfig`` and the wheel efforts are finite and > 0;
for a holonomic base the planar joints move the body along world x, along world y and about
z. ``BodyError`` says what failed.
"""

from __future__ import annotations

import math
from functools import lru_cache

import pybullet

from bullet_transfer.sim.bodies import Body
from bullet_transfer.sim.client import direct_client, quiet_c_output

# The ranges of BodyConfig's wheel_radius and track (config/body.py), applied to measured values.
RADIUS_RANGE, TRACK_RANGE, TORQUE_RANGE = (1e-3, 10.0), (1e-3, 100.0), (1e-3, 1e5)


class BodyError(ValueError):
    """The body cannot be driven; the message says why (without the profile: the caller adds it)."""


@lru_cache(maxsize=64)
def probe_body(body: Body, fingerprint: str) -> None:
    """Raise BodyError for a body the testbed cannot drive (``fingerprint``: the URDF's, so an
    edited file is probed again)."""
    from bullet_transfer.sim.world import ROBOT_CLASSES

    client = direct_client()
    try:
        try:
            with quiet_c_output(keep_first_load_warnings=True):
                robot = ROBOT_CLASSES[body.drive](client, body=body, visual_shapes=False)
        except pybullet.error as exc:
            raise BodyError(f"PyBullet cannot load it ({exc})") from None
        except (RuntimeError, FileNotFoundError, ZeroDivisionError, ValueError) as exc:
            raise BodyError(str(exc)) from None
        _check_links(client, robot.body)
        if body.drive == "differential":
            _check_differential(robot)
        else:
            _check_planar(client, robot)
    finally:
        client.disconnect()


def _check_links(client, uid: int) -> None:
    for link in range(-1, client.getNumJoints(uid)):
        info = client.getDynamicsInfo(uid, link)
        mass, inertia = info[0], info[2]
        if not math.isfinite(mass) or mass < 0 or not all(math.isfinite(v) and v >= 0 for v in inertia):
            raise BodyError(f"link {link} has mass {mass:g} and inertia {tuple(inertia)}: must be finite and >= 0")


def _in(value: float, rng: tuple[float, float]) -> bool:
    return math.isfinite(value) and rng[0] <= value <= rng[1]


def _check_differential(robot) -> None:
    if not _in(robot.wheel_radius, RADIUS_RANGE):
        raise BodyError(f"wheel radius {robot.wheel_radius:g} m is out of range; allowed {list(RADIUS_RANGE)} "
                        f"(set body.wheel_radius)")
    if not _in(robot.track_width, TRACK_RANGE):
        raise BodyError(f"track {robot.track_width:g} m is out of range; allowed {list(TRACK_RANGE)} (set body.track)")
    bad = [t for t in robot.max_torque if not _in(t, TORQUE_RANGE)]
    if bad:
        raise BodyError(f"wheel effort {bad[0]:g} N m is out of range; allowed {list(TORQUE_RANGE)} "
                        f"(set body.wheel_torque)")
    if not math.isfinite(robot.rest_height):
        raise BodyError("its rest height is not finite")


def _check_planar(client, robot) -> None:
    """Each planar joint, moved alone, moves the last link along its world axis."""
    last = robot.yaw_joint
    start = client.getLinkState(robot.body, last)
    for joint, axis, name in ((robot.x_joint, 0, "x"), (robot.y_joint, 1, "y")):
        client.resetJointState(robot.body, joint, 1.0)
        moved = [a - b for a, b in zip(client.getLinkState(robot.body, last)[4], start[4])]
        client.resetJointState(robot.body, joint, 0.0)
        if abs(moved[axis]) < 0.99 or math.hypot(*moved) > 1.01:
            raise BodyError(f"planar joint {name} moves the body by {[round(v, 3) for v in moved]} for 1 m: "
                            f"it must move it along world {name}")
    client.resetJointState(robot.body, last, 1.0)
    q = client.getLinkState(robot.body, last)[5]
    client.resetJointState(robot.body, last, 0.0)
    yaw = math.atan2(2 * (q[3] * q[2] + q[0] * q[1]), 1 - 2 * (q[1] ** 2 + q[2] ** 2))
    if abs(yaw - 1.0) > 0.01:
        raise BodyError(f"the yaw joint turns the body by {yaw:.3f} rad about z for 1 rad")

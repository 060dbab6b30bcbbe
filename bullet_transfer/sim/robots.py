"""PyBullet robot wrappers: a planar holonomic base and a differential-drive robot.

Both classes take a ``pybullet_utils.bullet_client.BulletClient``. Joints are looked
up by name. The hot-path methods (:meth:`command`, :meth:`pose`) make at most one or
two PyBullet calls each; the bound client functions are cached once at construction
(``BulletClient.__getattr__`` builds a new ``functools.partial`` on every attribute
access, which is measurable in a tight loop).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Dict, Tuple

import pybullet

__all__ = ["urdf_path", "joint_name_map", "HolonomicRobot", "DifferentialRobot"]


def urdf_path(name: str) -> str:
    """Absolute path of a URDF shipped with the package (``bullet_transfer.urdf``).

    Falls back to the repository's top-level ``urdf/`` folder when the package is not
    installed (running from a source checkout).
    """
    try:
        from importlib.resources import files

        p = files("bullet_transfer.urdf").joinpath(name)
        if p.is_file():
            return str(p)
    except (ImportError, ModuleNotFoundError, TypeError, FileNotFoundError):
        pass
    p = Path(__file__).resolve().parents[2] / "urdf" / name
    if not p.is_file():
        raise FileNotFoundError(f"URDF {name!r} not found (looked in bullet_transfer.urdf and {p.parent})")
    return str(p)


def joint_name_map(client, body: int) -> Dict[str, int]:
    """``{joint_name: joint_index}`` for a body."""
    return {
        client.getJointInfo(body, j)[1].decode("utf-8"): j for j in range(client.getNumJoints(body))
    }


def _yaw_from_quat(q) -> float:
    x, y, z, w = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _disable_default_motors(client, body: int, joints) -> None:
    for j in joints:
        client.setJointMotorControl2(body, j, pybullet.VELOCITY_CONTROL, targetVelocity=0.0, force=0.0)


def _zero_damping(client, body: int) -> None:
    # PyBullet defaults linear/angular damping to 0.04; we want the motors/contacts only.
    for link in range(-1, client.getNumJoints(body)):
        client.changeDynamics(body, link, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0)


class HolonomicRobot:
    """Planar holonomic base: prismatic x, prismatic y, revolute yaw on a fixed root.

    ``command(vx, vy)`` takes a world-frame velocity in m/s; yaw is held by a
    zero-velocity motor (it stays at the yaw given to :meth:`reset`, 0 by default).
    """

    drive = "holonomic"
    JOINT_NAMES = ("x_joint", "y_joint", "yaw_joint")

    def __init__(self, client, base_xy: Tuple[float, float] = (0.0, 0.0)):
        self.client = client
        self.base_xy = (float(base_xy[0]), float(base_xy[1]))
        self.body = client.loadURDF(
            urdf_path("holonomic.urdf"),
            basePosition=[self.base_xy[0], self.base_xy[1], 0.0],
            useFixedBase=True,
        )
        self.joints = joint_name_map(client, self.body)
        missing = [n for n in self.JOINT_NAMES if n not in self.joints]
        if missing:
            raise RuntimeError(f"holonomic.urdf lacks joints {missing}")
        self.x_joint, self.y_joint, self.yaw_joint = (self.joints[n] for n in self.JOINT_NAMES)
        self._idx = [self.x_joint, self.y_joint, self.yaw_joint]
        self.max_force = [client.getJointInfo(self.body, j)[10] for j in self._idx]
        self.motor_joints, self.motor_forces = self._idx, self.max_force  # what command() drives
        self.max_velocity = [client.getJointInfo(self.body, j)[11] for j in self._idx]
        _zero_damping(client, self.body)
        _disable_default_motors(client, self.body, self._idx)
        # Holonomic robots collide with nothing.
        for link in range(-1, client.getNumJoints(self.body)):
            client.setCollisionFilterGroupMask(self.body, link, 0, 0)
        client.changeDynamics(self.body, -1, activationState=pybullet.ACTIVATION_STATE_DISABLE_SLEEPING)
        # cached hot-path callables
        self._set_motors = client.setJointMotorControlArray
        self._get_states = client.getJointStates
        self._vel_mode = pybullet.VELOCITY_CONTROL
        self.command(0.0, 0.0)

    def reset(self, x: float, y: float, yaw: float = 0.0) -> None:
        # one call for the three joints (half the cost of three resetJointState calls)
        self.client.resetJointStatesMultiDof(
            self.body, self._idx,
            targetValues=[[float(x) - self.base_xy[0]], [float(y) - self.base_xy[1]], [float(yaw)]],
            targetVelocities=[[0.0], [0.0], [0.0]],
        )
        self.command(0.0, 0.0)

    def command(self, vx: float, vy: float) -> None:
        self._set_motors(
            self.body,
            self._idx,
            self._vel_mode,
            targetVelocities=[vx, vy, 0.0],
            forces=self.max_force,
        )

    def pose(self) -> Tuple[float, float, float]:
        s = self._get_states(self.body, self._idx)
        return (s[0][0] + self.base_xy[0], s[1][0] + self.base_xy[1], s[2][0])


class DifferentialRobot:
    """Differential drive: two velocity-controlled wheels and a low-friction sphere caster.

    ``command(v, omega)`` takes the robot-frame forward speed (m/s) and yaw rate (rad/s).
    ``wheel_radius`` and ``track_width`` are read from the loaded body.
    """

    drive = "differential"
    JOINT_NAMES = ("left_wheel_joint", "right_wheel_joint", "caster_joint")

    WHEEL_FRICTION = 1.0
    # Caster: a fixed sphere with a small sliding friction standing in for a swivel caster's
    # rolling resistance (0.01-0.05 typical). Fully frictionless (0.0) lets the iterative
    # solver leak the chassis' pitch load into the wheel motors: measured creep of 1.8 cm and
    # 0.05 rad over 10 s at a zero command; >= 0.02 removes it completely.
    CASTER_FRICTION = 0.03

    def __init__(self, client):
        self.client = client
        self.body = client.loadURDF(
            urdf_path("differential.urdf"),
            basePosition=[0.0, 0.0, 0.2],
            flags=pybullet.URDF_USE_IMPLICIT_CYLINDER,
        )
        self.joints = joint_name_map(client, self.body)
        missing = [n for n in self.JOINT_NAMES if n not in self.joints]
        if missing:
            raise RuntimeError(f"differential.urdf lacks joints {missing}")
        self.left_joint = self.joints["left_wheel_joint"]
        self.right_joint = self.joints["right_wheel_joint"]
        self.caster_link = self.joints["caster_joint"]
        self._wheels = [self.left_joint, self.right_joint]
        self.motor_joints = self._wheels

        # --- geometry read from the body -------------------------------------------------
        shape = client.getCollisionShapeData(self.body, self.left_joint)
        if not shape or shape[0][2] != pybullet.GEOM_CYLINDER:
            raise RuntimeError("left wheel must have a single cylinder collision shape")
        self.wheel_radius = float(shape[0][3][1])  # cylinder dims: (length, radius, 0)
        self.wheel_width = float(shape[0][3][0])
        left_info = client.getJointInfo(self.body, self.left_joint)
        right_info = client.getJointInfo(self.body, self.right_joint)
        self.track_width = float(abs(left_info[14][1] - right_info[14][1]))  # parentFramePos y
        # PyBullet's base position is that of the base *inertial* frame (COM); pose() and
        # reset() convert to/from the chassis link frame (origin = axle midpoint).
        self._com_offset = tuple(float(v) for v in client.getDynamicsInfo(self.body, -1)[3])
        # chassis link origin height at rest: wheel axle at r above ground
        # (parentFramePos is expressed relative to the parent's inertial frame)
        axle_z = left_info[14][2] + self._com_offset[2]
        self.rest_height = self.wheel_radius - axle_z
        self.max_torque = [float(left_info[10]), float(right_info[10])]
        self.max_wheel_speed = float(min(left_info[11], right_info[11]))
        self.motor_forces = self.max_torque

        # --- dynamics ------------------------------------------------------------------
        _zero_damping(client, self.body)
        _disable_default_motors(client, self.body, self._wheels)
        for w in self._wheels:
            client.changeDynamics(
                self.body, w, lateralFriction=self.WHEEL_FRICTION, rollingFriction=0.0, spinningFriction=0.0
            )
        client.changeDynamics(
            self.body, self.caster_link, lateralFriction=self.CASTER_FRICTION, rollingFriction=0.0,
            spinningFriction=0.0,
        )
        client.changeDynamics(self.body, -1, activationState=pybullet.ACTIVATION_STATE_DISABLE_SLEEPING)

        self._half_track = 0.5 * self.track_width
        self._inv_r = 1.0 / self.wheel_radius
        self._set_motors = client.setJointMotorControlArray
        self._get_base = client.getBasePositionAndOrientation
        self._vel_mode = pybullet.VELOCITY_CONTROL
        self.reset(0.0, 0.0, 0.0)

    def wheel_speeds(self, v: float, omega: float) -> Tuple[float, float]:
        """(left, right) wheel angular velocities in rad/s for a (v, omega) command.

        Works elementwise on numpy arrays too (BatchedWorld converts a whole batch at once).
        """
        d = omega * self._half_track
        return ((v - d) * self._inv_r, (v + d) * self._inv_r)

    def reset(self, x: float, y: float, yaw: float = 0.0, lift: float = 0.0) -> None:
        """Place at rest at (x, y, yaw); ``lift`` metres above the ground (used to clear contacts)."""
        c = self.client
        yaw = float(yaw)
        half = 0.5 * yaw
        cy, sy = math.cos(yaw), math.sin(yaw)
        ox, oy, oz = self._com_offset
        com = [float(x) + cy * ox - sy * oy, float(y) + sy * ox + cy * oy, self.rest_height + oz + lift]
        c.resetBasePositionAndOrientation(self.body, com, [0.0, 0.0, math.sin(half), math.cos(half)])
        c.resetBaseVelocity(self.body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        for w in self._wheels:
            c.resetJointState(self.body, w, 0.0, 0.0)
        self.command(0.0, 0.0)

    def command(self, v: float, omega: float) -> None:
        d = omega * self._half_track
        inv_r = self._inv_r
        self._set_motors(
            self.body,
            self._wheels,
            self._vel_mode,
            targetVelocities=[(v - d) * inv_r, (v + d) * inv_r],
            forces=self.max_torque,
        )

    def _link_frame(self, pos, q):
        # link origin = COM - R(q) @ com_offset  (v' = v + w t + q_xyz x t, t = 2 q_xyz x v)
        qx, qy, qz, qw = q
        ox, oy, oz = self._com_offset
        tx = 2.0 * (qy * oz - qz * oy)
        ty = 2.0 * (qz * ox - qx * oz)
        tz = 2.0 * (qx * oy - qy * ox)
        return (
            pos[0] - (ox + qw * tx + qy * tz - qz * ty),
            pos[1] - (oy + qw * ty + qz * tx - qx * tz),
            pos[2] - (oz + qw * tz + qx * ty - qy * tx),
        )

    def pose(self) -> Tuple[float, float, float]:
        """(x, y, yaw) of the chassis link frame (axle midpoint)."""
        pos, q = self._get_base(self.body)
        qx, qy, qz, qw = q
        ox, oy, oz = self._com_offset
        tx = 2.0 * (qy * oz - qz * oy)
        ty = 2.0 * (qz * ox - qx * oz)
        tz = 2.0 * (qx * oy - qy * ox)
        return (
            pos[0] - (ox + qw * tx + qy * tz - qz * ty),
            pos[1] - (oy + qw * ty + qz * tx - qx * tz),
            math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz)),
        )

    def base_state(self):
        """Chassis link-frame position (x, y, z) and (roll, pitch, yaw) — diagnostics/tests."""
        pos, q = self._get_base(self.body)
        return self._link_frame(pos, q), self.client.getEulerFromQuaternion(q)

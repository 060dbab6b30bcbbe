"""PyBullet robot wrappers: a planar holonomic base and a differential-drive robot.

One class per drive kind; each loads the URDF of a :class:`~.bodies.Body` (the shipped
bodies by default, :data:`~.bodies.DEFAULT_BODIES`) into a
``pybullet_utils.bullet_client.BulletClient``. Joints are looked up by name. The hot-path methods (:meth:`command`, :meth:`pose`) make at most one or
two PyBullet calls each; the bound client functions are cached once at construction
(``BulletClient.__getattr__`` builds a new ``functools.partial`` on every attribute
access, which is measurable in a tight loop).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Dict, Tuple

import pybullet

from .bodies import DEFAULT_BODIES, Body, find_urdf
from .client import load_urdf

__all__ = ["urdf_path", "body_urdf", "joint_name_map", "HolonomicRobot", "DifferentialRobot"]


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


def body_urdf(body: Body) -> str:
    """The absolute path of ``body``'s URDF (FileNotFoundError when it is nowhere)."""
    path = find_urdf(body.urdf)
    if path is None:
        raise FileNotFoundError(f"URDF {body.urdf!r} not found (an absolute path, a shipped URDF or a "
                                f"file of pybullet_data)")
    return str(path)


def _lookup(joints: Dict[str, int], names, urdf: str) -> list:
    missing = [n for n in names if n not in joints]
    if missing:
        raise RuntimeError(f"{Path(urdf).name} lacks joints {missing}")
    return [joints[n] for n in names]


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


def _scale_mass(client, body: int, scale: float) -> None:
    """Every link's mass and local inertia times ``scale`` (Body.mass_scale; 1.0: untouched)."""
    if scale == 1.0:
        return
    for link in range(-1, client.getNumJoints(body)):
        info = client.getDynamicsInfo(body, link)
        mass, inertia = info[0], info[2]
        if mass > 0.0:
            client.changeDynamics(body, link, mass=mass * scale, localInertiaDiagonal=[i * scale for i in inertia])


def _visual_flag(visual_shapes: bool) -> int:
    """loadURDF flag: without visual shapes when nothing renders. They change no physics, and
    Husky's meshes cost 7.4 MB per robot (a 500-robot online evaluation held 4 GB of them and
    two such stages side by side ran a 24 GB machine out of memory)."""
    return 0 if visual_shapes else pybullet.URDF_IGNORE_VISUAL_SHAPES


class HolonomicRobot:
    """Planar holonomic base: prismatic x, prismatic y, revolute yaw on a fixed root.

    ``command(vx, vy)`` takes a world-frame velocity in m/s; yaw is held by a
    zero-velocity motor (it stays at the yaw given to :meth:`reset`, 0 by default).
    """

    drive = "holonomic"

    def __init__(self, client, base_xy: Tuple[float, float] = (0.0, 0.0), body: Body | None = None,
                 visual_shapes: bool = True):
        self.client = client
        self.spec = body = body or DEFAULT_BODIES["holonomic"]
        self.base_xy = (float(base_xy[0]), float(base_xy[1]))
        path = body_urdf(body)
        self.body = load_urdf(
            client, path,
            basePosition=[self.base_xy[0], self.base_xy[1], body.start_height or 0.0],
            useFixedBase=True,
            flags=_visual_flag(visual_shapes),
            **({} if body.scale == 1.0 else {"globalScaling": body.scale}),
        )
        self.joints = joint_name_map(client, self.body)
        self.x_joint, self.y_joint, self.yaw_joint = _lookup(self.joints, body.planar_joints, path)
        self._idx = [self.x_joint, self.y_joint, self.yaw_joint]
        self.max_force = [client.getJointInfo(self.body, j)[10] for j in self._idx]
        self.motor_joints, self.motor_forces = self._idx, self.max_force  # what command() drives
        self.max_velocity = [client.getJointInfo(self.body, j)[11] for j in self._idx]
        _zero_damping(client, self.body)
        _scale_mass(client, self.body, body.mass_scale)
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
    """Differential drive: velocity-controlled wheels on each side (one each for the shipped
    robot, which rests on a low-friction sphere caster; two each for a skid-steer body).

    ``command(v, omega)`` takes the robot-frame forward speed (m/s) and yaw rate (rad/s).
    ``wheel_radius`` and ``track_width`` come from the body description, or are read from the
    loaded body where it leaves them out.
    """

    drive = "differential"

    def __init__(self, client, body: Body | None = None, visual_shapes: bool = True):
        self.client = client
        self.spec = body = body or DEFAULT_BODIES["differential"]
        path = body_urdf(body)
        self.body = load_urdf(
            client, path,
            basePosition=[0.0, 0.0, 0.2],
            flags=pybullet.URDF_USE_IMPLICIT_CYLINDER | _visual_flag(visual_shapes),
            **({} if body.scale == 1.0 else {"globalScaling": body.scale}),
        )
        self.joints = joint_name_map(client, self.body)
        left = _lookup(self.joints, body.left_wheels, path)
        right = _lookup(self.joints, body.right_wheels, path)
        self.caster_links = _lookup(self.joints, body.casters, path)
        self.left_joint, self.right_joint = left[0], right[0]
        self.caster_link = self.caster_links[0] if self.caster_links else None
        self._wheels = left + right
        self.sides = (len(left), len(right))  # wheel joints per side: motor_joints = left + right
        self.motor_joints = self._wheels
        self._measure(body, left, right)
        self.max_torque = ([float(body.wheel_torque)] * len(self._wheels) if body.wheel_torque is not None
                           else [float(client.getJointInfo(self.body, w)[10]) for w in self._wheels])
        self.max_wheel_speed = float(min(client.getJointInfo(self.body, w)[11] for w in self._wheels))
        self.motor_forces = self.max_torque

        # --- dynamics ------------------------------------------------------------------
        _zero_damping(client, self.body)
        _scale_mass(client, self.body, body.mass_scale)
        _disable_default_motors(client, self.body, self._wheels)
        for w in self._wheels:
            client.changeDynamics(
                self.body, w, lateralFriction=body.wheel_friction, rollingFriction=0.0, spinningFriction=0.0
            )
        for link in self.caster_links:
            client.changeDynamics(
                self.body, link, lateralFriction=body.caster_friction, rollingFriction=0.0,
                spinningFriction=0.0,
            )
        client.changeDynamics(self.body, -1, activationState=pybullet.ACTIVATION_STATE_DISABLE_SLEEPING)

        self._half_track = 0.5 * self.track_width
        self._inv_r = 1.0 / self.wheel_radius
        self._set_motors = client.setJointMotorControlArray
        self._get_base = client.getBasePositionAndOrientation
        self._vel_mode = pybullet.VELOCITY_CONTROL
        self.reset(0.0, 0.0, 0.0)

    def _measure(self, body: Body, left, right) -> None:
        """Wheel radius, track, the base COM offset and the rest height (given or measured)."""
        client = self.client
        if body.wheel_radius is not None:
            self.wheel_radius = float(body.wheel_radius)
        else:
            shape = client.getCollisionShapeData(self.body, left[0])
            if not shape or shape[0][2] not in (pybullet.GEOM_CYLINDER, pybullet.GEOM_SPHERE):
                raise RuntimeError("left wheel must have a single cylinder or sphere collision shape "
                                   "(or give the body's wheel_radius)")
            # cylinder dims: (length, radius, 0); sphere: (radius, ...)
            self.wheel_radius = float(shape[0][3][1] if shape[0][2] == pybullet.GEOM_CYLINDER else shape[0][3][0])
        info = {w: client.getJointInfo(self.body, w) for w in left + right}
        if body.track is not None:
            self.track_width = float(body.track)
        else:  # parentFramePos y; the mean of each side (a skid-steer body has several)
            mean_y = [sum(info[w][14][1] for w in side) / len(side) for side in (left, right)]
            self.track_width = float(abs(mean_y[0] - mean_y[1]))
        # PyBullet's base position is that of the base *inertial* frame (COM); pose() and
        # reset() convert to/from the root link frame (the shipped robot's: the axle midpoint).
        self._com_offset = tuple(float(v) for v in client.getDynamicsInfo(self.body, -1)[3])
        if body.start_height is not None:
            self.rest_height = float(body.start_height)
        else:  # root link origin height at rest: the lowest wheel axle at r above ground
            self.rest_height = max(self.wheel_radius - self._axle_z(w, info[w]) for w in left + right)

    def _axle_z(self, joint: int, info) -> float:
        """Height of a wheel's axle above the root link frame (the body at its load pose)."""
        if info[16] == -1:  # on the root: parentFramePos is relative to the root's inertial frame
            return info[14][2] + self._com_offset[2]
        pos, q = self._get_base_pose()
        link_z = self.client.getLinkState(self.body, joint, computeForwardKinematics=1)[4][2]
        return link_z - self._link_frame(pos, q)[2]

    def _get_base_pose(self):
        return self.client.getBasePositionAndOrientation(self.body)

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
            targetVelocities=[(v - d) * inv_r] * self.sides[0] + [(v + d) * inv_r] * self.sides[1],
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

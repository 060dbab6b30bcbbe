"""BatchedWorld: one PyBullet DIRECT client holding N robots of one body (one drive type).

Every robot lives in its own (identical) world frame: all start around the origin and
robot-robot collisions are off, so they never interact. Differential robots collide
only with the ground plane; holonomic robots collide with nothing.
"""

from __future__ import annotations

import os

import numpy as np
import pybullet

from .bodies import DEFAULT_BODIES, Body
from .world_pool import free as free_world, keep as keep_closed_world, take as take_closed_world
from .client import direct_client
from .robots import DifferentialRobot, HolonomicRobot

__all__ = ["BatchedWorld", "ROBOT_CLASSES"]

# Timestep and substeps come from the config (PhysicsConfig: control_dt and substeps per
# drive; control_dt = timestep * substeps = 0.1 s for both, so 5 m/s max speed -> 0.5 m per
# control step). Why its defaults are what they are:
# holonomic (0.1 s x 1): no contacts, only joint velocity motors, which the implicit
#   Featherstone solver meets exactly in one step (effort 5000 N >> the ~600 N needed for
#   6 m/s in 0.1 s); measured displacement error 0.0 % for 0.1x1, 0.05x2 and 0.025x4, so
#   one substep is the fastest exact choice.
# differential (0.05 s x 2): wheel/caster-ground contacts, the costly part of every mixed-grid
#   rollout. benchmarks/differential_physics.py (table in benchmarks/RESULTS.md): 0.05x2 runs
#   ~2x faster than 0.025x4; against a 0.0025x40 reference it errs 2.7 cm on a 2 m straight
#   (0.025x4: 0.3 cm) and ~0.3 m / 0.3 rad on a 2 s arc (0.15 / 0.14) and keeps roll and pitch
#   under 0.06 rad. Halving the solver iterations instead costs more accuracy for less speed,
#   and 0.1x1 lets the chassis tip (0.65 rad). 0.05x2 passes every motion and stability test in
#   tests/test_sim.py, and the learner needs consistent, stable dynamics more than reference
#   accuracy, so the 2x speed wins.
# Friction coefficients (ground, wheels, casters) are fields of the body (sim/bodies.py).

ROBOT_CLASSES = {"holonomic": HolonomicRobot, "differential": DifferentialRobot}
"""The robot class of each drive kind; the body (URDF, joints, friction) is a :class:`Body`."""

# collision groups: ground in group 1, robots in group 2; robots' mask = ground only,
# so robot-robot pairs are filtered out in the broadphase.
_GROUND_GROUP = 1
_ROBOT_GROUP = 2


class BatchedWorld:
    """N robots of one body in one PyBullet DIRECT client.

    Args:
        drive: "holonomic" or "differential".
        n: number of robots.
        timestep: physics timestep in seconds.
        substeps: stepSimulation calls per control step.
        solver_iterations: constraint-solver iterations.
        body: the robots' body (of this drive); None: the drive's shipped body (DEFAULT_BODIES).
        visual_shapes: load the URDF's visual shapes (rendering needs them; physics does not).
    """

    def __init__(self, drive: str, n: int, *, timestep: float, substeps: int, solver_iterations: int,
                 body: Body | None = None, visual_shapes: bool = True):
        if drive not in ROBOT_CLASSES:
            raise ValueError(f"unknown drive {drive!r}; expected one of {sorted(ROBOT_CLASSES)}")
        body = body or DEFAULT_BODIES[drive]
        if body.drive != drive:
            raise ValueError(f"body {body.urdf!r} is {body.drive}, not {drive}")
        self.body = body
        if int(n) < 1:
            raise ValueError("n must be >= 1")
        self.drive = drive
        self.n = int(n)
        self.timestep = float(timestep)
        self.substeps = int(substeps)
        if self.timestep <= 0 or self.substeps < 1:
            raise ValueError("timestep must be > 0 and substeps >= 1")
        self.solver_iterations = int(solver_iterations)
        self.visual_shapes = bool(visual_shapes)
        self._closed = True
        kept = take_closed_world(self._pool_key) if not self.visual_shapes else None
        if kept is not None:  # a closed world of this shape: reset below like a new one
            self.client, self.ground, self.robots = kept
            self._closed = False
        else:
            self._build(body)

        # Hot path: one raw pybullet call per robot with physicsClientId passed directly
        # (BulletClient wraps every call in a new functools.partial), and the per-robot
        # arithmetic done once for the whole batch in numpy: same IEEE operations as
        # robot.command()/robot.pose(), so the results are bit-identical to them.
        c = self.client
        self._cid = c._client
        self._step_sim = c.stepSimulation
        self._motor_calls = [(r.body, r.motor_joints, r.motor_forces) for r in self.robots]
        self._body_ids = [r.body for r in self.robots]
        if drive == "holonomic":
            self._joint_ids = self.robots[0].motor_joints
            self._base_xy = np.array([r.base_xy for r in self.robots], dtype=np.float64)
        self.reset(np.arange(self.n), np.zeros((self.n, 3)))

    def _build(self, body: Body) -> None:
        """A new client with the ground and the robots."""
        self.client = direct_client()
        self._closed = False
        c = self.client
        c.setPhysicsEngineParameter(
            fixedTimeStep=self.timestep,
            numSubSteps=0,
            numSolverIterations=self.solver_iterations,
            deterministicOverlappingPairs=1,
        )
        c.setGravity(0.0, 0.0, -9.81)

        plane_shape = c.createCollisionShape(pybullet.GEOM_PLANE)
        self.ground = c.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=plane_shape)
        c.changeDynamics(self.ground, -1, lateralFriction=body.ground_friction, rollingFriction=0.0,
                         spinningFriction=0.0)
        c.setCollisionFilterGroupMask(self.ground, -1, _GROUND_GROUP, _ROBOT_GROUP)

        cls = ROBOT_CLASSES[self.drive]
        self.robots = [cls(c, body=body, visual_shapes=self.visual_shapes) for _ in range(self.n)]
        if self.drive == "differential":
            for r in self.robots:
                for link in range(-1, c.getNumJoints(r.body)):
                    c.setCollisionFilterGroupMask(r.body, link, _ROBOT_GROUP, _GROUND_GROUP)
        # (holonomic robots already set group/mask 0/0: no collisions at all)

    @property
    def _pool_key(self) -> tuple:
        return (self.drive, self.n, self.timestep, self.substeps, self.solver_iterations, self.body)

    # ------------------------------------------------------------------ properties
    @property
    def control_dt(self) -> float:
        return self.timestep * self.substeps

    @property
    def closed(self) -> bool:
        return self._closed

    # ------------------------------------------------------------------ api
    def reset(self, slots, poses) -> None:
        """Place robots ``slots`` at ``poses`` (len(slots), 3) = x, y, yaw, at rest."""
        slots = np.asarray(slots, dtype=np.int64).reshape(-1)
        poses = np.asarray(poses, dtype=np.float64).reshape(len(slots), 3)
        if self.drive == "differential":
            # Contact points persist (with their impulses, used to warm-start the solver) while
            # a body stays within the breaking threshold, so a reset close to where the last
            # episode ended would start from its contacts. Lifting the robots clear of the
            # ground and running collision detection empties those manifolds: an episode then
            # does not depend on the previous one (bit-identical for a seed).
            for i in slots.tolist():
                self.robots[i].reset(0.0, 0.0, 0.0, lift=1.0)
            self.client.performCollisionDetection()
        for i, (x, y, yaw) in zip(slots.tolist(), poses.tolist()):
            self.robots[i].reset(x, y, yaw)

    def apply_commands(self, cmd) -> None:
        """Set velocity commands for all robots; ``cmd`` is (N, 2) in the drive's units."""
        cmd = np.asarray(cmd, dtype=np.float64)
        if cmd.shape != (self.n, 2):
            raise ValueError(f"expected commands of shape ({self.n}, 2), got {cmd.shape}")
        if self.drive == "holonomic":  # (vx, vy), yaw held at zero velocity
            targets = np.column_stack([cmd, np.zeros(self.n)]).tolist()
        else:  # (v, omega) -> wheel speeds; every robot of a world has the same geometry
            r0 = self.robots[0]
            left, right = r0.wheel_speeds(cmd[:, 0], cmd[:, 1])
            targets = np.column_stack([left] * r0.sides[0] + [right] * r0.sides[1]).tolist()
        set_motors, mode, cid = pybullet.setJointMotorControlArray, pybullet.VELOCITY_CONTROL, self._cid
        for (body, joints, forces), tv in zip(self._motor_calls, targets):
            set_motors(body, joints, mode, targetVelocities=tv, forces=forces, physicsClientId=cid)

    def step(self) -> None:
        """Advance one control step (``substeps`` physics steps)."""
        s = self._step_sim
        for _ in range(self.substeps):
            s()

    def poses(self) -> np.ndarray:
        """True poses, (N, 3) float64 array of x, y, yaw (a fresh array)."""
        cid = self._cid
        if self.drive == "holonomic":
            get, joints = pybullet.getJointStates, self._joint_ids
            states = [get(b, joints, physicsClientId=cid) for b in self._body_ids]
            out = np.array([(s[0][0], s[1][0], s[2][0]) for s in states], dtype=np.float64)
            out[:, :2] += self._base_xy
            return out
        return np.array([r.pose() for r in self.robots], dtype=np.float64)

    def close(self) -> None:
        """Close the world: kept for the next world of its shape (sim/world_pool.py) when it has
        no visual shapes and every pose is finite, else disconnected. Idempotent."""
        self._release(keep=True)

    def _release(self, keep: bool) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            reusable = (keep and not self.visual_shapes and self.client._pid == os.getpid()
                        and bool(np.isfinite(self.poses()).all()))
        except Exception:  # half built (a URDF that failed to load), or the client is gone
            reusable = False
        if reusable:
            keep_closed_world(self._pool_key, self.n, (self.client, self.ground, self.robots))
        else:  # a half-built world has a client and maybe nothing else
            free_world((self.client,))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        # Garbage collection can run this inside the pool's own lock (any allocation may collect),
        # so a world nobody closed is disconnected, never kept.
        try:
            self._release(keep=False)
        except Exception:
            pass

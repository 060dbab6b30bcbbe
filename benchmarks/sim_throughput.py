"""Throughput of the batched vector env and of BatchedWorld vs. a bare PyBullet loop.

env-steps/s = N * control_steps / seconds. Three loops over the same bodies and physics:
- vector env: ``gymnasium.make_vec("BulletTransfer/Nav-v0", num_envs=N)`` stepped with
  random actions (sensor models, observation windows, rewards, auto-reset included);
- BatchedWorld: apply_commands + step (``substeps`` x stepSimulation) + poses, and reset at
  every episode end;
- bare: the same PyBullet calls issued directly (setJointMotorControlArray, stepSimulation,
  getJointStates / getBasePositionAndOrientation, and raw joint/base resets at every episode
  end) with minimal Python around them.
The ratio is vector env / bare (target >= 0.8). The three loops are timed in turn, in
several short windows each, and the median rate of each is reported.

Per body (``--bodies``): the shipped ``holonomic`` and ``differential`` bodies, pybullet_data's
four-wheel skid-steer ``husky``, or ``CONFIG.yaml:PROFILE`` for the body of any profile.

    python benchmarks/sim_throughput.py --seconds 2
    python benchmarks/sim_throughput.py --bodies holonomic differential husky --ns 1 64
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np
import pybullet

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bullet_transfer.sim.world import BatchedWorld  # noqa: E402

from bullet_transfer.config import BodyConfig, PhysicsConfig, load_config, sim_body  # noqa: E402

DEFAULT_BODIES_PER_CLIENT = PhysicsConfig().bodies_per_client
EPISODE_LENGTH = 40  # control steps per episode in paper.yaml and mixed.yaml


HUSKY = BodyConfig(urdf="husky/husky.urdf", casters=(), left_wheels=("front_left_wheel", "rear_left_wheel"),
                   right_wheels=("front_right_wheel", "rear_right_wheel"), wheel_torque=40.0, track=1.4)
"""pybullet_data's Husky as in tests/test_urdf_bodies.py."""
SHIPPED = {"holonomic": ("holonomic", None), "differential": ("differential", None), "husky": ("differential", HUSKY)}


def parse_body(spec: str) -> tuple[str, BodyConfig | None]:
    """(drive, body) of a shipped name or of ``CONFIG.yaml:PROFILE``."""
    if spec in SHIPPED:
        return SHIPPED[spec]
    config, _, profile = spec.rpartition(":")
    hw = load_config(config).profile(profile)
    return hw.drive, hw.body


def _commands(drive: str, n: int, rng: np.random.Generator, count: int = 64) -> np.ndarray:
    hi = np.array([5.0, 5.0]) if drive == "holonomic" else np.array([3.0, 2.0])
    return rng.uniform(-hi, hi, size=(count, n, 2))


def _rate(one, cmds, n: int, seconds: float) -> float:
    """env-steps/s of calling ``one(c)`` for each command batch in ``cmds`` repeatedly."""
    for c in cmds[:5]:  # warm-up
        one(c)
    steps = 0
    t0 = time.perf_counter()
    deadline = t0 + seconds
    while True:
        for c in cmds:
            one(c)
        steps += len(cmds)
        t = time.perf_counter()
        if t >= deadline:
            return n * steps / (t - t0)


def _worlds(drive: str, n: int, body: BodyConfig | None = None) -> list[BatchedWorld]:
    """N robots split over clients of at most ``bodies_per_client``, as NavBatch splits them."""
    per, phys = DEFAULT_BODIES_PER_CLIENT, PhysicsConfig()
    return [BatchedWorld(drive, min(per, n - start), timestep=phys.timestep(drive), substeps=phys.substeps(drive),
                         solver_iterations=phys.solver_iterations, body=sim_body(drive, body))
            for start in range(0, n, per)]


def make_world_loop(drive: str, n: int, seed: int = 0, body: BodyConfig | None = None):
    worlds = _worlds(drive, n, body)
    bounds = np.cumsum([0] + [w.n for w in worlds])
    parts = [(w, slice(a, b)) for w, a, b in zip(worlds, bounds[:-1], bounds[1:])]
    t = [0]

    def one(c):
        if t[0] == EPISODE_LENGTH:  # episodes, as in bench_bare
            for w in worlds:
                w.reset(np.arange(w.n), np.zeros((w.n, 3)))
            t[0] = 0
        t[0] += 1
        for w, part in parts:
            w.apply_commands(c[part])
            w.step()
            w.poses()

    return one, _commands(drive, n, np.random.default_rng(seed)), lambda: [w.close() for w in worlds]


def make_vector_env_loop(drive: str, n: int, seed: int = 0, body: BodyConfig | None = None):
    import gymnasium as gym

    import bullet_transfer  # noqa: F401  (registers the env)

    config, hardware = ("paper", None) if drive == "holonomic" else ("mixed", ["diff0", "diff1", "diff2"])
    hw = None if hardware is None else [hardware[i % len(hardware)] for i in range(n)]
    if body is not None:  # the same profiles on this body
        cfg = load_config(config)
        config = dataclasses.replace(cfg, hardware=tuple(dataclasses.replace(p, body=body) for p in cfg.hardware))
    envs = gym.make_vec("BulletTransfer/Nav-v0", num_envs=n, config=config, hardware=hw)
    envs.reset(seed=seed)
    actions = np.random.default_rng(seed).uniform(-1, 1, size=(64, n, 2)).astype(np.float32)
    return envs.step, actions, envs.close


def make_bare_loop(drive: str, n: int, seed: int = 0, episode_length: int = EPISODE_LENGTH,
                   body: BodyConfig | None = None):
    """Same bodies and physics (built by a BatchedWorld), stepped with raw pybullet calls.

    Like the env, it runs episodes: every ``episode_length`` control steps all robots are put
    back at the origin at rest (raw reset calls). Without resets the robots random-walk apart
    and the broadphase gets cheaper than in any real rollout, where every episode starts at
    (0, 0): that alone made stepSimulation ~20 % faster than in the env (measured, N = 64).
    """
    worlds = _worlds(drive, n, body)
    robots = [(w.client._client, r) for w in worlds for r in w.robots]
    clients = [w.client._client for w in worlds]
    substeps = worlds[0].substeps
    rng = np.random.default_rng(seed)
    set_arr = pybullet.setJointMotorControlArray
    step = pybullet.stepSimulation
    vel = pybullet.VELOCITY_CONTROL
    reset_joint = pybullet.resetJointState
    if drive == "holonomic":
        bodies = [(cid, r.body, [r.x_joint, r.y_joint, r.yaw_joint], r.max_force) for cid, r in robots]
        # precomputed target-velocity lists (the bare loop does no per-step conversion)
        cmds = [[[vx, vy, 0.0] for vx, vy in c] for c in _commands(drive, n, rng).tolist()]
        reads = [partial(pybullet.getJointStates, b, j, physicsClientId=cid) for cid, b, j, _ in bodies]

        def reset():
            for cid, b, joints, _ in bodies:
                for j in joints:
                    reset_joint(b, j, 0.0, 0.0, physicsClientId=cid)
    else:
        bodies = [(cid, r.body, r.motor_joints, r.max_torque) for cid, r in robots]
        r0 = robots[0][1]
        (nl, nr), speeds = r0.sides, r0.wheel_speeds
        cmds = [[[lw] * nl + [rw] * nr for lw, rw in (speeds(v, om) for v, om in c)]
                for c in _commands(drive, n, rng).tolist()]
        reads = [partial(pybullet.getBasePositionAndOrientation, b, physicsClientId=cid) for cid, b, _, _ in bodies]
        rest = [pybullet.getBasePositionAndOrientation(b, physicsClientId=cid) for cid, b, _, _ in bodies]

        def reset():
            for (cid, b, joints, _), (pos, orn) in zip(bodies, rest):
                pybullet.resetBasePositionAndOrientation(b, pos, orn, physicsClientId=cid)
                pybullet.resetBaseVelocity(b, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=cid)
                for j in joints:
                    reset_joint(b, j, 0.0, 0.0, physicsClientId=cid)

    t = [0]

    def one(c):
        if t[0] == episode_length:
            reset()
            t[0] = 0
        t[0] += 1
        for (cid, b, j, f), tv in zip(bodies, c):
            set_arr(b, j, vel, targetVelocities=tv, forces=f, physicsClientId=cid)
        for cid in clients:
            for _ in range(substeps):
                step(physicsClientId=cid)
        return [read() for read in reads]

    return one, cmds, lambda: [w.close() for w in worlds]


def measure(drive: str, n: int, seconds: float, rounds: int,
            body: BodyConfig | None = None) -> tuple[float, float, float]:
    """Median env-steps/s of the three loops, timed in turn (``rounds`` windows each of
    ``seconds / rounds``), so a slow patch of the machine hits all three alike."""
    loops = [make_vector_env_loop(drive, n, body=body), make_world_loop(drive, n, body=body),
             make_bare_loop(drive, n, body=body)]
    try:
        rates = [[] for _ in loops]
        for _ in range(rounds):
            for (one, cmds, _), out in zip(loops, rates):
                out.append(_rate(one, cmds, n, seconds / rounds))
        return tuple(float(np.median(r)) for r in rates)
    finally:
        for _, _, close in loops:
            close()


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=2.0, help="seconds per loop and (drive, N)")
    ap.add_argument("--rounds", type=int, default=5, help="timing windows per loop (median reported)")
    ap.add_argument("--bodies", "--drives", nargs="+", default=["holonomic", "differential"],
                    help=f"bodies: {', '.join(SHIPPED)} or CONFIG.yaml:PROFILE")
    ap.add_argument("--ns", nargs="+", type=int, default=[1, 16, 64, 256])
    args = ap.parse_args(argv)

    print("| body | N | timestep x substeps | vector env env-steps/s | BatchedWorld env-steps/s "
          "| bare PyBullet env-steps/s | ratio vector env / bare |")
    print("|---|---:|---|---:|---:|---:|---:|")
    for spec in args.bodies:
        drive, body = parse_body(spec)
        dt, sub = PhysicsConfig().timestep(drive), PhysicsConfig().substeps(drive)
        for n in args.ns:
            vec, bw, bare = measure(drive, n, args.seconds, args.rounds, body)
            print(f"| {spec} | {n} | {dt} x {sub} | {vec:,.0f} | {bw:,.0f} | {bare:,.0f} | {vec / bare:.2f} |",
                  flush=True)


if __name__ == "__main__":
    main()

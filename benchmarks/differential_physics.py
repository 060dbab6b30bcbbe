"""Differential-drive physics settings: speed against accuracy, side by side in one run.

For each (timestep x substeps, solver iterations) it prints
- env-steps/s of a BatchedWorld of N robots under random (v, omega) commands, with an episode
  reset every 40 control steps (as in training);
- the error against a fine reference (0.0025 s x 40 substeps, 50 solver iterations) of three
  manoeuvres of 20 control steps (2 s): straight at 1 m/s (position error), a spin in place at
  2 rad/s (yaw error), and a 2 m/s, 1 rad/s arc (position and yaw error);
- the largest |roll| / |pitch| under 400 steps of random commands (the chassis must stay flat).

    python benchmarks/differential_physics.py [--n 64] [--seconds 2]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bullet_transfer.sim.world import BatchedWorld  # noqa: E402

SETTINGS = [(0.025, 4, 10), (0.05, 2, 10), (0.025, 4, 5), (0.05, 2, 5), (0.1, 1, 10)]
REFERENCE = (0.0025, 40, 50)
MANOEUVRES = {"straight 1 m/s": (1.0, 0.0), "spin 2 rad/s": (0.0, 2.0), "arc 2 m/s, 1 rad/s": (2.0, 1.0)}


def _world(setting, n: int) -> BatchedWorld:
    dt, sub, iters = setting
    return BatchedWorld("differential", n, timestep=dt, substeps=sub, solver_iterations=iters)


def throughput(setting, n: int, seconds: float) -> float:
    w = _world(setting, n)
    rng = np.random.default_rng(0)
    cmds = rng.uniform([-2.5, -4.0], [2.5, 4.0], size=(64, n, 2))
    steps, t0 = 0, time.perf_counter()
    try:
        while time.perf_counter() - t0 < seconds:
            for i, c in enumerate(cmds):
                if (steps + i) % 40 == 0:
                    w.reset(np.arange(n), np.zeros((n, 3)))
                w.apply_commands(c)
                w.step()
                w.poses()
            steps += len(cmds)
        return n * steps / (time.perf_counter() - t0)
    finally:
        w.close()


def manoeuvre(setting, cmd) -> np.ndarray:
    w = _world(setting, 1)
    try:
        for _ in range(20):
            w.apply_commands(np.array([cmd]))
            w.step()
        return w.poses()[0]
    finally:
        w.close()


def max_tilt(setting) -> float:
    w = _world(setting, 4)
    rng = np.random.default_rng(1234)
    tilt = 0.0
    try:
        for _ in range(400):
            w.apply_commands(rng.uniform([-5.0, -3.0], [5.0, 3.0], size=(4, 2)))
            w.step()
            for r in w.robots:
                _, (roll, pitch, _) = r.base_state()
                tilt = max(tilt, abs(roll), abs(pitch))
        return tilt
    finally:
        w.close()


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=64)
    ap.add_argument("--seconds", type=float, default=2.0)
    args = ap.parse_args(argv)
    ref = {k: manoeuvre(REFERENCE, c) for k, c in MANOEUVRES.items()}
    print(f"| timestep x substeps | solver iterations | env-steps/s (N = {args.n}) | straight: position error m "
          "| spin: yaw error rad | arc: position error m / yaw error rad | max roll/pitch rad |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for setting in SETTINGS:
        err = {}
        for k, c in MANOEUVRES.items():
            p = manoeuvre(setting, c)
            yaw = (p[2] - ref[k][2] + math.pi) % (2 * math.pi) - math.pi
            err[k] = (float(np.linalg.norm(p[:2] - ref[k][:2])), abs(yaw))
        dt, sub, iters = setting
        print(f"| {dt} x {sub} | {iters} | {throughput(setting, args.n, args.seconds):,.0f} "
              f"| {err['straight 1 m/s'][0]:.3f} | {err['spin 2 rad/s'][1]:.3f} "
              f"| {err['arc 2 m/s, 1 rad/s'][0]:.3f} / {err['arc 2 m/s, 1 rad/s'][1]:.3f} "
              f"| {max_tilt(setting):.3f} |", flush=True)


if __name__ == "__main__":
    main()

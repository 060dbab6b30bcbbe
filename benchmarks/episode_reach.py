"""Whether a drive can reach each goal within the episode at all: a scripted controller that
reads the TRUE pose (no sensor, no policy) turns toward the goal, or away from it and reverses
where the goal is behind (``--reverse``), and slows inside 1 m. Success at the episode's end and
the median step the robot is first inside the radius, per task: the physical bound against which
a policy's success on the drive is read.

    python benchmarks/episode_reach.py configs/husky_grid.yaml diff0,diff_weak,diff_slow --reverse
"""

from __future__ import annotations

import argparse

import numpy as np

from bullet_transfer.config import load_config
from bullet_transfer.envs.nav_batch import NavBatch


def scripted(pose: np.ndarray, goal: np.ndarray, reverse: bool, gain: float = 1.0) -> np.ndarray:
    """(N, 2) actions toward ``goal`` from the true ``pose`` (x, y, yaw)."""
    d = goal - pose[:, :2]
    err = np.angle(np.exp(1j * (np.arctan2(d[:, 1], d[:, 0]) - pose[:, 2])))
    forward = np.ones(len(pose))
    if reverse:
        back = np.abs(err) > np.pi / 2
        err = np.where(back, np.angle(np.exp(1j * (err + np.pi))), err)
        forward = np.where(back, -1.0, 1.0)
    dist = np.hypot(d[:, 0], d[:, 1])
    return np.column_stack([forward * np.clip(np.cos(err), 0, 1) * np.clip(dist, 0, 1), np.clip(gain * err, -1, 1)])


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("robots", help="comma-separated profile names")
    ap.add_argument("--reverse", action="store_true", help="reverse toward a goal behind the robot")
    ap.add_argument("--episodes", type=int, default=50)
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    for name in args.robots.split(","):
        batch = NavBatch(cfg, [cfg.profile(name)] * args.episodes, rng=np.random.default_rng(0))
        cells = []
        try:
            for t in range(len(cfg.tasks)):
                batch.reset(np.full(args.episodes, t))
                first = np.full(args.episodes, -1)
                for step in range(batch.episode_length):
                    _, _, _, info = batch.step(scripted(batch.true_pose, batch.goal, args.reverse))
                    first = np.where((first < 0) & info["success"], step + 1, first)
                reached = first[first > 0]
                cells.append(f"task {t} {info['success'].mean():.2f} (first inside at step "
                             f"{np.median(reached) if len(reached) else float('nan'):.0f} of {batch.episode_length})")
        finally:
            batch.close()
        print(f"{name} {'reversing' if args.reverse else 'forward'}: " + "; ".join(cells), flush=True)


if __name__ == "__main__":
    main()

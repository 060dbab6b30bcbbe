"""Cost of rendering (PyBullet's TinyRenderer, CPU): the env's rgb_array frames and the report's
rollout animation.

- env: ``gymnasium.make("BulletTransfer/Nav-v0", render_mode="rgb_array")``, one step and one
  256 x 256 frame per iteration;
- frames: 120 top-down 160 x 160 frames of a world of 3 robots with 3 goal markers (what one
  panel of the report's GIF shows), per shipped body;
- animation: 3 new profiles x 3 episodes x 40 steps simulated, replayed into 3 panels of 41
  frames and written as one GIF (report/animation.py without the trained model: fixed actions).

    python benchmarks/render.py
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import bullet_transfer  # noqa: F401  (registers the env)
from bullet_transfer.config import load_config
from bullet_transfer.envs import ENV_ID
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.report import animation as A
from bullet_transfer.sim.render import TopDownScene

ACTIONS = np.array([[0.5, 0.3], [-0.4, 0.5], [-0.5, -0.2]])


def env_frames(config: str, hardware: str, steps: int = 40) -> float:
    env = gym.make(ENV_ID, config=config, task=0, hardware=hardware, render_mode="rgb_array")
    env.reset(seed=0)
    env.render()
    t = time.perf_counter()
    for _ in range(steps):
        env.step(np.array([0.3, 0.2], np.float32))
        env.render()
    env.close()
    return (time.perf_counter() - t) / steps


def _episodes(cfg, hw: str) -> tuple[NavBatch, np.ndarray, np.ndarray]:
    batch = NavBatch(cfg, [cfg.profile(hw)] * 3)
    batch.reset([0, 1, 2], seed=0)
    xy, heading = [batch.true_pose[:, :2].copy()], [batch.true_pose[:, 2].copy()]
    for _ in range(batch.episode_length):
        batch.step(ACTIONS)
        xy.append(batch.true_pose[:, :2].copy())
        heading.append(batch.true_pose[:, 2].copy())
    return batch, np.array(xy), np.array(heading)


def frames_120(cfg, hw: str) -> float:
    batch, _, _ = _episodes(cfg, hw)
    scene = TopDownScene(batch.worlds[0][0].client, (0.0, 0.0), 4.5, A.PANEL, A.PANEL)
    scene.set_goals([(cfg.tasks[k].goal, cfg.tasks[k].success_radius, (0.9, 0.2, 0.2, 1.0)) for k in range(3)])
    scene.frame()
    t = time.perf_counter()
    for _ in range(120):
        scene.frame()
    batch.close()
    return time.perf_counter() - t


def animation(cfg, hws) -> tuple[float, float, int]:
    t = time.perf_counter()
    panels = []
    for hw in hws:
        batch, xy, heading = _episodes(cfg, hw)
        frames = A._replay(batch, cfg, [0, 1, 2], xy, heading, A.PANEL)
        batch.close()
        panels.append(A._panel_images(hw, [0, 1, 2], frames, 0))
    t_frames = time.perf_counter() - t
    with tempfile.TemporaryDirectory() as d:
        path = A.save_gif(A.compose(panels), Path(d) / "a.gif", 100)
        return t_frames, time.perf_counter() - t - t_frames, path.stat().st_size


def main() -> None:
    mixed = load_config("mixed")
    print("| what | result |\n|---|---:|")
    for config, hw in (("paper", "sensor3"), ("mixed", "diff1")):
        print(f"| env step + 256 x 256 frame, {config}/{hw} | {1000 * env_frames(config, hw):.1f} ms |")
    for hw in ("holo1", "diff1"):
        print(f"| 120 frames 160 x 160, 3 robots of {mixed.profile(hw).drive} ({hw}) | {frames_120(mixed, hw):.2f} s |")
    sim_render, gif, size = animation(mixed, ("diff1", "holo1", "diff2"))
    print(f"| animation, 3 profiles x 41 frames: simulate + render | {sim_render:.2f} s |")
    print(f"| animation: compose + write the GIF ({size // 1024} KB) | {gif:.2f} s |")


if __name__ == "__main__":
    main()

"""Rendering: top-down PyBullet frames (TinyRenderer, DIRECT mode), the env's rgb_array mode,
and the report's rollout GIF (Pillow)."""

from __future__ import annotations

import time
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import bullet_transfer  # noqa: F401  (registers the env)
from bullet_transfer.envs import ENV_ID
from bullet_transfer.sim.render import TopDownScene, add_marker, render_top_down
from bullet_transfer.sim.world import BatchedWorld


@pytest.mark.parametrize("config,hardware", [("paper", "sensor3"), ("mixed", "diff1")])
def test_check_env_passes_with_the_render_check(config, hardware):
    """check_env with rendering on: its render checks, and spec.make(render_mode=...) for
    every declared mode."""
    env = gym.make(ENV_ID, config=config, task=1, hardware=hardware, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()


def _frames(hardware: str, config: str, steps: int, action) -> tuple[list[np.ndarray], list[np.ndarray]]:
    env = gym.make(ENV_ID, config=config, task=0, hardware=hardware, render_mode="rgb_array")
    env.reset(seed=3)
    frames, positions = [env.render()], []
    for _ in range(steps):
        *_, info = env.step(np.asarray(action, np.float32))
        frames.append(env.render())
        positions.append(info["true_position"])
    env.close()
    return frames, positions


@pytest.mark.parametrize("config,hardware", [("paper", "sensor3"), ("mixed", "diff1")])
def test_frames_are_uint8_rgb_and_follow_the_robot(config, hardware):
    frames, positions = _frames(hardware, config, 4, [0.5, 0.5])
    size = bullet_transfer.envs.gym_env.NavEnv.RENDER_SIZE
    for f in frames:
        assert f.dtype == np.uint8 and f.shape == (size, size, 3) and f.flags.c_contiguous
    assert np.linalg.norm(positions[-1]) > 0.3  # the robot did move
    for a, b in zip(frames, frames[1:]):
        assert not np.array_equal(a, b)  # ... and every frame shows it somewhere else


def test_frames_show_the_goal_and_repeat_for_the_same_state():
    env = gym.make(ENV_ID, config="paper", task=0, hardware="sensor3", render_mode="rgb_array")
    env.reset(seed=0)
    a, b = env.render(), env.render()
    np.testing.assert_array_equal(a, b)
    # paper task 0's goal (3.5, 3.5) is up and right of the start: the red goal disc is there
    red = (a[:, :, 0] > 150) & (a[:, :, 1] < 80) & (a[:, :, 2] < 80)
    rows, cols = np.nonzero(red)
    assert len(rows) > 50 and rows.mean() < a.shape[0] / 2 < cols.mean()
    env.reset(options={"task": 2})  # goal (-3.5, -3.5): down and left
    rows, cols = np.nonzero((lambda f: (f[:, :, 0] > 150) & (f[:, :, 1] < 80) & (f[:, :, 2] < 80))(env.render()))
    assert len(rows) > 50 and cols.mean() < a.shape[0] / 2 < rows.mean()
    env.close()


def _episode(render: bool) -> list:
    env = gym.make(ENV_ID, config="mixed", task=2, hardware="diff1", render_mode="rgb_array" if render else None)
    obs, _ = env.reset(seed=11)
    out, rng = [obs], np.random.default_rng(5)
    for _ in range(25):
        obs, reward, _, _, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        if render:
            env.render()
        out += [obs, reward, info["true_position"], info["true_heading"]]
    env.close()
    return out


def test_rendering_leaves_the_episode_bit_identical():
    plain, rendered = _episode(False), _episode(True)
    for a, b in zip(plain, rendered):
        np.testing.assert_array_equal(a, b)


def test_render_without_a_mode_returns_none():
    env = gym.make(ENV_ID, config="smoke")
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert env.unwrapped.render() is None
    env.close()
    with pytest.raises(ValueError, match="render_mode"):
        bullet_transfer.envs.gym_env.NavEnv("smoke", render_mode="human")


def test_goal_marker_is_visual_only_and_frames_are_cheap():
    world = BatchedWorld("differential", 3, timestep=0.05, substeps=2, solver_iterations=10)
    try:
        c = world.client
        marker = add_marker(c, 0.5)
        assert c.getCollisionShapeData(marker, -1) == () and c.getDynamicsInfo(marker, -1)[0] == 0.0
        scene = TopDownScene(c, (1.75, 1.75), 4.0, 160, 160)
        scene.set_goals([((3.5, 3.5), 0.5, (0.9, 0.1, 0.1, 1.0))])
        scene.frame()
        t = time.perf_counter()
        for _ in range(120):
            frame = scene.frame()
        seconds = time.perf_counter() - t
        assert frame.shape == (160, 160, 3) and frame.dtype == np.uint8
        assert seconds < 10.0, f"120 frames took {seconds:.1f} s"  # ~2 s on 2 shared cores
        with pytest.raises(ValueError):
            render_top_down(c, (0, 0), 0.0, 160, 160)
    finally:
        world.close()


def test_gif_holds_every_frame(tmp_path):
    from PIL import Image, ImageSequence

    from bullet_transfer.report.animation import GAP, compose, save_gif

    panels = [[Image.new("RGB", (30, 20), (40 * i, 200 - 30 * i, k * 120)) for i in range(n)]
              for k, n in enumerate((5, 3))]
    path = save_gif(compose(panels), tmp_path / "a.gif", frame_ms=100)
    with Image.open(path) as im:
        frames = [f.convert("RGB") for f in ImageSequence.Iterator(im)]
        assert im.info["loop"] == 0
    assert len(frames) == 5 and frames[0].size == (60 + GAP, 20)
    for i, f in enumerate(frames):
        px = np.asarray(f)
        assert tuple(px[0, 0]) == (40 * i, 200 - 30 * i, 0)
        assert tuple(px[0, 30 + GAP]) == (40 * min(i, 2), 200 - 30 * min(i, 2), 120)  # the shorter panel holds its last frame

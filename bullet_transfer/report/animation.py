"""The report's rollout animation: a few episodes under every new profile, acted with the
first seed's transferred embedding, rendered top-down by PyBullet (TinyRenderer) and written
as one animated GIF (Pillow), a panel per profile.

Each panel shows ``EPISODES`` episodes at once, on the trained task first and then the other
pretraining tasks, each robot tinted like its goal; they act as in the final evaluation (mean
latents, deterministic actions, the profile's calibration) on a sensor-noise stream of their
own (``seeds.rollout_animation``). The episodes are simulated first and then replayed pose by
pose into the same world for the camera, so rendering cannot change what the robots do. The
GIF is a figure of the report (``report/specs.py``): drawn again only when its inputs change.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from bullet_transfer.core import seeds
from bullet_transfer.core.io import atomic_write
from bullet_transfer.envs.correction import ObservationCorrection
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.learn.latents import cell_latents, grid_task_index
from bullet_transfer.learn.rollout import run_episodes
from bullet_transfer.pipeline.artifacts import load_seed
from bullet_transfer.pipeline.layout import SeedFolder
from bullet_transfer.pipeline.validate import Expect, load_checked_embedding
from bullet_transfer.sim import render

__all__ = ["EPISODES", "GAP", "MAX_FRAMES", "PANEL", "animation_inputs", "compose", "profile_frames", "save_gif",
           "write_animation"]

EPISODES = 3      # episodes shown per profile (fewer when the grid has fewer tasks)
PANEL = 160       # pixels, square
MAX_FRAMES = 41   # longer episodes are shown every k-th step
COLUMNS = 3
GAP = 4           # white pixels between panels
COLORS = ((0.85, 0.2, 0.15), (0.15, 0.4, 0.85), (0.1, 0.6, 0.25))
_LABEL = 14       # pixel rows of a panel's title and of its legend


def _digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def animation_inputs(first: SeedFolder, cfg) -> dict[str, Any] | None:
    """What the animation shows, as hashable inputs (None: no new profile transferred here):
    the pretrained checkpoint, each transferred embedding, the config and this drawing code."""
    hws = first.transferred(cfg.new_hardware)
    if not hws:
        return None
    code = hashlib.sha256(Path(__file__).read_bytes() + Path(render.__file__).read_bytes()).hexdigest()
    return {"checkpoint": _digest(first.checkpoint), "config": cfg.hash(), "code": code,
            "embeddings": {hw: _digest(first.transfer_embedding(hw)) for hw in hws},
            "episodes": EPISODES, "panel": PANEL, "max_frames": MAX_FRAMES}


def _tasks(cfg, n: int) -> list[int]:
    grid = list(cfg.pretrain.tasks)
    return ([cfg.transfer.task] + [t for t in grid if t != cfg.transfer.task])[:n]


def profile_frames(model, cfg, hw: str, z_hw: torch.Tensor, seed: int, payload: dict | None = None,
                   size: int = PANEL) -> tuple[list[int], list[np.ndarray]]:
    """(tasks, frames): ``EPISODES`` episodes of profile ``hw`` with new hardware latent
    ``z_hw`` (1, z_hw_dim), simulated together, then one (size, size, 3) frame per step."""
    payload = payload or {}
    n = min(EPISODES, len(cfg.pretrain.tasks), cfg.physics.bodies_per_client)  # one client: one camera
    tasks = _tasks(cfg, n)
    latents = cell_latents(model, len(cfg.pretrain.tasks), z_hw)
    z = latents[[grid_task_index(cfg, t) for t in tasks], 0]
    correction = ObservationCorrection.from_payload(payload)
    batch = NavBatch(cfg, [cfg.profile(hw)] * n, visual_shapes=True)
    try:
        ro = run_episodes(model, batch, np.asarray(tasks), z, deterministic=True, seed=seeds.rollout_animation(seed),
                          correction=correction)
        return tasks, _replay(batch, cfg, tasks, ro.true_xy, ro.true_heading, size)
    finally:
        batch.close()


def _replay(batch: NavBatch, cfg, tasks: Sequence[int], xy: np.ndarray, heading: np.ndarray,
            size: int) -> list[np.ndarray]:
    """Place the batch's robots at the recorded poses, step by step, and render each."""
    world = batch.worlds[0][0]
    goals = [cfg.tasks[t] for t in tasks]
    center, extent = render.view_of([(0.0, 0.0), *(g.goal for g in goals)],
                                    margin=max(g.success_radius for g in goals) + 0.5)
    scene = render.TopDownScene(world.client, center, extent, size, size)
    scene.set_goals([(g.goal, g.success_radius, (*_light(COLORS[k]), 1.0)) for k, g in enumerate(goals)])
    for k, robot in enumerate(world.robots):
        render.tint(world.client, robot.body, (*COLORS[k], 1.0))
    stride = max(1, math.ceil((len(xy) - 1) / (MAX_FRAMES - 1)))
    steps = sorted(set(range(0, len(xy), stride)) | {len(xy) - 1})
    frames = []
    for t in steps:
        world.reset(np.arange(len(tasks)), np.column_stack([xy[t], heading[t]]))
        frames.append(scene.frame())
    return frames


def _light(rgb: Sequence[float]) -> tuple[float, ...]:
    return tuple(0.5 + 0.5 * c for c in rgb)


def _panel_images(name: str, tasks: Sequence[int], frames: list[np.ndarray], trained: int):
    """Each frame with the profile's name above and the tasks' colours below."""
    from PIL import Image, ImageDraw

    size = frames[0].shape[1]
    base = Image.new("RGB", (size, frames[0].shape[0] + 2 * _LABEL), "white")
    draw = ImageDraw.Draw(base)
    draw.text((3, 1), name[:24], fill="black")
    x = 3
    for k, t in enumerate(tasks):
        label = f"task {t}" + (" (trained)" if t == trained else "")
        draw.text((x, base.height - _LABEL + 1), label, fill=tuple(int(255 * c) for c in COLORS[k]))
        x += int(draw.textlength(label)) + 8
    out = []
    for f in frames:
        im = base.copy()
        im.paste(Image.fromarray(f), (0, _LABEL))
        out.append(im)
    return out


def compose(panels: list[list[Any]]) -> list[Any]:
    """Panels (lists of PIL images, one per frame) side by side, ``COLUMNS`` per row, ``GAP``
    pixels apart; a shorter panel holds its last frame."""
    from PIL import Image

    w, h = panels[0][0].size
    cols = min(COLUMNS, len(panels))
    rows = -(-len(panels) // cols)
    out = []
    for i in range(max(len(p) for p in panels)):
        sheet = Image.new("RGB", (cols * (w + GAP) - GAP, rows * (h + GAP) - GAP), "white")
        for k, p in enumerate(panels):
            sheet.paste(p[min(i, len(p) - 1)], ((k % cols) * (w + GAP), (k // cols) * (h + GAP)))
        out.append(sheet)
    return out


def save_gif(frames: list[Any], path: Path, frame_ms: int, hold_ms: int = 1000) -> Path:
    """An endlessly looping GIF, atomically; the last frame is held ``hold_ms``."""
    durations = [int(frame_ms)] * (len(frames) - 1) + [max(int(frame_ms), int(hold_ms))]
    return atomic_write(path, lambda fh: frames[0].save(fh, format="GIF", save_all=True, append_images=frames[1:],
                                                       duration=durations, loop=0, disposal=1))


def write_animation(first: SeedFolder, path: Path) -> Path:
    """The animation of every new profile transferred in ``first`` (a seed folder), at ``path``."""
    model, cfg, seed = load_seed(first)
    panels = []
    for hw in first.transferred(cfg.new_hardware):
        emb, payload = load_checked_embedding(first.transfer_embedding(hw), hw, Expect(cfg, seed))
        tasks, frames = profile_frames(model, cfg, hw, emb.mean.detach(), seed, payload)
        panels.append(_panel_images(f"{hw} ({cfg.profile(hw).drive})", tasks, frames, cfg.transfer.task))
    return save_gif(compose(panels), path, frame_ms=round(1000 * cfg.physics.control_dt))

"""Drive a transferred robot from Python, and from any Gymnasium tool.

    from bullet_transfer.api import load_run
    run = load_run("reports/paper")                 # config, seeds, summary, validated artifacts
    policy = run.policy("sensor4", task=1)          # obs -> action, z_t and z_e fixed
    env = run.make_env("sensor4", task=1, render_mode="rgb_array")  # correction applied
    robot = run.adapt({"name": "mine", "drive": "holonomic", "sensor": {"bias": [0.5, 1.0]}})

A profile name is a pretrained profile (its embedding's mean), a new profile the run
transferred (its ``transfer/<name>/embedding.pt`` and stored correction), or a robot given to
:meth:`TransferRun.adapt`. Every artifact is read through pipeline/validate.py, so a damaged or
foreign file is an ``ArtifactError`` naming it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from bullet_transfer.adapt.base import Adaptation, AdaptContext
from bullet_transfer.adapt.registry import make_adapter, run_adapter
from bullet_transfer.config import Config, ConfigError, config_from_dict
from bullet_transfer.config.schema import options_dict
from bullet_transfer.core.io import OutputError
from bullet_transfer.envs.correction import ObservationCorrection
from bullet_transfer.envs.gym_env import NavEnv
from bullet_transfer.envs.wrappers import CorrectedObservation
from bullet_transfer.learn.latents import cell_latents, grid_task_index
from bullet_transfer.learn.networks import SkillModel
from bullet_transfer.pipeline.artifacts import load_seed, seed_folders
from bullet_transfer.pipeline.layout import RunFolder, SeedFolder
from bullet_transfer.pipeline.validate import Expect, load_checked_embedding, load_checked_estimator

__all__ = ["AdaptedRobot", "Policy", "TransferRun", "load_run", "transferred_env"]


class Policy:
    """The pretrained policy with z = [z_t ; z_e] fixed, acting deterministically (its mean),
    as the pipeline's evaluation does. ``policy(obs)`` for one observation (or a batch);
    ``predict`` follows Stable-Baselines3 (``evaluate_policy`` accepts it)."""

    def __init__(self, model: SkillModel, z: torch.Tensor):
        self.model, self.z = model, z.detach().reshape(1, -1)

    @torch.no_grad()
    def __call__(self, obs: Any) -> np.ndarray:
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        one = x.ndim == 1
        x = x.reshape(1, -1) if one else x
        action = self.model.action_dist(x, self.z.expand(len(x), -1)).mean.numpy()
        return action[0] if one else action

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        return self(observation), state


@dataclass
class AdaptedRobot:
    """A robot given to :meth:`TransferRun.adapt`: its config (the run's, with the robot added),
    what the adapter found, and the seed whose pretrained model it adapted."""

    name: str
    cfg: Config
    adaptation: Adaptation
    seed: int


class TransferRun:
    """A finished (or partly finished) run folder: ``cfg``, ``seeds``, ``summary`` (summary.json,
    or None before the report), and per seed the pretrained model, read and checked."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.folders: dict[int, SeedFolder] = {}
        self._models: dict[int, tuple[SkillModel, Config]] = {}
        for sd in seed_folders(self.path):
            model, cfg, seed = load_seed(sd)
            model.requires_grad_(False)
            self.folders[seed], self._models[seed] = sd, (model, cfg)
        self.seeds = tuple(sorted(self.folders))
        self.cfg = self._models[self.seeds[0]][1]
        summary = RunFolder(self.path).summary_json
        self.summary = json.loads(summary.read_text()) if summary.is_file() else None
        self.adapted: dict[str, AdaptedRobot] = {}

    def _model(self, seed: int) -> tuple[SkillModel, Config]:
        if seed not in self._models:
            raise ValueError(f"seed {seed} is not in {self.path}; seeds: {list(self.seeds)}")
        return self._models[seed]

    def _seed(self, seed: int | None) -> int:
        return self.seeds[0] if seed is None else int(seed)

    def _hardware(self, name: str, seed: int) -> tuple[Config, torch.Tensor | None, ObservationCorrection | None]:
        """(config, new z_e or None for a pretrained profile, correction) of profile ``name``."""
        model, cfg = self._model(seed)
        if name in self.adapted:
            robot = self.adapted[name]
            return robot.cfg, robot.adaptation.z_e, robot.adaptation.correction
        if name in cfg.pretrain.hardware:
            return cfg, None, None
        folder: SeedFolder = self.folders[seed]
        if name in cfg.new_hardware and folder.transfer_embedding(name).is_file():
            emb, payload = load_checked_embedding(folder.transfer_embedding(name), name, Expect(cfg, seed))
            return cfg, emb.mean.detach()[0], ObservationCorrection.from_payload(payload)
        known = [*cfg.pretrain.hardware, *folder.transferred(cfg.new_hardware), *self.adapted]
        raise ValueError(f"profile {name!r} is neither pretrained, transferred in {self.path} nor adapted; known: {known}")

    def policy(self, hardware: str, task: int, seed: int | None = None) -> Policy:
        """The policy on ``hardware`` for config task ``task`` (a pretrained task), seed's model."""
        seed = self._seed(seed)
        model, _ = self._model(seed)
        cfg, z_e, _ = self._hardware(hardware, seed)
        if task not in cfg.pretrain.tasks:
            raise ValueError(f"task {task} is not a pretrained task; tasks: {list(cfg.pretrain.tasks)}")
        n_tasks, i = len(cfg.pretrain.tasks), grid_task_index(cfg, task)
        if z_e is None:
            z = cell_latents(model, n_tasks)[i, list(cfg.pretrain.hardware).index(hardware)]
        else:
            z = cell_latents(model, n_tasks, z_e.reshape(1, -1))[i, 0]
        return Policy(model, z)

    def make_env(self, hardware: str, task: int, render_mode: str | None = None, seed: int | None = None) -> gym.Env:
        """``BulletTransfer/Nav-v0`` for ``hardware`` on ``task``, wrapped so that its observations
        carry the robot's correction (as in the pipeline's evaluation); close it when done."""
        cfg, _, correction = self._hardware(hardware, self._seed(seed))
        env = NavEnv(cfg, task=task, hardware=hardware, render_mode=render_mode)
        return env if correction is None or correction.is_identity else CorrectedObservation(env, correction)

    def adapt(self, profile: dict[str, Any], adapter: str | None = None, task: int | None = None,
              seed: int | None = None, progress=None) -> AdaptedRobot:
        """Transfer to a robot described in the config's hardware format (a dict with ``name``,
        ``drive``, ``sensor``, ...) with ``adapter`` (default: the run's ``transfer.adapter``)
        on ``task`` (default: the run's transfer task); then ``policy(name, ...)`` and
        ``make_env(name, ...)`` drive it. ConfigError for a bad profile."""
        seed = self._seed(seed)
        model, cfg = self._model(seed)
        data = cfg.to_dict()
        if not isinstance(profile, dict) or "name" not in profile:
            raise ConfigError("adapt(profile): a mapping with at least 'name' and 'drive'")
        if profile["name"] in [h["name"] for h in data["hardware"]] or profile["name"] in self.adapted:
            raise ConfigError(f"adapt(profile): name {profile['name']!r} is already a profile of this run")
        data["hardware"] = [*data["hardware"], profile]
        if adapter is not None:
            data["transfer"]["adapter"], data["transfer"]["adapter_options"] = adapter, {}
        new_cfg = config_from_dict(data, f"{cfg.source} + adapt({profile['name']!r})")
        task = new_cfg.transfer.task if task is None else task
        folder = self.folders[seed]
        ctx = AdaptContext(model, new_cfg, new_cfg.profile(profile["name"]), task, seed,
                           estimator_loader=lambda: load_checked_estimator(folder.estimator, Expect(cfg, seed))[0],
                           progress=progress, options=options_dict(new_cfg.transfer.adapter_options))
        res = run_adapter(make_adapter(new_cfg), ctx)
        robot = AdaptedRobot(profile["name"], new_cfg, res, seed)
        self.adapted[robot.name] = robot
        return robot


def transferred_env(run: str | Path, hardware: str, task: int, seed: int | None = None,
                    render_mode: str | None = None) -> gym.Env:
    """``gymnasium.make("BulletTransfer/Transferred-v0", run=DIR, hardware=NAME, task=T)``: the
    env of :meth:`TransferRun.make_env`, for tools that take an env id."""
    return load_run(run).make_env(hardware, task, render_mode=render_mode, seed=seed)


def load_run(path: str | Path) -> TransferRun:
    """A run folder written by ``bullet-transfer run`` (or ``pretrain``)."""
    if not Path(path).is_dir():
        raise OutputError(f"{path}: run folder not found")
    return TransferRun(path)

"""Run one episode in every slot of a NavBatch with a fixed latent z per slot.

Shared by pretraining, transfer, identification and evaluation, so all of them act exactly
the same way: z is drawn once per episode by the caller and held for the whole episode.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from bullet_transfer.envs.correction import CorrectionFilter, ObservationCorrection
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.learn.networks import SkillModel, inference_input


@dataclass
class Rollout:
    obs: torch.Tensor          # (T, B, obs_size) observation each action was chosen on
    actions: torch.Tensor      # (T, B, 2) raw Gaussian samples (the env clips to [-1, 1])
    logp: torch.Tensor         # (T, B) log pi(a | s, z) at collection time
    q_input: torch.Tensor      # (T, B, inference_size) causal window for q
    rewards: torch.Tensor      # (T, B) task reward from the TRUE state
    true_xy: np.ndarray        # (T + 1, B, 2) true positions, start included
    true_heading: np.ndarray   # (T + 1, B) true yaw, start included (holonomic: constant 0)
    observed_xy: np.ndarray    # (T + 1, B, 2) sensor readings, first reading included
    success: np.ndarray        # (B,) true final distance below the task radius
    final_distance: np.ndarray  # (B,)
    sim_seconds: float
    policy_seconds: float

    @property
    def env_steps(self) -> int:
        return int(self.rewards.numel())


@torch.no_grad()
def run_episodes(model: SkillModel, batch: NavBatch, task_ids: np.ndarray, z: torch.Tensor,
                 deterministic: bool = False, seed: int | list[int] | None = None,
                 correction: ObservationCorrection | None = None) -> Rollout:
    """One episode per slot acting with latent ``z[slot]``; ``seed`` reseeds the batch's
    generator first (None: it continues its stream). ``correction``: what an adapter changes in
    the frames the networks see (envs/correction.py; its offset may be one per slot)."""
    T, B = batch.episode_length, batch.n
    window = model.spec.inference_window
    obs_np = batch.reset(task_ids, seed=seed)
    obs_buf = torch.empty(T, B, batch.obs_size)
    act_buf = torch.empty(T, B, 2)
    logp_buf = torch.empty(T, B)
    q_buf = torch.empty(T, B, model.spec.inference_size)
    rew_buf = torch.empty(T, B)
    true_xy = np.zeros((T + 1, B, 2))
    true_heading = np.zeros((T + 1, B))
    true_heading[0] = batch.true_pose[:, 2]
    observed = np.zeros((T + 1, B, 2))
    observed[0] = batch.reading[:, :2]
    action_window = torch.zeros(B, window, 2)
    gain = None if correction is None else CorrectionFilter(correction, batch)
    if gain is not None:
        gain.start(batch)
    sim_s = pol_s = 0.0
    for t in range(T):
        t0 = time.perf_counter()
        obs = torch.from_numpy(obs_np)
        if gain is not None:
            gain.apply(obs)
        dist = model.action_dist(obs, z)
        action = dist.mean if deterministic else dist.sample()
        action_window = torch.cat([action_window[:, 1:], action[:, None]], dim=1)
        obs_buf[t], act_buf[t], logp_buf[t] = obs, action, dist.log_prob(action).sum(-1)
        q_buf[t] = inference_input(obs, action_window, window, model.spec.position_scale)
        t1 = time.perf_counter()
        obs_np, reward, _, info = batch.step(action.numpy())
        if gain is not None:
            gain.step(action.numpy(), batch)
        rew_buf[t] = torch.from_numpy(reward)
        true_xy[t + 1], observed[t + 1] = info["true_position"], info["observed_position"]
        true_heading[t + 1] = info["true_heading"]
        t2 = time.perf_counter()
        pol_s += t1 - t0
        sim_s += t2 - t1
    return Rollout(obs_buf, act_buf, logp_buf, q_buf, rew_buf, true_xy, true_heading, observed,
                   info["success"].copy(), info["distance"].copy(), sim_s, pol_s)

"""Networks of the method: embeddings p(z_t | t), p(z_e | e), policy pi(a | s, z),
inference q(z | a, s^H) and a privileged critic, bundled in :class:`SkillModel`.

Input layout of the policy (see ``envs.nav_batch``): H frames [x, y, cos h, sin h] then t / T.
Positions are divided by the spec's ``position_scale`` (config ``learner.position_scale``,
stored in every checkpoint) so every input is O(1).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.distributions import Normal

from bullet_transfer.envs.nav_batch import FRAME

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
HALF_LOG_2PI_E = 0.5 * math.log(2 * math.pi * math.e)


def mlp(sizes: list[int], out: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(a, b), nn.Tanh()]
    layers.append(nn.Linear(sizes[-1], out))
    return nn.Sequential(*layers)


def scale_observation(obs: torch.Tensor, position_scale: float) -> torch.Tensor:
    """Divide the x, y columns of every frame by ``position_scale`` (t / T stays as is)."""
    frames = obs[..., :-1].unflatten(-1, (-1, FRAME))
    frames = torch.cat([frames[..., :2] / position_scale, frames[..., 2:]], dim=-1)
    return torch.cat([frames.flatten(-2), obs[..., -1:]], dim=-1)


class GaussianEmbedding(nn.Module):
    """One-hot id -> diagonal Gaussian; a linear layer on the one-hot is exactly a per-id
    table of means and log-stds, which is what is stored."""

    def __init__(self, num_ids: int, dim: int, *, init_log_std: float, init_scale: float, min_std: float = 0.0):
        super().__init__()
        self.mean = nn.Parameter(init_scale * torch.randn(num_ids, dim))
        self.log_std = nn.Parameter(torch.full((num_ids, dim), float(init_log_std)))
        self.min_log_std = max(LOG_STD_MIN, math.log(min_std)) if min_std > 0 else LOG_STD_MIN

    def dist(self, ids: torch.Tensor) -> Normal:
        return Normal(self.mean[ids], self.log_std[ids].clamp(self.min_log_std, LOG_STD_MAX).exp())

    def entropy(self) -> torch.Tensor:
        """Analytic entropy of each id's Gaussian (num_ids,), differentiable in log_std."""
        return (self.log_std.clamp(self.min_log_std, LOG_STD_MAX) + HALF_LOG_2PI_E).sum(-1)


@dataclass(frozen=True)
class ModelSpec:
    """Constructor parameters of SkillModel, stored in every checkpoint."""

    obs_size: int
    num_tasks: int
    num_hardware: int
    z_task_dim: int
    z_hw_dim: int
    hidden: tuple[int, ...]
    inference_window: int
    init_log_std: float
    embedding_init_spread: float   # config learner.embedding_init_spread
    embedding_init_std: float      # config learner.embedding_init_std
    position_scale: float          # config learner.position_scale: positions are divided by it
    variant: str = "separate"      # see learn.latents
    grid_tasks: int = 0            # size of the pretraining grid (critic one-hots); 0: num_tasks
    grid_hardware: int = 0
    critic_heading: bool = False   # the critic also sees cos/sin of the true heading
    hw_min_std: float = 0.0        # config learner.hw_embedding_min_std (0: no floor)

    def __post_init__(self) -> None:
        if not self.grid_tasks:
            object.__setattr__(self, "grid_tasks", self.num_tasks)
        if not self.grid_hardware:
            object.__setattr__(self, "grid_hardware", self.num_hardware)

    @property
    def z_dim(self) -> int:
        return self.z_task_dim + self.z_hw_dim

    @property
    def inference_size(self) -> int:
        return FRAME * self.inference_window + 2 * self.inference_window + 1

    def to_dict(self) -> dict:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        if not self.hw_min_std:
            d.pop("hw_min_std")  # no floor: the checkpoints written before the field
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ModelSpec":
        return cls(**{**d, "hidden": tuple(d["hidden"])})


class SkillModel(nn.Module):
    def __init__(self, spec: ModelSpec):
        super().__init__()
        self.spec = spec
        h = list(spec.hidden)
        emb_args = {"init_log_std": math.log(spec.embedding_init_std), "init_scale": spec.embedding_init_spread}
        self.task_embedding = GaussianEmbedding(spec.num_tasks, spec.z_task_dim, **emb_args)
        self.hw_embedding = GaussianEmbedding(spec.num_hardware, spec.z_hw_dim, **emb_args, min_std=spec.hw_min_std)
        self.policy = mlp([spec.obs_size + spec.z_dim] + h, 2)
        self.policy_log_std = nn.Parameter(torch.full((2,), float(spec.init_log_std)))
        self.inference = mlp([spec.inference_size] + h, 2 * spec.z_dim)
        critic_in = 2 + 1 + spec.grid_tasks + spec.grid_hardware + spec.z_dim + 2 * spec.critic_heading
        self.critic = mlp([critic_in] + h, 1)

    # -- policy
    def action_dist(self, obs: torch.Tensor, z: torch.Tensor) -> Normal:
        mean = self.policy(torch.cat([scale_observation(obs, self.spec.position_scale), z], dim=-1))
        std = self.policy_log_std.clamp(LOG_STD_MIN, LOG_STD_MAX).exp().expand_as(mean)
        # validate_args off: non-finite values are caught by ppo.check_finite with a message
        # naming the iteration, not by a ValueError from the distribution's constructor.
        return Normal(mean, std, validate_args=False)

    # -- inference network over a causal window
    def inference_dist(self, q_input: torch.Tensor) -> Normal:
        out = self.inference(q_input)
        mean, log_std = out.chunk(2, dim=-1)
        return Normal(mean, log_std.clamp(-4.0, 1.0).exp(), validate_args=False)

    def value(self, critic_input: torch.Tensor) -> torch.Tensor:
        return self.critic(critic_input).squeeze(-1)


def inference_input(obs: torch.Tensor, action_window: torch.Tensor, window: int,
                    position_scale: float) -> torch.Tensor:
    """q's input at step t: the newest ``window`` frames in obs_t, the actions a_{t-H+1..t}
    (zeros before the episode started) and t / T. Nothing after step t enters."""
    frames = scale_observation(obs, position_scale)[..., :-1].unflatten(-1, (-1, FRAME))[..., -window:, :]
    return torch.cat([frames.flatten(-2), action_window.flatten(-2), obs[..., -1:]], dim=-1)


def critic_input(true_xy: torch.Tensor, time_frac: torch.Tensor, task_onehot: torch.Tensor,
                 hw_onehot: torch.Tensor, z: torch.Tensor, true_heading: torch.Tensor | None = None, *,
                 position_scale: float) -> torch.Tensor:
    """Privileged training-time inputs: the true position and the ids (never seen by pi or q),
    and with ``true_heading`` its cos and sin: a differential robot's value depends on where
    it faces as much as on where it is."""
    parts = [true_xy / position_scale, time_frac, task_onehot, hw_onehot, z]
    if true_heading is not None:
        parts += [torch.cos(true_heading)[..., None], torch.sin(true_heading)[..., None]]
    return torch.cat(parts, dim=-1)

"""The two protocols of a method that acts on a new robot, and what they receive and return.

- An :class:`Adapter` trains something robot-specific with every pretrained network frozen
  and returns an :class:`Adaptation`: the new robot's z_e distribution, the correction of the
  observations its policy sees, the env steps it used on the robot and a per-iteration history.
- An :class:`Identifier` takes no gradient step: it reads the robot's stream and returns an
  :class:`Identification`, z_e estimates (with uncertainty) over env steps on the robot.

Both receive an :class:`AdaptContext`. Register a class by name (adapt/registry.py) or point a
config at it (``package.module:Class``); docs/extending.md has a worked example.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch

from bullet_transfer.config import Config, HardwareProfile
from bullet_transfer.envs.correction import ObservationCorrection
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.learn.networks import GaussianEmbedding, SkillModel


@dataclass(frozen=True)
class AdaptContext:
    """Everything a method may use on the new robot.

    ``model`` is the pretrained model with every parameter frozen (an adapter that changes it
    fails the transfer stage's guard). ``make_batch(n, rng)`` is the env factory: ``n``
    copies of the new robot in batched PyBullet worlds (envs/nav_batch.py), their sensor noise
    drawn from ``rng``; close it when done. ``estimator()`` loads the online-identification
    estimator of this seed (only for a method whose ``needs_estimator`` is true)."""

    model: SkillModel
    cfg: Config
    profile: HardwareProfile
    task: int                                   # the training task (an index into cfg.tasks)
    seed: int
    estimator_loader: Callable[[], Any] | None = None
    progress: Callable[[dict[str, Any]], None] | None = None
    options: dict[str, Any] = field(default_factory=dict)  # transfer.adapter_options, as given

    def make_batch(self, n: int, rng: np.random.Generator) -> NavBatch:
        return NavBatch(self.cfg, [self.profile] * n, rng=rng)

    def estimator(self):
        if self.estimator_loader is None:
            raise RuntimeError("this method needs the online-identification estimator: declare needs_estimator = True")
        return self.estimator_loader()

    def report(self, row: dict[str, Any]) -> None:
        if self.progress is not None:
            self.progress(row)


def latent_distribution(mean: torch.Tensor, std: torch.Tensor) -> GaussianEmbedding:
    """A one-id Gaussian embedding with the given (z_hw_dim,) mean and std: an adapter's z_e."""
    with torch.random.fork_rng():  # the constructor's random init must not move the caller's stream
        emb = GaussianEmbedding(1, int(mean.numel()), init_log_std=0.0, init_scale=0.0)
    with torch.no_grad():
        emb.mean.copy_(torch.as_tensor(mean, dtype=torch.float32).reshape(1, -1))
        emb.log_std.copy_(torch.as_tensor(std, dtype=torch.float32).reshape(1, -1).log())
    return emb


@dataclass
class Adaptation:
    """What an adapter found for the new robot. ``embedding`` is p_rho, the z_e distribution
    (one id; its mean is what the policy acts with at test). ``details``: more JSON values for
    the transfer's result.json (and its embedding payload). ``model``: a model other than the
    pretrained one, for a method that trains it (the fine-tune-everything baseline)."""

    embedding: GaussianEmbedding
    env_steps: int
    solved: bool
    correction: ObservationCorrection | None = None
    history: list[dict[str, Any]] = field(default_factory=list)
    details: dict[str, Any] = field(default_factory=dict)
    model: SkillModel | None = None

    @property
    def z_e(self) -> torch.Tensor:
        return self.embedding.mean.detach()[0]

    @property
    def z_e_std(self) -> torch.Tensor:
        return self.embedding.log_std.detach()[0].exp()


@runtime_checkable
class Adapter(Protocol):
    """``adapt(ctx)`` -> :class:`Adaptation`. Class attributes: ``needs_estimator`` (the stage
    loads the estimator first) and ``freezes_pretrained`` (False: it trains the shared networks,
    so it runs as a baseline, never as ``transfer.adapter``)."""

    needs_estimator: bool
    freezes_pretrained: bool

    def adapt(self, ctx: AdaptContext) -> Adaptation: ...


@dataclass
class Estimate:
    """One z_e estimate, after ``env_steps`` env steps on the robot (cumulative)."""

    env_steps: int
    z_e: torch.Tensor                     # (z_hw_dim,)
    z_e_std: torch.Tensor | None = None   # its uncertainty, where the method has one


@dataclass
class Identification:
    """An identifier's result. The identify stage scores every estimate on every task (success
    vs env steps in the report). ``curve``: success points the identifier measured itself
    (online identification: z_e changes within an episode, so no single estimate is scored);
    then ``estimates`` are not scored. ``details``: JSON values written under the method's
    name in identification/<hardware>.json."""

    estimates: list[Estimate]
    curve: list[dict[str, Any]] | None = None
    details: dict[str, Any] | None = None


@runtime_checkable
class Identifier(Protocol):
    """``identify(ctx)`` -> :class:`Identification`, without a gradient step. Class attributes:
    ``needs_estimator`` and ``eval_seed_offset`` (scoring seeds of its curve points; plug-ins
    get one derived from their name)."""

    needs_estimator: bool

    def identify(self, ctx: AdaptContext) -> Identification: ...

"""One iteration of policy lag: pretraining rolls out iteration k + 1 while it updates on k.

With ``learner.policy_lag: 1`` the rollout of iteration k + 1 acts with the weights from before
iteration k's update, so the rollout (PyBullet, the sensors, the policy's forward passes) and
the update (PPO, embeddings, q) need not wait for each other: with an evaluation worker
(learn/eval_workers.py, the CLI's default on 2 cores) the rollout runs in that helper process
while this one updates. PPO's ratio is taken against the policy that acted (the rollout's
log-probabilities and the latents' log-density are recorded when it acts), so the clipped
surrogate bounds the step from the behaviour policy, as in IMPALA's and APPO's one-step lag.

Why the numbers do not depend on where the rollout runs: a :class:`RolloutJob` carries the
behaviour weights and the rollout's two random streams (the batch's numpy generator and a
torch stream of its own, ``seeds.lagged_rollouts``), and the result hands both streams back.
Without a worker the same job runs here, before the update, on the trainer's own batch:
bit-identical (tests/test_policy_lag.py). The job in flight is part of the checkpoint
(:meth:`LaggedRollouts.state`), so a killed run resumes to the numbers of an uninterrupted one.
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Iterator
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from bullet_transfer.config import Config
from bullet_transfer.core import seeds
from bullet_transfer.learn import eval_workers
from bullet_transfer.learn.grid import TrainingGrid
from bullet_transfer.learn.losses import latent_log_prob, sample_latents
from bullet_transfer.learn.networks import ModelSpec, SkillModel
from bullet_transfer.learn.rollout import Rollout, run_episodes

__all__ = ["LaggedRollouts", "RolloutJob"]

_TENSORS = ("obs", "actions", "logp", "q_input", "rewards")  # Rollout's torch fields


@dataclass
class RolloutJob:
    """One rollout to act: the behaviour weights and where its random streams start."""

    weights: dict[str, np.ndarray]
    env_state: dict[str, Any]   # the batch generator's bit_generator.state
    torch_state: np.ndarray     # torch.get_rng_state() as uint8


@dataclass
class LaggedResult:
    """A job's rollout, the latents it acted with and where its streams ended."""

    rollout: Rollout
    z: torch.Tensor
    z_logp: torch.Tensor
    env_state: dict[str, Any]
    torch_state: np.ndarray


@contextlib.contextmanager
def _torch_stream(start: np.ndarray, end: list[np.ndarray]) -> Iterator[None]:
    """Draw from torch's generator at ``start``; its state afterwards goes into ``end``, and the
    caller's stream is restored, as if the draws had happened in another process."""
    outer = torch.get_rng_state()
    torch.set_rng_state(torch.from_numpy(np.array(start, dtype=np.uint8)))
    try:
        yield
    finally:
        end.append(torch.get_rng_state().numpy().copy())
        torch.set_rng_state(outer)


def act(model: SkillModel, grid: TrainingGrid, job: RolloutJob) -> LaggedResult:
    """The job on ``grid`` with ``model`` (loaded with the job's weights): latents drawn once per
    episode, then one episode per slot. The batch's generator is left where it was."""
    model.load_state_dict({k: torch.from_numpy(v) for k, v in job.weights.items()})
    gen = grid.batch.np_random.bit_generator
    before, end = gen.state, []
    gen.state = job.env_state
    try:
        with _torch_stream(job.torch_state, end):
            z, z_logp = sample_latents(model.task_embedding, model.hw_embedding, grid.task_idx, grid.hw_idx)
            ro = run_episodes(model, grid.batch, grid.env_task_ids, z)
        env_end = gen.state
    finally:
        gen.state = before
    return LaggedResult(ro, z, z_logp, env_end, end[0])


def proximal(model: SkillModel, res: LaggedResult, task_idx: torch.Tensor,
             hw_idx: torch.Tensor) -> tuple[Rollout, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Decoupled PPO (Hilton et al. 2021, "Batch size-invariance for policy optimization"): the
    update's ratio is clipped against the policy as the update starts (the proximal policy), and
    each term is weighted by pi_proximal / pi_behaviour, truncated at 1 as V-trace's rho. Clipped
    against the behaviour policy instead, the lag's own step used up the trust region: the
    paper's seed 0 had a training success of 0.57 at iteration 115, where on-policy solves.

    Returns the rollout with the proximal log-probabilities, their per-step weights, and the
    latents' proximal log-density with its per-episode weights."""
    ro = res.rollout
    with torch.no_grad():
        z_steps = res.z.expand(ro.obs.shape[0], -1, -1)
        logp = model.action_dist(ro.obs, z_steps).log_prob(ro.actions).sum(-1)
        z_logp = latent_log_prob(model.task_embedding, model.hw_embedding, task_idx, hw_idx, res.z)
    return (dataclasses.replace(ro, logp=logp), torch.exp(logp - ro.logp).clamp(max=1.0), z_logp,
            torch.exp(z_logp - res.z_logp).clamp(max=1.0))


def _to_numpy(res: LaggedResult) -> LaggedResult:  # plain arrays through the worker's pipe
    ro = dataclasses.replace(res.rollout, **{f: getattr(res.rollout, f).numpy() for f in _TENSORS})
    return dataclasses.replace(res, rollout=ro, z=res.z.numpy(), z_logp=res.z_logp.numpy())


def _from_numpy(res: LaggedResult) -> LaggedResult:
    ro = dataclasses.replace(res.rollout, **{f: torch.from_numpy(getattr(res.rollout, f)) for f in _TENSORS})
    return dataclasses.replace(res, rollout=ro, z=torch.from_numpy(res.z), z_logp=torch.from_numpy(res.z_logp))


_worker_grids: dict[str, tuple[TrainingGrid, SkillModel]] = {}  # in the helper: config hash -> its batch


def _act_in_worker(cfg: Config, spec: ModelSpec, job: RolloutJob) -> LaggedResult:
    """The helper's task: the config's pretraining batch, built on first use and kept loaded."""
    key = cfg.hash()
    if key not in _worker_grids:
        for grid, _ in _worker_grids.values():
            grid.batch.close()
        _worker_grids.clear()
        model = SkillModel(spec).requires_grad_(False)
        _worker_grids[key] = (TrainingGrid.pretraining(cfg, spec, np.random.default_rng()), model)
    grid, model = _worker_grids[key]
    return _to_numpy(act(model, grid, job))


class LaggedRollouts:
    """The pretraining's rollouts one update behind: :meth:`take` gives this iteration's (acted
    with the weights before the last update), :meth:`launch` starts the next one."""

    def __init__(self, cfg: Config, spec: ModelSpec, seed: int, grid: TrainingGrid):
        self.cfg, self.spec, self.grid = cfg, spec, grid
        self.env_rng = grid.batch.np_random  # the trainer's generator: its checkpointed stream
        self.torch_state = torch.Generator().manual_seed(seeds.lagged_rollouts(seed)).get_state().numpy()
        self._pending: tuple[RolloutJob, LaggedResult | Future] | None = None
        self._behaviour: SkillModel | None = None  # acts the jobs run here

    def take(self, model: SkillModel) -> LaggedResult:
        """The rollout launched last iteration (the first one: acted now, with ``model``)."""
        if self._pending is None:
            self.launch(model)
        _, res = self._pending
        self._pending = None
        res = _from_numpy(res.result()) if isinstance(res, Future) else res
        self.env_rng.bit_generator.state, self.torch_state = res.env_state, res.torch_state
        return res

    def launch(self, model: SkillModel) -> None:
        """Start the next rollout with ``model``'s weights as they are now."""
        weights = {k: v.detach().numpy().copy() for k, v in model.state_dict().items()}
        self._start(RolloutJob(weights, self.env_rng.bit_generator.state, self.torch_state))

    def _start(self, job: RolloutJob) -> None:
        if eval_workers.eval_workers() > 0:
            self._pending = (job, eval_workers.executor().submit(_act_in_worker, self.cfg, self.spec, job))
            return
        if self._behaviour is None:
            with torch.random.fork_rng(devices=[]):  # its initial weights are overwritten: draw none of ours
                self._behaviour = SkillModel(self.spec).requires_grad_(False)
        self._pending = (job, act(self._behaviour, self.grid, job))

    def state(self) -> dict[str, Any] | None:
        """The job in flight, for the checkpoint (torch types: it is loaded with weights_only)."""
        if self._pending is None:
            return None
        job = self._pending[0]
        return {"weights": {k: torch.from_numpy(v) for k, v in job.weights.items()}, "env_state": job.env_state,
                "torch_state": torch.from_numpy(np.asarray(job.torch_state, dtype=np.uint8))}

    def load_state(self, payload: dict[str, Any] | None) -> None:
        """Start again the job a checkpoint held in flight."""
        self.close()
        if payload is not None:
            self._start(RolloutJob({k: v.numpy() for k, v in payload["weights"].items()}, payload["env_state"],
                                   payload["torch_state"].numpy()))

    def close(self) -> None:
        """Drop the job in flight (waiting for it: the helper is shared with the next stage)."""
        if self._pending is not None and isinstance(self._pending[1], Future):
            future = self._pending[1]
            if not future.cancel():
                with contextlib.suppress(Exception):  # its error, if any, no longer matters
                    future.result()
        self._pending = None

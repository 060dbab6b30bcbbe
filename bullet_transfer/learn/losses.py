"""The method's loss terms and their small helpers, shared by pretraining, transfer and the
fine-tuning baseline: GAE, the episode-level latent sampling and its clipped policy gradient
with the analytic embedding entropy, and the finiteness guard."""

from __future__ import annotations

import torch

from bullet_transfer.core.errors import NonFiniteError
from bullet_transfer.learn.networks import GaussianEmbedding


def gae(rewards: torch.Tensor, values: torch.Tensor, gamma: float, lam: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Advantages and returns for (T, B) episodes that all end after step T (time is part of
    the state, so the last step is terminal: no bootstrap)."""
    T = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    for t in reversed(range(T)):
        next_v = values[t + 1] if t + 1 < T else torch.zeros_like(last)
        delta = rewards[t] + gamma * next_v - values[t]
        last = delta + gamma * lam * last
        adv[t] = last
    return adv, adv + values


def sample_latents(task_emb: GaussianEmbedding, hw_emb: GaussianEmbedding, task_idx: torch.Tensor,
                   hw_idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """z = [z_t ; z_e] drawn once per episode, and log p(z | t, e) at drawing time."""
    with torch.no_grad():
        dt, de = task_emb.dist(task_idx), hw_emb.dist(hw_idx)
        zt, ze = dt.sample(), de.sample()
        return torch.cat([zt, ze], -1), dt.log_prob(zt).sum(-1) + de.log_prob(ze).sum(-1)


def embedding_loss(task_emb: GaussianEmbedding | None, hw_emb: GaussianEmbedding, task_idx: torch.Tensor,
                   hw_idx: torch.Tensor, z: torch.Tensor, old_logp: torch.Tensor, advantage: torch.Tensor,
                   clip: float, alpha1: float) -> torch.Tensor:
    """Clipped episode-level policy gradient on z plus alpha1 * analytic entropy of the
    embeddings being trained (``task_emb=None``: only the hardware embedding learns, e.g. the
    new p_rho during transfer; the frozen task embedding's log-prob is a constant then)."""
    logp = latent_log_prob(task_emb, hw_emb, task_idx, hw_idx, z)
    entropy = hw_emb.entropy().mean()
    if task_emb is not None:
        entropy = entropy + task_emb.entropy().mean()
    return -clipped_surrogate(torch.exp(logp - old_logp), advantage, clip).mean() - alpha1 * entropy


def latent_log_prob(task_emb: GaussianEmbedding | None, hw_emb: GaussianEmbedding, task_idx: torch.Tensor,
                    hw_idx: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """log p(z | t, e) of latents z = [z_t ; z_e] under the embeddings (``task_emb=None``: the
    hardware part only)."""
    cut = z.shape[1] - hw_emb.mean.shape[1]
    logp = hw_emb.dist(hw_idx).log_prob(z[:, cut:]).sum(-1)
    if task_emb is not None:
        logp = logp + task_emb.dist(task_idx).log_prob(z[:, :cut]).sum(-1)
    return logp


def clipped_surrogate(ratio: torch.Tensor, advantage: torch.Tensor, clip: float) -> torch.Tensor:
    """PPO's clipped surrogate per sample (maximised): min(r A, clip(r, 1 - c, 1 + c) A).
    The one definition for pretraining, the embedding updates and every adapter."""
    return torch.min(ratio * advantage, ratio.clamp(1 - clip, 1 + clip) * advantage)


def normalised_returns(returns: torch.Tensor) -> torch.Tensor:
    """Episode returns standardised over the batch: the advantage of an episode-level latent."""
    return (returns - returns.mean()) / (returns.std(unbiased=False) + 1e-8)


def normalise_within_groups(x: torch.Tensor, groups: torch.Tensor) -> torch.Tensor:
    out = torch.zeros_like(x)
    for g in torch.unique(groups):
        m = groups == g
        out[m] = normalised_returns(x[m])
    return out


def r_squared(pred: torch.Tensor, target: torch.Tensor) -> float:
    if target.numel() == 0:
        return float("nan")  # the variant has no such latent
    ss_res = ((pred - target) ** 2).sum()
    ss_tot = ((target - target.mean(0)) ** 2).sum()
    return float(1.0 - ss_res / ss_tot.clamp_min(1e-12))


def check_finite(iteration: int, **values: torch.Tensor | float) -> None:
    for name, v in values.items():
        t = torch.as_tensor(v)
        if not torch.isfinite(t).all():
            raise NonFiniteError(f"iteration {iteration}: {name} is not finite; training stopped "
                                 f"(the last checkpoint written is the last good one)")

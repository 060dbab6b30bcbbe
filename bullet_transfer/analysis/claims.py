"""The paper's claims, checked on a run: the embedding measures they rest on and the claim rows.

Measures on a pretrained model (one seed): :func:`separation_margins`,
:func:`drive_cluster_margin`, :func:`drive_linear_gap`; a prediction from the config alone:
:func:`expected_nearest`. The ``*_claims`` functions turn measured results into
:class:`~bullet_transfer.analysis.results.Claim` rows, in the order the report lists them.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from bullet_transfer.analysis.results import CellMatrix, Claim, EmbeddingSeparation, TransferSection
from bullet_transfer.config import Config, HardwareProfile

__all__ = ["drive_claims", "drive_cluster_margin", "drive_linear_gap", "expected_nearest", "pretrain_claim",
           "separation_claims", "separation_margins", "transfer_claims"]


# ----------------------------------------------------------------------------- measures
def drive_cluster_margin(model, cfg: Config) -> float:
    """min distance between hardware means of different drive types minus the max distance
    between means of the same drive type (> 0: two clean clusters)."""
    mean = model.hw_embedding.mean.detach().numpy()
    drives = [p.drive for p in cfg.pretrain_profiles]
    inter, intra = [], []
    for i in range(len(drives)):
        for j in range(i + 1, len(drives)):
            (inter if drives[i] != drives[j] else intra).append(float(np.linalg.norm(mean[i] - mean[j])))
    return min(inter) - max(intra, default=0.0)


def drive_linear_gap(model, cfg: Config) -> float:
    """Gap between the drive types along the axis through their two centroids: the smallest
    projection of one type's hardware means minus the largest of the other's (> 0: a plane
    separates them). Weaker than ``drive_cluster_margin``, which also asks every bias
    difference within a drive type to be smaller than the distance between the types."""
    mean = model.hw_embedding.mean.detach().numpy()
    drives = np.array([p.drive for p in cfg.pretrain_profiles])
    kinds = sorted(set(drives))
    a, b = (mean[drives == k] for k in kinds[:2])
    axis = b.mean(0) - a.mean(0)
    axis = axis / (np.linalg.norm(axis) + 1e-12)
    return float((b @ axis).min() - (a @ axis).max())


def separation_margins(model, profiles: Sequence[HardwareProfile] | None = None) -> dict[str, float]:
    """min over pairs of ids of |mean_i - mean_j| - (|std_i| + |std_j|), per embedding
    (keys ``task`` and ``hw``). ``profiles``: the pretrained profiles of the hardware ids; a
    pair of them with the same sensor is left out (a grid of several bodies, as
    configs/husky_grid.yaml: the claim is about sensor settings, and the policy may drive Husky
    and the shipped robot alike under one sensor)."""
    out = {}
    for kind, emb in (("task", model.task_embedding), ("hw", model.hw_embedding)):
        mean, std = emb.mean.detach(), emb.log_std.detach().exp()
        n = mean.shape[0]
        pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
        if kind == "hw" and profiles is not None and len(profiles) == n:
            pairs = [(i, j) for i, j in pairs if profiles[i].sensor != profiles[j].sensor]
        out[kind] = min((float(np.linalg.norm(mean[i] - mean[j]) - np.linalg.norm(std[i]) - np.linalg.norm(std[j]))
                         for i, j in pairs), default=float("nan"))
    return out


def expected_nearest(cfg: Config, hardware: str) -> str | None:
    """The pretrained profile of the same drive whose sensor bias is closest to the new one's
    (paper: sensor 3); among equally close ones, the one with the new robot's body (a grid of
    several bodies: configs/husky_grid.yaml). None when two are equally close in both (no
    prediction to check)."""
    new = cfg.profile(hardware)
    # (bias distance, other body?, name) per same-drive profile, best first
    ranked = sorted((float(np.linalg.norm(np.subtract(p.sensor.bias, new.sensor.bias))), p.body != new.body, p.name)
                    for p in cfg.pretrain_profiles if p.drive == new.drive)
    if not ranked:
        return None
    if len(ranked) > 1 and ranked[1][0] - ranked[0][0] < 1e-9 and ranked[1][1] == ranked[0][1]:
        return None
    return ranked[0][2]


# ----------------------------------------------------------------------------- claim rows
def pretrain_claim(success: CellMatrix, tasks: Sequence[str], hardware: Sequence[str], target: float) -> Claim:
    """Every pretraining cell reaches the success target; the value is the worst cell's."""
    rate = np.array(success.rate)
    worst = np.unravel_index(rate.argmin(), rate.shape)
    _, low, high = success.cell(*worst)
    return Claim(claim=f"all {rate.size} pretraining cells solved (success >= {target})", value=float(rate.min()),
                 low=low, high=high, passed=bool(rate.min() >= target),
                 detail=f"worst cell: {tasks[worst[0]]} x {hardware[worst[1]]}")


def separation_claims(margins: Sequence[EmbeddingSeparation]) -> list[Claim]:
    """Each embedding keeps every pair of ids apart (on every seed)."""
    out = []
    for kind, label in (("task", "tasks"), ("hw", "sensor settings")):
        worst = min(getattr(m, kind) for m in margins)
        out.append(Claim(claim=f"the embedding separates every pair of {label} (distance between means > "
                               f"sum of their stds)", value=worst, low=None, high=None,
                         passed=bool(worst > 0), detail="value: the smallest margin over pairs and seeds"))
    return out


def transfer_claims(cfg: Config, section: TransferSection) -> list[Claim]:
    """Under one new profile: the trained task is solved, z_e lands where the biases predict
    (when they predict one profile), and the other tasks are solved zero-shot."""
    target = cfg.claim_target
    hw, n_seeds = section.hardware, len(section.nearest)
    tasks = list(cfg.pretrain.tasks)
    rate, low, high = section.success.cell(tasks.index(cfg.transfer.task), 0)
    out = [Claim(claim=f"task {cfg.transfer.task} solved under {hw} after transfer "
                       f"(<= {cfg.transfer.max_env_steps} env steps)",
                 value=rate, low=low, high=high, passed=bool(rate >= target),
                 detail=f"env steps per seed: {section.env_steps}")]
    expect = expected_nearest(cfg, hw)
    if expect is not None:
        hits = sum(n == expect for n in section.nearest)
        out.append(Claim(claim=f"the new embedding z_e({hw}) lands nearest {expect}", value=hits / n_seeds,
                         low=None, high=None, passed=hits == n_seeds,
                         detail=f"nearest per seed: {section.nearest}"))
    for t in cfg.transfer.zero_shot_tasks:
        rate, low, high = section.success.cell(tasks.index(t), 0)
        out.append(Claim(claim=f"task {t} solved zero-shot under {hw}", value=rate, low=low, high=high,
                         passed=bool(rate >= target), detail="never trained on this cell"))
    return out


def drive_claims(cluster_margins: Sequence[float], linear_gaps: Sequence[float]) -> list[Claim]:
    """With two drive types: the hardware embedding clusters by drive, and a plane separates them."""
    return [Claim(claim="the hardware embedding clusters by drive type (min distance across drive "
                        "types > max distance within one)", value=min(cluster_margins), low=None, high=None,
                  passed=bool(min(cluster_margins) > 0),
                  detail=f"margin per seed: {[round(m, 3) for m in cluster_margins]}"),
            Claim(claim="the drive types are linearly separable in the hardware embedding (gap along "
                        "the axis through their centroids > 0)", value=min(linear_gaps), low=None, high=None,
                  passed=bool(min(linear_gaps) > 0),
                  detail=f"gap per seed: {[round(g, 3) for g in linear_gaps]}")]

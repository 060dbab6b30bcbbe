"""Stages after pretraining, each reading and writing artifacts in a seed folder.

A seed folder is a pretraining run folder (``checkpoint.pt``, ``metrics.csv``); the later
stages add::

    transfer/<hardware>/embedding.pt, history.csv, result.json
    evaluation/cells.npz, summary.json
    identification/<hardware>.json

A run folder of the runner holds one ``seed_<s>/`` per seed. Every function here is a pure
function of (config, seed folder contents, seed): re-running gives the same numbers.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from bullet_transfer.config import Config, config_from_dict
from bullet_transfer.evaluate import BatchPool, CellResults, evaluate_cells
from bullet_transfer.io import atomic_write, write_csv, write_json
from bullet_transfer.learn.checkpoint import CheckpointError, load_embedding, load_model, save_embedding
from bullet_transfer.learn.latents import cell_latents
from bullet_transfer.learn.networks import SkillModel
from bullet_transfer.learn.pretrain import CHECKPOINT
from bullet_transfer.learn.transfer import identify_by_cem, identify_by_inference, transfer
from bullet_transfer.provenance import provenance
from bullet_transfer.seeding import seed_everything

IDENTIFICATION_EVAL_EPISODES = 64


def seed_dirs(run_dir: Path) -> list[Path]:
    """The pretraining folders under ``run_dir`` (itself, or its seed_* subfolders)."""
    if (run_dir / CHECKPOINT).is_file():
        return [run_dir]
    found = sorted((p for p in run_dir.glob("seed_*") if (p / CHECKPOINT).is_file()),
                   key=lambda p: int(p.name.split("_")[1]) if p.name.split("_")[1].isdigit() else 0)
    if not found:
        raise CheckpointError(f"{run_dir}: no pretrained checkpoint found (expected {CHECKPOINT} "
                              f"or seed_*/{CHECKPOINT}); run `bullet-transfer pretrain` first")
    return found


def load_seed(seed_dir: Path) -> tuple[SkillModel, Config, int]:
    model, payload = load_model(seed_dir / CHECKPOINT)
    try:
        cfg = config_from_dict(payload["config"], f"{seed_dir / CHECKPOINT} (stored config)")
    except KeyError:
        raise CheckpointError(f"{seed_dir / CHECKPOINT}: checkpoint has no stored config") from None
    if not payload.get("finished"):
        raise CheckpointError(f"{seed_dir / CHECKPOINT}: pretraining did not finish; resume it with "
                              f"`bullet-transfer pretrain CONFIG --out {seed_dir} --resume`")
    seed = payload.get("seed")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise CheckpointError(f"{seed_dir / CHECKPOINT}: checkpoint has no valid seed")
    model.requires_grad_(False)
    return model, cfg, seed


def distances_to_pretrained(model: SkillModel, cfg: Config, z_e: torch.Tensor) -> dict[str, float]:
    """Distance from a new hardware latent to each pretrained profile's latent (on the
    transfer task, which matters for the combined-id variant whose latents are per cell)."""
    ti = list(cfg.pretrain.tasks).index(cfg.transfer.task)
    pretrained = cell_latents(model, len(cfg.pretrain.tasks))[ti, :, model.spec.z_task_dim:]
    d = torch.linalg.norm(pretrained - z_e, dim=1)
    return {name: float(v) for name, v in zip(cfg.pretrain.hardware, d)}


# ----------------------------------------------------------------------------- transfer
def run_transfer(seed_dir: Path, hardware: str | None = None, task: int | None = None,
                 progress=None) -> dict[str, Any]:
    model, cfg, seed = load_seed(seed_dir)
    hardware = hardware or cfg.transfer.hardware
    task = cfg.transfer.task if task is None else task
    profile = cfg.profile(hardware)  # KeyError for unknown names is checked by the CLI
    seed_everything(seed, cfg.learner.torch_threads)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    res = transfer(model, cfg, profile, task, seed, progress=progress)
    frozen = all(torch.equal(before[k], v) for k, v in model.state_dict().items())
    if not frozen:  # a guard on our own code: transfer must never touch pretrained weights
        raise RuntimeError("pretrained parameters changed during transfer")
    out = seed_dir / "transfer" / hardware
    z_e = res.embedding.mean.detach()[0]
    dist = distances_to_pretrained(model, cfg, z_e)
    summary = {"hardware": hardware, "task": task, "env_steps": res.env_steps, "solved": res.solved,
               "iterations": len(res.history), "z_e": z_e.tolist(),
               "z_e_std": res.embedding.log_std.detach()[0].exp().tolist(),
               "distance_to_pretrained": dist, "nearest_pretrained": min(dist, key=dist.get),
               "pretrained_frozen": frozen, "provenance": provenance(cfg, seed)}
    write_csv(out / "history.csv", res.history)
    save_embedding(out / "embedding.pt", res.embedding, {"hardware": hardware, "task": task,
                                                          "provenance": summary["provenance"]})
    write_json(out / "result.json", summary)
    return summary


# ----------------------------------------------------------------------------- evaluation
def _cells_arrays(prefix: str, res: CellResults, keep: int) -> dict[str, np.ndarray]:
    T, E = len(res.tasks), len(res.hardware)
    steps = next(iter(res.true_paths.values())).shape[1] if res.true_paths else 1
    true = np.full((T, E, keep, steps, 2), np.nan)
    obs = np.full_like(true, np.nan)
    for i, t in enumerate(res.tasks):
        for j, h in enumerate(res.hardware):
            p = res.true_paths.get((t, h))
            if p is not None:
                true[i, j, :len(p)], obs[i, j, :len(p)] = p, res.observed_paths[(t, h)]
    return {f"{prefix}_success": res.success, f"{prefix}_distance": res.final_distance,
            f"{prefix}_true_paths": true, f"{prefix}_observed_paths": obs,
            f"{prefix}_tasks": np.array(res.tasks), f"{prefix}_hardware": np.array(res.hardware)}


def run_evaluation(seed_dir: Path, episodes: int | None = None) -> dict[str, Any]:
    """Pretraining cells, and every task under each transferred profile (mean latents)."""
    model, cfg, seed = load_seed(seed_dir)
    ev = cfg.evaluation
    episodes = episodes or ev.episodes_per_cell
    pool = BatchPool(cfg)
    arrays: dict[str, np.ndarray] = {}
    summary: dict[str, Any] = {"episodes_per_cell": episodes, "provenance": provenance(cfg, seed)}
    try:
        n_tasks = len(cfg.pretrain.tasks)
        pre = evaluate_cells(model, cfg, list(cfg.pretrain.tasks), list(cfg.pretrain_profiles),
                             cell_latents(model, n_tasks), episodes, seed=seed * 7919 + 1,
                             keep_paths=ev.saved_trajectories, pool=pool)
        arrays.update(_cells_arrays("pretrain", pre, ev.saved_trajectories))
        summary["pretrain_success"] = pre.success_rate.tolist()
        transfer_root = seed_dir / "transfer"
        for tdir in sorted(p for p in transfer_root.glob("*") if (p / "embedding.pt").exists()) \
                if transfer_root.exists() else []:
            emb, _ = load_embedding(tdir / "embedding.pt")
            res = evaluate_cells(model, cfg, list(cfg.pretrain.tasks), [cfg.profile(tdir.name)],
                                 cell_latents(model, n_tasks, emb.mean.detach()), episodes, seed=seed * 7919 + 2,
                                 keep_paths=ev.saved_trajectories, pool=pool)
            arrays.update(_cells_arrays(f"transfer_{tdir.name}", res, ev.saved_trajectories))
            summary[f"transfer_{tdir.name}_success"] = res.success_rate[:, 0].tolist()
    finally:
        pool.close()
    out = seed_dir / "evaluation"
    atomic_write(out / "cells.npz", lambda fh: np.savez_compressed(fh, **arrays))
    write_json(out / "summary.json", summary)
    return summary


# ----------------------------------------------------------------------------- identification
def run_identification(seed_dir: Path, hardware: str | None = None) -> dict[str, Any]:
    """Success (all tasks, mean latents) vs probe env steps for q pooling and CEM."""
    model, cfg, seed = load_seed(seed_dir)
    hardware = hardware or cfg.transfer.hardware
    profile, task = cfg.profile(hardware), cfg.transfer.task
    seed_everything(seed, cfg.learner.torch_threads)
    pool = BatchPool(cfg)

    def success_of(z_e: torch.Tensor, k: int) -> float:
        res = evaluate_cells(model, cfg, list(cfg.pretrain.tasks), [profile],
                             cell_latents(model, len(cfg.pretrain.tasks), z_e[None]),
                             IDENTIFICATION_EVAL_EPISODES, seed=seed * 7919 + 3 + k, pool=pool)
        return float(res.success.mean())

    try:
        curves: dict[str, list[dict[str, Any]]] = {"inference": [], "cem": []}
        for k, (steps, z) in enumerate(identify_by_inference(model, cfg, profile, task, seed)):
            curves["inference"].append({"env_steps": steps, "success": success_of(z, k), "z_e": z.tolist()})
        for k, (steps, z) in enumerate(identify_by_cem(model, cfg, profile, task, seed)):
            curves["cem"].append({"env_steps": steps, "success": success_of(z, 100 + k), "z_e": z.tolist()})
    finally:
        pool.close()
    result = {"hardware": hardware, "task": task, "curves": curves, "provenance": provenance(cfg, seed)}
    write_json(seed_dir / "identification" / f"{hardware}.json", result)
    return result

"""Reading a seed folder back: the finished pretraining checkpoint, its config and seed."""

from __future__ import annotations

from pathlib import Path

import torch

from bullet_transfer.config import Config, config_from_dict
from bullet_transfer.learn.checkpoint import CheckpointError, load_model
from bullet_transfer.learn.latents import cell_latents
from bullet_transfer.learn.networks import SkillModel
from bullet_transfer.pipeline.layout import RunFolder, SeedFolder


def seed_folders(run_dir: str | Path) -> list[SeedFolder]:
    """The pretraining folders under ``run_dir`` (itself, or its seed_* subfolders)."""
    found = RunFolder(run_dir).seed_folders()
    if not found:
        raise CheckpointError(f"{run_dir}: no pretrained checkpoint found (expected {SeedFolder.CHECKPOINT} "
                              f"or seed_*/{SeedFolder.CHECKPOINT}); run `bullet-transfer pretrain` first")
    return found


def load_seed(folder: SeedFolder | str | Path) -> tuple[SkillModel, Config, int]:
    """The finished pretrained model (frozen), the config it was trained with, and its seed."""
    folder = SeedFolder.of(folder)
    ckpt = folder.checkpoint
    model, payload = load_model(ckpt)
    try:
        cfg = config_from_dict(payload["config"], f"{ckpt} (stored config)")
    except KeyError:
        raise CheckpointError(f"{ckpt}: checkpoint has no stored config") from None
    if not payload.get("finished"):
        raise CheckpointError(f"{ckpt}: pretraining did not finish; resume it with "
                              f"`bullet-transfer pretrain CONFIG --out {folder.path} --resume`")
    seed = payload.get("seed")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise CheckpointError(f"{ckpt}: checkpoint has no valid seed")
    model.requires_grad_(False)
    return model, cfg, seed


def distances_to_pretrained(model: SkillModel, cfg: Config, z_e: torch.Tensor) -> dict[str, float]:
    """Distance from a new hardware latent to each pretrained profile's latent (on the
    transfer task, which matters for the combined-id variant whose latents are per cell)."""
    ti = list(cfg.pretrain.tasks).index(cfg.transfer.task)
    pretrained = cell_latents(model, len(cfg.pretrain.tasks))[ti, :, model.spec.z_task_dim:]
    d = torch.linalg.norm(pretrained - z_e, dim=1)
    return {name: float(v) for name, v in zip(cfg.pretrain.hardware, d)}

"""Reading a seed folder back: the finished pretraining checkpoint, its config and seed; the
checks of a seed folder's artifacts as a whole (each artifact's schema: pipeline/validate.py)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import torch

from bullet_transfer.config import Config, ConfigError, config_from_dict
from bullet_transfer.learn.checkpoint import CheckpointError, load_model
from bullet_transfer.learn.latents import cell_latents
from bullet_transfer.learn.networks import SkillModel
from bullet_transfer.pipeline.layout import RunFolder, SeedFolder
from bullet_transfer.pipeline.validate import (ArtifactError, Expect, Incomplete, as_artifact_error,
                                               check_checkpoint_payload, load_checked_embedding,
                                               load_checked_estimator, read_cells, read_evaluation_summary,
                                               read_identification, read_metrics, read_table, read_transfer_result,
                                               recorded_config_hashes)

_SEED_NAME = re.compile(r"seed_(\d+)$")


def seed_folders(run_dir: str | Path) -> list[SeedFolder]:
    """The pretraining folders under ``run_dir`` (itself, or its seed_* subfolders)."""
    found = RunFolder(run_dir).seed_folders()
    if not found:
        raise CheckpointError(f"{run_dir}: no pretrained checkpoint found (expected {SeedFolder.CHECKPOINT} "
                              f"or seed_*/{SeedFolder.CHECKPOINT}); run `bullet-transfer pretrain` first")
    return found


def load_seed(folder: SeedFolder | str | Path) -> tuple[SkillModel, Config, int]:
    """The finished pretrained model (frozen), the config it was trained with, and its seed."""
    model, _, cfg, seed = load_seed_payload(folder)
    return model, cfg, seed


def load_seed_payload(folder: SeedFolder | str | Path) -> tuple[SkillModel, dict, Config, int]:
    """:func:`load_seed` and the checkpoint's payload. The checkpoint must be of the config its
    run folder's run.json records, of the seed its folder is named for, and finished
    (:class:`~bullet_transfer.pipeline.validate.Incomplete` when it is not)."""
    folder = SeedFolder.of(folder)
    ckpt = folder.checkpoint
    model, payload = load_model(ckpt)
    try:
        cfg = config_from_dict(payload["config"], "stored config")
    except KeyError:
        raise CheckpointError(f"{ckpt}: checkpoint has no stored config") from None
    except ConfigError as exc:
        raise ArtifactError(ckpt, f"checkpoint's stored config is not valid ({exc})") from None
    seed = payload.get("seed")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise CheckpointError(f"{ckpt}: checkpoint has no valid seed")
    check_checkpoint_payload(ckpt, payload, Expect(cfg, seed))
    named = _SEED_NAME.match(folder.path.name)
    if named and folder.path.parent.joinpath(RunFolder.RECORD).exists() and int(named.group(1)) != seed:
        raise ArtifactError(ckpt, f"is of seed {seed}, but its folder is {folder.path.name}")
    for record, recorded in recorded_config_hashes(folder):
        if recorded != cfg.hash():
            raise ArtifactError(ckpt, f"was written for another config (hash {cfg.hash()}; {record} records "
                                      f"{recorded})")
    if not payload.get("finished"):
        raise Incomplete(f"{ckpt}: pretraining did not finish; resume it with "
                         f"`bullet-transfer pretrain CONFIG --out {folder.path} --resume`")
    model.requires_grad_(False)
    return model, payload, cfg, seed


def check_pretrain(folder: SeedFolder, cfg: Config, seed: int) -> dict:
    """The pretraining stage's files (checkpoint.pt, metrics.csv) of ``cfg`` and ``seed``:
    :class:`ArtifactError` when damaged or foreign, :class:`Incomplete` when unfinished."""
    try:
        _, payload, _, _ = load_seed_payload(folder)
    except Incomplete:
        raise
    except CheckpointError as exc:
        raise as_artifact_error(folder.checkpoint, exc) from None
    check_checkpoint_payload(folder.checkpoint, payload, Expect(cfg, seed))
    try:
        read_metrics(folder.metrics, payload)
    except ArtifactError as exc:  # only pretraining writes metrics.csv: it starts over
        raise ArtifactError(exc.path, exc.what, also=(folder.checkpoint,)) from None
    return payload


def check_transfer(folder: SeedFolder, hw: str, ex: Expect) -> dict[str, Any]:
    """The three files of transfer/<hw>/: result.json, embedding.pt, history.csv (a row per iteration)."""
    result = read_transfer_result(folder, hw, ex)
    load_checked_embedding(folder.transfer_embedding(hw), hw, ex)
    path = folder.transfer_history(hw)
    if len(read_table(path, ("iteration", "env_steps"))) != result["iterations"]:
        raise ArtifactError(path, f"does not have the {result['iterations']} rows of {folder.transfer_result(hw)}")
    return result


def check_seed_outputs(folder: SeedFolder, ex: Expect, payload: dict) -> None:
    """Every artifact of a pretrained seed folder (what the report reads): metrics.csv, the
    evaluation (required), and the estimator, transfers and identifications that are there."""
    read_metrics(folder.metrics, payload)
    if folder.estimator.exists():
        load_checked_estimator(folder.estimator, ex)
    for hw in ex.cfg.new_hardware:
        files = (folder.transfer_result(hw), folder.transfer_embedding(hw), folder.transfer_history(hw))
        if any(p.exists() for p in files):
            check_transfer(folder, hw, ex)
    read_cells(folder.cells, ex, require=tuple(folder.transferred(ex.cfg.new_hardware)))
    read_evaluation_summary(folder.evaluation_summary, ex)
    for hw in ex.cfg.new_hardware:
        if folder.identification(hw).exists():
            read_identification(folder, hw, ex)


def distances_to_pretrained(model: SkillModel, cfg: Config, z_e: torch.Tensor) -> dict[str, float]:
    """Distance from a new hardware latent to each pretrained profile's latent (on the
    transfer task, which matters for the combined-id variant whose latents are per cell)."""
    ti = list(cfg.pretrain.tasks).index(cfg.transfer.task)
    pretrained = cell_latents(model, len(cfg.pretrain.tasks))[ti, :, model.spec.z_task_dim:]
    d = torch.linalg.norm(pretrained - z_e, dim=1)
    return {name: float(v) for name, v in zip(cfg.pretrain.hardware, d)}

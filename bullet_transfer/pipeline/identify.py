"""Stage: identification of the new profile without gradient training (q pooling and CEM),
as success on every task vs env steps spent on the new robot."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from bullet_transfer.core import seeds
from bullet_transfer.core.io import write_json
from bullet_transfer.learn.evaluate import BatchPool, evaluate_cells
from bullet_transfer.learn.identify import identify_by_cem, identify_by_inference
from bullet_transfer.learn.latents import cell_latents
from bullet_transfer.pipeline.artifacts import load_seed
from bullet_transfer.pipeline.layout import SeedFolder
from bullet_transfer.pipeline.provenance import provenance

METHODS = ("inference", "cem")


def run_identification(folder: SeedFolder | str | Path, hardware: str | None = None) -> dict[str, Any]:
    """Writes identification/<hardware>.json; returns it."""
    folder = SeedFolder.of(folder)
    model, cfg, seed = load_seed(folder)
    hardware = hardware or cfg.transfer.hardware
    profile, task = cfg.profile(hardware), cfg.transfer.task
    seeds.seed_everything(seed, cfg.learner.torch_threads)
    pool = BatchPool(cfg)

    def success_of(z_e: torch.Tensor, point: int) -> float:
        res = evaluate_cells(model, cfg, list(cfg.pretrain.tasks), [profile],
                             cell_latents(model, len(cfg.pretrain.tasks), z_e[None]),
                             cfg.identification.eval_episodes, seed=seeds.identification_eval(seed, point), pool=pool)
        return float(res.success.mean())

    searches = {"inference": (identify_by_inference, 0), "cem": (identify_by_cem, seeds.CEM_CURVE_OFFSET)}
    curves: dict[str, list[dict[str, Any]]] = {}
    try:
        for method in METHODS:
            search, offset = searches[method]
            curves[method] = [{"env_steps": steps, "success": success_of(z, offset + k), "z_e": z.tolist()}
                              for k, (steps, z) in enumerate(search(model, cfg, profile, task, seed))]
    finally:
        pool.close()
    result = {"hardware": hardware, "task": task, "curves": curves, "provenance": provenance(cfg, seed)}
    write_json(folder.identification(hardware), result)
    return result

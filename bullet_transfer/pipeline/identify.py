"""Stage: identification of each new profile without gradient training, as success on every
task vs env steps spent on the new robot, by every identifier of ``identification.methods``
(adapt/registry.py): online identification from the sensor stream (the estimator stage's
estimator; it measures its own first and carried-over episodes), any plug-in, and with
--baselines the comparisons q pooling and CEM (searches over z_e, each estimate scored here on
every task); plus the paper's p_rho transfer on the same axes."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from bullet_transfer.adapt.registry import eval_seed_offset, make_identifiers, run_identifier
from bullet_transfer.core import seeds
from bullet_transfer.core.io import write_json
from bullet_transfer.learn.evaluate import BatchPool, evaluate_cells
from bullet_transfer.learn.latents import cell_latents
from bullet_transfer.pipeline.artifacts import load_seed
from bullet_transfer.pipeline.layout import SeedFolder, success_key, transfer_prefix
from bullet_transfer.pipeline.provenance import provenance
from bullet_transfer.pipeline.transfer import seed_context
from bullet_transfer.pipeline.validate import Expect, read_evaluation_summary, read_transfer_result

TRANSFER_CURVE = "transfer"  # the p_rho transfer's point beside the identifiers' curves


def run_identification(folder: SeedFolder | str | Path, hardware: str | None = None,
                       comparisons: bool = False) -> dict[str, Any]:
    """Writes identification/<hardware>.json; returns it. ``comparisons`` (--baselines): also
    the comparison identifiers (``identification.comparisons``)."""
    folder = SeedFolder.of(folder)
    model, cfg, seed = load_seed(folder)
    hardware = hardware or cfg.transfer.hardware
    profile, task = cfg.profile(hardware), cfg.transfer.task
    seeds.seed_everything(seed, cfg.learner.torch_threads)
    model.requires_grad_(False)
    ctx = seed_context(folder, model, cfg, seed, hardware, task)
    pool = BatchPool(cfg)

    def scored(steps: int, z_e: torch.Tensor, point: int) -> dict[str, Any]:
        res = evaluate_cells(model, cfg, list(cfg.pretrain.tasks), [profile],
                             cell_latents(model, len(cfg.pretrain.tasks), z_e[None]),
                             cfg.identification.eval_episodes, seed=seeds.identification_eval(seed, point), pool=pool)
        return {"env_steps": steps, "success": float(res.success.mean()), "z_e": z_e.tolist(),
                "successes_per_task": res.success[:, 0].sum(-1).tolist(), "episodes": int(res.success.shape[-1])}

    result: dict[str, Any] = {"hardware": hardware, "task": task, "curves": {}}
    curves, labels = result["curves"], {}
    try:
        for identifier in make_identifiers(cfg, comparisons):
            found = run_identifier(identifier, ctx)
            name, offset = identifier.name, eval_seed_offset(identifier)
            curves[name] = found.curve if found.curve is not None else [
                scored(int(e.env_steps), torch.as_tensor(e.z_e, dtype=torch.float32).reshape(-1), offset + k)
                for k, e in enumerate(found.estimates)]
            if found.details is not None:
                result[name] = found.details
            labels[name] = getattr(identifier, "label", name)
    finally:
        pool.close()
    result["labels"] = labels
    result["provenance"] = provenance(cfg, seed, stage="identify")
    if folder.transfer_result(hardware).is_file() and folder.evaluation_summary.is_file():
        # p_rho transfer on the same axes: its env steps, and its success over every task
        steps = read_transfer_result(folder, hardware, Expect(cfg, seed))["env_steps"]
        rates = read_evaluation_summary(folder.evaluation_summary, Expect(cfg, seed)).get(
            success_key(transfer_prefix(hardware)))
        if rates is not None:
            curves[TRANSFER_CURVE] = [{"env_steps": steps, "success": float(sum(rates) / len(rates))}]
    write_json(folder.identification(hardware), result)
    return result

"""Stage: identification of each new profile without gradient training, as success on every
task vs env steps spent on the new robot: q pooling and CEM (search over z_e), and, with
``identification.online``, online identification from the sensor stream (the estimator
stage's estimator: first episode, and second episode with the estimate carried over) plus
the no-shortcut test."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from bullet_transfer.core import seeds
from bullet_transfer.core.io import write_json
from bullet_transfer.learn.evaluate import BatchPool, evaluate_cells
from bullet_transfer.learn.identify import identify_by_cem, identify_by_inference
from bullet_transfer.learn.online import evaluate_online
from bullet_transfer.learn.latents import cell_latents
from bullet_transfer.pipeline.artifacts import load_seed
from bullet_transfer.pipeline.layout import SeedFolder, success_key, transfer_prefix
from bullet_transfer.pipeline.provenance import provenance
from bullet_transfer.pipeline.validate import (Expect, load_checked_estimator, read_evaluation_summary,
                                               read_transfer_result)

METHODS = ("inference", "cem")


def _online_section(model, cfg, folder: SeedFolder, profile, seed: int) -> dict[str, Any]:
    est, _ = load_checked_estimator(folder.estimator, Expect(cfg, seed))
    res = evaluate_online(model, cfg, est, profile, cfg.identification.online_episodes, seed)
    per_task = {"tasks": res.tasks, "episodes": int(res.first.shape[1]),
                "first_successes": res.first.sum(1).tolist(), "carried_successes": res.carried.sum(1).tolist(),
                "first_env_steps": res.first_env_steps, "carried_env_steps": res.carried_env_steps}
    return {**per_task,
            "curve": [{"env_steps": res.first_env_steps, "success": float(res.first.mean())},
                      {"env_steps": res.carried_env_steps, "success": float(res.carried.mean())}]}


def run_identification(folder: SeedFolder | str | Path, hardware: str | None = None) -> dict[str, Any]:
    """Writes identification/<hardware>.json; returns it."""
    folder = SeedFolder.of(folder)
    model, cfg, seed = load_seed(folder)
    hardware = hardware or cfg.transfer.hardware
    profile, task = cfg.profile(hardware), cfg.transfer.task
    seeds.seed_everything(seed, cfg.learner.torch_threads)
    pool = BatchPool(cfg)

    def scored(steps: int, z_e: torch.Tensor, point: int) -> dict[str, Any]:
        res = evaluate_cells(model, cfg, list(cfg.pretrain.tasks), [profile],
                             cell_latents(model, len(cfg.pretrain.tasks), z_e[None]),
                             cfg.identification.eval_episodes, seed=seeds.identification_eval(seed, point), pool=pool)
        return {"env_steps": steps, "success": float(res.success.mean()), "z_e": z_e.tolist(),
                "successes_per_task": res.success[:, 0].sum(-1).tolist(), "episodes": int(res.success.shape[-1])}

    searches = {"inference": (identify_by_inference, 0), "cem": (identify_by_cem, seeds.CEM_CURVE_OFFSET)}
    curves: dict[str, list[dict[str, Any]]] = {}
    try:
        for method in METHODS:
            search, offset = searches[method]
            curves[method] = [scored(steps, z, offset + k)
                              for k, (steps, z) in enumerate(search(model, cfg, profile, task, seed))]
    finally:
        pool.close()
    result = {"hardware": hardware, "task": task, "curves": curves,
              "provenance": provenance(cfg, seed, stage="identify")}
    if cfg.identification.online:
        result["online"] = _online_section(model, cfg, folder, profile, seed)
        curves["online"] = result["online"]["curve"]
    if folder.transfer_result(hardware).is_file() and folder.evaluation_summary.is_file():
        # p_rho transfer on the same axes: its env steps, and its success over every task
        steps = read_transfer_result(folder, hardware, Expect(cfg, seed))["env_steps"]
        rates = read_evaluation_summary(folder.evaluation_summary, Expect(cfg, seed)).get(
            success_key(transfer_prefix(hardware)))
        if rates is not None:
            curves["transfer"] = [{"env_steps": steps, "success": float(sum(rates) / len(rates))}]
    write_json(folder.identification(hardware), result)
    return result

"""Stage: transfer to a new hardware profile with the config's adapter (``transfer.adapter``,
adapt/registry.py): the paper's new p_rho by default, every pretrained network frozen."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from bullet_transfer.adapt.base import AdaptContext
from bullet_transfer.adapt.registry import make_adapter, run_adapter
from bullet_transfer.config.schema import options_dict
from bullet_transfer.core.io import write_csv, write_json
from bullet_transfer.core.seeds import seed_everything
from bullet_transfer.learn.checkpoint import save_embedding
from bullet_transfer.pipeline.artifacts import distances_to_pretrained, load_seed
from bullet_transfer.pipeline.layout import SeedFolder
from bullet_transfer.pipeline.provenance import provenance
from bullet_transfer.pipeline.validate import Expect, load_checked_estimator


def seed_context(folder: SeedFolder, model, cfg, seed: int, hardware: str, task: int, progress=None) -> AdaptContext:
    """What a method gets on ``hardware`` in this seed folder (the estimator loaded on demand)."""
    return AdaptContext(model, cfg, cfg.profile(hardware), task, seed,
                        estimator_loader=lambda: load_checked_estimator(folder.estimator, Expect(cfg, seed))[0],
                        progress=progress, options=options_dict(cfg.transfer.adapter_options))


def run_transfer(folder: SeedFolder | str | Path, hardware: str | None = None, task: int | None = None,
                 progress=None) -> dict[str, Any]:
    """Writes transfer/<hardware>/{history.csv, embedding.pt, result.json}; returns the result."""
    folder = SeedFolder.of(folder)
    model, cfg, seed = load_seed(folder)
    hardware = hardware or cfg.transfer.hardware
    task = cfg.transfer.task if task is None else task
    seed_everything(seed, cfg.learner.torch_threads)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    adapter = make_adapter(cfg)
    model.requires_grad_(False)
    res = run_adapter(adapter, seed_context(folder, model, cfg, seed, hardware, task, progress))
    frozen = all(torch.equal(before[k], v) for k, v in model.state_dict().items())
    if not frozen:  # a guard on every adapter: transfer must never touch pretrained weights
        raise RuntimeError(f"adapter {cfg.transfer.adapter!r} changed pretrained parameters during transfer")
    z_e = res.z_e
    dist = distances_to_pretrained(model, cfg, z_e)
    summary = {"hardware": hardware, "task": task, "env_steps": int(res.env_steps), "solved": bool(res.solved),
               "iterations": len(res.history), "z_e": z_e.tolist(), "z_e_std": res.z_e_std.tolist(),
               "distance_to_pretrained": dist, "nearest_pretrained": min(dist, key=dist.get),
               "pretrained_frozen": frozen, "adapter": cfg.transfer.adapter, **res.details,
               "provenance": provenance(cfg, seed, stage="transfer")}
    stored = {} if res.correction is None else res.correction.to_payload()
    write_csv(folder.transfer_history(hardware), res.history)
    save_embedding(folder.transfer_embedding(hardware), res.embedding,
                   {"hardware": hardware, "task": task, **res.details, **stored, "provenance": summary["provenance"]})
    write_json(folder.transfer_result(hardware), summary)
    return summary

"""Stage: transfer to a new hardware profile (a NEW p_rho, every pretrained network frozen;
with ``transfer.adapter: calibration`` also a 2-D reading offset, started from online
identification)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from bullet_transfer.core.io import write_csv, write_json
from bullet_transfer.core.seeds import seed_everything
from bullet_transfer.learn.calibration import transfer_calibrated
from bullet_transfer.learn.checkpoint import save_embedding
from bullet_transfer.learn.transfer import transfer
from bullet_transfer.pipeline.artifacts import distances_to_pretrained, load_seed
from bullet_transfer.pipeline.layout import SeedFolder
from bullet_transfer.pipeline.provenance import provenance
from bullet_transfer.pipeline.validate import Expect, load_checked_estimator


def run_transfer(folder: SeedFolder | str | Path, hardware: str | None = None, task: int | None = None,
                 progress=None) -> dict[str, Any]:
    """Writes transfer/<hardware>/{history.csv, embedding.pt, result.json}; returns the result."""
    folder = SeedFolder.of(folder)
    model, cfg, seed = load_seed(folder)
    hardware = hardware or cfg.transfer.hardware
    task = cfg.transfer.task if task is None else task
    profile = cfg.profile(hardware)  # KeyError for unknown names is checked by the CLI
    seed_everything(seed, cfg.learner.torch_threads)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    calibration: dict[str, Any] = {}
    if cfg.transfer.adapter == "calibration":
        estimator, _ = load_checked_estimator(folder.estimator, Expect(cfg, seed))
        res = transfer_calibrated(model, cfg, profile, task, seed, estimator, progress=progress)
        calibration = {"reading_offset": res.reading_offset.tolist(), "bias_estimate": res.bias_estimate,
                       "noise_covariance_estimate": res.noise_covariance,
                       "reading_correction": None if res.reading_correction is None else res.reading_correction.to_payload()}
    else:
        res = transfer(model, cfg, profile, task, seed, progress=progress)
    frozen = all(torch.equal(before[k], v) for k, v in model.state_dict().items())
    if not frozen:  # a guard on our own code: transfer must never touch pretrained weights
        raise RuntimeError("pretrained parameters changed during transfer")
    z_e = res.embedding.mean.detach()[0]
    dist = distances_to_pretrained(model, cfg, z_e)
    summary = {"hardware": hardware, "task": task, "env_steps": res.env_steps, "solved": res.solved,
               "iterations": len(res.history), "z_e": z_e.tolist(),
               "z_e_std": res.embedding.log_std.detach()[0].exp().tolist(),
               "distance_to_pretrained": dist, "nearest_pretrained": min(dist, key=dist.get),
               "pretrained_frozen": frozen, "adapter": cfg.transfer.adapter, **calibration,
               "provenance": provenance(cfg, seed, stage="transfer")}
    write_csv(folder.transfer_history(hardware), res.history)
    save_embedding(folder.transfer_embedding(hardware), res.embedding,
                   {"hardware": hardware, "task": task, **calibration, "provenance": summary["provenance"]})
    write_json(folder.transfer_result(hardware), summary)
    return summary

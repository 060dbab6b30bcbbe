"""Transfer map: transfer + zero-shot over a grid of unseen sensor biases.

At every bias mu of the grid a NEW hardware embedding (and, with ``transfer.adapter:
calibration``, a reading offset) is trained on the transfer task with every pretrained network
frozen, within the transfer budget; then the other tasks run zero-shot. Writes the map of the
config's adapter to ``transfer_map/summary.json`` of the run folder (first seed) and, when that
adapter is not the paper's and ``transfer_map.compare_paper_mode`` is set, the paper mode's
map to ``transfer_map/paper.json``, and with ``transfer_map.compare_finetune`` the
fine-tune-everything baseline's map to ``transfer_map/finetune.json``, for the report's
side-by-side heatmaps.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from bullet_transfer.adapt.base import AdaptContext
from bullet_transfer.adapt.estimator import load_estimator
from bullet_transfer.adapt.registry import make_adapter, run_adapter
from bullet_transfer.config import Config
from bullet_transfer.core import seeds
from bullet_transfer.core.io import write_json
from bullet_transfer.core.methods import FINETUNE_ADAPTER, PAPER_ADAPTER
from bullet_transfer.learn.evaluate import BatchPool, evaluate_cells
from bullet_transfer.learn.latents import cell_latents, grid_task_index
from bullet_transfer.learn.networks import SkillModel
from bullet_transfer.pipeline.artifacts import load_seed
from bullet_transfer.pipeline.layout import RunFolder, SeedFolder
from bullet_transfer.pipeline.provenance import provenance


def map_files(cfg: Config, run: RunFolder) -> list[tuple[str, Path]]:
    """(adapter, file) of every map a run with --transfer-map writes: the config's adapter, the
    paper's beside it (transfer_map.compare_paper_mode), the fine-tune-everything baseline's
    (transfer_map.compare_finetune)."""
    out = [(cfg.transfer.adapter, run.transfer_map_summary)]
    if cfg.transfer.adapter != PAPER_ADAPTER and cfg.transfer_map.compare_paper_mode:
        out.append((PAPER_ADAPTER, run.transfer_map_paper))
    if cfg.transfer_map.compare_finetune:
        out.append((FINETUNE_ADAPTER, run.transfer_map_finetune))
    return out


def transfer_map(model: SkillModel, cfg: Config, seed: int, adapter: str, estimator_loader=None,
                 progress: bool = True) -> dict[str, Any]:
    """The map for one adapter: success on the trained task and mean zero-shot success per point."""
    method = make_adapter(cfg) if adapter == cfg.transfer.adapter else make_adapter(cfg, adapter)
    n_tasks = len(cfg.pretrain.tasks)
    tm, base = cfg.transfer_map, cfg.profile(cfg.transfer.hardware)
    axis, tasks = tm.axis(), list(cfg.pretrain.tasks)
    trained = grid_task_index(cfg, cfg.transfer.task)
    others = [i for i in range(len(tasks)) if i != trained]
    shape = (len(axis), len(axis))                      # rows: mu_y, cols: mu_x
    zero_shot, trained_success, steps = np.zeros(shape), np.zeros(shape), np.zeros(shape, dtype=int)
    pool = BatchPool(cfg)
    points = [(iy, ix) for iy in range(len(axis)) for ix in range(len(axis))]
    try:
        for k, (iy, ix) in enumerate(tqdm(points, desc=f"transfer map ({adapter})", disable=not progress,
                                          leave=False)):
            mu = (axis[ix], axis[iy])
            prof = dataclasses.replace(base, name=f"mu=({mu[0]:g},{mu[1]:g})",
                                       sensor=dataclasses.replace(base.sensor, bias=mu))
            point_seed = seeds.transfer_map_point(seed, k)
            res = run_adapter(method, AdaptContext(model, cfg, prof, cfg.transfer.task, point_seed, estimator_loader))
            ev_model = res.model or model
            env_steps = res.env_steps
            ev = evaluate_cells(ev_model, cfg, tasks, [prof], cell_latents(ev_model, n_tasks, res.embedding.mean.detach()),
                                tm.episodes, seed=point_seed, pool=pool, correction=res.correction)
            rate = ev.success_rate[:, 0]
            zero_shot[iy, ix] = rate[others].mean() if others else np.nan
            trained_success[iy, ix], steps[iy, ix] = rate[trained], env_steps
    finally:
        pool.close()
    return {"adapter": adapter, "xs": axis, "ys": axis, "success": zero_shot.tolist(),
            "trained_task_success": trained_success.tolist(), "transfer_env_steps": steps.tolist(),
            "episodes": tm.episodes, "pretrained_biases": [list(p.sensor.bias) for p in cfg.pretrain_profiles],
            "provenance": provenance(cfg, seed)}


def run_transfer_map(folder: SeedFolder | str | Path, run: RunFolder | str | Path, progress: bool = True) -> dict[str, Any]:
    """Transfer map(s) of ``folder``'s model, written under ``run``'s transfer_map/."""
    folder, run = SeedFolder.of(folder), RunFolder.of(run)
    model, cfg, seed = load_seed(folder)
    model.requires_grad_(False)
    estimator = functools.cache(lambda: load_estimator(folder.estimator)[0])  # loaded once, if an adapter needs it
    summaries = {}
    for adapter, path in map_files(cfg, run):
        summaries[adapter] = transfer_map(model, cfg, seed, adapter, estimator, progress)
        write_json(path, summaries[adapter])
    return summaries[cfg.transfer.adapter]

"""Baselines, run by the same code on the same envs and budgets as the method:

1. ``combined``: Hausman et al.'s one embedding per (task, hardware) pair. The new robot gets
   a new embedding trained on the transfer task; it has no latent for the other tasks, so
   their "zero-shot" success is what that one embedding does there.
2. ``no_hardware``: a task-conditioned policy trained over all sensors; no transfer step.
3. ``finetune``: the method's pretrained model, every network fine-tuned on the transfer task
   under the new hardware (a new hardware row, fresh critic), with the transfer budget;
   forgetting is measured on the other tasks and on the pretrained cells.
4. ``oracle``: z_e is the true sensor bias, given (an upper bound, not a fair competitor).

Results go to ``baselines/summary.json`` beside the method's own row.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bullet_transfer.core.stats import wilson_interval
from bullet_transfer.config import Config, with_overrides
from bullet_transfer.core import seeds
from bullet_transfer.core.io import write_json
from bullet_transfer.learn.evaluate import BatchPool, evaluate_cells
from bullet_transfer.adapt.base import AdaptContext
from bullet_transfer.adapt.finetune import FinetuneAdapter
from bullet_transfer.learn.latents import cell_latents, grid_task_index
from bullet_transfer.learn.ppo import Callback
from bullet_transfer.pipeline.artifacts import load_seed
from bullet_transfer.pipeline.evaluate import run_evaluation
from bullet_transfer.pipeline.layout import PRETRAIN_PREFIX, RunFolder, SeedFolder, cells_key, transfer_prefix
from bullet_transfer.pipeline.pretrain import pretrain_run
from bullet_transfer.pipeline.provenance import provenance
from bullet_transfer.pipeline.transfer import run_transfer

VARIANT_BASELINES = ("combined", "no_hardware", "oracle")


def _rates(per_task: np.ndarray) -> dict[str, list[float]]:
    """(T, episodes) bool -> success, low, high per task (Wilson 95% interval)."""
    out: dict[str, list[float]] = {"success": [], "low": [], "high": []}
    for s in per_task:
        k, n = int(s.sum()), int(s.size)
        low, high = wilson_interval(k, n)
        out["success"].append(k / n)
        out["low"].append(low)
        out["high"].append(high)
    return out


def finetune(folder: SeedFolder | str | Path, progress=None) -> dict[str, Any]:
    """Fine-tune every network on the transfer cell within the transfer budget; success on
    every task under the new robot, and the pretrained cells before and after (forgetting)."""
    folder = SeedFolder.of(folder)
    model, cfg, seed = load_seed(folder)
    rng = seeds.seed_everything(seed, cfg.learner.torch_threads)
    tasks, new = list(cfg.pretrain.tasks), cfg.profile(cfg.transfer.hardware)
    ctx = AdaptContext(model, cfg, new, cfg.transfer.task, seed, progress=progress)
    tuned = FinetuneAdapter().adapt(ctx, rng)  # the rollouts draw from the stage's generator
    episodes = cfg.evaluation.episodes_per_cell
    pool = BatchPool(cfg)
    try:
        m = tuned.model
        E = m.spec.num_hardware - 1
        new_z = cell_latents(m, len(tasks), tuned.embedding.mean.detach())
        after_new = evaluate_cells(m, cfg, tasks, [new], new_z, episodes, seeds.new_hardware_eval(seed), pool=pool)
        pre_z = cell_latents(m, len(tasks), m.hw_embedding.mean.detach()[:E])
        after_pre = evaluate_cells(m, cfg, tasks, list(cfg.pretrain_profiles), pre_z, episodes,
                                   seeds.pretrain_cells_eval(seed), pool=pool)
    finally:
        pool.close()
    before = json.loads(folder.evaluation_summary.read_text())["pretrain_success"]
    return {"env_steps": tuned.env_steps,
            **_rates(after_new.success[:, 0]),
            "pretrain_cells_before": float(np.mean(before)), "pretrain_cells_after": float(after_pre.success.mean()),
            "trained_task_index": grid_task_index(cfg, cfg.transfer.task)}


def _variant_row(name: str, folder: SeedFolder, cfg: Config) -> dict[str, Any]:
    with np.load(folder.cells) as npz:
        succ = npz[cells_key(transfer_prefix(cfg.transfer.hardware), "success")][:, 0]   # (T, n)
        pretrain_cells = float(npz[cells_key(PRETRAIN_PREFIX, "success")].mean())
    res = json.loads(folder.transfer_result(cfg.transfer.hardware).read_text())
    return {"name": name, **_rates(succ), "env_steps": res["env_steps"], "pretrain_cells": pretrain_cells}


NOTES = {"combined": "no latent for (new robot, other task): tasks other than the trained one use the "
                     "trained cell's embedding",
         "no_hardware": "no transfer step: zero-shot on the new robot",
         "oracle": "true bias given as z_e: upper bound"}


def baselines_seed(seed_list: Sequence[int]) -> int:
    """One seed: the baselines answer "does the alternative work at all", at equal budget."""
    return seed_list[0]


def variants_to_pretrain(run: RunFolder, seed: int) -> list[str]:
    """The model variants whose folder under baselines/ is not evaluated yet."""
    return [v for v in VARIANT_BASELINES if not run.baseline_seed(v, seed).cells.exists()]


def variant_config(cfg: Config, variant: str) -> Config:
    """``cfg`` with the model variant ``variant`` (learner.variant)."""
    return with_overrides(cfg, {"learner.variant": variant})


def pretrain_variant(cfg: Config, run: RunFolder, variant: str, seed: int, progress: bool = False,
                     callbacks: Sequence[Callback] = ()) -> SeedFolder:
    """Pretrain, transfer and evaluate one model variant under baselines/<variant>/ (resumed if
    it was interrupted; nothing to do once evaluated). It reads nothing of the method's own
    seed folders, so the runner can pretrain the variants beside the seeds (run/runner.py).
    ``callbacks``: the pretraining's (pipeline/pretrain.pretrain_run)."""
    vdir = run.baseline_seed(variant, seed)
    if not vdir.cells.exists():
        pretrain_run(variant_config(cfg, variant), vdir.path, seed, resume=True, progress=progress,
                     callbacks=callbacks)
        run_transfer(vdir)
        run_evaluation(vdir)
    return vdir


def run_baselines(cfg: Config, run: RunFolder | str | Path, seed_list, progress: bool = True) -> dict[str, Any]:
    """Writes baselines/summary.json (variants pretrained under baselines/<variant>/)."""
    run = RunFolder.of(run)
    seed = baselines_seed(seed_list)
    rows = [_variant_row("ours (separate embeddings)", run.seed(seed), cfg)]
    for variant in VARIANT_BASELINES:
        vdir = pretrain_variant(cfg, run, variant, seed, progress=progress)
        rows.append(_variant_row(variant, vdir, variant_config(cfg, variant)))
    ft = finetune(run.seed(seed))
    rows.append({"name": "finetune", **{k: ft[k] for k in ("success", "low", "high")}, "env_steps": ft["env_steps"],
                 "pretrain_cells": ft["pretrain_cells_after"],
                 "note": f"pretrained cells {ft['pretrain_cells_before']:.3f} before fine-tuning, "
                         f"{ft['pretrain_cells_after']:.3f} after"})
    for r in rows:
        r.setdefault("note", NOTES.get(r["name"], ""))
    summary = {"seed": seed, "hardware": cfg.transfer.hardware, "trained_task": cfg.transfer.task,
               "tasks": [cfg.tasks[t].name for t in cfg.pretrain.tasks], "baselines": rows,
               "provenance": provenance(cfg, seed)}
    write_json(run.baselines_summary, summary)
    return summary

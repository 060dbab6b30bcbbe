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

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from bullet_transfer.config import Config, with_overrides
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.evaluate import BatchPool, evaluate_cells
from bullet_transfer.experiment import load_seed, run_evaluation, run_transfer
from bullet_transfer.io import write_json
from bullet_transfer.learn.latents import cell_latents, grid_task_index
from bullet_transfer.learn.networks import SkillModel
from bullet_transfer.learn.ppo import Trainer
from bullet_transfer.learn.pretrain import pretrain_run
from bullet_transfer.learn.transfer import new_embedding
from bullet_transfer.provenance import provenance
from bullet_transfer.seeding import seed_everything
from bullet_transfer.stats import wilson_interval

VARIANT_BASELINES = ("combined", "no_hardware", "oracle")


class FineTuner(Trainer):
    """PPO on one cell (transfer task x new hardware) starting from a pretrained model."""

    def __init__(self, cfg: Config, seed: int, rng: np.random.Generator, pretrained: SkillModel):
        self._pretrained = pretrained
        super().__init__(cfg, seed, rng)

    def __post_init__(self) -> None:
        cfg, L, src = self.cfg, self.cfg.learner, self._pretrained
        E = src.spec.num_hardware
        spec = dataclasses.replace(src.spec, num_hardware=E + 1, grid_hardware=E + 1)
        m = self.model = SkillModel(spec)
        state = {k: v for k, v in src.state_dict().items() if not k.startswith(("critic.", "hw_embedding."))}
        m.load_state_dict(state, strict=False)  # the critic starts fresh: it is not part of the skill
        with torch.no_grad():
            row = new_embedding(src, cfg.profile(cfg.transfer.hardware), grid_task_index(cfg, cfg.transfer.task),
                                cfg.pretrain_profiles)
            m.hw_embedding.mean.copy_(torch.cat([src.hw_embedding.mean, row.mean]))
            m.hw_embedding.log_std.copy_(torch.cat([src.hw_embedding.log_std, row.log_std]))
        m.requires_grad_(True)
        self.opt = torch.optim.Adam([*m.policy.parameters(), m.policy_log_std, *m.critic.parameters()], lr=L.lr)
        self.emb_opt = torch.optim.Adam([*m.task_embedding.parameters(), *m.hw_embedding.parameters()],
                                        lr=L.embedding_lr)
        self.q_opt = torch.optim.Adam(m.inference.parameters(), lr=L.inference_lr)
        n = cfg.transfer.episodes_per_iter
        self.grid_task = torch.full((n,), grid_task_index(cfg, cfg.transfer.task), dtype=torch.long)
        self.grid_hw = torch.full((n,), E, dtype=torch.long)
        self.task_idx, self.hw_idx = self.grid_task, self.grid_hw
        self.cell = torch.zeros(n, dtype=torch.long)
        self.batch = NavBatch(cfg, [cfg.profile(cfg.transfer.hardware)] * n, rng=self.rng)
        self.env_task_ids = np.full(n, cfg.transfer.task)
        self.task_onehot = nn.functional.one_hot(self.grid_task, spec.grid_tasks).float()
        self.hw_onehot = nn.functional.one_hot(self.grid_hw, spec.grid_hardware).float()
        self.eval_pool = BatchPool(cfg)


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


def finetune(seed_dir: Path, progress=None) -> dict[str, Any]:
    model, cfg, seed = load_seed(seed_dir)
    rng = seed_everything(seed, cfg.learner.torch_threads)
    tuner = FineTuner(cfg, seed, rng, model)
    T = len(cfg.pretrain.tasks)
    new = cfg.profile(cfg.transfer.hardware)
    ti = grid_task_index(cfg, cfg.transfer.task)
    episodes = cfg.evaluation.episodes_per_cell
    try:
        while tuner.env_steps + tuner.batch.n * tuner.batch.episode_length <= cfg.transfer.max_env_steps:
            row = tuner.iterate()
            if progress:
                progress(row)
            if row["train_success_mean"] >= cfg.learner.success_target:
                break
        m = tuner.model
        E = m.spec.num_hardware - 1
        new_z = cell_latents(m, T, m.hw_embedding.mean.detach()[E:E + 1])
        after_new = evaluate_cells(m, cfg, list(cfg.pretrain.tasks), [new], new_z, episodes, seed * 7919 + 2,
                                   pool=tuner.eval_pool)
        pre_z = cell_latents(m, T, m.hw_embedding.mean.detach()[:E])
        after_pre = evaluate_cells(m, cfg, list(cfg.pretrain.tasks), list(cfg.pretrain_profiles), pre_z, episodes,
                                   seed * 7919 + 1, pool=tuner.eval_pool)
    finally:
        tuner.close()
    before = json.loads((seed_dir / "evaluation" / "summary.json").read_text())["pretrain_success"]
    return {"env_steps": tuner.env_steps,
            **_rates(after_new.success[:, 0]),
            "pretrain_cells_before": float(np.mean(before)), "pretrain_cells_after": float(after_pre.success.mean()),
            "trained_task_index": ti}


def _variant_row(name: str, seed_dir: Path, cfg: Config) -> dict[str, Any]:
    npz = np.load(seed_dir / "evaluation" / "cells.npz")
    hw = cfg.transfer.hardware
    succ = npz[f"transfer_{hw}_success"][:, 0]          # (T, n)
    res = json.loads((seed_dir / "transfer" / hw / "result.json").read_text())
    return {"name": name, **_rates(succ), "env_steps": res["env_steps"],
            "pretrain_cells": float(npz["pretrain_success"].mean())}


def run_baselines(cfg: Config, run_dir: Path, seeds, progress: bool = True) -> dict[str, Any]:
    seed = seeds[0]  # one seed: baselines answer "does the alternative work at all", at equal budget
    rows = [_variant_row("ours (separate embeddings)", run_dir / f"seed_{seed}", cfg)]
    for variant in VARIANT_BASELINES:
        vcfg = with_overrides(cfg, {"learner.variant": variant})
        vdir = run_dir / "baselines" / variant / f"seed_{seed}"
        if not (vdir / "evaluation" / "cells.npz").exists():
            pretrain_run(vcfg, vdir, seed, resume=True, progress=progress)
            run_transfer(vdir)
            run_evaluation(vdir)
        rows.append(_variant_row(variant, vdir, vcfg))
    ft = finetune(run_dir / f"seed_{seed}")
    rows.append({"name": "finetune", **{k: ft[k] for k in ("success", "low", "high")}, "env_steps": ft["env_steps"],
                 "pretrain_cells": ft["pretrain_cells_after"],
                 "note": f"pretrained cells {ft['pretrain_cells_before']:.3f} before fine-tuning, "
                         f"{ft['pretrain_cells_after']:.3f} after"})
    notes = {"combined": "no latent for (new robot, other task): tasks other than the trained one use the "
                         "trained cell's embedding",
             "no_hardware": "no transfer step: zero-shot on the new robot",
             "oracle": "true bias given as z_e: upper bound"}
    for r in rows:
        r.setdefault("note", notes.get(r["name"], ""))
    summary = {"seed": seed, "hardware": cfg.transfer.hardware, "trained_task": cfg.transfer.task,
               "tasks": [cfg.tasks[t].name for t in cfg.pretrain.tasks], "baselines": rows,
               "provenance": provenance(cfg, seed)}
    write_json(run_dir / "baselines" / "summary.json", summary)
    return summary

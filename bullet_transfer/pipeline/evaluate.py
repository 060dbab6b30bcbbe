"""Stage: the final evaluation of a seed: every pretraining cell, and every task under each
transferred profile (mean latents, deterministic actions)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from bullet_transfer.core import seeds
from bullet_transfer.core.io import atomic_write, write_json
from bullet_transfer.envs.correction import ObservationCorrection
from bullet_transfer.learn.evaluate import BatchPool, CellResults, evaluate_cells
from bullet_transfer.learn.latents import cell_latents
from bullet_transfer.pipeline.artifacts import load_seed
from bullet_transfer.pipeline.layout import (CELLS_PROVENANCE, PRETRAIN_PREFIX, PROVENANCE_KEY, SeedFolder, cells_key,
                                             success_key, transfer_prefix)
from bullet_transfer.pipeline.provenance import provenance
from bullet_transfer.pipeline.validate import Expect, load_checked_embedding


def cells_arrays(prefix: str, res: CellResults, keep: int) -> dict[str, np.ndarray]:
    """The cells.npz arrays of one evaluation: success and final distance per episode, up to
    ``keep`` NaN-padded true and observed paths per cell, and the row / column labels."""
    T, E = len(res.tasks), len(res.hardware)
    steps = next(iter(res.true_paths.values())).shape[1] if res.true_paths else 1
    true = np.full((T, E, keep, steps, 2), np.nan)
    obs = np.full_like(true, np.nan)
    for i, t in enumerate(res.tasks):
        for j, h in enumerate(res.hardware):
            p = res.true_paths.get((t, h))
            if p is not None:
                true[i, j, :len(p)], obs[i, j, :len(p)] = p, res.observed_paths[(t, h)]
    values = {"success": res.success, "distance": res.final_distance, "true_paths": true,
              "observed_paths": obs, "tasks": np.array(res.tasks), "hardware": np.array(res.hardware)}
    return {cells_key(prefix, k): v for k, v in values.items()}


def run_evaluation(folder: SeedFolder | str | Path, episodes: int | None = None) -> dict[str, Any]:
    """Writes evaluation/cells.npz and evaluation/summary.json (with ``episodes`` other than the
    config's: evaluation/episodes_<n>/, beside the run's own); returns the summary."""
    folder = SeedFolder.of(folder)
    model, cfg, seed = load_seed(folder)
    ev = cfg.evaluation
    episodes = episodes or ev.episodes_per_cell
    tasks, n_tasks = list(cfg.pretrain.tasks), len(cfg.pretrain.tasks)
    pool = BatchPool(cfg)
    arrays: dict[str, np.ndarray] = {}
    prov = provenance(cfg, seed, stage="evaluate")
    summary: dict[str, Any] = {"episodes_per_cell": episodes, "provenance": prov}
    try:
        pre = evaluate_cells(model, cfg, tasks, list(cfg.pretrain_profiles), cell_latents(model, n_tasks),
                             episodes, seed=seeds.pretrain_cells_eval(seed), keep_paths=ev.saved_trajectories,
                             pool=pool)
        arrays.update(cells_arrays(PRETRAIN_PREFIX, pre, ev.saved_trajectories))
        summary[success_key(PRETRAIN_PREFIX)] = pre.success_rate.tolist()
        for hw in sorted(folder.transferred(cfg.new_hardware)):  # name order, as recorded runs did
            emb, payload = load_checked_embedding(folder.transfer_embedding(hw), hw, Expect(cfg, seed))
            res = evaluate_cells(model, cfg, tasks, [cfg.profile(hw)], cell_latents(model, n_tasks, emb.mean.detach()),
                                 episodes, seed=seeds.new_hardware_eval(seed), keep_paths=ev.saved_trajectories,
                                 pool=pool, correction=ObservationCorrection.from_payload(payload))
            arrays.update(cells_arrays(transfer_prefix(hw), res, ev.saved_trajectories))
            summary[success_key(transfer_prefix(hw))] = res.success_rate[:, 0].tolist()
    finally:
        pool.close()
    # Only what identifies the file (not package versions or the git commit, which are in
    # summary.json beside it): cells.npz stays a function of the config and the seed.
    arrays[PROVENANCE_KEY] = np.array(json.dumps({k: prov[k] for k in CELLS_PROVENANCE}, sort_keys=True))
    cells, summary_file = folder.evaluation_for(episodes, ev.episodes_per_cell)
    atomic_write(cells, lambda fh: np.savez_compressed(fh, **arrays))
    write_json(summary_file, summary)
    return summary

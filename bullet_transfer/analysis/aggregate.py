"""Aggregate the evaluation artifacts of all seeds of a run into numbers with 95% CIs.

Per cell: success over every episode of every seed, CI by a bootstrap that resamples
episodes within each seed (stratified by seed). Across cells: mean and IQM over the
(seeds x cells) score matrix with rliable's stratified bootstrap (resampling seeds within each
cell; needs >= 2 seeds to have width). The paper's claims (``analysis/claims.py``) are checked
against the config's success target. The result is a typed
:class:`~bullet_transfer.analysis.results.RunResults`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from bullet_transfer.analysis.identification import identification_claims, identification_results, shortcut_r2
from bullet_transfer.analysis.claims import (drive_claims, drive_cluster_margin, drive_linear_gap, expected_nearest,
                                             pretrain_claim, separation_claims, separation_margins, transfer_claims)
from bullet_transfer.analysis.results import (CellMatrix, EmbeddingSeparation, FinalDistance, PretrainSection,
                                              RunResults, ScoreAggregate, TransferSection)
from bullet_transfer.core.stats import aggregate, success_rate_ci
from bullet_transfer.config import Config
from bullet_transfer.core import seeds as seed_streams
from bullet_transfer.pipeline.artifacts import load_seed, seed_folders
from bullet_transfer.pipeline.layout import PRETRAIN_PREFIX, SeedFolder, cells_key, transfer_prefix
from bullet_transfer.pipeline.validate import Expect, read_cells, read_transfer_result

# The measures the claims rest on are importable from here too (tests, benchmarks/pretrain.py).
__all__ = ["aggregate_run", "drive_cluster_margin", "drive_linear_gap", "expected_nearest", "format_summary",
           "separation_margins"]


def _cell_ci(success: np.ndarray, reps: int, conf: float, rng: np.random.Generator) -> tuple[float, float, float]:
    """success: (seeds, episodes) -> (rate, low, high); episodes resampled within seeds."""
    return success_rate_ci(success.T.astype(float), reps=reps, confidence=conf, rng=rng)


def _cell_matrix(success: np.ndarray, reps: int, conf: float, rng: np.random.Generator) -> CellMatrix:
    """success (seeds, T, E, episodes) -> rate / low / high matrices (T, E)."""
    _, T, E, _ = success.shape
    rate, low, high = (np.zeros((T, E)) for _ in range(3))
    for i in range(T):
        for j in range(E):
            rate[i, j], low[i, j], high[i, j] = _cell_ci(success[:, i, j], reps, conf, rng)
    return CellMatrix(rate=rate.tolist(), low=low.tolist(), high=high.tolist())


def _pretrain_section(cfg: Config, cells: Sequence, rng: np.random.Generator) -> PretrainSection:
    ev = cfg.evaluation
    success = np.stack([c[cells_key(PRETRAIN_PREFIX, "success")] for c in cells])     # (S, T, E, n)
    dist = np.stack([c[cells_key(PRETRAIN_PREFIX, "distance")] for c in cells])
    # The rng is shared: the per-cell CIs draw first, then the aggregate (the order fixes the numbers).
    matrix = _cell_matrix(success, ev.bootstrap_reps, ev.confidence, rng)
    per_seed = success.mean(-1)
    final = FinalDistance(mean=dist.mean((0, 3)).tolist(), median=np.median(dist, (0, 3)).tolist(),
                          p90=np.percentile(dist, 90, axis=(0, 3)).tolist())
    scores = aggregate(per_seed.reshape(len(cells), -1), reps=ev.bootstrap_reps, rng=rng, confidence=ev.confidence)
    return PretrainSection(success=matrix, per_seed=per_seed.tolist(), final_distance=final,
                           aggregate=ScoreAggregate(**scores))


def _transfer_section(cfg: Config, hw: str, cells: Sequence, seed_dirs: Sequence[SeedFolder], seeds: Sequence[int],
                      rng: np.random.Generator) -> TransferSection | None:
    """Success per task under a transferred profile, with CIs; None where a seed lacks it."""
    ev = cfg.evaluation
    key = cells_key(transfer_prefix(hw), "success")
    if not all(key in c for c in cells):
        return None
    success = np.stack([c[key] for c in cells])                                      # (S, T, 1, n)
    dist = np.stack([c[cells_key(transfer_prefix(hw), "distance")] for c in cells])
    results = [read_transfer_result(sd, hw, Expect(cfg, s)) for sd, s in zip(seed_dirs, seeds)]
    return TransferSection(hardware=hw, trained_task=cfg.transfer.task,
                           success=_cell_matrix(success, ev.bootstrap_reps, ev.confidence, rng),
                           per_seed=success.mean(-1)[..., 0].tolist(),
                           final_distance_mean=dist.mean((0, 3))[:, 0].tolist(),
                           env_steps=[r["env_steps"] for r in results],
                           distance_to_pretrained=[r["distance_to_pretrained"] for r in results],
                           nearest=[r["nearest_pretrained"] for r in results])


def aggregate_run(run_dir: Path, episodes: int | None = None) -> RunResults:
    """Every seed of ``run_dir`` aggregated, and the claims checked on the result. ``episodes``:
    that of an evaluation other than the run's own (``evaluate --episodes``)."""
    seed_dirs = seed_folders(run_dir)
    loaded = [load_seed(sd) for sd in seed_dirs]  # each checkpoint read once
    models, cfg, seeds = [m for m, _, _ in loaded], loaded[0][1], [s for _, _, s in loaded]
    rng = np.random.default_rng(seed_streams.BOOTSTRAP_SEED)
    target = cfg.claim_target
    cells = [read_cells(sd.evaluation_for(episodes, cfg.evaluation.episodes_per_cell)[0], Expect(cfg, s), episodes)
             for sd, s in zip(seed_dirs, seeds)]
    tasks = [cfg.tasks[t].name for t in cfg.pretrain.tasks]
    hardware = list(cfg.pretrain.hardware)

    pretrain = _pretrain_section(cfg, cells, rng)
    margins = [EmbeddingSeparation(**separation_margins(m, list(cfg.pretrain_profiles))) for m in models]
    claims = [pretrain_claim(pretrain.success, tasks, hardware, target), *separation_claims(margins)]
    sections = []
    for hw in cfg.new_hardware:
        section = _transfer_section(cfg, hw, cells, seed_dirs, seeds, rng)
        if section is not None:
            claims += transfer_claims(cfg, section)
        sections.append(section)
    primary, extra = sections[0], [s for s in sections[1:] if s is not None]

    cluster = gaps = None
    if len({p.drive for p in cfg.pretrain_profiles}) > 1:
        cluster = [drive_cluster_margin(m, cfg) for m in models]
        gaps = [drive_linear_gap(m, cfg) for m in models]
        claims += drive_claims(cluster, gaps)
    identification = identification_results(cfg, seed_dirs, seeds)
    claims += identification_claims(cfg, identification, shortcut_r2(cfg, seed_dirs, seeds))
    return RunResults(config=cfg.name, config_hash=cfg.hash(), seeds=seeds, target=target, tasks=tasks,
                      pretrain_hardware=hardware, pretrain=pretrain, embedding_separation=margins,
                      transfer=primary, transfer_extra=extra, drive_cluster_margin=cluster,
                      drive_linear_gap=gaps, claims=claims, identification=identification)


def format_summary(results: RunResults) -> str:
    """The aggregate as text for the terminal (``bullet-transfer evaluate``)."""
    lines = [f"config {results.config} ({results.config_hash}), seeds {results.seeds}, target {results.target}",
             "pretraining success (rows: tasks, cols: hardware) with 95% CI:"]
    hw = results.pretrain_hardware
    lines.append("  " + " " * 10 + "".join(f"{h:>22}" for h in hw))
    pre = results.pretrain.success
    for i, t in enumerate(results.tasks):
        cells = "".join(f"{pre.rate[i][j]:>8.3f} [{pre.low[i][j]:.3f},{pre.high[i][j]:.3f}]" for j in range(len(hw)))
        lines.append(f"  {t:>10}{cells}")
    if results.transfer is not None:
        tr = results.transfer
        lines.append(f"under {tr.hardware} (trained on task {tr.trained_task} only):")
        for i, t in enumerate(results.tasks):
            rate, low, high = tr.success.cell(i, 0)
            lines.append(f"  {t:>10}{rate:>8.3f} [{low:.3f},{high:.3f}]")
    lines.append("claims:")
    for c in results.claims:
        ci = "" if c.low is None else f" [{c.low:.3f}, {c.high:.3f}]"
        lines.append(f"  [{'PASS' if c.passed else 'FAIL'}] {c.claim}: {c.value:.3f}{ci} ({c.detail})")
    return "\n".join(lines)

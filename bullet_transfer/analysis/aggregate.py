"""Aggregate the evaluation artifacts of all seeds of a run into numbers with 95% CIs.

Per cell: success over every episode of every seed, CI by a bootstrap that resamples
episodes within each seed (stratified by seed). Across cells: mean and IQM over the
(seeds x cells) score matrix with rliable's stratified bootstrap (resampling seeds within each
cell; needs >= 2 seeds to have width). The paper's claims are checked against the config's
success target.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from bullet_transfer.config import Config
from bullet_transfer.core import seeds as seed_streams
from bullet_transfer.pipeline.artifacts import load_seed, seed_folders
from bullet_transfer.pipeline.layout import PRETRAIN_PREFIX, cells_key, transfer_prefix
from bullet_transfer.analysis.stats import aggregate, stratified_bootstrap_ci


def _cell_ci(success: np.ndarray, reps: int, conf: float, rng: np.random.Generator) -> tuple[float, float, float]:
    """success: (seeds, episodes) -> (rate, low, high); episodes resampled within seeds."""
    return stratified_bootstrap_ci(success.T.astype(float), np.mean, reps=reps, confidence=conf, rng=rng)


def _matrix(success: np.ndarray, reps: int, conf: float, rng: np.random.Generator) -> dict[str, list]:
    """success (seeds, T, E, episodes) -> rate / low / high matrices (T, E)."""
    _, T, E, _ = success.shape
    rate, low, high = (np.zeros((T, E)) for _ in range(3))
    for i in range(T):
        for j in range(E):
            rate[i, j], low[i, j], high[i, j] = _cell_ci(success[:, i, j], reps, conf, rng)
    return {"rate": rate.tolist(), "low": low.tolist(), "high": high.tolist()}


def _transfer_section(cfg: Config, hw: str, data, seeds_dirs, claims: list, rng) -> dict[str, Any] | None:
    """Success per task under a transferred profile (with CIs) and its claims."""
    ev, target = cfg.evaluation, cfg.learner.success_target
    key = cells_key(transfer_prefix(hw), "success")
    if not all(key in d for d in data):
        return None
    tr = np.stack([d[key] for d in data])                         # (S, T, 1, n)
    trd = np.stack([d[cells_key(transfer_prefix(hw), "distance")] for d in data])
    m = _matrix(tr, ev.bootstrap_reps, ev.confidence, rng)
    results = [json.loads(sd.transfer_result(hw).read_text()) for sd in seeds_dirs]
    sec = {"hardware": hw, "trained_task": cfg.transfer.task, **m, "per_seed": tr.mean(-1)[..., 0].tolist(),
           "final_distance_mean": trd.mean((0, 3))[:, 0].tolist(),
           "env_steps": [r["env_steps"] for r in results],
           "distance_to_pretrained": [r["distance_to_pretrained"] for r in results],
           "nearest": [r["nearest_pretrained"] for r in results]}
    tasks = list(cfg.pretrain.tasks)
    ti = tasks.index(cfg.transfer.task)
    claims.append({"claim": f"task {cfg.transfer.task} solved under {hw} after transfer "
                            f"(<= {cfg.transfer.max_env_steps} env steps)",
                   "value": m["rate"][ti][0], "low": m["low"][ti][0], "high": m["high"][ti][0],
                   "passed": bool(m["rate"][ti][0] >= target),
                   "detail": f"env steps per seed: {sec['env_steps']}"})
    expect = expected_nearest(cfg, hw)
    if expect is not None:
        hits = sum(n == expect for n in sec["nearest"])
        claims.append({"claim": f"the new embedding z_e({hw}) lands nearest {expect}",
                       "value": hits / len(seeds_dirs), "low": None, "high": None,
                       "passed": hits == len(seeds_dirs), "detail": f"nearest per seed: {sec['nearest']}"})
    for t in cfg.transfer.zero_shot_tasks:
        i = tasks.index(t)
        claims.append({"claim": f"task {t} solved zero-shot under {hw}", "value": m["rate"][i][0],
                       "low": m["low"][i][0], "high": m["high"][i][0],
                       "passed": bool(m["rate"][i][0] >= target), "detail": "never trained on this cell"})
    return sec


def drive_cluster_margin(model, cfg: Config) -> float:
    """min distance between hardware means of different drive types minus the max distance
    between means of the same drive type (> 0: two clean clusters)."""
    mean = model.hw_embedding.mean.detach().numpy()
    drives = [p.drive for p in cfg.pretrain_profiles]
    inter, intra = [], []
    for i in range(len(drives)):
        for j in range(i + 1, len(drives)):
            (inter if drives[i] != drives[j] else intra).append(float(np.linalg.norm(mean[i] - mean[j])))
    return min(inter) - max(intra, default=0.0)


def drive_linear_gap(model, cfg: Config) -> float:
    """Gap between the drive types along the axis through their two centroids: the smallest
    projection of one type's hardware means minus the largest of the other's (> 0: a plane
    separates them). Weaker than ``drive_cluster_margin``, which also asks every bias
    difference within a drive type to be smaller than the distance between the types."""
    mean = model.hw_embedding.mean.detach().numpy()
    drives = np.array([p.drive for p in cfg.pretrain_profiles])
    kinds = sorted(set(drives))
    a, b = (mean[drives == k] for k in kinds[:2])
    axis = b.mean(0) - a.mean(0)
    axis = axis / (np.linalg.norm(axis) + 1e-12)
    return float((b @ axis).min() - (a @ axis).max())


def separation_margins(model) -> dict[str, float]:
    """min over pairs of ids of |mean_i - mean_j| - (|std_i| + |std_j|), per embedding."""
    out = {}
    for kind, emb in (("task", model.task_embedding), ("hw", model.hw_embedding)):
        mean, std = emb.mean.detach(), emb.log_std.detach().exp()
        n = mean.shape[0]
        pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
        out[kind] = min((float(np.linalg.norm(mean[i] - mean[j]) - np.linalg.norm(std[i]) - np.linalg.norm(std[j]))
                         for i, j in pairs), default=float("nan"))
    return out


def expected_nearest(cfg: Config, hardware: str) -> str | None:
    """The pretrained profile of the same drive whose sensor bias is closest to the new one's
    (paper: sensor 3); None when two are equally close (no prediction to check)."""
    new = cfg.profile(hardware)
    d = {p.name: float(np.linalg.norm(np.array(p.sensor.bias) - np.array(new.sensor.bias)))
         for p in cfg.pretrain_profiles if p.drive == new.drive}
    ranked = sorted(d.values())
    if not ranked or (len(ranked) > 1 and ranked[1] - ranked[0] < 1e-9):
        return None
    return min(d, key=d.get)


def aggregate_run(run_dir: Path) -> dict[str, Any]:
    seeds_dirs = seed_folders(run_dir)
    loaded = [load_seed(sd) for sd in seeds_dirs]  # each checkpoint read once
    models, cfg = [m for m, _, _ in loaded], loaded[0][1]
    ev = cfg.evaluation
    rng = np.random.default_rng(seed_streams.BOOTSTRAP_SEED)
    target = cfg.learner.success_target
    data = [np.load(sd.cells) for sd in seeds_dirs]
    seeds = [s for _, _, s in loaded]
    out: dict[str, Any] = {"config": cfg.name, "config_hash": cfg.hash(), "seeds": seeds, "target": target,
                           "tasks": [cfg.tasks[t].name for t in cfg.pretrain.tasks],
                           "pretrain_hardware": list(cfg.pretrain.hardware)}

    pre = np.stack([d[cells_key(PRETRAIN_PREFIX, "success")] for d in data])            # (S, T, E, n)
    dist = np.stack([d[cells_key(PRETRAIN_PREFIX, "distance")] for d in data])
    out["pretrain"] = _matrix(pre, ev.bootstrap_reps, ev.confidence, rng)
    out["pretrain"]["per_seed"] = pre.mean(-1).tolist()
    out["pretrain"]["final_distance"] = {"mean": dist.mean((0, 3)).tolist(), "median": np.median(dist, (0, 3)).tolist(),
                                         "p90": np.percentile(dist, 90, axis=(0, 3)).tolist()}
    per_seed_cells = pre.mean(-1).reshape(len(seeds), -1)
    out["pretrain"]["aggregate"] = aggregate(per_seed_cells, reps=ev.bootstrap_reps, rng=rng, confidence=ev.confidence)
    rate = np.array(out["pretrain"]["rate"])
    worst = np.unravel_index(rate.argmin(), rate.shape)
    claims = [{"claim": f"all {rate.size} pretraining cells solved (success >= {target})",
               "value": float(rate.min()), "low": out["pretrain"]["low"][worst[0]][worst[1]],
               "high": out["pretrain"]["high"][worst[0]][worst[1]], "passed": bool(rate.min() >= target),
               "detail": f"worst cell: {out['tasks'][worst[0]]} x {out['pretrain_hardware'][worst[1]]}"}]

    margins = [separation_margins(m) for m in models]
    out["embedding_separation"] = margins
    for kind, label in (("task", "tasks"), ("hw", "sensor settings")):
        worst = min(m[kind] for m in margins)
        claims.append({"claim": f"the embedding separates every pair of {label} (distance between means > "
                                f"sum of their stds)", "value": worst, "low": None, "high": None,
                       "passed": bool(worst > 0), "detail": "value: the smallest margin over pairs and seeds"})

    for k, hw in enumerate((cfg.transfer.hardware, *cfg.transfer.also_hardware)):
        section = _transfer_section(cfg, hw, data, seeds_dirs, claims, rng)
        if section is not None:
            out.setdefault("transfer" if k == 0 else "transfer_extra", section if k == 0 else [])
            if k > 0:
                out["transfer_extra"].append(section)
    drives = {p.drive for p in cfg.pretrain_profiles}
    if len(drives) > 1:
        margins = [drive_cluster_margin(m, cfg) for m in models]
        out["drive_cluster_margin"] = margins
        claims.append({"claim": "the hardware embedding clusters by drive type (min distance across drive "
                                "types > max distance within one)", "value": min(margins), "low": None,
                       "high": None, "passed": bool(min(margins) > 0), "detail": f"margin per seed: "
                       f"{[round(m, 3) for m in margins]}"})
        gaps = [drive_linear_gap(m, cfg) for m in models]
        out["drive_linear_gap"] = gaps
        claims.append({"claim": "the drive types are linearly separable in the hardware embedding (gap along "
                                "the axis through their centroids > 0)", "value": min(gaps), "low": None,
                       "high": None, "passed": bool(min(gaps) > 0),
                       "detail": f"gap per seed: {[round(g, 3) for g in gaps]}"})
    out["claims"] = claims
    return out


def format_summary(agg: dict[str, Any]) -> str:
    lines = [f"config {agg['config']} ({agg['config_hash']}), seeds {agg['seeds']}, target {agg['target']}",
             "pretraining success (rows: tasks, cols: hardware) with 95% CI:"]
    hw = agg["pretrain_hardware"]
    lines.append("  " + " " * 10 + "".join(f"{h:>22}" for h in hw))
    for i, t in enumerate(agg["tasks"]):
        cells = "".join(f"{agg['pretrain']['rate'][i][j]:>8.3f} [{agg['pretrain']['low'][i][j]:.3f},"
                        f"{agg['pretrain']['high'][i][j]:.3f}]" for j in range(len(hw)))
        lines.append(f"  {t:>10}{cells}")
    if "transfer" in agg:
        tr = agg["transfer"]
        lines.append(f"under {tr['hardware']} (trained on task {tr['trained_task']} only):")
        for i, t in enumerate(agg["tasks"]):
            lines.append(f"  {t:>10}{tr['rate'][i][0]:>8.3f} [{tr['low'][i][0]:.3f},{tr['high'][i][0]:.3f}]")
    lines.append("claims:")
    for c in agg["claims"]:
        ci = "" if c["low"] is None else f" [{c['low']:.3f}, {c['high']:.3f}]"
        lines.append(f"  [{'PASS' if c['passed'] else 'FAIL'}] {c['claim']}: {c['value']:.3f}{ci} ({c['detail']})")
    return "\n".join(lines)

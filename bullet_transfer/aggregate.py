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
from bullet_transfer.experiment import load_seed, seed_dirs
from bullet_transfer.stats import aggregate, stratified_bootstrap_ci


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


def expected_nearest(cfg: Config, hardware: str) -> str:
    """The pretrained profile whose sensor bias is closest to the new one's (paper: sensor 3)."""
    new = np.array(cfg.profile(hardware).sensor.bias)
    d = {p.name: float(np.linalg.norm(np.array(p.sensor.bias) - new)) for p in cfg.pretrain_profiles}
    return min(d, key=d.get)


def aggregate_run(run_dir: Path) -> dict[str, Any]:
    seeds_dirs = seed_dirs(run_dir)
    _, cfg, _ = load_seed(seeds_dirs[0])
    ev = cfg.evaluation
    rng = np.random.default_rng(0)
    target = cfg.learner.success_target
    data = [np.load(sd / "evaluation" / "cells.npz") for sd in seeds_dirs]
    seeds = [load_seed(sd)[2] for sd in seeds_dirs]
    out: dict[str, Any] = {"config": cfg.name, "config_hash": cfg.hash(), "seeds": seeds, "target": target,
                           "tasks": [cfg.tasks[t].name for t in cfg.pretrain.tasks],
                           "pretrain_hardware": list(cfg.pretrain.hardware)}

    pre = np.stack([d["pretrain_success"] for d in data])            # (S, T, E, n)
    dist = np.stack([d["pretrain_distance"] for d in data])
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

    hw = cfg.transfer.hardware
    key = f"transfer_{hw}_success"
    if all(key in d for d in data):
        tr = np.stack([d[key] for d in data])                         # (S, T, 1, n)
        trd = np.stack([d[f"transfer_{hw}_distance"] for d in data])
        m = _matrix(tr, ev.bootstrap_reps, ev.confidence, rng)
        out["transfer"] = {"hardware": hw, "trained_task": cfg.transfer.task, **m,
                           "per_seed": tr.mean(-1)[..., 0].tolist(),
                           "final_distance_mean": trd.mean((0, 3))[:, 0].tolist()}
        results = [json.loads((sd / "transfer" / hw / "result.json").read_text()) for sd in seeds_dirs]
        out["transfer"]["env_steps"] = [r["env_steps"] for r in results]
        out["transfer"]["distance_to_pretrained"] = [r["distance_to_pretrained"] for r in results]
        out["transfer"]["nearest"] = [r["nearest_pretrained"] for r in results]
        expect = expected_nearest(cfg, hw)
        tasks = list(cfg.pretrain.tasks)
        ti = tasks.index(cfg.transfer.task)
        claims.append({"claim": f"task {cfg.transfer.task} solved under {hw} after transfer "
                                f"(<= {cfg.transfer.max_env_steps} env steps)",
                       "value": m["rate"][ti][0], "low": m["low"][ti][0], "high": m["high"][ti][0],
                       "passed": bool(m["rate"][ti][0] >= target),
                       "detail": f"env steps per seed: {out['transfer']['env_steps']}"})
        nearest_hits = sum(n == expect for n in out["transfer"]["nearest"])
        claims.append({"claim": f"the new embedding z_e({hw}) lands nearest {expect}",
                       "value": nearest_hits / len(seeds), "low": None, "high": None,
                       "passed": nearest_hits == len(seeds),
                       "detail": f"nearest per seed: {out['transfer']['nearest']}"})
        for t in cfg.transfer.zero_shot_tasks:
            i = tasks.index(t)
            claims.append({"claim": f"task {t} solved zero-shot under {hw}", "value": m["rate"][i][0],
                           "low": m["low"][i][0], "high": m["high"][i][0],
                           "passed": bool(m["rate"][i][0] >= target), "detail": "never trained on this cell"})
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

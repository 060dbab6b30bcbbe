"""A bench's numbers from its job files: rows per (scenario, method, seed, task), the scenario x
method table with CIs, and per family and split rliable's aggregates (IQM with stratified-
bootstrap CIs, performance profiles) from core/stats.py.

CIs: a row (one seed, one task) has the Wilson interval of its episodes. A table cell pools
every seed and task: its CI is a two-stage bootstrap (seeds resampled, then each (seed, task)'s
episodes binomially), so seed-to-seed spread widens it; a cell at exactly 0 or 1, where that
bootstrap has no width, takes the Wilson interval of its pooled episodes. The rng is seeded
once, so the same job files give the same CIs.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bullet_transfer.bench.suite import BenchMethod, Suite
from bullet_transfer.core.stats import aggregate, wilson_interval

BOOTSTRAP_REPS = 2000
PROFILE_TAUS = np.linspace(0.0, 1.0, 41)
TARGET = 0.95  # the testbed's success target: cells below it are marked


def load_records(scenarios: dict[str, dict], errors: dict[str, str]) -> dict[str, dict[str, Any]]:
    """Job id -> its record (from the job file), or {"error": ...} where it failed or is missing."""
    out = {}
    for jid, spec in scenarios.items():
        if jid in errors:
            out[jid] = {"error": errors[jid]}
            continue
        try:
            rec = json.loads(Path(spec["out"]).read_text())
        except (OSError, ValueError):
            rec = None
        out[jid] = rec if isinstance(rec, dict) and rec.get("key") == spec["key"] else {"error": "no result"}
    return out


def rows(suite: Suite, methods: Sequence[BenchMethod], seeds: Sequence[int],
         records: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (scenario, method, seed, task); a failed job gives one row with its error."""
    out = []
    for sc in suite.scenarios:
        cfg = suite.grids[sc.grid]
        for m in methods:
            if not m.runs_on(sc.grid):
                continue
            for seed in seeds:
                rec = records.get(f"{sc.name}/{m.name}/seed_{seed}", {"error": "not run"})
                base = {"scenario": sc.name, "family": sc.family, "split": sc.split, "grid": sc.grid,
                        "method": m.name, "seed": seed}
                if "error" in rec:
                    out.append({**base, "task": None, "task_name": None, "successes": None, "episodes": None,
                                "success": None, "ci_low": None, "ci_high": None, "env_steps": None,
                                "grad_steps": None, "wall_seconds": None, "error": rec["error"]})
                    continue
                for t, k in zip(rec["tasks"], rec["successes"]):
                    n = rec["episodes"]
                    lo, hi = wilson_interval(k, n)
                    out.append({**base, "task": t, "task_name": cfg.tasks[t].name, "successes": k, "episodes": n,
                                "success": k / n, "ci_low": lo, "ci_high": hi, "env_steps": rec["env_steps"],
                                "grad_steps": rec["grad_steps"], "wall_seconds": rec["wall_seconds"], "error": None})
    return out


def pooled_ci(counts: np.ndarray, n: np.ndarray, rng: np.random.Generator) -> tuple[float, float, float]:
    """counts, n: (seeds, tasks) -> pooled rate and its two-stage bootstrap percentile CI."""
    rate = float(counts.sum() / n.sum())
    if rate in (0.0, 1.0):
        return (rate, *wilson_interval(int(counts.sum()), int(n.sum())))
    S = counts.shape[0]
    idx = rng.integers(0, S, size=(BOOTSTRAP_REPS, S))
    draws = rng.binomial(n[idx].astype(np.int64), counts[idx] / n[idx])   # (reps, S, tasks)
    samples = draws.sum((1, 2)) / n[idx].sum((1, 2))
    lo, hi = np.percentile(samples, [2.5, 97.5])
    return rate, float(lo), float(hi)


def table(suite: Suite, methods: Sequence[BenchMethod], table_rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Scenario x method cells: pooled success, CI, median env / gradient steps, errors; the best
    method per scenario (highest pooled success) marked."""
    rng = np.random.default_rng(0)
    out = []
    for sc in suite.scenarios:
        cells = {}
        for m in methods:
            if not m.runs_on(sc.grid):
                continue
            rs = [r for r in table_rows if r["scenario"] == sc.name and r["method"] == m.name]
            errs = sorted({r["error"] for r in rs if r["error"]})
            if errs or not rs:
                cells[m.name] = {"error": "; ".join(errs) or "not run"}
                continue
            seeds = sorted({r["seed"] for r in rs})
            tasks = sorted({r["task"] for r in rs})
            at = {(r["seed"], r["task"]): r for r in rs}
            k, n = (np.array([[at[s, t][key] for t in tasks] for s in seeds], dtype=float)
                    for key in ("successes", "episodes"))
            rate, lo, hi = pooled_ci(k, n, rng)
            per_seed = {s: next(r for r in rs if r["seed"] == s) for s in seeds}
            cells[m.name] = {"success": rate, "ci_low": lo, "ci_high": hi, "worst_task": float((k.sum(0) / n.sum(0)).min()),
                             "env_steps": float(np.median([r["env_steps"] for r in per_seed.values()])),
                             "grad_steps": float(np.median([r["grad_steps"] for r in per_seed.values()])),
                             "wall_seconds": float(np.median([r["wall_seconds"] for r in per_seed.values()]))}
        scored = {name: c["success"] for name, c in cells.items() if "success" in c}
        best = max(scored.values()) if scored else None
        for name, c in cells.items():  # a row where nothing succeeds has no best
            c["best"] = bool(best) and c.get("success") == best
        out.append({"scenario": sc.name, "family": sc.family, "split": sc.split, "grid": sc.grid,
                    "beyond": list(sc.beyond), "cells": cells})
    return out


def family_aggregates(suite: Suite, methods: Sequence[BenchMethod], seeds: Sequence[int],
                      table_rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (family, split), per method: mean and IQM over the (seeds x scenario-task) success
    matrix with stratified-bootstrap CIs, the performance profile, and its median env steps.
    A method enters with the scenarios it finished in every seed; the winner is the highest IQM
    among the methods that finished all of them, the oracle excluded (ties: fewer env steps)."""
    rng = np.random.default_rng(1)
    upper_bounds = {m.name for m in methods if m.kind == "variant" and m.target == "oracle"}
    groups = sorted({(sc.family, sc.split) for sc in suite.scenarios}, key=lambda g: (list(suite.families).index(g[0]), g[1]))
    out = []
    for family, split in groups:
        names = [sc.name for sc in suite.scenarios if sc.family == family and sc.split == split]
        per_method = {}
        for m in methods:
            rs = [r for r in table_rows if r["scenario"] in names and r["method"] == m.name]
            failed = {r["scenario"] for r in rs if r["error"] is not None}
            done = [s for s in names if s not in failed and any(r["scenario"] == s for r in rs)]
            if not done:
                continue
            cols = sorted({(r["scenario"], r["task"]) for r in rs if r["scenario"] in done})
            score = np.array([[next(r["success"] for r in rs if r["seed"] == s and (r["scenario"], r["task"]) == c)
                               for c in cols] for s in seeds])
            agg = aggregate(score, reps=BOOTSTRAP_REPS, rng=rng)
            steps = [r["env_steps"] for r in rs if r["scenario"] in done]
            per_method[m.name] = {**agg, "scenarios": len(done), "env_steps": float(np.median(steps)),
                                  "profile": [float((score > tau).mean()) for tau in PROFILE_TAUS]}
        # The winner is a fair competitor that ran every scenario of the group: not the oracle (an
        # upper bound), not a column limited to some grids; and none where nothing succeeds.
        fair = [k for k, v in per_method.items()
                if v["scenarios"] == len(names) and k not in upper_bounds and v["iqm"] > 0]
        winner = max(fair, key=lambda k: (per_method[k]["iqm"], -per_method[k]["env_steps"]), default=None)
        out.append({"family": family, "split": split, "scenarios": names, "methods": per_method, "winner": winner})
    return out

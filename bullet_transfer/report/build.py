"""Build the HTML report of a run folder from its artifacts (no training, no simulation).

``build_report(run_dir)`` writes::

    run_dir/index.html          summary of claims, figures, tables, config and provenance
    run_dir/figures/*.png       one PNG per figure (see FIGURES)
    run_dir/figures/.hashes.json  input hash per PNG; a PNG whose inputs are unchanged is not redrawn
    run_dir/summary.json, summary.csv  per-cell success with CIs (pretraining grid + transferred profile)

Every file is written atomically. Optional artifacts (``baselines/summary.json``,
``transfer_map/summary.json``, ``run.json``, identification curves) get their section only
when present; otherwise the page says "not run".
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
from matplotlib.figure import Figure

from bullet_transfer.analysis.aggregate import aggregate_run
from bullet_transfer.learn.metrics import train_success_column
from bullet_transfer.pipeline.artifacts import load_seed, seed_folders
from bullet_transfer.pipeline.layout import RunFolder
from bullet_transfer.core.io import atomic_write, read_csv, write_csv, write_json, write_text
from bullet_transfer.pipeline.provenance import git_commit, package_versions
from bullet_transfer.report import figures as F
from bullet_transfer.report.html import render_page

__all__ = ["build_report", "FIGURES", "collect"]

FIGURES_DIR = RunFolder.FIGURES
HASHES = RunFolder.FIGURE_HASHES
# Figure file names, in page order (a file is only written when its inputs exist).
FIGURES = {
    "fig2_pretrain_trajectories.png": "Fig. 2: trajectories after pretraining, every task x sensor cell (first seed)",
    "fig3_task_embedding.png": "Fig. 3: task embedding space (first seed; means with +-1 std ellipses)",
    "fig4_sensor_embedding.png": "Fig. 4: sensor (hardware) embedding space (first seed)",
    "fig5_transfer_trajectories.png": "Fig. 5: trajectories under the new sensor for all tasks "
                                      "(trained task highlighted; first seed)",
    "fig6_sensor_embedding_transfer.png": "Fig. 6: sensor embedding space with the new profile's z_e (first seed)",
    "learning_curves.png": "Pretraining learning curves: train success per cell vs env steps (band: min-max over seeds)",
    "success_pretrain.png": "Pretraining success per cell with 95% CI (all seeds)",
    "success_transfer.png": "Success under the new hardware, per task, with 95% CI (all seeds)",
    "baselines.png": "Baselines: success per task with 95% CI",
    "transfer_map.png": "Transfer success over a grid of sensor biases",
    "identification.png": "Identifying the new sensor: success vs probe env steps (band: min-max over seeds)",
}


# ----------------------------------------------------------------------------- hashing
def _feed(h, obj: Any) -> None:
    """Feed a canonical byte form of ``obj`` (nested dict/list/array/scalars) into ``h``."""
    if isinstance(obj, np.ndarray):
        h.update(f"nd{obj.dtype.str}{obj.shape}".encode())
        h.update(np.ascontiguousarray(obj).tobytes())
    elif isinstance(obj, dict):
        h.update(b"{")
        for k in sorted(obj, key=str):
            h.update(repr(str(k)).encode())
            _feed(h, obj[k])
        h.update(b"}")
    elif isinstance(obj, (list, tuple)):
        h.update(b"[")
        for v in obj:
            _feed(h, v)
        h.update(b"]")
    else:
        h.update(repr(obj.item() if isinstance(obj, np.generic) else obj).encode())
        h.update(b";")


def _code_digest() -> str:
    """Drawing code is an input too: a change to it re-renders every figure."""
    h = hashlib.sha256()
    for p in (Path(F.__file__), Path(__file__)):
        h.update(p.read_bytes())
    return h.hexdigest()


def input_hash(inputs: Any) -> str:
    h = hashlib.sha256(_code_digest().encode())
    _feed(h, inputs)
    return h.hexdigest()[:32]


# ----------------------------------------------------------------------------- reading
def _mpl(s: Any) -> str:
    """A label from a config for matplotlib: '$' would start mathtext."""
    return str(s).replace("$", r"\$")


def _paths(arr: np.ndarray) -> list[np.ndarray]:
    """(k, steps, 2) NaN-padded -> list of finite (n, 2) paths."""
    out = []
    for p in np.asarray(arr, float):
        p = p[np.all(np.isfinite(p), axis=1)]
        if len(p):
            out.append(p)
    return out


def _read_json(path: Path) -> Any | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _floats(rows: list[dict[str, str]], key: str) -> np.ndarray:
    out = []
    for r in rows:
        v = r.get(key, "")
        try:
            out.append(float(v) if v not in ("", None) else math.nan)
        except ValueError:
            out.append(math.nan)
    return np.array(out, float)


def _stack_curves(per_seed: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray] | None:
    """[(steps, y)] per seed -> (steps, (n_seeds, n)) on the first seed's steps, cut to the
    range every seed covers; other seeds are interpolated onto those steps."""
    per_seed = [(s, y) for s, y in per_seed if len(s)]
    if not per_seed:
        return None
    end = min(float(s[-1]) for s, _ in per_seed)
    steps = per_seed[0][0]
    steps = steps[steps <= end]
    if not len(steps):
        return None
    ys = np.stack([np.interp(steps, s, y) for s, y in per_seed])
    return steps, ys


def collect(run_dir: Path) -> dict[str, Any]:
    """Everything the report needs, read from the run folder's artifacts."""
    run_dir = Path(run_dir)
    sdirs = seed_folders(run_dir)
    run = RunFolder(run_dir)
    model, cfg, seed0 = load_seed(sdirs[0])
    agg = aggregate_run(run_dir)
    tasks = list(cfg.pretrain.tasks)
    hws = list(cfg.pretrain.hardware)
    thw = cfg.transfer.hardware
    d: dict[str, Any] = {"run_dir": run_dir, "cfg": cfg, "agg": agg, "seed_dirs": sdirs, "tasks": tasks,
                         "hardware": hws, "transfer_hw": thw,
                         "task_names": {t: cfg.tasks[t].name for t in tasks}}
    d["seeds"] = [load_seed(sd)[2] for sd in sdirs] if len(sdirs) > 1 else [seed0]
    d["task_emb"] = (model.task_embedding.mean.detach().numpy().astype(float),
                     model.task_embedding.log_std.detach().exp().numpy().astype(float))
    d["hw_emb"] = (model.hw_embedding.mean.detach().numpy().astype(float),
                   model.hw_embedding.log_std.detach().exp().numpy().astype(float))
    with np.load(sdirs[0].cells) as z:
        d["cells0"] = {k: z[k] for k in z.files}
    d["results"] = [_read_json(sd.transfer_result(thw)) for sd in sdirs]
    d["metrics"] = [read_csv(sd.metrics) if sd.metrics.exists() else [] for sd in sdirs]
    d["identification"] = [_read_json(sd.identification(thw)) for sd in sdirs]
    d["baselines"] = _read_json(run.baselines_summary)
    d["transfer_map"] = _read_json(run.transfer_map_summary)
    d["run_json"] = _read_json(run.record)
    # Provenance stored by the run itself (first artifact that has it).
    run_prov = None
    for p in [sdirs[0].evaluation_summary, sdirs[0].transfer_result(thw)]:
        j = _read_json(p)
        if isinstance(j, dict) and isinstance(j.get("provenance"), dict):
            run_prov = j["provenance"]
            break
    d["run_provenance"] = run_prov
    return d


# ----------------------------------------------------------------------------- figure specs
def _fig_trajectories(d: dict, prefix: str, highlight=()) -> tuple[Any, Callable[[], Figure]] | None:
    cells = d["cells0"]
    key = f"{prefix}_true_paths"
    if key not in cells:
        return None
    cfg = d["cfg"]
    tasks = [int(t) for t in cells[f"{prefix}_tasks"]]
    hws = [str(h) for h in cells[f"{prefix}_hardware"]]
    true, obs = cells[key], cells.get(f"{prefix}_observed_paths")
    trajs, observed = {}, {}
    for i, t in enumerate(tasks):
        for j, h in enumerate(hws):
            trajs[(t, h)] = _paths(true[i, j])
            if obs is not None:
                observed[(t, h)] = _paths(obs[i, j])
    goals = {t: tuple(cfg.tasks[t].goal) for t in tasks}
    radius = max(cfg.tasks[t].success_radius for t in tasks)
    task_labels = {t: _mpl(f"{t}: {cfg.tasks[t].name}") for t in tasks}
    hw_labels = {h: _mpl(h) for h in hws}
    inputs = {"true": true, "obs": obs, "tasks": tasks, "hws": hws, "goals": goals, "radius": radius,
              "labels": [task_labels, hw_labels], "highlight": list(highlight)}

    def draw():
        return F.trajectory_grid(trajs, goals, task_labels, hw_labels, highlight_tasks=highlight,
                                 observed=observed or None, success_radius=radius)
    return inputs, draw


def _fig_embedding(means, stds, labels, title, extra=()) -> tuple[Any, Callable[[], Figure]]:
    labels = [_mpl(x) for x in labels]
    extra = [(np.asarray(m, float), np.asarray(s, float), _mpl(lab)) for m, s, lab in extra]
    inputs = {"means": means, "stds": stds, "labels": labels, "extra": extra, "title": title}

    def draw():
        fig = Figure(figsize=(5, 4.5), constrained_layout=True)
        F.draw_embedding(fig.add_subplot(), means, stds, labels, extra=extra, title=title)
        return fig
    return inputs, draw


def _fig_learning_curves(d: dict):
    metrics = d["metrics"]
    if not any(metrics):
        return None
    cfg = d["cfg"]
    curves = {}
    for i, t in enumerate(d["tasks"]):
        for j, h in enumerate(d["hardware"]):
            col = train_success_column(i, j)
            st = _stack_curves([(_floats(m, "env_steps"), _floats(m, col)) for m in metrics
                                if m and col in m[0]])
            if st is not None:
                curves[_mpl(f"{cfg.tasks[t].name} | {h}")] = st
    summary = {}
    for col, label in (("train_success_mean", "train mean"), ("eval_success_min", "eval min (worst cell)"),
                       ("eval_success_mean", "eval mean")):
        per = []
        for m in metrics:
            if not m or col not in m[0]:
                continue
            s, y = _floats(m, "env_steps"), _floats(m, col)
            ok = np.isfinite(y) & np.isfinite(s)
            per.append((s[ok], y[ok]))
        st = _stack_curves(per) if per else None
        if st is not None:
            summary[label] = st
    if not curves and not summary:
        return None
    target = cfg.learner.success_target
    inputs = {"curves": curves, "summary": summary, "target": target}

    def draw():
        fig = Figure(figsize=(11, 4), constrained_layout=True)
        a1, a2 = fig.subplots(1, 2)
        F.draw_learning_curves(a1, curves, target=target)
        a1.set_title("train success per cell")
        F.draw_learning_curves(a2, summary, target=target)
        a2.set_title("mean train success / evaluation")
        return fig
    return inputs, draw


def _fig_heatmap(matrix, low, high, rows, cols, title, size):
    rows, cols = [_mpl(r) for r in rows], [_mpl(c) for c in cols]
    inputs = {"m": np.asarray(matrix, float), "lo": np.asarray(low, float), "hi": np.asarray(high, float),
              "rows": rows, "cols": cols, "title": title}

    def draw():
        fig = Figure(figsize=size, constrained_layout=True)
        ax = fig.add_subplot()
        out = F.draw_success_heatmap(ax, matrix, rows, cols, low=low, high=high, title=title)
        fig.colorbar(out["image"], ax=ax, label="success rate")
        return fig
    return inputs, draw


def _baseline_rows(d: dict) -> list[dict[str, Any]] | None:
    """Normalised baselines: [{name, success: [..], low: [..], high: [..], env_steps, note}]."""
    b = d["baselines"]
    if isinstance(b, dict):
        b = b.get("baselines", list(b.values()) if all(isinstance(v, dict) for v in b.values()) else None)
    if not isinstance(b, list):
        return None
    rows = []
    for item in b:
        if not isinstance(item, dict) or "name" not in item or "success" not in item:
            continue

        def as_list(v, n=None):
            if v is None:
                return [math.nan] * (n or 1)
            return [float(x) if x is not None else math.nan for x in (v if isinstance(v, list) else [v])]
        s = as_list(item["success"])
        rows.append({"name": str(item["name"]), "success": s, "low": as_list(item.get("low"), len(s)),
                     "high": as_list(item.get("high"), len(s)), "env_steps": item.get("env_steps"),
                     "note": item.get("note", "")})
    return rows or None


def _fig_baselines(d: dict):
    rows = _baseline_rows(d)
    if not rows:
        return None
    tnames = [d["task_names"][t] for t in d["tasks"]]
    names, vals, lows, highs = [], [], [], []
    for r in rows:
        for k, v in enumerate(r["success"]):
            tn = tnames[k] if len(r["success"]) == len(tnames) else (f"#{k}" if len(r["success"]) > 1 else "")
            names.append(_mpl(f"{r['name']} | {tn}" if tn else r["name"]))
            vals.append(v)
            lows.append(r["low"][k] if k < len(r["low"]) and np.isfinite(r["low"][k]) else v)
            highs.append(r["high"][k] if k < len(r["high"]) and np.isfinite(r["high"][k]) else v)
    inputs = {"names": names, "v": vals, "lo": lows, "hi": highs}

    def draw():
        fig = Figure(figsize=(7, 1.0 + 0.3 * len(names)), constrained_layout=True)
        F.draw_bar_table(fig.add_subplot(), names, vals, lows, highs, title="success per task (95% CI)")
        return fig
    return inputs, draw


def _fig_transfer_map(d: dict):
    tm = d["transfer_map"]
    if not isinstance(tm, dict) or not all(k in tm for k in ("xs", "ys", "success")):
        return None
    xs, ys = np.asarray(tm["xs"], float), np.asarray(tm["ys"], float)
    s = np.asarray(tm["success"], float)
    if s.shape != (ys.size, xs.size):
        return None
    trained = np.array([p.sensor.bias for p in d["cfg"].pretrain_profiles], float)
    inputs = {"xs": xs, "ys": ys, "s": s, "trained": trained}

    def draw():
        fig = Figure(figsize=(6, 5), constrained_layout=True)
        ax = fig.add_subplot()
        out = F.draw_transfer_map(ax, xs, ys, s, trained, title="transfer success vs sensor bias")
        fig.colorbar(out["mesh"], ax=ax, label="success rate")
        return fig
    return inputs, draw


def _fig_identification(d: dict):
    docs = [j for j in d["identification"] if isinstance(j, dict) and isinstance(j.get("curves"), dict)]
    if not docs:
        return None
    curves = {}
    for method in sorted({m for j in docs for m in j["curves"]}):
        per = []
        for j in docs:
            pts = j["curves"].get(method) or []
            s = np.array([float(p["env_steps"]) for p in pts])
            y = np.array([float(p["success"]) for p in pts])
            order = np.argsort(s, kind="stable")
            per.append((s[order], y[order]))
        st = _stack_curves(per)
        if st is not None:
            curves[_mpl(method)] = st
    if not curves:
        return None
    target = d["cfg"].learner.success_target
    inputs = {"curves": curves, "target": target}

    def draw():
        fig = Figure(figsize=(6, 4), constrained_layout=True)
        ax = fig.add_subplot()
        F.draw_identification(ax, curves, target=target)
        ax.set_title(_mpl(f"identifying {d['transfer_hw']} (all tasks)"))
        return fig
    return inputs, draw


def figure_specs(d: dict) -> dict[str, tuple[Any, Callable[[], Figure]]]:
    """file name -> (inputs to hash, draw function); only figures whose inputs exist."""
    cfg, agg = d["cfg"], d["agg"]
    specs: dict[str, Any] = {}
    specs["fig2_pretrain_trajectories.png"] = _fig_trajectories(d, "pretrain")
    tm, ts = d["task_emb"]
    specs["fig3_task_embedding.png"] = _fig_embedding(
        tm, ts, [f"{t}: {cfg.tasks[t].name}" for t in d["tasks"]], "task embedding z_t")
    hm, hs = d["hw_emb"]
    specs["fig4_sensor_embedding.png"] = _fig_embedding(hm, hs, d["hardware"], "sensor embedding z_e")
    thw = d["transfer_hw"]
    specs["fig5_transfer_trajectories.png"] = _fig_trajectories(d, f"transfer_{thw}",
                                                                highlight=(cfg.transfer.task,))
    r0 = d["results"][0]
    if isinstance(r0, dict) and "z_e" in r0:
        std = r0.get("z_e_std") or [0.0, 0.0]
        specs["fig6_sensor_embedding_transfer.png"] = _fig_embedding(
            hm, hs, d["hardware"], f"sensor embedding with new z_e ({thw})",
            extra=[(r0["z_e"], std, f"{thw} (new)")])
    specs["learning_curves.png"] = _fig_learning_curves(d)
    tn = [d["task_names"][t] for t in d["tasks"]]
    pre = agg["pretrain"]
    specs["success_pretrain.png"] = _fig_heatmap(
        pre["rate"], pre["low"], pre["high"], tn, d["hardware"], "pretraining success (rows: tasks)",
        (1.8 + 1.5 * len(d["hardware"]), 1.4 + 0.8 * len(tn)))
    if "transfer" in agg:
        tr = agg["transfer"]
        T = lambda m: np.asarray(m, float).T  # noqa: E731  (T, 1) -> (1, T): hardware x tasks
        specs["success_transfer.png"] = _fig_heatmap(
            T(tr["rate"]), T(tr["low"]), T(tr["high"]), [tr["hardware"]], tn,
            f"success under {tr['hardware']} (trained on task {tr['trained_task']})",
            (1.8 + 1.5 * len(tn), 2.6))
    specs["baselines.png"] = _fig_baselines(d)
    specs["transfer_map.png"] = _fig_transfer_map(d)
    specs["identification.png"] = _fig_identification(d)
    return {k: v for k, v in specs.items() if v is not None}


def _hashes(report_dir: Path) -> dict[str, str]:
    found = _read_json(report_dir / FIGURES_DIR / HASHES)
    return found if isinstance(found, dict) else {}


def render_figures(run_dir: Path, d: dict, reuse_from: Sequence[Path] = ()) -> tuple[list[str], list[str]]:
    """Write the figures whose inputs changed; returns (figure names present, names redrawn).
    A figure that another report folder in ``reuse_from`` already drew from the same inputs
    (same input hash, drawing code included) is copied from there instead of redrawn."""
    fdir = run_dir / FIGURES_DIR
    old = _hashes(run_dir)
    others: list[tuple[Path, dict[str, str]]] | None = None  # read on the first figure to redraw
    new, present, drawn = {}, [], []
    for name, (inputs, draw) in figure_specs(d).items():
        h = input_hash(inputs)
        if old.get(name) != h or not (fdir / name).is_file():
            if others is None:
                others = [(Path(r) / FIGURES_DIR, _hashes(Path(r))) for r in reuse_from]
            src = next((o / name for o, hashes in others if hashes.get(name) == h and (o / name).is_file()), None)
            if src is not None:
                png = src.read_bytes()
                atomic_write(fdir / name, lambda fh: fh.write(png))
            else:
                F.save(draw(), fdir / name)
                drawn.append(name)
        new[name] = h
        present.append(name)
    if new != old:
        write_json(fdir / HASHES, new)
    return present, drawn


# ----------------------------------------------------------------------------- summary
def summary_rows(d: dict) -> list[dict[str, Any]]:
    """One row per (hardware, task): pretraining cells, then the transferred profile."""
    agg, cfg = d["agg"], d["cfg"]
    cells = d["cells0"]
    rows = []
    pre = agg["pretrain"]
    for j, h in enumerate(d["hardware"]):
        for i, t in enumerate(d["tasks"]):
            rows.append({"stage": "pretrain", "hardware": h, "task_id": t, "task": cfg.tasks[t].name,
                         "success": pre["rate"][i][j], "low": pre["low"][i][j], "high": pre["high"][i][j],
                         "trained": True, "n_seeds": len(d["seed_dirs"]),
                         "episodes_per_seed": int(cells["pretrain_success"].shape[-1])})
    if "transfer" in agg:
        tr = agg["transfer"]
        key = f"transfer_{tr['hardware']}_success"
        n_ep = int(cells[key].shape[-1]) if key in cells else None
        for i, t in enumerate(d["tasks"]):
            rows.append({"stage": "transfer", "hardware": tr["hardware"], "task_id": t, "task": cfg.tasks[t].name,
                         "success": tr["rate"][i][0], "low": tr["low"][i][0], "high": tr["high"][i][0],
                         "trained": t == tr["trained_task"], "n_seeds": len(d["seed_dirs"]),
                         "episodes_per_seed": n_ep})
    return rows


def build_report(run_dir: Path, reuse_figures_from: Sequence[Path] = ()) -> Path:
    """Write index.html, figures/*.png, summary.json and summary.csv; return the index path.
    ``reuse_figures_from``: report folders whose identical figures are copied, not redrawn
    (a sweep's aggregate report takes the first-seed figures from that seed's own run)."""
    run_dir = Path(run_dir)
    d = collect(run_dir)
    present, _ = render_figures(run_dir, d, reuse_figures_from)
    rows = summary_rows(d)
    agg, cfg = d["agg"], d["cfg"]
    write_json(run_dir / "summary.json", {
        "config": cfg.name, "config_hash": cfg.hash(), "seeds": d["seeds"], "target": agg["target"],
        "claims": agg["claims"], "cells": rows, "transfer": {k: v for k, v in agg.get("transfer", {}).items()}})
    write_csv(run_dir / "summary.csv", rows)
    page = render_page(d, rows, [(f"{FIGURES_DIR}/{n}", FIGURES[n]) for n in FIGURES if n in present],
                       {"packages": package_versions(), "git_commit": git_commit()})
    return write_text(run_dir / "index.html", page)

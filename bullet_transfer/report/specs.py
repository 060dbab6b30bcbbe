"""The report's figures as specs: for each PNG, the inputs it is drawn from and a draw closure
(the rollout animation, a GIF rendered by PyBullet, writes its own file: report/animation.py).

:func:`figure_specs` gives ``file name -> FigureSpec`` for the figures whose inputs exist in
the run; :func:`input_hash` fingerprints a spec's inputs together with the drawing code, so
that a figure is redrawn exactly when what it shows could have changed.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from bullet_transfer.learn import metrics
from bullet_transfer.learn.metrics import train_success_column
from bullet_transfer.pipeline.layout import PRETRAIN_PREFIX, cells_key, transfer_prefix
from bullet_transfer.report import animation
from bullet_transfer.report import figures as F
from bullet_transfer.report.collect import ReportData
from bullet_transfer.report.figure_names import FIGURES, PER_PROFILE, figure_captions, per_profile_name

__all__ = ["FIGURES", "PER_PROFILE", "FigureSpec", "figure_captions", "figure_specs", "input_hash"]

# metrics.csv columns written outside learn/metrics.py's column helpers (the row counter and
# the evaluation screen of learn/stopping.py), with the label of their curve.
ENV_STEPS_COLUMN = metrics.ENV_STEPS
SUMMARY_CURVES = ((metrics.TRAIN_SUCCESS_MEAN, "train mean"), (metrics.EVAL_SUCCESS_MIN, "eval min (worst cell)"),
                  (metrics.EVAL_SUCCESS_MEAN, "eval mean"))


@dataclass(frozen=True)
class FigureSpec:
    """``inputs``: everything the figure shows (hashed); ``draw``: makes the figure from them;
    ``write``: writes the file itself instead (a figure that is not a matplotlib PNG)."""

    inputs: Any
    draw: Callable[[], Figure] | None
    write: Callable[[Path], Any] | None = None


# ----------------------------------------------------------------------------- input hash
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


# ----------------------------------------------------------------------------- inputs
def _mpl_label(s: Any) -> str:
    """A label from a config for matplotlib: '$' would start mathtext."""
    return str(s).replace("$", r"\$")


def _column_floats(rows: list[dict[str, str]], column: str) -> np.ndarray:
    """One metrics.csv column as floats; NaN where empty or not a number."""
    out = []
    for r in rows:
        v = r.get(column, "")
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


def _paths(arr: np.ndarray) -> list[np.ndarray]:
    """(k, steps, 2) NaN-padded -> list of finite (n, 2) paths."""
    out = []
    for p in np.asarray(arr, float):
        p = p[np.all(np.isfinite(p), axis=1)]
        if len(p):
            out.append(p)
    return out


# ----------------------------------------------------------------------------- specs
def _trajectories(data: ReportData, prefix: str, highlight=()) -> FigureSpec | None:
    cells = data.first_seed_cells
    if cells_key(prefix, "true_paths") not in cells:
        return None
    cfg = data.cfg
    tasks = [int(t) for t in cells[cells_key(prefix, "tasks")]]
    hws = [str(h) for h in cells[cells_key(prefix, "hardware")]]
    true, obs = cells[cells_key(prefix, "true_paths")], cells.get(cells_key(prefix, "observed_paths"))
    trajs, observed = {}, {}
    for i, t in enumerate(tasks):
        for j, h in enumerate(hws):
            trajs[(t, h)] = _paths(true[i, j])
            if obs is not None:
                observed[(t, h)] = _paths(obs[i, j])
    goals = {t: tuple(cfg.tasks[t].goal) for t in tasks}
    radius = max(cfg.tasks[t].success_radius for t in tasks)
    task_labels = {t: _mpl_label(f"{t}: {cfg.tasks[t].name}") for t in tasks}
    hw_labels = {h: _mpl_label(h) for h in hws}
    inputs = {"true": true, "obs": obs, "tasks": tasks, "hws": hws, "goals": goals, "radius": radius,
              "labels": [task_labels, hw_labels], "highlight": list(highlight)}

    def draw():
        return F.trajectory_grid(trajs, goals, task_labels, hw_labels, highlight_tasks=highlight,
                                 observed=observed or None, success_radius=radius)
    return FigureSpec(inputs, draw)


def _embedding(means, stds, labels, title, extra=()) -> FigureSpec:
    labels = [_mpl_label(x) for x in labels]
    extra = [(np.asarray(m, float), np.asarray(s, float), _mpl_label(lab)) for m, s, lab in extra]
    inputs = {"means": means, "stds": stds, "labels": labels, "extra": extra, "title": title}

    def draw():
        fig = Figure(figsize=(5, 4.5), constrained_layout=True)
        F.draw_embedding(fig.add_subplot(), means, stds, labels, extra=extra, title=title)
        return fig
    return FigureSpec(inputs, draw)


def _summary_curves(metrics) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Mean train success and the evaluation screen, per seed stacked: label -> (steps, ys)."""
    out = {}
    for col, label in SUMMARY_CURVES:
        per = []
        for m in metrics:
            if not m or col not in m[0]:
                continue
            s, y = _column_floats(m, ENV_STEPS_COLUMN), _column_floats(m, col)
            ok = np.isfinite(y) & np.isfinite(s)
            per.append((s[ok], y[ok]))
        st = _stack_curves(per) if per else None
        if st is not None:
            out[label] = st
    return out


def _learning_curves(data: ReportData) -> FigureSpec | None:
    if not any(data.metrics):
        return None
    cfg = data.cfg
    curves = {}
    for i, t in enumerate(data.tasks):
        for j, h in enumerate(data.hardware):
            col = train_success_column(i, j)
            st = _stack_curves([(_column_floats(m, ENV_STEPS_COLUMN), _column_floats(m, col)) for m in data.metrics
                               if m and col in m[0]])
            if st is not None:
                curves[_mpl_label(f"{cfg.tasks[t].name} | {h}")] = st
    summary = _summary_curves(data.metrics)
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
    return FigureSpec(inputs, draw)


def _heatmap(matrix, low, high, rows, cols, title, size) -> FigureSpec:
    rows, cols = [_mpl_label(r) for r in rows], [_mpl_label(c) for c in cols]
    inputs = {"m": np.asarray(matrix, float), "lo": np.asarray(low, float), "hi": np.asarray(high, float),
              "rows": rows, "cols": cols, "title": title}

    def draw():
        fig = Figure(figsize=size, constrained_layout=True)
        ax = fig.add_subplot()
        out = F.draw_success_heatmap(ax, matrix, rows, cols, low=low, high=high, title=title)
        fig.colorbar(out["image"], ax=ax, label="success rate")
        return fig
    return FigureSpec(inputs, draw)


def _success_heatmaps(data: ReportData) -> dict[str, FigureSpec]:
    task_labels, pre = data.task_labels, data.results.pretrain.success
    out = {"success_pretrain.png": _heatmap(
        pre.rate, pre.low, pre.high, task_labels, data.hardware, "pretraining success (rows: tasks)",
        (1.8 + 1.5 * len(data.hardware), 1.4 + 0.8 * len(task_labels)))}
    tr = data.results.transfer
    if tr is not None:
        def hw_by_task(m):  # (T, 1) -> (1, T): hardware x tasks
            return np.asarray(m, float).T
        out["success_transfer.png"] = _heatmap(
            hw_by_task(tr.success.rate), hw_by_task(tr.success.low), hw_by_task(tr.success.high), [tr.hardware],
            task_labels, f"success under {tr.hardware} (trained on task {tr.trained_task})",
            (1.8 + 1.5 * len(task_labels), 2.6))
    return out


def _baselines(data: ReportData) -> FigureSpec | None:
    if not data.baselines:
        return None
    task_labels = data.task_labels
    names, vals, lows, highs = [], [], [], []
    for r in data.baselines:
        for k, v in enumerate(r.success):
            # One value per task: label by task; several of another count: by index; one: none.
            tn = task_labels[k] if len(r.success) == len(task_labels) else (f"#{k}" if len(r.success) > 1 else "")
            names.append(_mpl_label(f"{r.name} | {tn}" if tn else r.name))
            vals.append(v)
            lows.append(r.low[k] if k < len(r.low) and np.isfinite(r.low[k]) else v)
            highs.append(r.high[k] if k < len(r.high) and np.isfinite(r.high[k]) else v)
    inputs = {"names": names, "v": vals, "lo": lows, "hi": highs}

    def draw():
        fig = Figure(figsize=(7, 1.0 + 0.3 * len(names)), constrained_layout=True)
        F.draw_bar_table(fig.add_subplot(), names, vals, lows, highs, title="success per task (95% CI)")
        return fig
    return FigureSpec(inputs, draw)


def _transfer_map(data: ReportData, doc: Any, mode: str) -> FigureSpec | None:
    """One transfer mode's map: task 0 after transfer, mean zero-shot success, env steps."""
    if not isinstance(doc, dict) or not all(k in doc for k in ("xs", "ys", "success")):
        return None
    xs, ys = np.asarray(doc["xs"], float), np.asarray(doc["ys"], float)
    panels = [("success", "mean zero-shot success (other tasks)", 1.0)]
    if "trained_task_success" in doc and "transfer_env_steps" in doc:
        steps = np.asarray(doc["transfer_env_steps"], float) / 1000.0
        panels = [("trained_task_success", f"task {data.cfg.transfer.task} after transfer", 1.0), *panels,
                  ("transfer_env_steps", "env steps on the robot (thousands)", float(max(steps.max(), 1.0)))]
    values = {key: np.asarray(doc[key], float) / (1000.0 if key == "transfer_env_steps" else 1.0)
              for key, _, _ in panels}
    if any(v.shape != (ys.size, xs.size) for v in values.values()):
        return None
    trained = np.array([p.sensor.bias for p in data.cfg.pretrain_profiles], float)
    inputs = {"xs": xs, "ys": ys, "values": values, "trained": trained, "mode": mode}

    def draw():
        fig = Figure(figsize=(6 * len(panels), 5), constrained_layout=True)
        for ax, (key, title, vmax) in zip(fig.subplots(1, len(panels), squeeze=False)[0], panels):
            out = F.draw_transfer_map(ax, xs, ys, values[key], trained, title=f"{mode}: {title}", vmax=vmax)
            fig.colorbar(out["mesh"], ax=ax)
        return fig
    return FigureSpec(inputs, draw)


def _method_curves(docs: list[dict]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """method -> (env steps, success per seed) over the seeds' identification files. A method
    with one point per seed (online first episode, the p_rho transfer) is placed at the seeds'
    mean env steps, since its steps differ from seed to seed."""
    curves = {}
    for method in sorted({m for j in docs for m in j["curves"]}):
        per = []
        for j in docs:
            pts = j["curves"].get(method) or []
            s = np.array([float(p["env_steps"]) for p in pts])
            y = np.array([float(p["success"]) for p in pts])
            order = np.argsort(s, kind="stable")
            per.append((s[order], y[order]))
        if per and all(len(s) == 1 for s, _ in per):
            st = (np.array([np.mean([s[0] for s, _ in per])]), np.array([[y[0]] for _, y in per]))
        else:
            st = _stack_curves(per)
        if st is not None:
            curves[_mpl_label(method)] = st
    return curves


def _identification(data: ReportData) -> FigureSpec | None:
    """Success on every task vs env steps on the new robot, one panel per new profile: q
    pooling, CEM, online identification and the p_rho transfer on the same axes."""
    panels = {}
    for hw, seeds_docs in data.identification.items():
        docs = [j for j in seeds_docs if isinstance(j, dict) and isinstance(j.get("curves"), dict)]
        curves = _method_curves(docs) if docs else {}
        if curves:
            panels[hw] = curves
    if not panels:
        return None
    target = data.cfg.claim_target
    inputs = {"panels": panels, "target": target}

    def draw():
        fig = Figure(figsize=(6 * min(len(panels), 3), 4 * -(-len(panels) // 3)), constrained_layout=True)
        axes = fig.subplots(-(-len(panels) // 3), min(len(panels), 3), squeeze=False).ravel()
        for ax, (hw, curves) in zip(axes, panels.items()):
            F.draw_identification(ax, curves, target=target)
            ax.set_title(_mpl_label(f"identifying {hw} (all tasks)"))
        for ax in axes[len(panels):]:
            ax.set_visible(False)
        return fig
    return FigureSpec(inputs, draw)


def _sensor_embedding_transfer(data: ReportData) -> FigureSpec | None:
    """Fig. 6: the first seed's new z_e among the pretrained sensor embeddings."""
    first = data.transfer_results[0]
    if not (isinstance(first, dict) and "z_e" in first):
        return None
    std = first.get("z_e_std") or [0.0, 0.0]
    hw = data.hw_embedding
    return _embedding(hw.mean, hw.std, data.hardware, f"sensor embedding with new z_e ({data.transfer_hw})",
                      extra=[(first["z_e"], std, f"{data.transfer_hw} (new)")])


def _rollout_animation(data: ReportData) -> FigureSpec | None:
    """The GIF of a few rollouts per new profile (simulated and rendered only when redrawn)."""
    first = data.seed_dirs[0]
    inputs = animation.animation_inputs(first, data.cfg)
    if inputs is None:
        return None
    return FigureSpec(inputs, None, write=lambda path: animation.write_animation(first, path))


def figure_specs(data: ReportData) -> dict[str, FigureSpec]:
    """file name -> spec, only for the figures whose inputs exist."""
    cfg = data.cfg
    task, hw = data.task_embedding, data.hw_embedding
    specs: dict[str, FigureSpec | None] = {
        "fig2_pretrain_trajectories.png": _trajectories(data, PRETRAIN_PREFIX),
        "fig3_task_embedding.png": _embedding(task.mean, task.std, [f"{t}: {cfg.tasks[t].name}" for t in data.tasks],
                                              "task embedding z_t"),
        "fig4_sensor_embedding.png": _embedding(hw.mean, hw.std, data.hardware, "sensor embedding z_e"),
        "fig5_transfer_trajectories.png": _trajectories(data, transfer_prefix(data.transfer_hw),
                                                        highlight=(cfg.transfer.task,)),
        **{per_profile_name("fig5_transfer_trajectories.png", h): _trajectories(data, transfer_prefix(h),
                                                                               highlight=(cfg.transfer.task,))
           for h in cfg.transfer.also_hardware},
        "rollouts_new_hardware.gif": _rollout_animation(data),
        "fig6_sensor_embedding_transfer.png": _sensor_embedding_transfer(data),
        "learning_curves.png": _learning_curves(data),
        **_success_heatmaps(data),
        "baselines.png": _baselines(data),
        "transfer_map.png": _transfer_map(data, data.transfer_map, f"adapter {cfg.transfer.adapter}"),
        "transfer_map_paper.png": _transfer_map(data, data.transfer_map_paper, "adapter none (the paper)"),
        "transfer_map_finetune.png": _transfer_map(data, data.transfer_map_finetune, "fine-tune everything"),
        "identification.png": _identification(data),
    }
    return {k: v for k, v in specs.items() if v is not None}

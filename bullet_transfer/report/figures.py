"""Figure primitives for the paper's plots (trajectories, embeddings, curves, heatmaps).

Every ``draw_*`` function draws on an axes it is given and returns a dict of the artists
it created (``{"lines": [...], ...}``), so callers can compose panels freely and tests can
count what was drawn. ``trajectory_grid`` builds a whole figure; ``save`` writes it.
Figures are built with ``matplotlib.figure.Figure`` (not pyplot) so long experiment runs
do not accumulate figures in pyplot's global registry, and importing this module selects no
backend: a bare Figure renders its PNG through Agg whatever the user's backend is.
"""

from __future__ import annotations

import os
import sys
from typing import Mapping, Sequence

import matplotlib
import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Ellipse

from bullet_transfer.core.io import atomic_write

__all__ = [
    "save",
    "draw_trajectory_cell",
    "trajectory_grid",
    "draw_embedding",
    "project_embedding",
    "draw_learning_curves",
    "draw_success_heatmap",
    "draw_transfer_map",
    "draw_identification",
    "draw_bar_table",
]

HIGHLIGHT_COLOR = "crimson"
EXTRA_COLOR = "darkorange"


def _color(i: int):
    return matplotlib.colormaps["tab10"](i % 10)


def save(fig: Figure, path: str | os.PathLike) -> str:
    """Write ``fig`` as PNG atomically (see ``bullet_transfer.io.atomic_write``), close it."""
    try:
        atomic_write(path, lambda fh: fig.savefig(fh, format="png"))
    finally:
        # A bare Figure renders through Agg by itself (no backend to select, none changed);
        # a pyplot figure is also released from pyplot's registry.
        pyplot = sys.modules.get("matplotlib.pyplot")
        if pyplot is not None:
            pyplot.close(fig)
    return os.fspath(path)


# ----------------------------------------------------------------------------- trajectories
def draw_trajectory_cell(
    ax,
    trajectories: Sequence[np.ndarray],
    goal,
    start=(0.0, 0.0),
    title: str = "",
    observed: Sequence[np.ndarray] | None = None,
    success_radius: float | None = None,
) -> dict:
    """True (x, y) paths as lines, goal point (+ success circle), start marker, optional
    faint scatter of the (biased) observed positions. One line per trajectory."""
    out = {"paths": [], "goal": [], "start": [], "radius": [], "observed": []}
    for i, traj in enumerate(trajectories):
        traj = np.asarray(traj, dtype=float).reshape(-1, 2)
        (line,) = ax.plot(traj[:, 0], traj[:, 1], color=_color(i), lw=1.2, alpha=0.9)
        out["paths"].append(line)
    for i, obs in enumerate(observed or ()):
        obs = np.asarray(obs, dtype=float).reshape(-1, 2)
        out["observed"].append(ax.scatter(obs[:, 0], obs[:, 1], s=4, color=_color(i), alpha=0.25))
    gx, gy = float(goal[0]), float(goal[1])
    out["goal"].append(ax.scatter([gx], [gy], s=60, marker="*", color="gold", edgecolor="k", zorder=5))
    out["start"].append(ax.scatter([start[0]], [start[1]], s=40, marker="s", color="k", zorder=5))
    if success_radius is not None:
        circ = Circle((gx, gy), success_radius, fill=False, ls="--", color="gray")
        ax.add_patch(circ)
        out["radius"].append(circ)
    # Patches (the circle) are ignored by autoscale; include them in the limits by hand.
    pts = [np.asarray(t, float).reshape(-1, 2) for t in trajectories]
    pts += [np.asarray(o, float).reshape(-1, 2) for o in (observed or ())]
    r = success_radius or 0.0
    pts += [np.array([[gx - r, gy - r], [gx + r, gy + r], [start[0], start[1]]])]
    allp = np.vstack(pts)
    _set_limits(ax, allp.min(axis=0), allp.max(axis=0))
    ax.set_aspect("equal", adjustable="box")
    ax.set_title(title, fontsize=9)
    return out


def trajectory_grid(
    trajectories: Mapping[tuple, Sequence[np.ndarray]],
    goals: Mapping,
    task_labels: Mapping,
    hw_labels: Mapping,
    highlight_tasks=(),
    observed: Mapping[tuple, Sequence[np.ndarray]] | None = None,
    success_radius: float | None = None,
    cell_size: float = 2.4,
) -> Figure:
    """Rows = hardware ids (hw_labels order), columns = task ids (task_labels order).
    Cells of ``highlight_tasks`` (e.g. the task trained on during transfer) get a
    coloured frame and a "(trained)" title mark."""
    tasks, hws = list(task_labels), list(hw_labels)
    fig = Figure(figsize=(cell_size * len(tasks), cell_size * len(hws)), constrained_layout=True)
    axes = fig.subplots(len(hws), len(tasks), squeeze=False)
    highlight = set(highlight_tasks)
    for r, hw in enumerate(hws):
        for c, task in enumerate(tasks):
            ax = axes[r, c]
            title = f"{task_labels[task]} | {hw_labels[hw]}"
            if task in highlight:
                title += " (trained)"
            draw_trajectory_cell(
                ax,
                trajectories.get((task, hw), []),
                goals[task],
                title=title,
                observed=(observed or {}).get((task, hw)),
                success_radius=success_radius,
            )
            if task in highlight:
                for spine in ax.spines.values():
                    spine.set_edgecolor(HIGHLIGHT_COLOR)
                    spine.set_linewidth(2.5)
                ax.title.set_color(HIGHLIGHT_COLOR)
    return fig


# ----------------------------------------------------------------------------- embeddings
def project_embedding(means, stds, extra=()) -> tuple[np.ndarray, np.ndarray, list, bool]:
    """Gaussian embeddings of any dimension as 2-D ones, for drawing.

    2-D: unchanged. 1-D: a zero second axis. More: the first two principal axes of ``means``
    (centred); a diagonal Gaussian with stds s projects onto a unit axis v with std
    sqrt(sum v_i^2 s_i^2). ``extra`` entries are projected on the same axes. Returns means,
    stds, extra and whether a projection was made."""
    means, stds = np.atleast_2d(np.asarray(means, float)), np.atleast_2d(np.asarray(stds, float))
    if means.shape != stds.shape:
        raise ValueError("means and stds must have the same shape (K, dim)")
    dim = means.shape[1]
    if dim == 2:
        return means, stds, list(extra), False
    if dim < 2:
        pad = lambda a: np.concatenate([np.atleast_2d(a), np.zeros((len(np.atleast_2d(a)), 2 - dim))], 1)  # noqa: E731
        return pad(means), pad(stds), [(pad(m)[0], pad(s)[0], lab) for m, s, lab in extra], False
    centre = means.mean(0)
    _, _, vt = np.linalg.svd(means - centre, full_matrices=False)
    axes = vt[:2].T  # (dim, 2)
    proj = lambda m: (np.asarray(m, float) - centre) @ axes  # noqa: E731
    proj_std = lambda s: np.sqrt((np.asarray(s, float) ** 2) @ axes ** 2)  # noqa: E731
    return proj(means), proj_std(stds), [(proj(m), proj_std(s), lab) for m, s, lab in extra], True


def draw_embedding(ax, means, stds, labels: Sequence[str], extra=(), title: str = "") -> dict:
    """Gaussian embeddings: a point per id + an axis-aligned ±1 std ellipse (width 2*std_x,
    height 2*std_y); more than 2 dimensions are drawn on their first two principal axes
    (:func:`project_embedding`). ``extra`` = [(mean, std, label)] drawn hatched in a distinct
    colour (e.g. the inferred embedding of a new sensor setting)."""
    means, stds, extra, projected = project_embedding(means, stds, extra)
    if len(labels) != len(means):
        raise ValueError("means, stds and labels must describe the same K ids")
    out = {"ellipses": [], "points": [], "labels": []}
    items = [(m, s, lab, _color(i), None) for i, (m, s, lab) in enumerate(zip(means, stds, labels))]
    items += [(np.asarray(m, float), np.asarray(s, float), lab, EXTRA_COLOR, "//") for m, s, lab in extra]
    for m, s, lab, col, hatch in items:
        ell = Ellipse(tuple(m), 2 * s[0], 2 * s[1], facecolor=col, edgecolor=col,
                      alpha=0.35 if hatch is None else 0.6, hatch=hatch, fill=hatch is None)
        ax.add_patch(ell)
        out["ellipses"].append(ell)
        out["points"].append(ax.scatter([m[0]], [m[1]], color=col, s=18, zorder=3,
                                        marker="o" if hatch is None else "D"))
        out["labels"].append(ax.annotate(lab, tuple(m), xytext=(3, 3),
                                         textcoords="offset points", fontsize=8))
    if items:
        # Autoscale ignores patches, so set the limits from the ellipse extents explicitly.
        lo = np.min([m - np.abs(s) for m, s, *_ in items], axis=0)
        hi = np.max([m + np.abs(s) for m, s, *_ in items], axis=0)
        _set_limits(ax, lo, hi)
    ax.set_xlabel("principal axis 1" if projected else "dim 1")
    ax.set_ylabel("principal axis 2" if projected else "dim 2")
    ax.set_title(title)
    return out


# ----------------------------------------------------------------------------- curves
def _mean_band(y, band: str):
    y = np.atleast_2d(np.asarray(y, dtype=float))
    mean = y.mean(axis=0)
    if y.shape[0] == 1:
        return mean, None, None
    if band == "std":
        sd = y.std(axis=0)
        return mean, mean - sd, mean + sd
    return mean, y.min(axis=0), y.max(axis=0)


def _draw_curves(ax, curves, target, band):
    out = {"lines": [], "bands": [], "target": []}
    for i, (label, (steps, success)) in enumerate(curves.items()):
        steps = np.asarray(steps, dtype=float)
        mean, lo, hi = _mean_band(success, band)
        # a curve of one point (e.g. the p_rho transfer's cost and success) needs a marker to show
        (line,) = ax.plot(steps, mean, color=_color(i), label=label, marker="o" if steps.size == 1 else None)
        out["lines"].append(line)
        if lo is not None and steps.size == 1:
            out["bands"].append(ax.errorbar(steps, mean, yerr=[mean - lo, hi - mean], color=_color(i), capsize=3))
        elif lo is not None:
            out["bands"].append(ax.fill_between(steps, lo, hi, color=_color(i), alpha=0.2, lw=0))
    if target is not None:
        out["target"].append(ax.axhline(target, ls="--", color="k", lw=1, label="target"))
    ax.set_ylim(-0.02, 1.02)
    ax.set_ylabel("success rate")
    if out["lines"]:
        # Past the paper grid's 16 cells one column of labels is taller than the axes (the
        # mixed4 grid's 28 collapsed the layout): two columns in a smaller font.
        many = len(out["lines"]) > 16
        ax.legend(fontsize=6 if many else 8, ncol=2 if many else 1)
    return out


def draw_learning_curves(ax, curves: Mapping, target: float | None = None, band: str = "minmax") -> dict:
    """One mean-over-seeds line per label with a seed band ("minmax" or "std");
    ``curves[label] = (env_steps (n,), success (n_seeds, n) or (n,))``."""
    if band not in ("minmax", "std"):
        raise ValueError(f"band must be 'minmax' or 'std', got {band!r}")
    out = _draw_curves(ax, curves, target, band)
    ax.set_xlabel("environment steps")
    return out


def draw_identification(ax, curves: Mapping, target: float | None = None, band: str = "minmax") -> dict:
    """Success vs probe env steps for identifying a new sensor's embedding; log-x when the
    step range spans more than 100x (symlog if it includes 0)."""
    out = _draw_curves(ax, curves, target, band)
    steps = np.concatenate([np.asarray(s, dtype=float).ravel() for s, _ in curves.values()]) \
        if curves else np.array([])
    pos = steps[steps > 0]
    if pos.size and pos.max() / pos.min() > 100:
        if np.any(steps <= 0):
            ax.set_xscale("symlog", linthresh=pos.min())
        else:
            ax.set_xscale("log")
    ax.set_xlabel("environment steps on the new robot")
    return out


# ----------------------------------------------------------------------------- heatmaps
def _annotate(ax, x, y, value, low=None, high=None):
    if not np.isfinite(value):
        txt = "n/a"
    else:
        txt = f"{value:.2f}"
        if low is not None and high is not None:
            txt += f"\n[{low:.2f}, {high:.2f}]"
    # Dark text on the bright end of viridis, white elsewhere, for legibility.
    color = "black" if np.isfinite(value) and value > 0.6 else "white"
    return ax.text(x, y, txt, ha="center", va="center", fontsize=7, color=color)


def draw_success_heatmap(ax, matrix, row_labels, col_labels, low=None, high=None, title="") -> dict:
    """Success-rate matrix (R, C) on a fixed [0, 1] colour scale; one annotation per cell
    ("0.97" plus "[0.95, 0.99]" when CI bounds are given). Returns the image for a colorbar."""
    m = np.asarray(matrix, dtype=float)
    if m.ndim != 2 or m.shape != (len(row_labels), len(col_labels)):
        raise ValueError(f"matrix shape {m.shape} does not match labels "
                         f"({len(row_labels)}, {len(col_labels)})")
    lo = None if low is None else np.asarray(low, dtype=float)
    hi = None if high is None else np.asarray(high, dtype=float)
    img = ax.imshow(m, vmin=0.0, vmax=1.0, cmap="viridis", aspect="auto")
    texts = [_annotate(ax, c, r, m[r, c],
                       None if lo is None else lo[r, c], None if hi is None else hi[r, c])
             for r in range(m.shape[0]) for c in range(m.shape[1])]
    ax.set_xticks(range(len(col_labels)), [str(c) for c in col_labels], rotation=30, ha="right")
    ax.set_yticks(range(len(row_labels)), [str(r) for r in row_labels])
    ax.set_title(title)
    return {"image": img, "texts": texts}


def _edges(centers: np.ndarray) -> np.ndarray:
    """Cell edges from (possibly uneven) cell centres, so each cell is centred on its value."""
    if centers.size == 1:
        return np.array([centers[0] - 0.5, centers[0] + 0.5])
    mid = (centers[1:] + centers[:-1]) / 2
    return np.concatenate([[2 * centers[0] - mid[0]], mid, [2 * centers[-1] - mid[-1]]])


def draw_transfer_map(ax, xs, ys, success, trained_points=None, title: str = "", vmax: float = 1.0) -> dict:
    """Transfer success over a grid of sensor biases (x = mu_x, y = mu_y); cells are
    centred on the grid values; pretrained sensor biases marked with crosses. ``vmax``: the
    colour scale's top (1 for success rates; e.g. the largest env-step count in thousands)."""
    xs, ys = np.asarray(xs, dtype=float), np.asarray(ys, dtype=float)
    s = np.asarray(success, dtype=float)
    if s.shape != (ys.size, xs.size):
        raise ValueError(f"success must have shape (ny, nx) = {(ys.size, xs.size)}, got {s.shape}")
    mesh = ax.pcolormesh(_edges(xs), _edges(ys), s, vmin=0.0, vmax=vmax, cmap="viridis")
    texts = [_annotate(ax, x, y, s[j, i]) for j, y in enumerate(ys) for i, x in enumerate(xs)]
    trained = []
    if trained_points is not None and len(trained_points):
        tp = np.asarray(trained_points, dtype=float).reshape(-1, 2)
        trained.append(ax.scatter(tp[:, 0], tp[:, 1], marker="X", s=80, color=HIGHLIGHT_COLOR,
                                  edgecolor="white", zorder=4, label="pretrained biases"))
        ax.legend(loc="upper right", fontsize=7)
    ax.set_xlabel(r"bias $\mu_x$")
    ax.set_ylabel(r"bias $\mu_y$")
    ax.set_title(title)
    return {"mesh": mesh, "texts": texts, "trained": trained}


# ----------------------------------------------------------------------------- baselines
def draw_bar_table(ax, names: Sequence[str], values, low, high, title: str = "") -> dict:
    """Horizontal bars (first name on top) with asymmetric CI error bars and value labels."""
    v, lo, hi = (np.asarray(a, dtype=float).ravel() for a in (values, low, high))
    if not (len(names) == v.size == lo.size == hi.size):
        raise ValueError("names, values, low and high must have the same length")
    y = np.arange(v.size)
    # Clip so a CI that does not bracket its point estimate cannot make a negative error bar.
    xerr = np.vstack([np.clip(v - lo, 0, None), np.clip(hi - v, 0, None)])
    bars = ax.barh(y, v, xerr=xerr, color=[_color(i) for i in y], capsize=3, alpha=0.85)
    texts = [ax.text(hi[i] + 0.01, i, f"{v[i]:.2f}", va="center", fontsize=8) for i in y]
    ax.set_yticks(y, list(names))
    ax.invert_yaxis()
    ax.set_xlim(0, max(1.0, float(np.max(hi)) + 0.15) if v.size else 1.0)
    ax.set_title(title)
    return {"bars": list(bars.patches), "errorbar": bars.errorbar, "texts": texts}


# ----------------------------------------------------------------------------- helpers
def _set_limits(ax, lo, hi, pad: float = 0.08):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    span = np.where(hi - lo > 0, hi - lo, 1.0)  # degenerate extent -> unit window
    ax.set_xlim(lo[0] - pad * span[0], hi[0] + pad * span[0])
    ax.set_ylim(lo[1] - pad * span[1], hi[1] + pad * span[1])

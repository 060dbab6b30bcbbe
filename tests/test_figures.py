import os
import subprocess
import sys

import numpy as np
import pytest
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Ellipse

from bullet_transfer.report import figures as F


@pytest.fixture
def ax():
    fig = Figure(figsize=(3, 3))
    return fig.add_subplot()


def _traj(rng, goal, T=20):
    t = np.linspace(0, 1, T + 1)[:, None]
    return t * np.asarray(goal) + rng.normal(0, 0.05, size=(T + 1, 2))


def test_import_selects_no_backend_and_draws_headless(tmp_path):
    """Importing the report's figure code leaves the user's backend alone and still writes PNGs."""
    code = ("import matplotlib; matplotlib.use('svg'); import bullet_transfer.report.figures as F; "
            "from matplotlib.figure import Figure; f = Figure(); f.add_subplot().plot([0, 1]); "
            f"F.save(f, {str(tmp_path / 'x.png')!r}); print(matplotlib.get_backend())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "svg"
    assert (tmp_path / "x.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_trajectory_cell_counts(ax):
    rng = np.random.default_rng(0)
    goal = (1.0, 2.0)
    trajs = [_traj(rng, goal) for _ in range(3)]
    obs = [t + 0.3 for t in trajs]
    out = F.draw_trajectory_cell(ax, trajs, goal, title="t", observed=obs, success_radius=0.5)
    assert len(out["paths"]) == 3 and len(ax.lines) == 3
    assert len(out["observed"]) == 3
    assert len(out["goal"]) == 1 and len(out["start"]) == 1
    circles = [p for p in ax.patches if isinstance(p, Circle)]
    assert len(circles) == 1 and circles[0].radius == 0.5
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    assert x0 <= 0.5 and x1 >= 1.5 and y0 <= 0 and y1 >= 2.5  # circle + start inside
    assert ax.get_title() == "t"


def test_trajectory_cell_minimal(ax):
    out = F.draw_trajectory_cell(ax, [], (0.0, 0.0), title="")
    assert out["paths"] == [] and out["radius"] == [] and out["observed"] == []


def test_trajectory_grid_layout_and_highlight():
    rng = np.random.default_rng(1)
    goals = {0: (1, 0), 1: (0, 1), 2: (-1, 0)}
    hws = {"a": "hw A", "b": "hw B"}
    trajs = {(t, h): [_traj(rng, g) for _ in range(2)] for t, g in goals.items() for h in hws}
    del trajs[(2, "b")]  # a missing cell is drawn empty, not an error
    fig = F.trajectory_grid(trajs, goals, {0: "T0", 1: "T1", 2: "T2"}, hws, highlight_tasks={1})
    axes = fig.axes
    assert len(axes) == 2 * 3
    n_lines = [len(a.lines) for a in axes]
    assert n_lines == [2, 2, 2, 2, 2, 0]
    marked = [a for a in axes if "(trained)" in a.get_title()]
    assert [a.get_title() for a in marked] == ["T1 | hw A (trained)", "T1 | hw B (trained)"]
    for a in marked:
        assert a.spines["left"].get_linewidth() == 2.5
    assert axes[0].get_title() == "T0 | hw A"


def test_embedding_ellipses_and_limits(ax):
    means = np.array([[0.0, 0.0], [3.0, 1.0], [-2.0, 4.0], [1.0, -5.0]])
    stds = np.array([[0.5, 0.2], [1.0, 2.0], [0.1, 0.1], [2.0, 0.5]])
    extra = [(np.array([6.0, 6.0]), np.array([1.5, 1.0]), "new")]
    out = F.draw_embedding(ax, means, stds, ["a", "b", "c", "d"], extra=extra, title="z_e")
    ells = [p for p in ax.patches if isinstance(p, Ellipse)]
    assert len(ells) == len(out["ellipses"]) == 4 + 1
    assert len(out["points"]) == 5 and len(out["labels"]) == 5
    for e, s in zip(ells[:4], stds):
        assert (e.width, e.height) == pytest.approx((2 * s[0], 2 * s[1]))
    assert ells[-1].get_hatch() == "//"
    assert ells[-1].get_edgecolor() != ells[0].get_edgecolor()
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    for e in ells:
        cx, cy = e.center
        assert x0 <= cx - e.width / 2 and cx + e.width / 2 <= x1
        assert y0 <= cy - e.height / 2 and cy + e.height / 2 <= y1
    assert [t.get_text() for t in out["labels"]] == ["a", "b", "c", "d", "new"]


def test_embedding_of_three_dimensions_is_drawn_on_its_principal_axes(ax):
    # Points spread along x and z only: the projection keeps their pairwise distances.
    means = np.array([[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [0.0, 0.0, 2.0], [4.0, 0.0, 2.0]])
    stds = np.full((4, 3), 0.3)
    extra = [(np.array([2.0, 0.0, 1.0]), np.array([0.1, 0.5, 0.1]), "new")]
    m2, s2, ex2, projected = F.project_embedding(means, stds, extra)
    assert projected and m2.shape == (4, 2) and s2.shape == (4, 2)
    d3 = np.linalg.norm(means[:, None] - means[None], axis=-1)
    d2 = np.linalg.norm(m2[:, None] - m2[None], axis=-1)
    assert np.allclose(d2, d3)
    assert np.allclose(s2, 0.3)  # an isotropic std stays itself on any unit axis
    assert np.allclose(ex2[0][0], 0.0, atol=1e-9)  # the centre of the four points
    out = F.draw_embedding(ax, means, stds, ["a", "b", "c", "d"], extra=extra)
    assert len(out["ellipses"]) == 5 and ax.get_xlabel() == "principal axis 1"


def test_embedding_rejects_mismatch(ax):
    with pytest.raises(ValueError):
        F.draw_embedding(ax, np.zeros((2, 2)), np.ones((3, 2)), ["a", "b"])


def test_learning_curves(ax):
    steps = np.linspace(0, 1e5, 11)
    rng = np.random.default_rng(2)
    curves = {f"m{i}": (steps, rng.uniform(size=(3, 11))) for i in range(4)}
    curves["single"] = (steps, rng.uniform(size=11))
    out = F.draw_learning_curves(ax, curves, target=0.9)
    assert len(out["lines"]) == 5
    assert len(out["bands"]) == 4  # a single seed has no band
    assert len(out["target"]) == 1 and out["target"][0].get_linestyle() == "--"
    assert len(ax.lines) == 5 + 1
    assert len([c for c in ax.collections if isinstance(c, PolyCollection)]) == 4
    np.testing.assert_allclose(out["lines"][0].get_ydata(), curves["m0"][1].mean(axis=0))


def test_learning_curves_of_a_28_cell_grid_keep_the_layout(tmp_path):
    """The report's learning-curve figure (11 x 4 in, constrained layout) with the mixed4 grid's 28
    cells: one legend column of 28 labels collapsed the axes (a matplotlib warning, an unreadable
    figure); past 16 the legend takes two columns."""
    import warnings

    steps = np.linspace(0, 1e5, 11)
    curves = {f"task {t} | diff{h}": (steps, np.full((3, 11), 0.5)) for t in range(4) for h in range(7)}
    fig = Figure(figsize=(11, 4), constrained_layout=True)
    a1, a2 = fig.subplots(1, 2)
    F.draw_learning_curves(a1, curves, target=0.9)
    F.draw_learning_curves(a2, dict(list(curves.items())[:3]), target=0.9)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # "constrained_layout not applied because axes sizes collapsed"
        fig.savefig(tmp_path / "curves.png")
    assert len(a1.get_legend().get_texts()) == 28 + 1  # every cell and the target


def test_learning_curves_std_band_and_no_target(ax):
    steps = np.arange(5.0)
    out = F.draw_learning_curves(ax, {"a": (steps, np.ones((2, 5)))}, target=None, band="std")
    assert out["target"] == [] and len(out["lines"]) == 1
    with pytest.raises(ValueError):
        F.draw_learning_curves(ax, {}, band="bogus")


def test_success_heatmap_annotations(ax):
    m = np.array([[0.97, 0.5, 0.1], [0.0, 1.0, 0.33]])
    out = F.draw_success_heatmap(ax, m, ["r0", "r1"], ["c0", "c1", "c2"], title="h")
    assert len(out["texts"]) == 2 * 3 == len(ax.texts)
    assert out["texts"][0].get_text() == "0.97"
    assert out["image"].get_clim() == (0.0, 1.0)


def test_success_heatmap_with_ci(ax):
    m = np.full((2, 2), 0.97)
    out = F.draw_success_heatmap(ax, m, ["a", "b"], ["c", "d"], low=m - 0.02, high=m + 0.02)
    assert len(out["texts"]) == 4
    assert out["texts"][0].get_text() == "0.97\n[0.95, 0.99]"
    with pytest.raises(ValueError):
        F.draw_success_heatmap(ax, m, ["a"], ["c", "d"])


def test_transfer_map(ax):
    xs = np.linspace(-1, 1, 5)
    ys = np.linspace(-0.5, 0.5, 3)
    s = np.random.default_rng(3).uniform(size=(3, 5))
    out = F.draw_transfer_map(ax, xs, ys, s, trained_points=[[0.5, 0.0], [-0.5, 0.25]])
    assert len(out["texts"]) == 15
    assert len(out["trained"]) == 1 and out["trained"][0].get_offsets().shape == (2, 2)
    # Cells centred on grid values: extents go half a cell beyond the outer centres.
    assert ax.get_xlim() == pytest.approx((-1.25, 1.25))
    assert ax.get_ylim() == pytest.approx((-0.75, 0.75))
    # Annotation for cell (row j, col i) sits at (xs[i], ys[j]).
    assert out["texts"][6].get_position() == pytest.approx((xs[1], ys[1]))
    with pytest.raises(ValueError):
        F.draw_transfer_map(ax, xs, ys, s.T)


def test_identification_logx():
    fig = Figure()
    a1, a2, a3 = fig.subplots(1, 3)
    wide = np.array([100.0, 1e3, 1e4, 1e5])
    out = F.draw_identification(a1, {"ours": (wide, np.array([0.1, 0.5, 0.8, 0.9])),
                                     "base": (wide, np.full((3, 4), 0.2))}, target=0.8)
    assert a1.get_xscale() == "log" and len(out["lines"]) == 2 and len(out["target"]) == 1
    F.draw_identification(a2, {"ours": (np.array([10.0, 50.0, 200.0]), np.ones(3))})
    assert a2.get_xscale() == "linear"
    F.draw_identification(a3, {"ours": (np.array([0.0, 10.0, 1e4]), np.ones(3))})
    assert a3.get_xscale() == "symlog"


def test_bar_table(ax):
    names = ["ours", "finetune", "scratch"]
    v = np.array([0.9, 0.6, 0.2])
    out = F.draw_bar_table(ax, names, v, v - 0.05, v + 0.1, title="baselines")
    assert len(out["bars"]) == 3 and len(out["texts"]) == 3
    assert [b.get_width() for b in out["bars"]] == pytest.approx(v.tolist())
    assert [t.get_text() for t in ax.get_yticklabels()] == names
    assert ax.get_ylim()[0] > ax.get_ylim()[1]  # first name on top
    with pytest.raises(ValueError):
        F.draw_bar_table(ax, names, v[:2], v[:2], v[:2])


def test_save_png_atomic(tmp_path):
    fig = Figure(figsize=(2, 2))
    F.draw_success_heatmap(fig.add_subplot(), np.eye(2), ["a", "b"], ["c", "d"])
    target = tmp_path / "sub" / "heat.png"
    assert F.save(fig, target) == str(target)
    with open(target, "rb") as fh:
        assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    assert os.listdir(target.parent) == ["heat.png"]  # no temp file left behind


def test_save_closes_pyplot_figure_and_cleans_up_on_error(tmp_path):
    import matplotlib.pyplot as plt

    fig = plt.figure()
    F.save(fig, tmp_path / "a.png")
    assert not plt.fignum_exists(fig.number)

    class Boom(Figure):
        def savefig(self, *a, **k):
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        F.save(Boom(), tmp_path / "b.png")
    assert sorted(os.listdir(tmp_path)) == ["a.png"]


def test_grid_renders_and_saves(tmp_path):
    rng = np.random.default_rng(4)
    goals = {0: (1, 1), 1: (-1, 1)}
    trajs = {(t, h): [_traj(rng, g, T=10)] for t, g in goals.items() for h in (0, 1)}
    fig = F.trajectory_grid(trajs, goals, {0: "A", 1: "B"}, {0: "h0", 1: "h1"},
                            highlight_tasks={0}, success_radius=0.2)
    path = F.save(fig, tmp_path / "grid.png")
    assert os.path.getsize(path) > 1000

"""Build the HTML report of a run folder from its artifacts (no training; one short simulation).

``build_report(run_dir)`` writes::

    run_dir/index.html          summary of claims, figures, tables, config and provenance
    run_dir/figures/*.png       one PNG per figure (see FIGURES; Fig. 5 once per new profile)
    run_dir/figures/rollouts_new_hardware.gif  a few rollouts per new profile, simulated and rendered
                                by PyBullet (report/animation.py: the report's one simulation)
    run_dir/figures/.hashes.json  input hash per PNG; a PNG whose inputs are unchanged and that
                                  decodes completely is not redrawn
    run_dir/summary.json, summary.csv  per-cell success with CIs (pretraining grid + every new profile);
                                summary.json also claims, transfer, identification and ``links`` to the
                                optional artifacts (layout: report/summary.schema.json, ``schema_version``)

Every file is written atomically. Optional artifacts (``baselines/summary.json``,
``transfer_map/summary.json``, ``run.json``, identification curves) get their section only
when present; otherwise the page says "not run".

The steps live in their own modules: ``collect`` (artifacts -> ReportData), ``specs`` (figure
inputs, drawing, input hashes), ``summary`` (summary.json / .csv), ``html`` (the page).
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import Future, wait
from pathlib import Path
from urllib.parse import quote

from bullet_transfer.core.io import atomic_write, write_json, write_text
from bullet_transfer.core.processes import running_helper
from bullet_transfer.pipeline.layout import RunFolder
from bullet_transfer.pipeline.provenance import git_commit, package_versions
from bullet_transfer.pipeline.validate import image_intact
from bullet_transfer.report import figures as F
from bullet_transfer.report.collect import ReportData, collect, read_json
from bullet_transfer.report.figure_cache import FigureCache
from bullet_transfer.report.html import render_page
from bullet_transfer.report.specs import FIGURES, FigureSpec, figure_captions, figure_specs, input_hash
from bullet_transfer.report.summary import summary_rows, write_summary

__all__ = ["build_report", "FIGURES", "collect", "render_figures"]


def _figure_hashes(run: RunFolder) -> dict[str, str]:
    found = read_json(run.figure_hashes)
    return found if isinstance(found, dict) else {}


def render_figures(run_dir: Path, data: ReportData, reuse_from: Sequence[Path] = ()) -> tuple[list[str], list[str]]:
    """Write the figures whose inputs changed; returns (figure names present, names redrawn).
    A figure that another report folder in ``reuse_from`` already drew from the same inputs
    (same input hash, drawing code included) is copied from there instead of redrawn, and so
    is one the figure cache holds ($BULLET_TRANSFER_FIGURE_CACHE, report/figure_cache.py)."""
    run = RunFolder(run_dir)
    cache = FigureCache.from_env()
    old = _figure_hashes(run)
    specs = figure_specs(data)
    others: list[tuple[RunFolder, dict[str, str]]] | None = None  # read on the first figure to redraw
    new, drawn = {}, []
    for name, spec in specs.items():
        h = new[name] = input_hash(spec.inputs)
        target = run.figures_dir / name
        if old.get(name) != h or not target.is_file() or not image_intact(target):
            if others is None:
                others = [(other, _figure_hashes(other)) for other in map(RunFolder, reuse_from)]
            src = next((o.figures_dir / name for o, hashes in others
                        if hashes.get(name) == h and (o.figures_dir / name).is_file()), None)
            found = src.read_bytes() if src is not None else cache.fetch(name, h)
            if found is not None:
                atomic_write(target, lambda fh: fh.write(found))
            else:
                drawn.append(name)
    aside = _draw_aside(run.path, drawn)
    try:
        for name in drawn[1 if aside is not None else 0:]:
            _draw(specs[name], run.figures_dir / name)
    finally:
        if aside is not None:  # never left writing after an error here, nor hiding that error
            wait([aside])
    if aside is not None:
        aside.result()  # what failed there
    for name in drawn:
        cache.store(name, new[name], run.figures_dir / name)
    if new != old:
        write_json(run.figure_hashes, new)
    return list(specs), drawn


def _draw(spec: FigureSpec, target: Path) -> None:
    if spec.write is not None:
        spec.write(target)
    else:
        F.save(spec.draw(), target)


def _draw_aside(run_dir: Path, names: list[str]) -> Future | None:
    """The first figure of ``names`` drawn in the helper process, when it is up and there is more
    than one to draw: the first is the grid of every pretraining cell's trajectories (Fig. 2), a
    third of a fresh report's drawing time, while this process draws the rest."""
    helper = running_helper()
    if helper is None or len(names) < 2:
        return None
    return helper.submit(draw_figures, str(run_dir), names[:1])


def draw_figures(run_dir: str, names: list[str]) -> None:
    """Draw the named figures of a run folder from its artifacts (in the helper process; the same
    inputs as the caller's, as the folder's artifacts do not change while its report is built)."""
    run = RunFolder(Path(run_dir))
    specs = figure_specs(collect(run.path))
    for name in names:
        _draw(specs[name], run.figures_dir / name)


def build_report(run_dir: Path, reuse_figures_from: Sequence[Path] = ()) -> Path:
    """Write index.html, figures/*.png, summary.json and summary.csv; return the index path.
    ``reuse_figures_from``: report folders whose identical figures are copied, not redrawn
    (a sweep's aggregate report takes the first-seed figures from that seed's own run)."""
    run = RunFolder(run_dir)
    data = collect(run.path)
    present, _ = render_figures(run.path, data, reuse_figures_from)
    rows = summary_rows(data)
    write_summary(run, data, rows)
    captions = figure_captions(data.cfg)  # FIGURES, with a Fig. 5 per new profile
    figures = [(f"{RunFolder.FIGURES}/{quote(n)}", captions[n]) for n in captions if n in present]
    page = render_page(data, figures, {"packages": package_versions(), "git_commit": git_commit()}, cells=rows)
    return write_text(run.index, page)

"""A bench's outputs: ``summary.csv`` (one row per scenario, method, seed and task),
``summary.json`` (the same rows, the table, the family aggregates; layout:
``bench/summary.schema.json``, versioned by ``schema_version``), three figures and
``index.html``: the scenario x method table (best per row in bold, cells below 0.95 in red),
per family and split the IQM with CIs and performance profiles, and success against env steps
on the new robot for every method on one axis."""

from __future__ import annotations

import html
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from bullet_transfer.bench.results import PROFILE_TAUS, TARGET, family_aggregates, load_records, rows, table
from bullet_transfer.bench.suite import BenchMethod, Suite
from bullet_transfer.core.io import write_csv, write_json, write_text
from bullet_transfer.pipeline.provenance import cpu_model, git_state, package_versions
from bullet_transfer.report.figures import _color, draw_bar_table, save

SCHEMA_VERSION = 1  # summary.json's schema_version (bench/summary.schema.json)
SCHEMA_FILE = "summary.schema.json"
CSV_COLUMNS = ("scenario", "family", "split", "grid", "method", "seed", "task", "task_name", "successes",
               "episodes", "success", "ci_low", "ci_high", "env_steps", "grad_steps", "wall_seconds", "error")
FIGURES = {"iqm": "figures/bench_iqm.png", "profiles": "figures/bench_profiles.png",
           "steps": "figures/bench_success_vs_env_steps.png"}


def validate_bench_summary(doc: Any) -> None:
    """Raise ``jsonschema.ValidationError`` when a loaded bench summary.json does not fit its schema."""
    import json
    from importlib.resources import files

    from jsonschema import Draft202012Validator

    schema = json.loads(files("bullet_transfer.bench").joinpath(SCHEMA_FILE).read_text(encoding="utf-8"))
    Draft202012Validator.check_schema(schema)
    Draft202012Validator(schema).validate(doc)


def _iqm_figure(families: list[dict[str, Any]], path: Path) -> None:
    n = max(1, len(families))
    fig = Figure(figsize=(5.0 * min(n, 3), 3.2 * ((n + 2) // 3)))
    for i, fam in enumerate(families):
        ax = fig.add_subplot((n + 2) // 3, min(n, 3), i + 1)
        names = list(fam["methods"])
        vals = [fam["methods"][m] for m in names]
        draw_bar_table(ax, names, [v["iqm"] for v in vals], [v["iqm_low"] for v in vals],
                       [v["iqm_high"] for v in vals], title=f"{fam['family']} ({fam['split']}): IQM")
        ax.axvline(TARGET, color="crimson", lw=0.8, ls="--")
    fig.tight_layout()
    save(fig, path)


def _profile_figure(families: list[dict[str, Any]], methods: Sequence[str], path: Path) -> None:
    n = max(1, len(families))
    fig = Figure(figsize=(4.2 * min(n, 4), 3.2 * ((n + 3) // 4)))
    for i, fam in enumerate(families):
        ax = fig.add_subplot((n + 3) // 4, min(n, 4), i + 1)
        for m, v in fam["methods"].items():
            ax.plot(PROFILE_TAUS, v["profile"], color=_color(list(methods).index(m)), label=m, lw=1.2)
        ax.set_title(f"{fam['family']} ({fam['split']})", fontsize=9)
        ax.set_xlabel("success threshold tau", fontsize=8)
        ax.set_ylabel("fraction of runs > tau", fontsize=8)
        ax.set_ylim(-0.02, 1.02)
    fig.tight_layout(rect=(0, 0, 0.86, 1))
    handles = {h.get_label(): h for ax in fig.axes for h in ax.get_lines()}  # one legend for every panel
    fig.legend(list(handles.values()), list(handles), loc="center right", fontsize=8)
    save(fig, path)


def _steps_figure(cells: list[dict[str, Any]], methods: Sequence[str], path: Path) -> None:
    fig = Figure(figsize=(9, 4.5))
    ax = fig.add_subplot(1, 1, 1)
    for i, m in enumerate(methods):
        pts = [(max(1.0, c["cells"][m]["env_steps"]), c["cells"][m]["success"]) for c in cells
               if m in c["cells"] and "success" in c["cells"][m]]
        if not pts:
            continue
        x, y = np.array(pts).T
        ax.scatter(x, y, s=10, alpha=0.35, color=_color(i))
        ax.errorbar([np.median(x)], [y.mean()], yerr=[[y.mean() - y.min()], [y.max() - y.mean()]], fmt="o",
                    color=_color(i), ms=7, capsize=3, label=f"{m} (mean over scenarios)")
    ax.set_xscale("log")
    ax.axhline(TARGET, color="crimson", lw=0.8, ls="--")
    ax.set_xlabel("env steps on the new robot (median over seeds; 1 = none)")
    ax.set_ylabel("success, every task pooled")
    ax.set_title("Success vs env steps on the new robot (small: one scenario)", fontsize=10)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    save(fig, path)


def _cell_html(c: dict[str, Any] | None) -> str:
    if c is None:
        return '<td class="na">not run</td>'
    if "error" in c:
        return f'<td class="err" title="{html.escape(c["error"])}">failed</td>'
    cls = " ".join(x for x in ("low" if c["success"] < TARGET else "", "best" if c["best"] else "") if x)
    return (f'<td class="{cls}">{c["success"]:.3f}<br><small>[{c["ci_low"]:.3f}, {c["ci_high"]:.3f}] '
            f'{c["env_steps"]:,.0f} st</small></td>')


def _html(suite: Suite, methods: Sequence[str], seeds: Sequence[int], cells, families, prov) -> str:
    head = "".join(f"<th>{html.escape(m)}</th>" for m in methods)
    body = "".join(
        f'<tr><td title="{html.escape("; ".join(r["beyond"]))}">{html.escape(r["scenario"])}</td>'
        f'<td>{html.escape(r["family"])}</td><td>{r["split"][:6]}</td><td>{html.escape(r["grid"])}</td>'
        + "".join(_cell_html(r["cells"].get(m)) for m in methods) + "</tr>" for r in cells)
    fam_rows = "".join(
        f"<tr><td>{html.escape(f['family'])}</td><td>{f['split']}</td><td>{len(f['scenarios'])}</td>"
        f"<td><b>{html.escape(f['winner'] or 'none')}</b></td>"
        + "".join(f"<td>{v['iqm']:.3f} [{v['iqm_low']:.3f}, {v['iqm_high']:.3f}]<br><small>{v['env_steps']:,.0f} st"
                  f"</small></td>" if (v := f["methods"].get(m)) else "<td class=na>-</td>" for m in methods)
        + "</tr>" for f in families)
    figs = "".join(f'<p><img src="{p}" alt="{k}" style="max-width:100%"></p>' for k, p in FIGURES.items())
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>bench {html.escape(suite.name)}</title>
<style>body{{font-family:sans-serif;margin:1.5em}} table{{border-collapse:collapse;font-size:12px}}
td,th{{border:1px solid #ccc;padding:3px 6px;text-align:center}} td.low{{color:#c00}} td.best{{font-weight:bold}}
td.err{{background:#fdd}} td.na{{color:#999}}</style></head><body>
<h1>Benchmark {html.escape(suite.name)} v{suite.version}</h1>
<p>Suite digest <code>{suite.digest}</code> ({html.escape(suite.source)}); seeds {list(seeds)}; {suite.episodes}
evaluation episodes per task, seed and cell. {html.escape(suite.description)}</p>
<h2>Success per scenario and method</h2>
<p>Every task pooled over seeds, with its 95% CI and the median env steps on the new robot. Bold: the best of
the row; red: below {TARGET}. Hover a scenario for why it is extrapolation.</p>
<table><tr><th>scenario</th><th>family</th><th>split</th><th>grid</th>{head}</tr>{body}</table>
<h2>Per family and split: IQM over seeds x (scenario, task), stratified-bootstrap 95% CI</h2>
<table><tr><th>family</th><th>split</th><th>scenarios</th><th>winner</th>{head}</tr>{fam_rows}</table>
{figs}
<h2>Provenance</h2><pre>{html.escape(str(prov))}</pre></body></html>"""


def write_bench_report(suite: Suite, out: Path, seeds: Sequence[int], methods: Sequence[BenchMethod],
                       scenarios: dict[str, dict], errors: dict[str, str]) -> dict[str, Any]:
    out = Path(out)
    records = load_records(scenarios, errors)
    table_rows = rows(suite, methods, seeds, records)
    cells = table(suite, methods, table_rows)
    families = family_aggregates(suite, methods, seeds, table_rows)
    names = [m.name for m in methods]
    prov = {"git": git_state(), "cpu": cpu_model(), "packages": package_versions()}
    summary = {"schema_version": SCHEMA_VERSION, "suite": suite.name, "version": suite.version,
               "suite_digest": suite.digest, "seeds": list(seeds), "episodes": suite.episodes,
               "methods": [m.to_dict() for m in methods], "target": TARGET,
               "scenarios": [{"name": s.name, "family": s.family, "split": s.split, "grid": s.grid,
                              "beyond": list(s.beyond), "robot": s.robot} for s in suite.scenarios],
               "rows": table_rows, "table": cells, "families": families, "provenance": prov}
    write_csv(out / "summary.csv", [{c: ("" if r[c] is None else r[c]) for c in CSV_COLUMNS} for r in table_rows])
    write_json(out / "summary.json", summary)
    _iqm_figure(families, out / FIGURES["iqm"])
    _profile_figure(families, names, out / FIGURES["profiles"])
    _steps_figure(cells, names, out / FIGURES["steps"])
    write_text(out / "index.html", _html(suite, names, seeds, cells, families, prov))
    return summary

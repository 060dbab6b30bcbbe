"""HTML page of the report: plain, self-contained HTML + CSS (no JavaScript, no external URLs).

:func:`render_page` lays out what it is given (the collected :class:`ReportData`, the figure
files, the report's provenance); it reads no file. Every string that comes from a config or
an artifact goes through :func:`esc`.
"""

from __future__ import annotations

import html
import json
import math
from typing import Any, Iterable, Sequence

from bullet_transfer.analysis.results import RunResults
from bullet_transfer.pipeline.provenance import describe_git
from bullet_transfer.report.collect import BaselineRow, ReportData

__all__ = ["esc", "render_page", "table"]

CSS = """
body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:0 auto;max-width:1200px;
padding:1em 2em;color:#222;background:#fff;line-height:1.4}
h1{font-size:1.6em;margin-bottom:.2em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
.sub{color:#666;margin-top:0}
.summary h2{margin-top:.2em}
.summary{border:2px solid #444;border-radius:6px;padding:.6em 1em;background:#f7f7f7}
.summary.allpass{border-color:#2a7a2a}.summary.somefail{border-color:#b22}
table{border-collapse:collapse;margin:.6em 0;font-size:.92em}
th,td{border:1px solid #ccc;padding:.25em .6em;text-align:left;vertical-align:top}
th{background:#eee}td.num{text-align:right;font-variant-numeric:tabular-nums}
.pass{color:#fff;background:#2a7a2a;font-weight:bold;padding:0 .4em;border-radius:3px}
.fail{color:#fff;background:#b22;font-weight:bold;padding:0 .4em;border-radius:3px}
figure{margin:1em 0;padding:.5em;border:1px solid #ddd;border-radius:4px;display:inline-block;vertical-align:top;max-width:100%}
figure img{max-width:100%;height:auto;display:block}figcaption{color:#444;font-size:.9em;margin-top:.3em}
pre{background:#f4f4f4;border:1px solid #ddd;padding:.6em;overflow:auto;max-height:30em;font-size:.85em}
.notrun{color:#888;font-style:italic}
.matrix td.trained{background:#eef3fb;font-weight:bold}.matrix td.below{color:#b22}
"""


def esc(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _num(v: Any, fmt: str = ".3f") -> str:
    if v is None:
        return "n/a"
    try:
        f = float(v)
    except (TypeError, ValueError):
        return esc(v)
    return "n/a" if not math.isfinite(f) else format(f, fmt)


def _ci(v, lo, hi) -> str:
    s = _num(v)
    if lo is not None and hi is not None:
        s += f" [{_num(lo)}, {_num(hi)}]"
    return s


def table(header: Sequence[str], rows: Iterable[Sequence[Any]], raw_cols: set[int] = frozenset(),
          num_cols: set[int] = frozenset()) -> str:
    """Cells are escaped, except columns in raw_cols (already-built HTML)."""
    out = ["<table><thead><tr>", *(f"<th>{esc(h)}</th>" for h in header), "</tr></thead><tbody>"]
    for r in rows:
        out.append("<tr>")
        for k, c in enumerate(r):
            cls = ' class="num"' if k in num_cols else ""
            out.append(f"<td{cls}>{c if k in raw_cols else esc(c)}</td>")
        out.append("</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def _mark(passed: bool) -> str:
    return '<span class="pass">PASS</span>' if passed else '<span class="fail">FAIL</span>'


def _not_run(what: str) -> str:
    return f'<p class="notrun">{esc(what)}: not run.</p>'


def _summary_box(results: RunResults) -> str:
    claims = results.claims
    ok = all(c.passed for c in claims)
    rows = [(_mark(c.passed), c.claim, _ci(c.value, c.low, c.high), c.detail) for c in claims]
    n_pass = sum(c.passed for c in claims)
    return (f'<section class="summary {"allpass" if ok else "somefail"}" id="summary"><h2>Summary of claims</h2>'
            f"<p>{n_pass} of {len(claims)} claims pass (success target {esc(_num(results.target, 'g'))}; "
            f"values with 95% CI).</p>"
            + table(["result", "claim", "measured [95% CI]", "detail"], rows, raw_cols={0}, num_cols={2})
            + "</section>")


def _profile_matrix(cells: Sequence[Any], target: Any, trained_task: int) -> str:
    """Success of every new profile (rows) on every task (columns) with its 95% CI, from
    summary.json's transfer cells; the trained task is marked, cells below the target are red."""
    rows = [c for c in cells if c.stage == "transfer"]
    if not rows:
        return ""  # the transfer tables below say so
    profiles = list(dict.fromkeys(c.hardware for c in rows))
    tasks = list(dict.fromkeys((c.task_id, c.task) for c in rows))
    by = {(c.hardware, c.task_id): c for c in rows}
    head = "".join(f"<th>{esc(f'task {t}: {name}')}{' (trained)' if t == trained_task else ''}</th>"
                   for t, name in tasks)
    body = []
    for hw in profiles:
        tds = []
        for t, _ in tasks:
            c = by.get((hw, t))
            if c is None:
                tds.append('<td class="num">n/a</td>')
                continue
            below = target is not None and math.isfinite(float(c.success)) and float(c.success) < float(target)
            cls = " ".join(["num", *(["trained"] if c.trained else []), *(["below"] if below else [])])
            mark = " &#9733;" if c.trained else ""
            tds.append(f'<td class="{cls}">{esc(_ci(c.success, c.low, c.high))}{mark}</td>')
        body.append(f"<tr><th>{esc(hw)}</th>{''.join(tds)}</tr>")
    n = max((c.n_seeds for c in rows), default=0)
    return (f'<section class="matrix" id="matrix"><h2>Success per new profile and task</h2>'
            f"<p>Rows: every new profile; columns: tasks. Success [95% CI] over {esc(n)} seed(s); "
            f"&#9733; the task the profile was trained on (the others zero-shot); red: below the target "
            f"{esc(_num(target, 'g'))}.</p>"
            f"<table><thead><tr><th>new profile</th>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"
            "</section>")


def _success_tables(data: ReportData) -> str:
    pre, tn = data.results.pretrain.success, data.task_labels
    rows = [[f"{t}: {tn[i]}"] + [_ci(*pre.cell(i, j)) for j in range(len(data.hardware))]
            for i, t in enumerate(data.tasks)]
    out = ["<h3>Pretraining success (rows: tasks, columns: hardware; 95% CI)</h3>",
           table(["task"] + list(data.hardware), rows, num_cols=set(range(1, len(data.hardware) + 1)))]
    tr = data.results.transfer
    if tr is not None:
        rows = [[f"{t}: {tn[i]}", "yes" if t == tr.trained_task else "zero-shot", _ci(*tr.success.cell(i, 0))]
                for i, t in enumerate(data.tasks)]
        out += [f"<h3>Success under the new hardware {esc(tr.hardware)} (95% CI)</h3>",
                table(["task", "trained", "success [95% CI]"], rows, num_cols={2})]
    else:
        out.append(_not_run("Transfer evaluation"))
    return "".join(out)


def _transfer_tables(data: ReportData) -> str:
    hws = data.hardware
    rows, drows = [], []
    for seed, res in zip(data.seeds, data.transfer_results):
        if not isinstance(res, dict):
            rows.append([seed, "missing", "", "", ""])
            continue
        rows.append([seed, res.get("env_steps", "n/a"), res.get("solved", "n/a"), res.get("iterations", "n/a"),
                     res.get("nearest_pretrained", "n/a")])
        dist = res.get("distance_to_pretrained") or {}
        z = res.get("z_e") or []
        drows.append([seed, ", ".join(_num(v) for v in z)] + [_num(dist.get(h)) for h in hws])
    if not any(isinstance(r, dict) for r in data.transfer_results):
        return _not_run(f"Transfer to {data.transfer_hw}")
    return (f"<h3>Transfer to {esc(data.transfer_hw)}: env steps per seed</h3>"
            + table(["seed", "env steps", "solved", "iterations", "nearest pretrained"], rows, num_cols={1, 3})
            + "<h3>Distance from z_e to each pretrained sensor mean, per seed</h3>"
            + table(["seed", "z_e"] + [f"to {h}" for h in hws], drows, num_cols=set(range(2, 2 + len(hws)))))


def _baselines_table(rows: list[BaselineRow] | None, task_names: list[str]) -> str:
    if not rows:
        return _not_run("Baselines")
    n = max(len(r.success) for r in rows)
    heads = task_names if n == len(task_names) else [f"#{k}" for k in range(n)]
    body = []
    for r in rows:
        cells = [_ci(r.success[k], r.low[k] if k < len(r.low) else None,
                     r.high[k] if k < len(r.high) else None) if k < len(r.success) else ""
                 for k in range(n)]
        body.append([r.name] + cells + [r.env_steps if r.env_steps is not None else "n/a", r.note])
    return table(["baseline"] + list(heads) + ["env steps", "note"], body, num_cols=set(range(1, n + 2)))


def _identification_table(data: ReportData) -> str:
    """Per new profile and method: success per task [95% CI] and env steps on the new robot."""
    results = data.results.identification
    if not results:
        return _not_run("Identification")
    tasks = results[0].tasks
    body = [[r.hardware, r.label or r.method]
            + [_ci(r.success[i], r.low[i], r.high[i]) for i in range(len(tasks))]
            + [", ".join(map(str, r.env_steps)), r.episodes] for r in results]
    return ("<h3>Identification without gradient training: success per task [95% CI]</h3>"
            + table(["new hardware", "method"] + [f"task {t}" for t in tasks]
                    + ["env steps on the robot (per seed)", "episodes per task"], body,
                    num_cols=set(range(2, 4 + len(tasks)))))


def _stages(run_json: Any) -> str:
    stages = run_json.get("stages") if isinstance(run_json, dict) else None
    if not isinstance(stages, dict) or not stages:
        return _not_run("Stage timing (run.json)")
    rows = []
    for name, info in stages.items():
        secs = info.get("seconds") if isinstance(info, dict) else info
        extra = {k: v for k, v in info.items() if k != "seconds"} if isinstance(info, dict) else {}
        rows.append([name, _num(secs, ".1f"), json.dumps(extra, sort_keys=True, default=str) if extra else ""])
    total = sum(float(i.get("seconds", 0) or 0) if isinstance(i, dict) else 0 for i in stages.values())
    rows.append(["total", _num(total, ".1f"), ""])
    return table(["stage", "wall seconds", "details"], rows, num_cols={1})


# Optional figures whose absence the page states (their stage was not run).
OPTIONAL_FIGURES = (("baselines.png", "Baselines"), ("transfer_map.png", "Transfer map"),
                    ("identification.png", "Identification curves"))


def _figures(figures: list[tuple[str, str]]) -> list[str]:
    parts = [f'<figure><img src="{esc(src)}" alt="{esc(caption)}"><figcaption>{esc(caption)}</figcaption></figure>'
             for src, caption in figures]
    names = {src.rsplit("/", 1)[-1] for src, _ in figures}
    return parts + [_not_run(what) for fname, what in OPTIONAL_FIGURES if fname not in names]


def _provenance(data: ReportData, report_provenance: dict) -> list[str]:
    cfg, run_prov = data.cfg, data.run_provenance or {}
    return ["<h2>Configuration and provenance</h2>",
            table(["item", "value"], [
                ["config name", cfg.name], ["config hash", cfg.hash()], ["config source", cfg.source],
                ["seeds", ", ".join(map(str, data.seeds))],
                ["git commit (report)", report_provenance.get("git_commit", "unknown")],
                ["git commit (run)", describe_git(run_prov)],
                ["platform (run)", run_prov.get("platform", "unknown")],
                # torch rounds differently per CPU type: a seed's numbers reproduce on this one
                ["CPU (run)", run_prov.get("cpu", "not recorded")]]),
            "<h3>Package versions (report / run)</h3>",
            table(["package", "report", "run"],
                  [[k, v, (run_prov.get("packages") or {}).get(k, "n/a")]
                   for k, v in report_provenance.get("packages", {}).items()]),
            "<h3>Wall time per stage</h3>", _stages(data.run_record),
            "<h3>Config</h3>",
            f"<pre>{esc(json.dumps(cfg.to_dict(), indent=2, sort_keys=False, default=list))}</pre>"]


def render_page(data: ReportData, figures: list[tuple[str, str]], report_provenance: dict,
                cells: Sequence[Any] = ()) -> str:
    """The whole page. ``figures``: (src relative to the page, caption) in page order;
    ``report_provenance``: ``git_commit`` and ``packages`` of the process building the report;
    ``cells``: summary.json's rows (report/summary.py ``SummaryRow``), whose transfer cells
    open the page as a profile x task matrix."""
    cfg = data.cfg
    title = f"bullet-transfer report: {cfg.name}"
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             '<meta name="viewport" content="width=device-width, initial-scale=1">',
             f"<title>{esc(title)}</title><style>{CSS}</style></head><body>",
             f"<h1>{esc(title)}</h1>",
             f'<p class="sub">config hash {esc(cfg.hash())} &middot; seeds {esc(", ".join(map(str, data.seeds)))}'
             f" &middot; new hardware {esc(data.transfer_hw)} trained on task {esc(cfg.transfer.task)}</p>",
             _profile_matrix(cells, data.results.target, cfg.transfer.task),
             _summary_box(data.results), "<h2>Figures</h2>", *_figures(figures),
             "<h2>Tables</h2>", _success_tables(data), _transfer_tables(data), _identification_table(data),
             "<h3>Baselines</h3>", _baselines_table(data.baselines, data.task_labels),
             "<p>Per-cell numbers: <a href=\"summary.csv\">summary.csv</a>, "
             "<a href=\"summary.json\">summary.json</a>.</p>",
             *_provenance(data, report_provenance), "</body></html>\n"]
    return "\n".join(parts)

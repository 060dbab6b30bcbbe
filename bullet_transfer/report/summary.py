"""The report's machine-readable files: summary.json and summary.csv.

One :class:`SummaryRow` per (hardware, task) cell: the pretraining grid, then every transferred
profile (the transfer target and each ``transfer.also_hardware``). summary.json adds the claims and the transfer section; its layout is what
downstream scripts read, so it is kept key for key.

Its layout is versioned (``schema_version``) and documented, key by key, in the JSON Schema
``summary.schema.json`` beside this module (:mod:`bullet_transfer.report.schema`). Results kept
in files of their own (baselines, transfer map, the per-seed identification files, a sweep's
per-run summaries) are linked from its ``links`` by paths relative to the summary's folder.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bullet_transfer.analysis.results import identification_section
from bullet_transfer.core.io import write_csv, write_json
from bullet_transfer.pipeline.layout import PRETRAIN_PREFIX, RunFolder, cells_key, transfer_prefix
from bullet_transfer.report.collect import ReportData
from bullet_transfer.report.schema import SCHEMA_VERSION

__all__ = ["SCHEMA_VERSION", "SummaryRow", "summary_document", "summary_links", "summary_rows", "write_summary"]


@dataclass(frozen=True)
class SummaryRow:
    """One cell; the field order is summary.csv's column order."""

    stage: str                              # pretrain | transfer | identification
    hardware: str
    task_id: int
    task: str
    success: float
    low: float
    high: float
    trained: bool                           # the cell was trained on (transfer: the trained task only)
    n_seeds: int
    episodes_per_seed: int | None           # None: the first seed has no such cells
    transfer_env_steps: float | None = None  # transfer rows: env steps on the new robot, mean over seeds
    nearest_pretrained: str | None = None   # transfer rows: the pretrained profile nearest in z_e (most seeds)
    method: str | None = None               # transfer rows: the adapter; identification rows: the identifier


def _episodes_per_seed(data: ReportData, prefix: str) -> int | None:
    key = cells_key(prefix, "success")
    cells = data.first_seed_cells
    return int(cells[key].shape[-1]) if key in cells else None


def primary_and_extra(res) -> list:
    """Every transferred profile's section: the transfer target first, then also_hardware."""
    return ([res.transfer] if res.transfer is not None else []) + list(res.transfer_extra)


def summary_rows(data: ReportData) -> list[SummaryRow]:
    """One row per (hardware, task): pretraining cells, then every transferred profile."""
    n_seeds, pre = len(data.seed_dirs), data.results.pretrain.success
    pre_episodes = _episodes_per_seed(data, PRETRAIN_PREFIX)
    rows = [SummaryRow(stage="pretrain", hardware=h, task_id=t, task=data.cfg.tasks[t].name, success=pre.rate[i][j],
                       low=pre.low[i][j], high=pre.high[i][j], trained=True, n_seeds=n_seeds,
                       episodes_per_seed=pre_episodes)
            for j, h in enumerate(data.hardware) for i, t in enumerate(data.tasks)]
    for tr in primary_and_extra(data.results):  # every new profile, not just the first
        episodes = _episodes_per_seed(data, transfer_prefix(tr.hardware))
        steps = sum(tr.env_steps) / len(tr.env_steps) if tr.env_steps else None
        nearest = max(sorted(set(tr.nearest)), key=tr.nearest.count) if tr.nearest else None
        rows += [SummaryRow(stage="transfer", hardware=tr.hardware, task_id=t, task=data.cfg.tasks[t].name,
                            success=tr.success.rate[i][0], low=tr.success.low[i][0], high=tr.success.high[i][0],
                            trained=t == tr.trained_task, n_seeds=n_seeds, episodes_per_seed=episodes,
                            transfer_env_steps=steps, nearest_pretrained=nearest, method=data.cfg.transfer.adapter)
                 for i, t in enumerate(data.tasks)]
    for r in data.results.identification:  # every identifier beside the adapter, success per task pooled
        rows += [SummaryRow(stage="identification", hardware=r.hardware, task_id=t, task=data.cfg.tasks[t].name,
                            success=r.success[i], low=r.low[i], high=r.high[i], trained=False, n_seeds=n_seeds,
                            episodes_per_seed=r.episodes // n_seeds, transfer_env_steps=sum(r.env_steps) / len(r.env_steps),
                            method=r.method)
                 for i, t in enumerate(r.tasks)]
    return rows


def _relative(path: Path, root: Path) -> str:
    """``path`` relative to ``root``, '/'-separated (lexically: a sweep's seed links stay links)."""
    return Path(os.path.relpath(path, root)).as_posix()


def summary_links(data: ReportData) -> dict[str, Any]:
    """summary.json's ``links``: each artifact kept in a file of its own that exists in this run
    folder, by its path relative to the folder (the schema documents every key)."""
    run, root = RunFolder(data.run_dir), Path(data.run_dir)
    links: dict[str, Any] = {}
    for key, path in (("baselines", run.baselines_summary), ("transfer_map", run.transfer_map_summary),
                      ("transfer_map_paper", run.transfer_map_paper),
                      ("transfer_map_finetune", run.transfer_map_finetune)):
        if path.is_file():
            links[key] = _relative(path, root)
    identified = dict.fromkeys(r.hardware for r in data.results.identification)  # profiles with pooled results
    if identified:
        links["identification"] = {hw: [_relative(sd.identification(hw), root) for sd in data.seed_dirs]
                                   for hw in identified}
    if run.sweep_record.is_file():  # a sweep's aggregate: the run behind each seed, with its own summary
        links["sweep"] = _relative(run.sweep_record, root)
        runs = []
        for seed in data.seeds:
            one = run.sweep_run(seed)
            if one.summary_json.is_file():
                runs.append({"seed": seed, "summary": _relative(one.summary_json, root),
                             **({"baselines": _relative(one.baselines_summary, root)}
                                if one.baselines_summary.is_file() else {})})
        links["runs"] = runs
    return links


def summary_document(data: ReportData, rows: list[SummaryRow]) -> dict[str, Any]:
    """The content of summary.json (layout: summary.schema.json, version ``SCHEMA_VERSION``)."""
    res, links = data.results, summary_links(data)
    return {"schema_version": SCHEMA_VERSION,
            "config": data.cfg.name, "config_hash": data.cfg.hash(), "seeds": res.seeds, "target": res.target,
            "claims": [dataclasses.asdict(c) for c in res.claims], "cells": [dataclasses.asdict(r) for r in rows],
            "transfer": res.transfer.to_dict() if res.transfer is not None else {},
            "transfer_profiles": {tr.hardware: tr.to_dict() for tr in primary_and_extra(res)},
            **({"identification": identification_section(res.identification)} if res.identification else {}),
            **({"links": links} if links else {})}


def write_summary(run: RunFolder, data: ReportData, rows: list[SummaryRow]) -> None:
    write_json(run.summary_json, summary_document(data, rows))
    write_csv(run.summary_csv, [dataclasses.asdict(r) for r in rows])

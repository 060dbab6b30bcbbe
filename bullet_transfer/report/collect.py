"""Read what the report shows from a run folder's artifacts into a typed :class:`ReportData`.

Every path comes from :mod:`bullet_transfer.pipeline.layout` (RunFolder / SeedFolder), every
cells.npz key from ``cells_key``/``transfer_prefix``, every metrics.csv column from
:mod:`bullet_transfer.learn.metrics`. Optional artifacts (baselines, transfer map, run record,
identification curves) are None where missing: their section then says "not run". Every
artifact of every seed folder, and run.json, is checked first (pipeline/validate.py): a damaged
or foreign one is an ArtifactError naming the file, never a section quietly left out.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bullet_transfer.analysis.aggregate import aggregate_run
from bullet_transfer.analysis.results import RunResults
from bullet_transfer.config import Config
from bullet_transfer.pipeline.artifacts import check_seed_outputs, load_seed_payload, seed_folders
from bullet_transfer.pipeline.layout import RunFolder, SeedFolder
from bullet_transfer.pipeline.validate import (Expect, read_cells, read_identification, read_metrics, read_run_record,
                                               read_transfer_result)
from bullet_transfer.pipeline.validate_run import read_baselines_summary, read_optional, read_transfer_map

__all__ = ["BaselineRow", "Embedding", "ReportData", "baseline_rows", "collect", "read_json"]

MetricsRows = list[dict[str, str]]


@dataclass(frozen=True)
class Embedding:
    """Means and stds of one embedding table, (ids, dims) each."""

    mean: np.ndarray
    std: np.ndarray


@dataclass(frozen=True)
class BaselineRow:
    """One baseline of baselines/summary.json, normalised: success/low/high are lists (one
    entry per task, or a single entry), NaN where the file has no value."""

    name: str
    success: list[float]
    low: list[float]
    high: list[float]
    env_steps: Any
    note: Any


@dataclass(frozen=True)
class ReportData:
    """Everything the report's figures, tables and summary files are made from."""

    run_dir: Path
    cfg: Config
    results: RunResults
    seed_dirs: list[SeedFolder]
    tasks: list[int]                        # task ids of the pretraining grid, in order
    hardware: list[str]                     # pretraining profiles, in order
    transfer_hw: str                        # the config's transfer target
    task_names: dict[int, str]
    task_embedding: Embedding               # first seed
    hw_embedding: Embedding                 # first seed
    first_seed_cells: dict[str, np.ndarray]  # the first seed's cells.npz
    transfer_results: list[Any]             # transfer/<transfer_hw>/result.json per seed (None: missing)
    metrics: list[MetricsRows]              # metrics.csv per seed ([]: missing)
    identification: dict[str, list[Any]]    # new profile -> identification/<hw>.json per seed
    baselines: list[BaselineRow] | None
    transfer_map: Any                       # transfer_map/summary.json
    transfer_map_paper: Any                 # transfer_map/paper.json (beside another adapter's map)
    transfer_map_finetune: Any              # transfer_map/finetune.json (transfer_map.compare_finetune)
    run_record: Any                         # run.json
    run_provenance: dict | None             # provenance the run stored with its artifacts

    @property
    def seeds(self) -> list[int]:
        return self.results.seeds

    @property
    def task_labels(self) -> list[str]:
        """Task names in grid order."""
        return [self.task_names[t] for t in self.tasks]


def read_json(path: Path) -> Any | None:
    """The file's JSON, or None when it is missing or unreadable (an optional artifact)."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _float_list(v: Any, n: int | None = None) -> list[float]:
    if v is None:
        return [math.nan] * (n or 1)
    return [float(x) if x is not None else math.nan for x in (v if isinstance(v, list) else [v])]


def baseline_rows(doc: Any) -> list[BaselineRow] | None:
    """baselines/summary.json ({"baselines": [...]}, a list, or a dict of rows) as rows; None
    when it holds no usable row."""
    if isinstance(doc, dict):
        doc = doc.get("baselines", list(doc.values()) if all(isinstance(v, dict) for v in doc.values()) else None)
    if not isinstance(doc, list):
        return None
    rows = []
    for item in doc:
        if not isinstance(item, dict) or "name" not in item or "success" not in item:
            continue
        success = _float_list(item["success"])
        rows.append(BaselineRow(name=str(item["name"]), success=success, low=_float_list(item.get("low"), len(success)),
                                high=_float_list(item.get("high"), len(success)), env_steps=item.get("env_steps"),
                                note=item.get("note", "")))
    return rows or None


def _embedding(emb) -> Embedding:
    return Embedding(mean=emb.mean.detach().numpy().astype(float), std=emb.log_std.detach().exp().numpy().astype(float))


def _run_provenance(first: SeedFolder, transfer_hw: str) -> dict | None:
    """Provenance stored by the run itself: from the first artifact that has it."""
    for path in (first.evaluation_summary, first.transfer_result(transfer_hw)):
        doc = read_json(path)
        if isinstance(doc, dict) and isinstance(doc.get("provenance"), dict):
            return doc["provenance"]
    return None


def collect(run_dir: Path) -> ReportData:
    """Everything the report needs, read from the run folder's artifacts."""
    run_dir = Path(run_dir)
    run = RunFolder(run_dir)
    seed_dirs = seed_folders(run_dir)
    run_record = read_run_record(run.record) if run.record.exists() else None
    loaded = [load_seed_payload(sd) for sd in seed_dirs]
    model, cfg = loaded[0][0], loaded[0][2]
    expect = [Expect(c, s) for _, _, c, s in loaded]
    for sd, ex, (_, payload, _, _) in zip(seed_dirs, expect, loaded):
        check_seed_outputs(sd, ex, payload)
    tasks = list(cfg.pretrain.tasks)
    transfer_hw = cfg.transfer.hardware
    first_seed_cells = read_cells(seed_dirs[0].cells, expect[0])

    def optional(path, read):  # read(sd, ex) where path(sd) exists, else None
        return [read(sd, ex) if path(sd).exists() else None for sd, ex in zip(seed_dirs, expect)]
    return ReportData(
        run_dir=run_dir, cfg=cfg, results=aggregate_run(run_dir), seed_dirs=seed_dirs, tasks=tasks,
        hardware=list(cfg.pretrain.hardware), transfer_hw=transfer_hw,
        task_names={t: cfg.tasks[t].name for t in tasks},
        task_embedding=_embedding(model.task_embedding), hw_embedding=_embedding(model.hw_embedding),
        first_seed_cells=first_seed_cells,
        transfer_results=optional(lambda sd: sd.transfer_result(transfer_hw),
                                  lambda sd, ex: read_transfer_result(sd, transfer_hw, ex)),
        metrics=[read_metrics(sd.metrics, payload) for sd, (_, payload, _, _) in zip(seed_dirs, loaded)],
        identification={hw: optional(lambda sd, hw=hw: sd.identification(hw),
                                     lambda sd, ex, hw=hw: read_identification(sd, hw, ex))
                        for hw in cfg.new_hardware},
        baselines=baseline_rows(read_optional(run.baselines_summary, read_baselines_summary, expect[0])),
        transfer_map=read_optional(run.transfer_map_summary, read_transfer_map, expect[0]),
        transfer_map_paper=read_optional(run.transfer_map_paper, read_transfer_map, expect[0]),
        transfer_map_finetune=read_optional(run.transfer_map_finetune, read_transfer_map, expect[0]),
        run_record=run_record,
        run_provenance=_run_provenance(seed_dirs[0], transfer_hw))

"""Checks on read of the run folder's own optional artifacts: baselines/summary.json and the
transfer maps (transfer_map/summary.json, paper.json, finetune.json).

Like every seed artifact (pipeline/validate.py) they must be of this run's config and first
seed; a damaged or foreign one is an ArtifactError (one line, exit 2), which ``run`` answers by
moving it aside and rebuilding its stage, and ``report`` by refusing, never by silently leaving
its section out. Missing is not damaged: the stage was not asked for.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from bullet_transfer.pipeline.validate import (ArtifactError, Expect, _field, _is_int, _is_rate, _nums,
                                               check_provenance, read_json_doc)


def read_baselines_summary(path: Path, ex: Expect) -> dict[str, Any]:
    """baselines/summary.json: a row per variant with success, low and high per task."""
    doc = read_json_doc(path, "the baselines have not run")
    n = len(ex.tasks)
    rows = _field(path, doc, "baselines", lambda v: isinstance(v, list) and len(v) > 0, "a non-empty list of rows")
    for i, row in enumerate(rows):
        if not isinstance(row, dict) or not isinstance(row.get("name"), str):
            raise ArtifactError(path, f"baselines[{i}] is not a row with a name")
        for key in ("success", "low", "high"):
            if not _nums(n, _is_rate)(row.get(key)):
                raise ArtifactError(path, f"baselines[{i}].{key} is not {n} rates")
    check_provenance(path, doc.get("provenance"), ex)
    return doc


def read_transfer_map(path: Path, ex: Expect) -> dict[str, Any]:
    """A transfer map: axes, and matrices (rows: y, columns: x) of rates and env steps."""
    doc = read_json_doc(path, "the transfer map has not run")
    xs = _field(path, doc, "xs", _nums(), "a list of numbers")
    ys = _field(path, doc, "ys", _nums(), "a list of numbers")

    def matrix(item):
        return lambda v: isinstance(v, list) and len(v) == len(ys) and all(_nums(len(xs), item)(r) for r in v)
    _field(path, doc, "success", matrix(_is_rate), f"a {len(ys)} x {len(xs)} matrix of rates")
    _field(path, doc, "trained_task_success", matrix(_is_rate), f"a {len(ys)} x {len(xs)} matrix of rates")
    _field(path, doc, "transfer_env_steps", matrix(_is_int), f"a {len(ys)} x {len(xs)} matrix of counts")
    check_provenance(path, doc.get("provenance"), ex)
    return doc


def read_optional(path: Path, read, ex: Expect) -> dict[str, Any] | None:
    """``read(path, ex)`` when the file exists, None when it does not."""
    return read(path, ex) if path.exists() else None

"""Every artifact of a run folder checked on read, in one place (the schemas live here; the paths
in :mod:`bullet_transfer.pipeline.layout`).

A reader here returns the artifact's content only after checking it against its schema: keys,
types, shapes, dtypes, finiteness, and its provenance (the config hash and seed it was written
for, the stage that wrote it and the layout version; see ``layout.py``). Anything else raises
:class:`ArtifactError`, a :class:`~bullet_transfer.learn.checkpoint.CheckpointError` whose
message is ``<file>: <what>``, so every command prints one line and exits 2. ``run`` catches it
instead, moves the file aside (:func:`move_aside`) and rebuilds that stage and the ones after it.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from bullet_transfer.config import Config
from bullet_transfer.adapt.estimator import load_estimator
from bullet_transfer.learn.checkpoint import CheckpointError, load_embedding
from bullet_transfer.learn.latents import spec_for_variant
from bullet_transfer.pipeline.layout import (CELL_FIELDS, LAYOUT_VERSION, PRETRAIN_PREFIX, PROVENANCE_KEY,
                                             RunFolder, SeedFolder, cells_key, success_key, transfer_prefix)


class ArtifactError(CheckpointError):
    """A damaged or foreign artifact. ``path``: the file; ``also``: files of the same stage that
    cannot be kept once it is rebuilt (metrics.csv is only rewritten by pretraining again)."""

    def __init__(self, path: str | Path, what: str, also: tuple[Path, ...] = ()):
        self.path, self.what, self.also = Path(path), " ".join(str(what).split()), tuple(also)
        super().__init__(f"{self.path}: {self.what}")


class Incomplete(CheckpointError):
    """A sound artifact not finished yet (a pretraining to resume): ``run`` does not move it aside."""


@dataclass(frozen=True)
class Expect:
    """What an artifact of one seed folder must have been written for."""

    cfg: Config
    seed: int

    config_hash = property(lambda self: self.cfg.hash())
    tasks = property(lambda self: list(self.cfg.pretrain.tasks))

    @property
    def hw_dim(self) -> int:
        """Width of a new hardware latent z_e under the config's learner variant."""
        c, n = self.cfg, len(self.cfg.pretrain.tasks)
        return spec_for_variant(c.learner.variant, 1, n, len(c.pretrain.hardware), c.learner.z_task_dim,
                                c.learner.z_hw_dim, hidden=(), inference_window=1, init_log_std=0.0,
                                embedding_init_spread=0.0, embedding_init_std=0.0, position_scale=1.0).z_hw_dim


# ----------------------------------------------------------------------------- small checks
def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _is_rate(v: Any) -> bool:
    return _is_num(v) and 0.0 <= v <= 1.0


def _nums(n: int | None = None, item=_is_num):
    return lambda v: isinstance(v, list) and (n is None or len(v) == n) and all(item(x) for x in v)


def _field(path: Path, doc: dict, key: str, check, what: str) -> Any:
    if key not in doc:
        raise ArtifactError(path, f"has no {key!r}")
    if not check(doc[key]):
        raise ArtifactError(path, f"{key!r} is not {what}")
    return doc[key]


def check_provenance(path: Path, prov: Any, ex: Expect, stage: str | None = None) -> None:
    """``prov`` (an artifact's provenance) is of ``ex``'s config and seed, this layout, ``stage``."""
    if not isinstance(prov, dict):
        raise ArtifactError(path, "records no provenance (not written by this bullet-transfer)")
    if prov.get("config_hash") != ex.config_hash:
        raise ArtifactError(path, f"was written for another config (hash {prov.get('config_hash')}; "
                                  f"this run's is {ex.config_hash})")
    if prov.get("seed") != ex.seed:
        raise ArtifactError(path, f"was written for seed {prov.get('seed')}, not seed {ex.seed}")
    if prov.get("layout_version", LAYOUT_VERSION) != LAYOUT_VERSION:
        raise ArtifactError(path, f"layout version {prov.get('layout_version')} is not {LAYOUT_VERSION}")
    if stage is not None and prov.get("stage", stage) != stage:
        raise ArtifactError(path, f"was written by stage {prov.get('stage')!r}, not {stage!r}")


def read_json_doc(path: Path, hint: str = "re-run `bullet-transfer run`") -> dict[str, Any]:
    """A JSON object from ``path``: missing, undecodable, invalid or not an object is an ArtifactError."""
    if not path.is_file():
        raise ArtifactError(path, "not found: " + hint)
    try:
        doc = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ArtifactError(path, f"not valid JSON ({type(exc).__name__}: {exc})") from None
    if not isinstance(doc, dict):
        raise ArtifactError(path, f"not a JSON object (a {type(doc).__name__})")
    return doc


# ----------------------------------------------------------------------------- run record
def read_run_record(path: Path) -> dict[str, Any]:
    """run.json: an object with the config hash and a ``stages`` object of objects."""
    doc = read_json_doc(path)
    _field(path, doc, "config_hash", lambda v: isinstance(v, str), "a config hash")
    _field(path, doc, "stages", lambda v: isinstance(v, dict) and all(isinstance(s, dict) for s in v.values()),
           "an object of stage records")
    return doc


def config_file_hash(path: Path) -> str | None:
    """The hash in config.yaml's first line (``# config hash H``); None when absent or unreadable."""
    try:
        with open(path, encoding="utf-8") as fh:
            first = fh.readline()
    except (OSError, UnicodeDecodeError):
        return None
    prefix = "# config hash "
    return first[len(prefix):].strip() if first.startswith(prefix) else None


def recorded_config_hashes(folder: SeedFolder) -> list[tuple[Path, str]]:
    """(run.json, its config hash) of the run folder(s) holding ``folder`` (a sweep's seed link
    resolves into its own run folder); [] for a bare pretraining folder."""
    out = []
    for parent in dict.fromkeys((folder.path.parent, folder.path.resolve().parent)):
        record = RunFolder(parent).record
        if record.exists():
            out.append((record, read_run_record(record)["config_hash"]))
    return out


# ----------------------------------------------------------------------------- pretraining
def check_checkpoint_payload(path: Path, payload: dict, ex: Expect) -> None:
    """The checkpoint is of ``ex`` (config hash of its stored config and provenance, seed)."""
    check_provenance(path, payload.get("provenance"), ex, stage="pretrain")
    if payload.get("seed") != ex.seed:
        raise ArtifactError(path, f"is of seed {payload.get('seed')}, not seed {ex.seed}")


def read_metrics(path: Path, payload: dict | None = None) -> list[dict[str, str]]:
    """metrics.csv rows (strings, as csv gives them). ``payload``: the finished checkpoint, whose
    iteration and env steps the last row must match."""
    rows = read_table(path, ("iteration", "env_steps", "train_success_mean"))
    if payload is not None and payload.get("finished"):
        last = rows[-1] if rows else {}
        if len(rows) != payload.get("iteration") or last.get("env_steps") != str(payload.get("env_steps")):
            raise ArtifactError(path, f"does not belong to {path.parent / SeedFolder.CHECKPOINT} ({len(rows)} rows, "
                                      f"the checkpoint is at iteration {payload.get('iteration')})")
    return rows


def _cell_ok(v: str) -> bool:
    if v in ("", "True", "False"):
        return True
    try:
        return not math.isinf(float(v))
    except ValueError:
        return False


def read_table(path: Path, columns: tuple[str, ...]) -> list[dict[str, str]]:
    """A csv of numbers: UTF-8, a header with ``columns``, no ragged row, iterations 1..N."""
    if not path.is_file():
        raise ArtifactError(path, "not found: re-run `bullet-transfer run`")
    try:
        text = path.read_bytes().decode("utf-8")
        rows = list(csv.DictReader(io.StringIO(text, newline="")))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ArtifactError(path, f"not a readable csv ({type(exc).__name__}: {exc})") from None
    header = text.split("\n", 1)[0].split(",")
    if missing := [c for c in columns if c not in header]:
        raise ArtifactError(path, f"has no column {missing[0]!r}")
    for i, row in enumerate(rows, start=1):
        if None in row or None in row.values():
            raise ArtifactError(path, f"row {i} does not have the header's {len(header)} fields")
        if row["iteration"] != str(i) or not all(_cell_ok(v) for v in row.values()):
            raise ArtifactError(path, f"row {i} is not iteration {i} with numeric values")
    if not text.endswith("\n"):
        raise ArtifactError(path, "is truncated (no final newline)")
    return rows


# ----------------------------------------------------------------------------- torch files
def as_artifact_error(path: Path, exc: Exception) -> ArtifactError:
    """``exc`` (a loader's one-line error about ``path``) as an ArtifactError naming ``path``."""
    if isinstance(exc, ArtifactError):
        return exc
    text = str(exc)
    return ArtifactError(path, text[len(f"{path}: "):] if text.startswith(f"{path}: ") else text)


def _torch_errors(path: Path, what: str, load):
    try:
        return load(path)
    except CheckpointError as exc:
        raise as_artifact_error(path, exc) from None
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as exc:
        raise ArtifactError(path, f"{what} does not match its parameters ({type(exc).__name__}: {exc})") from None


def _finite_state(path: Path, state: dict) -> None:
    for k, v in state.items():
        if isinstance(v, torch.Tensor) and v.is_floating_point() and not torch.isfinite(v).all():
            raise ArtifactError(path, f"parameter {k!r} is not finite")


def load_checked_embedding(path: Path, hw: str, ex: Expect):
    """transfer/<hw>/embedding.pt: one id of the config's z_hw_dim, finite, for ``hw``."""
    emb, payload = _torch_errors(path, "embedding", load_embedding)  # unexpected state keys: refused there
    if tuple(emb.mean.shape) != (1, ex.hw_dim):
        raise ArtifactError(path, f"embedding is {tuple(emb.mean.shape)}, expected (1, {ex.hw_dim})")
    _finite_state(path, emb.state_dict())
    if payload.get("hardware") != hw:
        raise ArtifactError(path, f"is an embedding of hardware {payload.get('hardware')!r}, not {hw!r}")
    check_provenance(path, payload.get("provenance"), ex, stage="transfer")
    offset = payload.get("reading_offset")
    if offset is not None and not _nums(2)(offset):
        raise ArtifactError(path, "'reading_offset' is not 2 finite numbers")
    return emb, payload


def load_checked_estimator(path: Path, ex: Expect):
    """estimator.pt of ``ex``: finite, with its no-shortcut R^2 per step."""
    est, payload = _torch_errors(path, "estimator", load_estimator)
    _finite_state(path, est.state_dict())
    check_provenance(path, payload.get("provenance"), ex, stage="estimator")
    _field(path, payload, "shortcut_r2_per_step", _nums(), "a list of finite numbers")
    return est, payload


# ----------------------------------------------------------------------------- transfer, evaluation
def read_transfer_result(folder: SeedFolder, hw: str, ex: Expect) -> dict[str, Any]:
    path = folder.transfer_result(hw)
    doc = read_json_doc(path, f"the transfer to {hw} has not run")
    pretrained = list(ex.cfg.pretrain.hardware)
    z = ex.hw_dim
    _field(path, doc, "hardware", lambda v: v == hw, f"{hw!r} (a result of other hardware)")
    _field(path, doc, "task", lambda v: v in ex.tasks, f"one of the tasks {ex.tasks}")
    for key in ("env_steps", "iterations"):
        _field(path, doc, key, _is_int, "a count")
    for key in ("solved", "pretrained_frozen"):
        _field(path, doc, key, lambda v: isinstance(v, bool), "true or false")
    _field(path, doc, "z_e", _nums(z), f"{z} finite numbers")
    _field(path, doc, "z_e_std", _nums(z), f"{z} finite numbers")
    _field(path, doc, "distance_to_pretrained", lambda v: isinstance(v, dict) and sorted(v) == sorted(pretrained)
           and all(_is_num(x) for x in v.values()), f"a finite distance to each of {pretrained}")
    _field(path, doc, "nearest_pretrained", lambda v: v in pretrained, f"one of {pretrained}")
    check_provenance(path, doc.get("provenance"), ex, stage="transfer")
    return doc


def read_evaluation_summary(path: Path, ex: Expect, episodes: int | None = None) -> dict[str, Any]:
    doc = read_json_doc(path, "the evaluation has not run")
    T, E = len(ex.tasks), len(ex.cfg.pretrain.hardware)
    want = episodes or ex.cfg.evaluation.episodes_per_cell
    _field(path, doc, "episodes_per_cell", lambda v: v == want, f"{want}")
    _field(path, doc, success_key(PRETRAIN_PREFIX), lambda v: isinstance(v, list) and len(v) == T
           and all(_nums(E, _is_rate)(r) for r in v), f"a {T} x {E} matrix of rates")
    for hw in ex.cfg.new_hardware:
        if success_key(transfer_prefix(hw)) in doc:
            _field(path, doc, success_key(transfer_prefix(hw)), _nums(T, _is_rate), f"{T} rates")
    check_provenance(path, doc.get("provenance"), ex, stage="evaluate")
    return doc


def _cells_shapes(ex: Expect, hardware: list[str], n: int) -> dict[str, tuple]:
    T, E, keep = len(ex.tasks), len(hardware), ex.cfg.evaluation.saved_trajectories
    return {"success": ((T, E, n), "b"), "distance": ((T, E, n), "f"), "true_paths": ((T, E, keep, None, 2), "f"),
            "observed_paths": ((T, E, keep, None, 2), "f"), "tasks": ((T,), "i"), "hardware": ((E,), "U")}


def _check_array(path: Path, key: str, a: np.ndarray, shape: tuple, kind: str) -> None:
    if a.dtype.kind != kind or a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        raise ArtifactError(path, f"{key!r} is {a.dtype} {a.shape}, expected kind {kind!r} of shape "
                                  f"{tuple('*' if s is None else s for s in shape)}")
    if kind == "f" and (np.isinf(a).any() or (key.endswith("distance") and np.isnan(a).any())):
        raise ArtifactError(path, f"{key!r} is not finite")


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise ArtifactError(path, "not found: the evaluation has not run (`bullet-transfer evaluate` or `run`)")
    try:
        with np.load(path, allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    except Exception as exc:  # truncated zip, not a zip, object arrays, ...
        raise ArtifactError(path, f"not a readable npz ({type(exc).__name__}: {exc})") from None


def read_cells(path: Path, ex: Expect, episodes: int | None = None,
               require: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """evaluation/cells.npz: the pretraining cells and those of each transferred profile
    (``require``: profiles that must be there), each with the arrays of ``CELL_FIELDS``."""
    arrays = _load_npz(path)
    prov = arrays.pop(PROVENANCE_KEY, None)
    try:
        prov = json.loads(str(prov)) if prov is not None and prov.dtype.kind == "U" and prov.ndim == 0 else None
    except ValueError:
        prov = None
    check_provenance(path, prov, ex, stage="evaluate")
    n = episodes or ex.cfg.evaluation.episodes_per_cell
    groups = {PRETRAIN_PREFIX: list(ex.cfg.pretrain.hardware)}
    groups.update({transfer_prefix(h): [h] for h in ex.cfg.new_hardware
                   if h in require or cells_key(transfer_prefix(h), "success") in arrays})
    expected = {cells_key(p, f) for p in groups for f in CELL_FIELDS}
    if missing := sorted(expected - set(arrays)):
        raise ArtifactError(path, f"has no {missing[0]!r}")
    if extra := sorted(set(arrays) - expected):
        raise ArtifactError(path, f"unexpected array {extra[0]!r}")
    for prefix, hardware in groups.items():
        for f, (shape, kind) in _cells_shapes(ex, hardware, n).items():
            _check_array(path, cells_key(prefix, f), arrays[cells_key(prefix, f)], shape, kind)
        if arrays[cells_key(prefix, "tasks")].tolist() != ex.tasks or \
                arrays[cells_key(prefix, "hardware")].tolist() != hardware:
            raise ArtifactError(path, f"{prefix!r} cells are not of tasks {ex.tasks} x hardware {hardware}")
    return arrays


# ----------------------------------------------------------------------------- identification
def _curve_ok(points: Any, T: int, scored: bool) -> bool:
    if not isinstance(points, list) or not points:
        return False
    for p in points:
        if not isinstance(p, dict) or not _is_int(p.get("env_steps")) or not _is_rate(p.get("success")):
            return False
        if scored and not (_is_int(p.get("episodes")) and _nums(T, _is_int)(p.get("successes_per_task"))):
            return False
    return True


def read_identification(folder: SeedFolder, hw: str, ex: Expect, comparisons: bool = False) -> dict[str, Any]:
    """identification/<hw>.json: a curve per configured identifier (points scored on every task,
    or measured by the identifier itself), each identifier's own section where it wrote one
    (online: first and carried-over episodes per task), and its display label. ``comparisons``
    (a run with --baselines): the comparison identifiers' curves are required too."""
    path = folder.identification(hw)
    doc = read_json_doc(path, f"the identification of {hw} has not run")
    T = len(ex.tasks)
    _field(path, doc, "hardware", lambda v: v == hw, f"{hw!r}")
    _field(path, doc, "task", lambda v: v in ex.tasks, f"one of the tasks {ex.tasks}")
    curves = _field(path, doc, "curves", lambda v: isinstance(v, dict), "an object of curves")
    missing = [m for m in ex.cfg.identification.names(comparisons) if m not in curves]
    if missing and not set(missing) & set(ex.cfg.identification.methods):  # a run before --baselines
        raise Incomplete(f"{path}: no curve of the comparison identifier {missing[0]!r} yet")
    if missing:
        raise ArtifactError(path, f"no curve of the configured identifier {missing[0]!r}")
    for method, points in curves.items():
        scored = isinstance(points, list) and any(isinstance(p, dict) and "successes_per_task" in p for p in points)
        if not _curve_ok(points, T, scored=scored):
            raise ArtifactError(path, f"curve {method!r} is not a list of scored points")
    _field(path, doc, "labels", lambda v: isinstance(v, dict) and all(isinstance(x, str) for x in v.values()),
           "an object of method labels")
    for method in ex.cfg.identification.names(comparisons=True):
        section = doc.get(method)
        if isinstance(section, dict) and "first_successes" in section:  # an episode-measured section (online)
            _field(path, section, "tasks", lambda v: v == ex.tasks, f"the tasks {ex.tasks}")
            _field(path, section, "episodes", _is_int, "a count")
            for key in ("first_successes", "carried_successes"):
                _field(path, section, key, _nums(T, _is_int), f"{T} counts")
            for key in ("first_env_steps", "carried_env_steps"):
                _field(path, section, key, _is_int, "a count")
    check_provenance(path, doc.get("provenance"), ex, stage="identify")
    return doc


# ----------------------------------------------------------------------------- figures
def image_intact(path: Path) -> bool:
    """The image at ``path`` is whole: a PNG has every chunk up to its end with its checksum right
    (PIL's verify: a truncated or altered file fails, and nothing is decompressed, about 0.1 ms
    where a full decode of a figure takes 40), every frame of a GIF decodes."""
    from PIL import Image, ImageSequence

    try:
        with Image.open(path) as im:
            if im.format == "PNG":
                im.verify()
            else:
                for frame in ImageSequence.Iterator(im):
                    frame.load()
        return True
    except Exception:  # noqa: BLE001 - any decoder failure means: redraw it
        return False

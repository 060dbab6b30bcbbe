"""Checkpoints: constructor parameters beside the state dicts, loaded with weights_only=True.

``torch.load(..., weights_only=True)`` only rebuilds tensors and plain containers, so a file
whose pickle would run code is refused instead of executed.
"""

from __future__ import annotations

import hashlib
import io
import pickle
from collections import OrderedDict
from pathlib import Path
from typing import Any

import torch

from bullet_transfer.core.errors import CheckpointError, NonFiniteCheckpointError
from bullet_transfer.core.io import atomic_write
from bullet_transfer.learn.networks import GaussianEmbedding, ModelSpec, SkillModel

FORMAT = "bullet-transfer/skill-model"
# 2: written by the layered package (ModelSpec stores every embedding-init setting; the stored
# config has the identification section). Version 1 folders (before that) are refused.
VERSION = 2


def save_checkpoint(path: str | Path, model: SkillModel, extra: dict[str, Any]) -> Path:
    payload = {"format": FORMAT, "version": VERSION, "spec": model.spec.to_dict(),
               "model": model.state_dict(), **extra}
    return atomic_write(path, lambda fh: torch.save(payload, fh))


def load_payload(path: str | Path) -> dict[str, Any]:
    return load_torch_file(path, "checkpoint", FORMAT)


def load_model(path: str | Path) -> tuple[SkillModel, dict[str, Any]]:
    payload = load_payload(path)
    try:
        model = SkillModel(ModelSpec.from_dict(payload["spec"]))
        model.load_state_dict(payload["model"])
    except (KeyError, TypeError, RuntimeError) as exc:
        raise CheckpointError(f"{path}: checkpoint does not match the model ({exc})") from None
    return model, payload


def save_embedding(path: str | Path, emb: GaussianEmbedding, extra: dict[str, Any]) -> Path:
    payload = {"format": FORMAT + "/embedding", "version": VERSION,
               "num_ids": emb.mean.shape[0], "dim": emb.mean.shape[1], "state": emb.state_dict(), **extra}
    return atomic_write(path, lambda fh: torch.save(payload, fh))


def load_torch_file(path: str | Path, what: str, fmt: str) -> dict[str, Any]:
    """The payload of a checkpoint, embedding or estimator file (``what``), refused with one clear
    line when it is missing, unsafe, unreadable, or of another format (``fmt``) or version."""
    path = Path(path)
    if path.exists() and not path.is_file():
        raise CheckpointError(f"{path}: is not a file")
    if not path.is_file():
        raise CheckpointError(f"{path}: {what} not found")
    data = path.read_bytes()
    key = (what, fmt, hashlib.sha256(data).hexdigest())
    if key in _READ:
        _READ.move_to_end(key)
        return _fresh(_READ[key][0])
    try:
        payload = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "unpickling refused"
        raise CheckpointError(f"{path}: refused to load: the file contains objects other than "
                              f"tensors and plain data ({first})") from None
    except Exception as exc:  # truncated zip, wrong file type, ...
        raise CheckpointError(f"{path}: not a readable {what} ({type(exc).__name__}: {exc})") from None
    if not isinstance(payload, dict) or payload.get("format") != fmt:
        raise CheckpointError(f"{path}: not a bullet-transfer {what}")
    if payload.get("version") != VERSION:
        raise CheckpointError(f"{path}: {what} version {payload.get('version')} is not supported "
                              f"(this bullet-transfer reads version {VERSION}); re-run the experiment "
                              f"into a new folder")
    bad = _non_finite_tensor(payload)
    if bad is not None:
        raise NonFiniteCheckpointError(f"{path}: {what} parameter '{bad}' is not finite (NaN or inf): the "
                                       f"training that wrote it diverged or the file was altered; "
                                       f"re-run it into a new folder")
    _READ[key] = (payload, len(data))
    while sum(n for _, n in _READ.values()) > _READ_MAX_BYTES:
        _READ.popitem(last=False)
    return _fresh(payload)


# Payloads already read and checked, by their bytes' digest: a stage reads the same checkpoint
# several times, and the weights-only unpickler costs 10-20 ms a file. Keyed by content, so a
# file rewritten in place is read anew; only files that passed every check are kept, the most
# recently read up to 64 MB of files (a smoke checkpoint is 0.1 MB, husky_grid's 0.8 MB).
_READ: OrderedDict[tuple[str, str, str], tuple[dict[str, Any], int]] = OrderedDict()
_READ_MAX_BYTES = 64 * 2**20


def _fresh(value: Any) -> Any:
    """A copy of a cached payload its caller may change: containers rebuilt (their type and a
    state dict's ``_metadata`` kept), tensors cloned; strings and numbers are immutable."""
    if isinstance(value, torch.Tensor):
        return value.clone()
    if isinstance(value, dict):
        out = type(value)((k, _fresh(v)) for k, v in value.items())
        if hasattr(value, "_metadata"):
            out._metadata = _fresh(value._metadata)
        return out
    if isinstance(value, (list, tuple)):
        return type(value)(_fresh(v) for v in value)
    return value


def _non_finite_tensor(payload: Any) -> str | None:
    """The dotted name of the first floating-point tensor holding a NaN or inf anywhere in
    ``payload`` (state dicts, optimizer states, nested lists), None when all are finite."""
    todo: list[tuple[str, Any]] = [("", payload)]
    while todo:
        name, value = todo.pop()
        if isinstance(value, torch.Tensor):
            if value.is_floating_point() and not bool(torch.isfinite(value).all()):
                return name
        elif isinstance(value, dict):
            todo += reversed([(f"{name}.{k}" if name else str(k), v) for k, v in value.items()])
        elif isinstance(value, (list, tuple)):
            todo += reversed([(f"{name}[{i}]", v) for i, v in enumerate(value)])
    return None


def load_embedding(path: str | Path) -> tuple[GaussianEmbedding, dict[str, Any]]:
    payload = load_torch_file(path, "embedding", f"{FORMAT}/embedding")
    emb = GaussianEmbedding(int(payload["num_ids"]), int(payload["dim"]), init_log_std=0.0, init_scale=0.0)
    emb.load_state_dict(payload["state"])
    return emb, payload

"""One folder, one config: claiming a run or sweep folder for the config about to write it.

``run`` and ``sweep`` both refuse a folder whose record (``run.json``, ``sweep.json``) was
written for another config, because the stages skip what is recorded as done and would mix
the numbers of two configs. A claimed folder gets its ``config.yaml`` once, when it has none.
Call these under the folder's :class:`~bullet_transfer.pipeline.lock.RunLock`.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import yaml

from bullet_transfer.config import Config, ConfigError
from bullet_transfer.core.io import OutputError, write_text
from bullet_transfer.pipeline.layout import RunFolder


def read_record(path: Path, kind: str = "run") -> dict[str, Any] | None:
    """The JSON record at ``path``; None when there is none yet. An unreadable one is an
    OutputError: guessing what it held could resume over another config's stages."""
    if not path.exists():
        return None
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise OutputError(f"{path}: unreadable {kind} record ({exc}); move the folder aside") from None
    if not isinstance(record, dict):
        raise OutputError(f"{path}: unreadable {kind} record (not a JSON object); move the folder aside")
    return record


def refuse_other_config(record: dict[str, Any] | None, cfg: Config, folder: Path, *, kind: str = "run",
                        this: str = "this config", note: str = "") -> None:
    """ConfigError when ``record`` (read from ``folder``) is not of ``cfg``; no record: nothing
    to refuse. ``this`` and ``note`` word the message for the command at hand."""
    if record is None:
        return
    recorded = record.get("config_hash")
    if recorded != cfg.hash():
        raise ConfigError(f"{folder} holds a {kind} of another config (hash {recorded}, {this} is "
                          f"{cfg.hash()}{note}); choose another --out")


def _same_text(folder: RunFolder, cfg: Config) -> bool:
    """config.yaml holds ``cfg``'s values exactly (its hash may differ: the files it names)."""
    try:
        data = yaml.safe_load(folder.config_file.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return False
    return data == json.loads(json.dumps(cfg.to_dict()))


def write_config_once(folder: RunFolder, cfg: Config) -> None:
    """``config.yaml``, headed by the config hash, unless the folder has it already (a claimed
    folder's file is of the same config)."""
    if not folder.config_file.exists():
        write_text(folder.config_file, f"# config hash {cfg.hash()}\n" +
                   yaml.safe_dump(cfg.to_dict(), sort_keys=False))


def claim_folder(folder: RunFolder, cfg: Config, record: Path, *, kind: str = "run",
                 this: str = "this config", note: str = "") -> dict[str, Any] | None:
    """Claim ``folder`` for ``cfg``: refuse it when its ``record`` holds another config, write
    its config.yaml once. Returns the record as read (None for a new folder)."""
    found = read_record(record, kind)
    if found is not None and found.get("config_hash") != cfg.hash() and _same_text(folder, cfg):
        # The same config, but a file it names (a body's URDF or mesh) changed since: every stage
        # is of the old body, so the record moves to the new hash and each stage is rebuilt.
        print(f"bullet-transfer: {folder.path}: a robot body file of this config changed since the {kind} was "
              f"written (hash {found.get('config_hash')} -> {cfg.hash()}); rebuilding every stage", file=sys.stderr)
        found = {**found, "config_hash": cfg.hash()}
        write_text(folder.config_file, f"# config hash {cfg.hash()}\n" + yaml.safe_dump(cfg.to_dict(), sort_keys=False))
    refuse_other_config(found, cfg, folder.path, kind=kind, this=this, note=note)
    write_config_once(folder, cfg)
    return found

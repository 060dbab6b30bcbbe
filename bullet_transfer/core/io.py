"""Artifact writing: every file is written to a temporary sibling and atomically renamed, so a
crash at any moment leaves either the old complete file or the new complete file."""

from __future__ import annotations

import csv
import io
import json
import os
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, Any


class OutputError(OSError):
    """The output folder cannot be used (missing parent, not writable, disk full)."""


MIN_FREE_BYTES = 20 * 1024 * 1024


def check_output_path(path: str | Path) -> Path:
    """``path`` as a Path; OutputError for "" (which would be the current folder) and for a
    filesystem root (``/``, ``/..``, ``//``): a run never writes its files straight there."""
    if isinstance(path, str) and not path.strip():
        raise OutputError(f"output folder {path!r} is empty; give the run its own folder")
    path = Path(path)
    try:
        resolved = path.resolve()
    except (OSError, ValueError, RuntimeError):  # NUL byte, symlink loop: prepare_output_dir says why
        return path
    if resolved == Path(resolved.anchor):
        raise OutputError(f"output folder {path} is the root of the filesystem ({resolved}); "
                          f"give the run its own folder")
    return path


def prepare_output_dir(path: str | Path) -> Path:
    """Create ``path`` if needed and check it can take artifacts; OutputError otherwise."""
    import shutil

    path = check_output_path(path)
    try:
        if path.exists() and not path.is_dir():
            raise OutputError(f"output folder {path} exists and is not a folder")
        path.mkdir(parents=True, exist_ok=True)
        probe = tempfile.NamedTemporaryFile(dir=path, prefix=".write-test.", delete=True)
        probe.close()
        free = shutil.disk_usage(path).free
    except OutputError:
        raise
    except (OSError, ValueError) as exc:  # ValueError: a NUL byte in the path
        raise OutputError(f"cannot write to output folder {path}: "
                          f"{getattr(exc, 'strerror', None) or exc}") from None
    if free < MIN_FREE_BYTES:
        raise OutputError(f"output folder {path}: only {free // 1024} KiB free on its disk "
                          f"(need at least {MIN_FREE_BYTES // 2**20} MiB)")
    return path


def atomic_write(path: str | Path, write: Callable[[IO[bytes]], None]) -> Path:
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
    try:
        # mkstemp creates 0600; give artifacts the usual umask-derived mode so others can read them.
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(exc, OSError):
            raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
        raise
    return path


def write_text(path: str | Path, text: str) -> Path:
    return atomic_write(path, lambda fh: fh.write(text.encode("utf-8")))


def write_json(path: str | Path, data: Any) -> Path:
    return write_text(path, json.dumps(data, indent=2, sort_keys=True, default=_json_default) + "\n")


def write_csv(path: str | Path, rows: Sequence[dict[str, Any]]) -> Path:
    buf = io.StringIO()
    fields: list[str] = []
    for row in rows:
        fields += [k for k in row if k not in fields]
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return write_text(path, buf.getvalue())


def read_csv(path: str | Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _json_default(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (set, tuple)):
        return list(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")

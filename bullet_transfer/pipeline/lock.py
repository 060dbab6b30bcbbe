"""The run folder's lock: one process at a time writes a run folder."""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
from typing import Any

from bullet_transfer.core.io import OutputError, prepare_output_dir
from bullet_transfer.pipeline.layout import RunFolder


class RunLock:
    """An exclusive flock on ``run_dir/.lock``: released by the kernel if the process dies,
    so a crashed run never leaves the folder locked."""

    def __init__(self, run_dir: str | Path):
        self.path = RunFolder(run_dir).lock
        self._fh = None

    def __enter__(self) -> "RunLock":
        prepare_output_dir(self.path.parent)
        try:
            fh = open(self.path, "a+")
        except OSError as exc:
            raise OutputError(f"cannot use output folder {self.path.parent}: {exc.strerror or exc}") from None
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.close()
            raise OutputError(f"{self.path.parent} is in use by another bullet-transfer process "
                              f"(lock {self.path}); wait for it or choose another --out") from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"{os.getpid()}\n")
        fh.flush()
        self._fh = fh
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._fh is not None:
            fcntl.flock(self._fh, fcntl.LOCK_UN)
            self._fh.close()
            self._fh = None

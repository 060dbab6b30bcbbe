"""The run folder's lock: one process at a time writes a run folder."""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

from bullet_transfer.core.io import OutputError, prepare_output_dir
from bullet_transfer.pipeline.layout import RunFolder


class RunLock:
    """An exclusive flock on ``run_dir/.lock``: released by the kernel if the process dies,
    so a crashed run never leaves the folder locked."""

    def __init__(self, run_dir: str | Path, command: str | None = None, holder: str = "run"):
        self.path = RunFolder(run_dir).lock
        self.command = command  # a command on an existing folder (report, evaluate): its wording
        self.holder = command or holder  # what the lock file says holds it (run, sweep, report, ...)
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
            if self.command is None:
                raise OutputError(f"{self.path.parent} is in use by another bullet-transfer process "
                                  f"(lock {self.path}); wait for it or choose another --out") from None
            raise OutputError(f"{self.path.parent} is in use: {_holder(self.path)} holds {self.path}; run "
                              f"`{self.command}` again when it has finished (nothing was written)") from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"{os.getpid()} {self.holder}\n")
        fh.flush()
        self._fh = fh
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._fh is not None:
            fcntl.flock(self._fh, fcntl.LOCK_UN)
            self._fh.close()
            self._fh = None


def _holder(lock: Path) -> str:
    """What the lock file says holds it: '`bullet-transfer report` (process 123)', else 'another process'."""
    try:
        pid, _, command = lock.read_text()[:64].split("\n", 1)[0].strip().partition(" ")
    except (OSError, ValueError):
        return "another process"
    if not pid.isdigit():
        return "another process"
    return f"`bullet-transfer {command}` (process {pid})" if command.isidentifier() else f"bullet-transfer process {pid}"


def _is_run_folder(path: Path) -> bool:
    folder = RunFolder(path)
    return folder.record.is_file() or folder.sweep_record.is_file()


def folders_to_lock(path: str | Path) -> list[Path]:
    """The folders whose locks a command writing into ``path`` takes, outermost first: every run
    or sweep folder among the 3 folders above it (``RUN`` for ``RUN/seed_0``, the sweep for
    ``SWEEP/runs/seed_0``), and ``path`` itself unless it is a plain seed folder of one."""
    given = Path(path)
    try:
        here = given.resolve()
    except (OSError, ValueError, RuntimeError):  # NUL byte, symlink loop: RunLock says why
        return [given]
    above = [p for p in list(here.parents)[:3] if _is_run_folder(p)]
    own = [given] if not above or _is_run_folder(here) else []
    return above[::-1] + own


@contextmanager
def lock_folders(path: str | Path, command: str) -> Iterator[None]:
    """Hold the locks of :func:`folders_to_lock` while ``command`` (a CLI command other than
    ``run`` / ``sweep``, which lock their own folder) writes into ``path``; OutputError
    naming the command when a live process holds one of them."""
    with ExitStack() as stack:
        for folder in folders_to_lock(path):
            stack.enter_context(RunLock(folder, command))
        yield

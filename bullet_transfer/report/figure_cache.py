"""A folder of drawn figures shared by every report built on a machine, keyed by input hash.

``$BULLET_TRANSFER_FIGURE_CACHE`` names the folder; unset or empty, there is no cache. A report
about to draw a figure whose input hash (its inputs and the drawing code, report/specs.py
``input_hash``) has an entry copies the entry instead, and every figure it does draw becomes an
entry. Run folders of one config and seed that differ only after pretraining (another
evaluation size, another adapter, an extra stage) then draw their shared figures once: a sweep
of such variants, or the test suite's many smoke runs (tests/conftest.py sets it).

Entries are written atomically (core/io.atomic_write) and never changed, so processes share the
folder safely; one that does not decode completely is never used. Nothing prunes the folder:
delete it whenever. A cache that cannot be read or written costs time, never a report: the
figure is drawn and one line on stderr names the folder.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from bullet_transfer.core.io import atomic_write
from bullet_transfer.pipeline.validate import image_intact

__all__ = ["ENV", "FigureCache"]

ENV = "BULLET_TRANSFER_FIGURE_CACHE"


class FigureCache:
    """``fetch`` / ``store`` of figure files by (name, input hash) in ``folder`` (None: off)."""

    def __init__(self, folder: str | os.PathLike | None):
        self.folder = Path(folder) if folder else None
        self._warned = False

    @classmethod
    def from_env(cls) -> FigureCache:
        return cls(os.environ.get(ENV) or None)

    def _entry(self, name: str, input_hash: str) -> Path:
        assert self.folder is not None
        return self.folder / f"{input_hash}-{name}"  # the name last: the entry keeps its extension

    def fetch(self, name: str, input_hash: str) -> bytes | None:
        """The entry's bytes if there is a complete one, else None."""
        if self.folder is None:
            return None
        entry = self._entry(name, input_hash)
        try:
            if entry.is_file() and image_intact(entry):
                return entry.read_bytes()
        except OSError as exc:
            self._warn(exc)
        return None

    def store(self, name: str, input_hash: str, drawn: Path) -> None:
        """Make the file just drawn at ``drawn`` the entry for (name, input hash)."""
        if self.folder is None:
            return
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            data = drawn.read_bytes()
            atomic_write(self._entry(name, input_hash), lambda fh: fh.write(data))
        except OSError as exc:
            self._warn(exc)

    def _warn(self, exc: OSError) -> None:
        if not self._warned:
            self._warned = True
            print(f"bullet-transfer: figure cache {self.folder} (${ENV}) not used: {exc}; "
                  f"figures are drawn instead", file=sys.stderr)

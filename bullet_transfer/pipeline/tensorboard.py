"""TensorBoard event files of pretraining: every metrics.csv column under a namespaced tag.

Optional twice over: the ``tensorboard`` extra must be installed (``pip install
'bullet-transfer[tensorboard]'``) and the command asked for it (``run --tensorboard``,
``pretrain --tensorboard``). Asked for without the package: :class:`TensorBoardMissing` (a
ConfigError, so one line and exit status 2) before anything is written.

The event files go to ``seed_<s>/tensorboard/`` (layout: ``SeedFolder.tensorboard``), one
scalar per column and iteration with the env steps as the step, tagged by
:func:`bullet_transfer.learn.metrics.tensorboard_tag` (``train/``, ``losses/``, ``embedding/``,
``eval/``). They record, they are not read back: nothing of a run depends on them.
"""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path
from typing import Any

from bullet_transfer.config import ConfigError
from bullet_transfer.learn.metrics import ENV_STEPS, tensorboard_tag

INSTALL_HINT = "--tensorboard needs TensorBoard, which is not installed: pip install 'bullet-transfer[tensorboard]'"


class TensorBoardMissing(ConfigError):
    """TensorBoard was asked for but is not installed (the CLI exits with status 2)."""


def tensorboard_installed() -> bool:
    return importlib.util.find_spec("tensorboard") is not None


def require_tensorboard() -> None:
    if not tensorboard_installed():
        raise TensorBoardMissing(INSTALL_HINT)


def scalars(row: dict[str, Any]) -> dict[str, float]:
    """tag -> value of one metrics row (numbers and booleans; the env-step counter is the step)."""
    out = {}
    for column, value in row.items():
        tag = tensorboard_tag(column)
        if tag is None or isinstance(value, str) or not isinstance(value, (int, float)):
            continue
        if math.isfinite(float(value)):
            out[tag] = float(value)
    return out


class TensorBoardWriter:
    """Callback of :func:`bullet_transfer.learn.ppo.train`: writes each row's scalars, flushed
    at once (a killed run keeps what it wrote). A resumed pretraining passes the env steps it
    resumes from: events after them, written before the kill, are purged by TensorBoard, so
    the resumed curves read as an uninterrupted run's."""

    def __init__(self, folder: Path, resumed_at: int | None = None):
        require_tensorboard()
        from torch.utils.tensorboard import SummaryWriter

        Path(folder).mkdir(parents=True, exist_ok=True)
        purge = None if not resumed_at else resumed_at + 1
        self.writer = SummaryWriter(log_dir=str(folder), purge_step=purge)

    def write(self, row: dict[str, Any]) -> None:
        step = int(row[ENV_STEPS])
        for tag, value in scalars(row).items():
            self.writer.add_scalar(tag, value, global_step=step)
        self.writer.flush()

    def __call__(self, row: dict[str, Any], trainer: Any) -> bool:
        self.write(row)
        return False

    def close(self) -> None:
        self.writer.close()

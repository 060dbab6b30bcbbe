"""Live per-seed progress of ``run --workers N``: the workers send, the parent draws.

A worker process (run/runner.py ``_run_seed_stages``) puts small dicts on the queue the pool
gave it (core/processes.py): ``{"seed", "stage", "index", "stages"}`` when a stage starts,
``{"seed", "env_steps", "max_env_steps", "success"[, "eval_min"]}`` after each pretraining
iteration (:class:`RowReporter`, a pretraining callback) and ``{"seed", "done": True}`` at the
end. The parent drains the queue while it waits for the seeds and draws one tqdm line per seed
(:class:`SeedLines`, below the run's own bar); with the progress bars off nothing is drawn,
but the messages are still counted (``SeedLines.latest``, ``SeedLines.received``).
"""

from __future__ import annotations

import queue as queue_module
from typing import Any

from tqdm import tqdm

from bullet_transfer.learn.metrics import ENV_STEPS, EVAL_SUCCESS_MIN, TRAIN_SUCCESS_MEAN


class RowReporter:
    """Pretraining callback in a worker: each iteration's env steps and training success."""

    def __init__(self, queue: Any, seed: int):
        self.queue, self.seed = queue, seed

    def __call__(self, row: dict[str, Any], trainer: Any) -> bool:
        message = {"seed": self.seed, "env_steps": int(row[ENV_STEPS]),
                   "max_env_steps": int(trainer.cfg.learner.max_env_steps), "success": row.get(TRAIN_SUCCESS_MEAN)}
        if row.get(EVAL_SUCCESS_MIN) is not None:  # the last evaluation stays on the line until the next
            message["eval_min"] = row[EVAL_SUCCESS_MIN]
        send(self.queue, message)
        return False


def send(queue: Any, message: dict[str, Any]) -> None:
    """Best effort: progress never stops a seed (a parent gone or a full pipe drops the line)."""
    if queue is None:
        return
    try:
        queue.put_nowait(message)
    except (OSError, ValueError, queue_module.Full):
        pass


class SeedLines:
    """One line per seed, at positions 1..n below the run's bar (position 0)."""

    def __init__(self, seeds: list[int], enabled: bool, file: Any = None):
        self.enabled = enabled
        self.latest: dict[int, dict[str, Any]] = {s: {} for s in seeds}
        self.received: dict[int, int] = {s: 0 for s in seeds}
        self.bars = {s: tqdm(total=None, position=k + 1, leave=False, disable=not enabled, file=file,
                             dynamic_ncols=True, bar_format="{desc}")
                     for k, s in enumerate(seeds)}
        for s in seeds:
            self._draw(s)

    def update(self, message: dict[str, Any]) -> None:
        seed = message.get("seed")
        if seed not in self.latest:
            return
        self.received[seed] += 1
        self.latest[seed].update(message)
        self._draw(seed)

    def drain(self, queue: Any) -> int:
        """Apply every message waiting on ``queue``; returns how many there were."""
        n = 0
        while queue is not None:
            try:
                message = queue.get_nowait()
            except (queue_module.Empty, OSError, EOFError, ValueError):
                break
            if isinstance(message, dict):
                self.update(message)
                n += 1
        return n

    def line(self, seed: int) -> str:
        m = self.latest[seed]
        if "stage" not in m and not m.get("done"):
            return f"seed {seed}: waiting for a worker"
        stage = "done" if m.get("done") else str(m["stage"]).split("/", 1)[-1]
        parts = [f"seed {seed}: done" if m.get("done") else
                 f"seed {seed}: stage {m.get('index', '?')}/{m.get('stages', '?')} {stage}"]
        if "env_steps" in m and stage == "pretrain":
            parts.append(f"pretraining {m['env_steps']:,}/{m.get('max_env_steps', 0):,} env steps")
        elif "env_steps" in m:
            parts.append(f"pretrained in {m['env_steps']:,} env steps")
        if "env_steps" in m:
            if m.get("success") is not None:
                parts.append(f"train success {float(m['success']):.2f}")
            if m.get("eval_min") is not None:
                parts.append(f"worst eval cell {float(m['eval_min']):.2f}")
        return ", ".join(parts)

    def _draw(self, seed: int) -> None:
        if self.enabled:
            self.bars[seed].set_description_str(self.line(seed), refresh=True)

    def close(self) -> None:
        for bar in self.bars.values():
            bar.close()

"""The pretraining stopping rule: is every grid cell at the success target?

Used as the first callback of :func:`bullet_transfer.learn.ppo.train`. It only needs a
trainer's ``cfg``, ``iteration``, ``seed``, ``eval_env_steps`` and ``evaluate(episodes, seed,
cells)``, so tests can script it.
"""

from __future__ import annotations

from typing import Any

from bullet_transfer.core import seeds
from bullet_transfer.learn.metrics import EVAL_SUCCESS_MEAN, EVAL_SUCCESS_MIN, TRAIN_SUCCESS_MEAN


class StoppingRule:
    """Every ``eval_every`` iterations, once training success reaches ``eval_min_train_success``,
    run :func:`stopping_check` on fresh episodes; its numbers go into the row, and a solved
    grid stops training."""

    def __call__(self, row: dict[str, Any], trainer: Any) -> bool:
        L = trainer.cfg.learner
        if trainer.iteration % L.eval_every or row[TRAIN_SUCCESS_MEAN] < L.eval_min_train_success:
            return False
        row.update(stopping_check(trainer, seed=seeds.stopping_screen(trainer.seed, trainer.iteration)))
        return bool(row["solved"])


def stopping_check(trainer: Any, seed: int) -> dict[str, Any]:
    """Is every pretraining cell at the success target? Two stages, both on fresh episodes.

    1. Screen every cell on ``eval_episodes``. A cell at >= target + margin passes.
    2. If no cell is below target - margin, the cells in between are run for another
       ``eval_confirm_episodes`` and pass when the pooled rate is >= target + margin / 2.

    Why: one threshold on few episodes gets stricter the more cells there are. With 64 cells at
    a true 0.975, some cell falls below 0.97 on 100 episodes in nearly every evaluation, so a
    large grid kept training long after it was solved. The second stage measures only the
    doubtful cells, on as many episodes as the final evaluation uses (100 + 400 = 500).
    """
    L = trainer.cfg.learner
    target, margin = L.success_target, L.eval_margin
    screen = trainer.evaluate(L.eval_episodes, seed)
    out: dict[str, Any] = {EVAL_SUCCESS_MIN: round(float(screen.min()), 4),
                           EVAL_SUCCESS_MEAN: round(float(screen.mean()), 4)}
    doubtful = screen < min(1.0, target + margin)
    solved = not doubtful.any()
    if not solved and L.eval_confirm_episodes and screen.min() >= target - margin:
        more = trainer.evaluate(L.eval_confirm_episodes, seed + 1, cells=doubtful)  # the next stream
        n0, n1 = L.eval_episodes, L.eval_confirm_episodes
        pooled = (screen[doubtful] * n0 + more[doubtful] * n1) / (n0 + n1)
        out["eval_confirmed_cells"] = int(doubtful.sum())
        out["eval_confirmed_min"] = round(float(pooled.min()), 4)
        solved = bool(pooled.min() >= min(1.0, target + margin / 2))
    out["solved"] = solved
    out["eval_env_steps"] = trainer.eval_env_steps
    return out

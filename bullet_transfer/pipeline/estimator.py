"""Stage: train the online-identification estimator of a seed (every pretrained network frozen)
and run its no-shortcut test on the pretrained profiles (a property of the estimator, not of
any new robot)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from bullet_transfer.core.seeds import seed_everything
from bullet_transfer.adapt.estimator import save_estimator
from bullet_transfer.adapt.online import shortcut_r2, train_estimator
from bullet_transfer.pipeline.artifacts import load_seed
from bullet_transfer.pipeline.layout import SeedFolder
from bullet_transfer.pipeline.provenance import provenance


def run_estimator(folder: SeedFolder | str | Path) -> dict[str, Any]:
    """Writes estimator.pt (with its training history); returns the history summary."""
    folder = SeedFolder.of(folder)
    model, cfg, seed = load_seed(folder)
    seed_everything(seed, cfg.learner.torch_threads)
    t0 = time.perf_counter()
    est, history = train_estimator(model, cfg, seed)
    info = {"env_steps": history[-1]["env_steps"], "seconds": round(time.perf_counter() - t0, 2),
            "history": history,
            "shortcut_r2_per_step": shortcut_r2(model, cfg, est, cfg.identification.shortcut_episodes, seed)}
    save_estimator(folder.estimator, est, {**info, "provenance": provenance(cfg, seed, stage="estimator")})
    return info

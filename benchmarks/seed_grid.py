"""A seed folder read beside a config file of the same grid, for the benchmarks that run a
config's robots on a pretrained policy (body_fit.py, sequence_online.py, descriptor_anchor.py)."""

from __future__ import annotations

from collections.abc import Sequence

from bullet_transfer.adapt.estimator import load_estimator
from bullet_transfer.pipeline.artifacts import load_seed
from bullet_transfer.pipeline.layout import SeedFolder


def seed_on_grid(seed_dir: str, cfg, config: str):
    """(model, seed, estimator) of ``seed_dir``, refused unless it was pretrained on the grid of
    ``cfg`` (the config file ``config``)."""
    folder = SeedFolder(seed_dir)
    model, folder_cfg, seed = load_seed(folder)
    if [p.sensor for p in cfg.pretrain_profiles] != [p.sensor for p in folder_cfg.pretrain_profiles]:
        raise SystemExit(f"{seed_dir}: not pretrained on {config}'s grid")
    estimator, _ = load_estimator(folder.estimator)
    return model, seed, estimator


def robots_of(cfg, names: Sequence[str], config: str) -> list:
    """The profiles of ``cfg`` named ``names``, all checked before anything runs."""
    named = {p.name: p for p in cfg.hardware}
    unknown = [n for n in names if n not in named]
    if unknown:
        raise SystemExit(f"{', '.join(unknown)}: not a robot of {config} (have: {', '.join(named)})")
    return [named[n] for n in names]

"""``bench --reuse-grid GRID=RUN_DIR``: a finished ``bullet-transfer run`` (or ``pretrain``) of a
suite grid's config stands in for the bench's own pretraining of that grid.

A bench pretrains a grid with the same ``pretrain_run`` and estimator stage as a run, so a run's
seed folder of the same config hash and seed holds the weights the bench would train. Its
``checkpoint.pt``, ``metrics.csv`` and (when there) ``estimator.pt`` are copied into
``grids/<grid>/separate/seed_<s>/``; the grid job then finds a finished checkpoint and trains
nothing. Every seed is checked before anything is copied: a checkpoint or estimator of another
config or seed, or an unfinished one, is one line and exit 2 with nothing written. A grid folder
that already holds a checkpoint is left as it is (the bench's own, or one adopted before).
"""

from __future__ import annotations

import shutil
from collections.abc import Callable, Sequence
from pathlib import Path

from bullet_transfer.config import Config, ConfigError
from bullet_transfer.core.io import atomic_write
from bullet_transfer.pipeline.layout import SeedFolder


def parse_reuse(specs: Sequence[str], grids: dict[str, Config]) -> dict[str, Path]:
    """``GRID=RUN_DIR`` specs -> {grid: run folder}; a grid the suite does not name is an error."""
    out: dict[str, Path] = {}
    for spec in specs:
        grid, _, folder = spec.partition("=")
        if grid not in grids or not folder:
            raise ConfigError(f"--reuse-grid {spec!r}: expected GRID=RUN_DIR with GRID one of {sorted(grids)}")
        out[grid] = Path(folder)
    return out


def _checked(run_dir: Path, cfg: Config, seed: int) -> list[Path]:
    """The files of ``run_dir``'s seed folder to copy, each checked to be ``cfg``'s at ``seed``."""
    from bullet_transfer.adapt.estimator import load_estimator
    from bullet_transfer.learn.checkpoint import load_payload

    folder = SeedFolder(run_dir / f"seed_{seed}")
    if not folder.checkpoint.is_file() or not folder.metrics.is_file():
        raise ConfigError(f"--reuse-grid: {folder.path} has no checkpoint.pt and metrics.csv (a finished run of "
                          f"{cfg.name}, seed {seed}, is needed)")
    payload = load_payload(folder.checkpoint)
    readings = [(folder.checkpoint, payload.get("provenance", {}), payload.get("finished"))]
    if folder.estimator.is_file():
        readings.append((folder.estimator, load_estimator(folder.estimator)[1].get("provenance", {}), True))
    for path, prov, finished in readings:
        if prov.get("config_hash") != cfg.hash() or prov.get("seed") != seed:
            raise ConfigError(f"--reuse-grid: {path} is of config {prov.get('config_hash')} seed {prov.get('seed')}, "
                              f"the grid is {cfg.hash()} seed {seed}: not the same pretraining")
        if not finished:
            raise ConfigError(f"--reuse-grid: {path} is an unfinished pretraining; finish it with `bullet-transfer "
                              f"run` (or `pretrain --resume`) first")
    return [p for p in (folder.checkpoint, folder.metrics, folder.estimator) if p.is_file()]


def _copy(src: Path, dest: Path) -> None:
    with open(src, "rb") as fh_in:
        atomic_write(dest, lambda fh: shutil.copyfileobj(fh_in, fh))


Checked = list[tuple[str, int, list[Path]]]   # (grid, seed, the files to copy)


def check_reused(reuse: dict[str, Path], grids: dict[str, Config], seeds: Sequence[int]) -> Checked:
    """Every (grid, seed)'s files to copy, each checked; reads only, so a refusal writes nothing."""
    return [(grid, seed, _checked(run_dir, grids[grid], seed)) for grid, run_dir in reuse.items() for seed in seeds]


def adopt_grid_folders(checked: Checked, target: Callable[[str, int], Path]) -> None:
    """Copy :func:`check_reused`'s files into ``target(grid, seed)`` unless it holds a checkpoint."""
    for grid, seed, files in checked:
        dest = Path(target(grid, seed))
        if (dest / "checkpoint.pt").exists():
            continue
        dest.mkdir(parents=True, exist_ok=True)
        # The checkpoint last: a kill mid-copy leaves no checkpoint, and the next run copies again.
        for src in sorted(files, key=lambda p: p.name == "checkpoint.pt"):
            _copy(src, dest / src.name)

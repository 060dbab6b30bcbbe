"""The stages of a run, in order, with the files that show each one done.

``bullet-transfer run`` (run/runner.py) executes this list; a stage whose outputs exist, pass
its ``check`` (pipeline/validate.py) and whose record carries the config hash is skipped. A
stage whose check fails is rebuilt, and so is every stage after it (of its seed; and the stages
after the seeds). Per-seed stages depend only on the config
and their seed, so they can run in parallel across seeds. To add a stage: write its module
here in pipeline/, declare its files in layout.py, and append it below.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bullet_transfer.adapt.registry import make_adapter, needs_estimator
from bullet_transfer.config import Config
from bullet_transfer.pipeline.artifacts import check_pretrain, check_transfer
from bullet_transfer.pipeline.baselines.variants import run_baselines
from bullet_transfer.pipeline.estimator import run_estimator
from bullet_transfer.pipeline.evaluate import run_evaluation
from bullet_transfer.pipeline.identify import run_identification
from bullet_transfer.pipeline.layout import RunFolder
from bullet_transfer.pipeline.pretrain import pretrain_run
from bullet_transfer.pipeline.transfer import run_transfer
from bullet_transfer.pipeline.transfer_map import map_files, run_transfer_map
from bullet_transfer.pipeline.validate import (Expect, load_checked_estimator, read_cells, read_evaluation_summary,
                                               read_identification)
from bullet_transfer.pipeline.validate_run import read_baselines_summary, read_transfer_map


@dataclass(frozen=True)
class Stage:
    name: str
    outputs: Callable[[], list[Path]]   # files that must exist for the stage to count as done
    action: Callable[[], Any]
    seed: int | None = None             # the seed a per-seed stage belongs to
    check: Callable[[], Any] | None = None  # validates the outputs: ArtifactError / Incomplete
    # The stages whose outputs this one reads; None: every stage before it. A stage with its
    # inputs ready may run beside another (run/runner.py runs one aside on a second core).
    after: tuple[str, ...] | None = None

    def outputs_exist(self) -> bool:
        return all(p.exists() for p in self.outputs())

    def validate(self) -> None:
        """Raise ArtifactError (damaged or foreign output) or Incomplete (to be resumed)."""
        if self.check is not None:
            self.check()


def seed_stages(cfg: Config, run: RunFolder, seed: int, progress: bool, tensorboard: bool = False,
                callbacks: Sequence[Any] = (), comparisons: bool = False) -> list[Stage]:
    """pretrain -> [estimator] -> transfer (every new profile) -> evaluate -> identify (every new
    profile), for one seed. ``tensorboard`` and ``callbacks`` go to pretraining (pipeline/pretrain.py);
    ``comparisons`` (--baselines) adds the comparison identifiers to identify."""
    sd, ex = run.seed(seed), Expect(cfg, seed)

    def evaluated() -> None:
        read_cells(sd.cells, ex, require=cfg.new_hardware)
        read_evaluation_summary(sd.evaluation_summary, ex)

    pretrain = f"seed_{seed}/pretrain"
    estimator = (f"seed_{seed}/estimator",) if needs_estimator(cfg) else ()
    # An adapter that identifies the robot first (calibration) reads the estimator; the paper's does not.
    transfer_after = (pretrain, *(estimator if make_adapter(cfg).needs_estimator else ()))
    transfers = tuple(f"seed_{seed}/transfer/{h}" for h in cfg.new_hardware)
    out = [Stage(pretrain, lambda: [sd.checkpoint],
                 lambda: pretrain_run(cfg, sd.path, seed, resume=True, progress=progress,
                                      tensorboard=tensorboard, callbacks=callbacks), seed=seed,
                 check=lambda: check_pretrain(sd, cfg, seed), after=())]
    if estimator:
        out.append(Stage(estimator[0], lambda: [sd.estimator], lambda: run_estimator(sd), seed=seed,
                         check=lambda: load_checked_estimator(sd.estimator, ex), after=(pretrain,)))
    out += [Stage(name, lambda h=h: [sd.transfer_result(h)], lambda h=h: run_transfer(sd, h), seed=seed,
                  check=lambda h=h: check_transfer(sd, h, ex), after=transfer_after)
            for name, h in zip(transfers, cfg.new_hardware)]
    out.append(Stage(f"seed_{seed}/evaluate", lambda: [sd.cells], lambda: run_evaluation(sd), seed=seed,
                     check=evaluated, after=(pretrain, *transfers)))
    out += [Stage(f"seed_{seed}/identify/{h}", lambda h=h: [sd.identification(h)],
                  lambda h=h: run_identification(sd, h, comparisons), seed=seed,
                  check=lambda h=h: read_identification(sd, h, ex, comparisons),
                  after=(pretrain, *estimator, f"seed_{seed}/evaluate"))
            for h in cfg.new_hardware]
    return out


def run_stages(cfg: Config, run: RunFolder, seeds: tuple[int, ...], baselines: bool, transfer_map: bool,
               progress: bool, report: Callable[[], Any], tensorboard: bool = False,
               callbacks: Sequence[Any] = ()) -> list[Stage]:
    """Every stage of a run: each seed's chain, then the optional stages, then the report."""
    out = [st for s in seeds for st in seed_stages(cfg, run, s, progress, tensorboard, callbacks, baselines)]
    if baselines:
        first = Expect(cfg, seeds[0])
        out.append(Stage("baselines", lambda: [run.baselines_summary],
                         lambda: run_baselines(cfg, run, seeds, progress=progress),
                         check=lambda: read_baselines_summary(run.baselines_summary, first)))
    if transfer_map:
        maps = [path for _, path in map_files(cfg, run)]
        out.append(Stage("transfer_map", lambda: maps,
                         lambda: run_transfer_map(run.seed(seeds[0]), run, progress=progress),
                         check=lambda: [read_transfer_map(m, Expect(cfg, seeds[0])) for m in maps]))
    out.append(Stage("report", lambda: [run.index], report))
    return out

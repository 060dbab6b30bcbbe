"""``bullet-transfer run``: pretrain -> transfer -> evaluate -> identify -> [baselines] -> report.

Every stage writes its artifacts into the run folder and is recorded in ``run.json`` with the
config hash; a stage already recorded for the same config hash whose outputs exist is skipped,
so an interrupted run continues where it stopped (pretraining itself resumes from its last
checkpoint). A run folder belongs to one config: pointing another config at it is refused,
and a lock keeps two processes from using one folder at once.

Every existing output is validated first (pipeline/validate.py): a damaged or foreign one
(another config's, another seed's, truncated, wrong keys or shapes, not finite) is moved aside
as ``<name>.corrupt-<time>`` and its stage rebuilt, with every later stage of its seed and the
stages after the seeds. A damaged run.json is moved aside too when config.yaml shows that this
config wrote the folder. Leftover ``.*.tmp`` files (a kill mid-write) are removed at the start.

With several seeds and ``workers`` > 1 the per-seed stage chains (pretrain -> transfer ->
evaluate -> identify) run in parallel, one spawned process per seed at a time; each chain is
a function of the config and its seed only, so the numbers do not depend on the number of
workers. Only this process writes ``run.json``; the stages after the seeds (baselines,
transfer map, report) run here. With ``--baselines`` the model variants' own pretrainings
(pipeline/baselines/variants.py) are queued in the same pool after the seeds, so a worker
that the last seed leaves idle takes one; the baselines stage here then only fine-tunes.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from concurrent.futures.process import BrokenProcessPool

from tqdm import tqdm

from bullet_transfer.adapt.registry import check_methods
from bullet_transfer.core.errors import WorkerFailure
from bullet_transfer.sim import parallel
from bullet_transfer.sim.parallel import PhysicsWorkerError
from bullet_transfer.config import MAX_SEED, Config, ConfigError, config_from_dict
from bullet_transfer.config.load import MAX_SEEDS
from bullet_transfer.core.io import write_json
from bullet_transfer.pipeline.baselines.variants import baselines_seed, pretrain_variant, variants_to_pretrain
from bullet_transfer.pipeline.layout import RunFolder
from bullet_transfer.pipeline.lock import RunLock
from bullet_transfer.pipeline.provenance import provenance
from bullet_transfer.pipeline.stages import Stage, run_stages
from bullet_transfer.pipeline.tensorboard import require_tensorboard
from bullet_transfer.pipeline.layout import move_aside
from bullet_transfer.pipeline.validate import ArtifactError, Incomplete, config_file_hash, read_run_record
from bullet_transfer.report.build import build_report
from bullet_transfer.run.claim import claim_folder
from bullet_transfer.run.freed_cores import FreedCores, physics_allowance, take_freed_cores
from bullet_transfer.run.progress import RowReporter, SeedLines, send
from bullet_transfer.core.processes import WORKERS, drop_helper, process_pool, progress_queue, worker_threads
from bullet_transfer.run.overlap import AsideLane, can_overlap, run_overlapped
from bullet_transfer.sim.parallel import physics_workers


# A second process costs ~2-3 s of imports; runs with a smaller pretraining budget (smoke:
# 20k env steps) have stages of a second or less, and stay in one process.
ASIDE_MIN_BUDGET = 1_000_000


def parse_seeds(text: str) -> tuple[int, ...]:
    """'0-4' -> (0, 1, 2, 3, 4); '0,2,5' -> (0, 2, 5). At most MAX_SEEDS seeds, counted from
    the bounds before any list is built ('1-99999999999' is refused at once)."""
    shown = repr(text) if len(text) <= 60 else repr(text[:57] + "...")
    bounds: list[tuple[int, int]] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if "-" in part[1:]:
                lo, hi = part.split("-", 1)
                bounds.append((int(lo), int(hi)))
            elif part:
                bounds.append((int(part), int(part)))
    except ValueError:
        raise ConfigError(f"--seeds {shown}: expected e.g. '0-4' or '0,2,5'") from None
    if not bounds or any(not (0 <= lo <= MAX_SEED and 0 <= hi <= MAX_SEED) for lo, hi in bounds):
        raise ConfigError(f"--seeds {shown}: expected integers in [0, {MAX_SEED}]")
    if any(lo > hi for lo, hi in bounds):
        raise ConfigError(f"--seeds {shown}: a range runs low-high, e.g. '0-4'")
    count = sum(hi - lo + 1 for lo, hi in bounds)
    if count > MAX_SEEDS:
        raise ConfigError(f"--seeds {shown}: {count} seeds; at most {MAX_SEEDS} in one run or sweep")
    return tuple(dict.fromkeys(s for lo, hi in bounds for s in range(lo, hi + 1)))


def _run_seed_stages(config_dict: dict, source: str, run_dir: str, seed: int, names: list[str],
                     tensorboard: bool = False, baselines: bool = False) -> list[tuple[str, float, str]]:
    """Run the named stages of one seed (in order) in a worker process; returns
    (stage name, seconds, finished at) for each, and sends its progress to the pool's queue
    (run/progress.py). Top-level so that it pickles by name. ``baselines``: the parent's flag
    (its identify stage also runs the comparison identifiers)."""
    queue = progress_queue()
    runner = Runner(config_from_dict(config_dict, source), Path(run_dir), seeds=(seed,), progress=False,
                    tensorboard=tensorboard, baselines=baselines)
    runner.pretrain_callbacks = (*((RowReporter(queue, seed),) if queue is not None else ()), FreedCores())
    todo = [stage for stage in runner.stages() if stage.name in names]
    done = []
    for k, stage in enumerate(todo, 1):
        take_freed_cores()
        send(queue, {"seed": seed, "stage": stage.name, "index": k, "stages": len(todo)})
        t0 = time.perf_counter()
        stage.action()
        done.append((stage.name, round(time.perf_counter() - t0, 2), time.strftime("%Y-%m-%dT%H:%M:%S")))
    send(queue, {"seed": seed, "done": True})
    return done


def _pretrain_baseline_variant(config_dict: dict, source: str, run_dir: str, variant: str, seed: int) -> list:
    """One model variant of ``--baselines`` pretrained, transferred and evaluated in a worker
    process beside the seeds; the baselines stage here then finds it done. Nothing is recorded
    for it in run.json: the baselines stage is, when it has run."""
    take_freed_cores()
    pretrain_variant(config_from_dict(config_dict, source), RunFolder(run_dir), variant, seed, callbacks=(FreedCores(),))
    return []


# A worker process that died under a stage (PhysicsWorkerError: a physics worker; BrokenProcessPool:
# a seed worker or the helper): the run is tried MAX_ATTEMPTS times in all, as a sweep's runs are.
WORKER_FAILURES = (PhysicsWorkerError, BrokenProcessPool)
MAX_ATTEMPTS = 2


def _restart_workers() -> None:
    """Stop the helper and the physics workers after one died: the next use starts new ones."""
    drop_helper()
    parallel.shutdown()


class Runner:
    """One run folder's stages for ``cfg`` and ``seeds``: what is done is skipped, the rest
    runs (per-seed chains in parallel with ``workers`` > 1), and ``run.json`` records it."""

    def __init__(self, cfg: Config, run_dir: Path, seeds: Sequence[int] | None = None,
                 baselines: bool = False, transfer_map: bool = False, progress: bool = True,
                 workers: int = 1, tensorboard: bool = False):
        if tensorboard:
            require_tensorboard()  # before the folder is claimed
        check_methods(cfg)  # every adapter and identifier importable and of its kind, before anything runs
        self.cfg, self.run_dir, self.folder = cfg, Path(run_dir), RunFolder(run_dir)
        self.seeds = tuple(seeds) if seeds else cfg.seeds
        self.baselines, self.transfer_map, self.progress = baselines, transfer_map, progress
        self.workers = max(1, int(workers))
        self.tensorboard = tensorboard
        self.pretrain_callbacks: tuple = ()  # a worker's progress reporter (see _run_seed_stages)
        self.seed_lines: SeedLines | None = None  # the last parallel run's per-seed progress
        self.record: dict[str, Any] = {}
        self.set_aside: list[str] = []   # artifacts moved aside by this run (damaged or foreign)

    # ------------------------------------------------------------------ bookkeeping
    def _claim(self) -> None:
        """Take the folder for this config (refused if its run.json is of another), and
        continue its record (a damaged one is moved aside when config.yaml is of this config)."""
        if self.folder.record.exists():
            try:
                read_run_record(self.folder.record)
            except ArtifactError as exc:
                if config_file_hash(self.folder.config_file) != self.cfg.hash():
                    raise ArtifactError(exc.path, f"{exc.what}; config.yaml does not show that this config "
                                                  f"({self.cfg.hash()}) wrote the folder: move it aside") from None
                self._set_aside(exc, "run record")
        found = claim_folder(self.folder, self.cfg, self.folder.record)
        self.record = found if found is not None else {
            "config_hash": self.cfg.hash(), "config_name": self.cfg.name, "stages": {}}

    def _save_record(self) -> None:
        self.record["provenance"] = provenance(self.cfg)
        self.record["seeds"] = sorted(set(self.record.get("seeds", [])) | set(self.seeds))
        write_json(self.folder.record, self.record)

    def _set_aside(self, exc: ArtifactError, stage: str) -> None:
        """Move a damaged or foreign artifact (and the files its rebuild replaces) aside."""
        moved = move_aside(exc.path)
        for other in exc.also:
            move_aside(other, "superseded")
        self.set_aside.append(str(exc.path))
        print(f"bullet-transfer: rebuilding {stage}: {exc} (moved aside to {moved.name if moved else '-'})",
              file=sys.stderr)

    def _done(self, stage: Stage) -> bool:
        """Recorded for this config, outputs there and valid; damaged or foreign ones are moved aside."""
        if not stage.outputs_exist():
            return False
        try:
            stage.validate()
        except Incomplete:
            return False
        except ArtifactError as exc:
            self._set_aside(exc, stage.name)
            return False
        rec = self.record["stages"].get(stage.name)
        return bool(rec and rec.get("config_hash") == self.cfg.hash())

    def _must_run(self, stage: Stage, ran: set) -> bool:
        """Not done, or after a stage of its seed that ran (a stage after the seeds: after one
        that was set aside), or the report (always rebuilt)."""
        upstream = stage.seed in ran if stage.seed is not None else bool(self.set_aside)
        return stage.name == "report" or upstream or not self._done(stage)

    # ------------------------------------------------------------------ stages
    def stages(self) -> list[Stage]:
        return run_stages(self.cfg, self.folder, self.seeds, self.baselines, self.transfer_map, self.progress,
                          report=lambda: build_report(self.run_dir), tensorboard=self.tensorboard,
                          callbacks=self.pretrain_callbacks)

    def _mark_done(self, name: str, seconds: float, finished_at: str) -> None:
        self.record["stages"].setdefault(name, {}).update(
            {"config_hash": self.cfg.hash(), "seconds": seconds, "finished_at": finished_at})
        self._save_record()

    def _run_seeds_in_parallel(self, stages: list[Stage], bar: tqdm) -> None:
        """Each seed's unfinished stages in a spawned worker, ``self.workers`` at a time, with a
        live line per seed (``self.seed_lines``). A failing seed does not stop the others; its
        error is raised once they are done."""
        from concurrent.futures import FIRST_COMPLETED, wait

        todo: dict[int, list[str]] = {}
        for st in stages:
            if self._must_run(st, set(todo)):
                todo.setdefault(st.seed, []).append(st.name)
            else:
                bar.update(1)
        # --baselines: its model variants are pretrainings of their own, queued after the seeds so
        # that a worker a seed leaves idle takes one (the baselines stage here then only fine-tunes).
        variant_seed = baselines_seed(self.seeds)
        variants = variants_to_pretrain(self.folder, variant_seed) if self.baselines else []
        threads = self.cfg.learner.torch_threads
        errors: list[tuple[str, BaseException]] = []
        queue, self.seed_lines = WORKERS.Queue(), SeedLines(list(todo), enabled=self.progress)
        jobs = max(1, len(todo) + len(variants))
        # Physics workers per seed worker, raised as jobs finish (run/freed_cores.py).
        enabled = physics_workers() > 0 and self.cfg.learner.max_env_steps >= ASIDE_MIN_BUDGET
        allowance = WORKERS.Value("i", physics_allowance(jobs, enabled), lock=False)
        with worker_threads(threads), process_pool(min(self.workers, jobs), threads, queue, allowance) as pool:
            args = (self.cfg.to_dict(), self.cfg.source, str(self.run_dir))
            futures = {pool.submit(_run_seed_stages, *args, seed, names, self.tensorboard, self.baselines):
                       f"seed {seed}" for seed, names in todo.items()}
            futures.update({pool.submit(_pretrain_baseline_variant, *args, v, variant_seed):
                            f"baseline {v}" for v in variants})
            also = f" and {len(variants)} baseline pretrainings" if variants else ""
            bar.set_description(f"run [seeds {', '.join(map(str, todo))}{also} on {self.workers} workers]")
            pending = set(futures)
            while pending:
                finished, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                allowance.value = physics_allowance(len(pending), enabled)
                self.seed_lines.drain(queue)
                for fut in finished:
                    try:
                        for name, seconds, at in fut.result():
                            self._mark_done(name, seconds, at)
                            bar.update(1)
                    except Exception as exc:  # raised after the other seeds finish
                        errors.append((futures[fut], exc))
        self.seed_lines.drain(queue)
        self.seed_lines.close()
        for job, exc in errors[1:]:
            print(f"{job} failed too: {type(exc).__name__}: {exc}", file=sys.stderr)
        if errors:
            raise errors[0][1]  # the worker's own exception (the CLI maps user errors to exit 2)

    def _aside_lane(self, todo: list[Stage]) -> AsideLane | None:
        """A second process for stages whose inputs are ready while this one runs another (the
        estimator beside the transfer and the evaluation): only with a core to spare (the
        simulation workers' setting, cli --sim-workers) and two stages that do not read each other."""
        if physics_workers() < 1 or not can_overlap(todo):  # --sim-workers 0: one process
            return None
        if self.cfg.learner.max_env_steps < ASIDE_MIN_BUDGET:  # seconds of stages: not worth a spawn
            return None
        return AsideLane(lambda st: (_run_seed_stages, self.cfg.to_dict(), self.cfg.source, str(self.run_dir),
                                     st.seed, [st.name], self.tensorboard, self.baselines),
                         self.cfg.learner.torch_threads)

    def run(self, pretrain_only: bool = False) -> dict[str, Any]:
        """Every stage not done yet; with ``pretrain_only`` just the pretrainings (a sweep
        schedules them apart from the short stages that follow; the report is not built)."""
        with RunLock(self.run_dir):
            self.set_aside = []
            self._claim()
            for tmp in self.folder.stale_temporaries():
                tmp.unlink(missing_ok=True)
            self._save_record()
            start = time.perf_counter()
            for attempt in range(1, MAX_ATTEMPTS + 1):
                try:
                    self._run_stages(pretrain_only)
                    break
                except WORKER_FAILURES as exc:
                    # A dead worker process (killed, out of memory): as a sweep does, the run is
                    # tried once more; it resumes from the stages finished so far.
                    where = ", ".join(self._unfinished(pretrain_only)[:2]) or "the report"
                    what = f"{type(exc).__name__}: {' '.join(str(exc).split())[:300]}"
                    if attempt == MAX_ATTEMPTS:
                        raise WorkerFailure(f"a worker process failed in stage {where} ({what}) again after a "
                                            f"retry; the finished stages are kept: run again to resume") from None
                    print(f"bullet-transfer: a worker process failed in stage {where} ({what}); retrying",
                          file=sys.stderr)
                    _restart_workers()
            self.record["last_run_seconds"] = round(time.perf_counter() - start, 2)
            self._save_record()
        return self.record

    def _unfinished(self, pretrain_only: bool) -> list[str]:
        return [st.name for st in self.stages() if (not pretrain_only or st.name.endswith("/pretrain"))
                and st.name not in self.record["stages"]]

    def _run_stages(self, pretrain_only: bool) -> None:
        stages = [st for st in self.stages() if not pretrain_only or st.name.endswith("/pretrain")]
        bar = tqdm(total=len(stages), desc="run", unit="stage", disable=not self.progress, dynamic_ncols=True)
        try:
            if self.workers > 1 and len(self.seeds) > 1:
                self._run_seeds_in_parallel([st for st in stages if st.seed is not None], bar)
                stages = [st for st in stages if st.seed is None]
            ran: set = set()
            todo = []
            for stage in stages:
                if self._must_run(stage, ran):
                    ran.add(stage.seed)
                    todo.append(stage)
                else:
                    bar.update(1)
            run_overlapped(todo, self._mark_done, bar, aside=self._aside_lane(todo))
        finally:
            bar.close()

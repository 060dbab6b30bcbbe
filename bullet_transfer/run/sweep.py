"""``bullet-transfer sweep``: one complete run per seed, in parallel, on a local process pool or Ray.

Every run is a pure function (:func:`run_one`: config in, run folder out), so both backends
(run/backends.py) run exactly the same code and give the same numbers for a seed. Layout of
a sweep folder (paths: :class:`~bullet_transfer.pipeline.layout.RunFolder`)::

    DIR/runs/seed_<s>/            the complete run folder of seed s (Runner with seeds=(s,))
    DIR/seed_<s> -> runs/seed_<s>/seed_<s>   relative symlink, so build_report(DIR) aggregates
    DIR/index.html, figures/, summary.*      the aggregate report over every finished seed
    DIR/config.yaml, DIR/sweep.json          the config, and per run: status, attempts, seconds,
                                             span in the sweep, host and CPU

A run is two tasks for the backend: its pretraining, then the rest, queued behind every
waiting pretraining (see :class:`SweepDriver`). A run that fails (an exception in either
task, or its worker dying) is reported and retried once by the sweep itself (not by the
backend), so both backends behave the same; a run that fails again is listed in the summary
and :func:`run_sweep` reports ``ok=False``.

Do not import torch, numpy or the simulator at module level here: a spawned worker imports
this module to unpickle its task.
"""

from __future__ import annotations

import os
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bullet_transfer.pipeline.layout import RunFolder
from bullet_transfer.run.backends import BACKENDS, RayNotInstalled, Task, make_backend
from bullet_transfer.core.processes import available_cpus

__all__ = ["BACKENDS", "MAX_ATTEMPTS", "PHASES", "RayNotInstalled", "RunStatus", "SweepDriver", "SweepResult",
           "attempt", "format_summary", "run_one", "run_sweep"]

MAX_ATTEMPTS = 2  # the first try and one retry
PHASES = ("pretrain", "rest")  # a run's two tasks, see SweepDriver


# ----------------------------------------------------------------------------- the run
def run_one(config_dict: dict, source: str, seed: int, out: str, phase: str = "all") -> dict[str, Any]:
    """One complete run (pretrain -> transfer -> evaluate -> identify -> report) of ``seed``
    into the run folder ``out``; returns a small summary. Top-level, so it pickles by name
    for a spawned process or a Ray worker. Raises on failure. Resumes a partial folder.
    ``phase="pretrain"`` stops after the pretraining; ``"rest"`` (or ``"all"``) runs every
    stage not done yet. Either way the run folder ends as a full run would leave it."""
    from bullet_transfer.config import config_from_dict
    from bullet_transfer.pipeline.provenance import cpu_model
    from bullet_transfer.run.runner import Runner

    if phase not in ("all", *PHASES):
        raise ValueError(f"phase {phase!r}: expected 'all' or one of {PHASES}")
    cfg = config_from_dict(config_dict, source)
    run_dir = Path(out)
    t0 = time.perf_counter()
    runner = Runner(cfg, run_dir, seeds=(seed,), baselines=False, progress=False)
    record = runner.run(pretrain_only=phase == "pretrain")
    return {"seed": seed, "run_dir": str(run_dir), "config_hash": record.get("config_hash"),
            "seconds": round(time.perf_counter() - t0, 2), "pid": os.getpid(),
            "host": os.uname().nodename, "cpu": cpu_model()}


def attempt(config_dict: dict, source: str, seed: int, out: str, phase: str = "all",
            run: Callable[..., dict[str, Any]] = run_one) -> dict[str, Any]:
    """One try at one phase of a run, as the backends run it: ``run`` (:func:`run_one`; a
    caller may wrap it) with its exception turned into a picklable failed result, which the
    driver reports and retries. The default task of :func:`run_sweep`."""
    t0 = time.perf_counter()
    try:
        res = run(config_dict, source, seed, out, phase)
        return {"ok": True, **res}
    except Exception as exc:  # reported and retried by the driver
        return {"ok": False, "seed": seed, "error": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc(), "seconds": round(time.perf_counter() - t0, 2)}


# ----------------------------------------------------------------------------- the driver
@dataclass
class RunStatus:
    seed: int
    run_dir: str  # relative to the sweep folder
    status: str = "pending"  # pending | running | retrying | ok | failed
    attempts: int = 0
    seconds: float = 0.0
    errors: list[str] = field(default_factory=list)
    span: tuple[float, float] | None = None  # first task's start, last task's end: s after the sweep began
    host: str | None = None  # where it ran, and on which CPU type (numbers reproduce per CPU type)
    cpu: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"seed": self.seed, "run_dir": self.run_dir, "status": self.status, "attempts": self.attempts,
                "seconds": round(self.seconds, 2), "errors": self.errors,
                "span_s": [round(t, 2) for t in self.span] if self.span else None,
                "host": self.host, "cpu": self.cpu}


@dataclass
class SweepResult:
    out: Path
    runs: list[RunStatus]
    report: Path | None
    seconds: float

    @property
    def failed(self) -> list[RunStatus]:
        return [r for r in self.runs if r.status != "ok"]

    @property
    def ok(self) -> bool:
        return not self.failed


class SweepDriver:
    """One sweep of ``cfg`` over ``seeds`` into ``folder`` on ``backend``: claims the folder,
    hands each run's tasks to the backend, retries a failed run once, keeps sweep.json
    current, links the finished runs and builds the aggregate report.

    ``settings`` are the backend's entries of sweep.json (backend, workers, cpus_per_run,
    torch_threads, ray_address)."""

    def __init__(self, cfg, seeds: tuple[int, ...], folder: RunFolder, backend: Any, settings: dict[str, Any],
                 progress: bool):
        self.cfg, self.seeds, self.folder, self.backend = cfg, seeds, folder, backend
        self.settings, self.progress = settings, progress
        self.cfg_dict, self.source = cfg.to_dict(), cfg.source
        self.runs = {s: RunStatus(s, str(folder.sweep_run(s).path.relative_to(folder.path))) for s in seeds}
        self.started_at, self.t_start = time.strftime("%Y-%m-%dT%H:%M:%S"), time.perf_counter()
        self.report_seconds = 0.0
        self.submitted: list[str] = []  # "seed:phase" of every task, in the order handed to the backend
        # A run goes to the backend as two tasks: its pretraining (most of its time, and of
        # unknown length), then the rest (transfer, evaluation, identification, its report:
        # seconds), queued behind every pretraining still waiting. The long tasks start first
        # and the short ones fill the time a worker would otherwise sit idle while the last
        # pretraining finishes. Entries: (seed, phase, is a retry).
        self.queue: list[tuple[int, str, bool]] = [(s, PHASES[0], False) for s in seeds]
        self.inflight: dict[Any, tuple[int, str, float]] = {}  # handle -> (seed, phase, submitted at)
        self.bar: Any = None

    def run(self) -> SweepResult:
        from bullet_transfer.pipeline.lock import RunLock

        with RunLock(self.folder.path, holder="sweep"):
            self.claim()
            self.write_record()
            self.run_tasks()
            report = self.build_report()
            self.write_record(finished=True)
        return SweepResult(self.folder.path, list(self.runs.values()), report,
                           round(time.perf_counter() - self.t_start, 2))

    # ------------------------------------------------------------------ the folder
    def claim(self) -> None:
        """Refuse before launching anything: a seed_<s> entry that is not our link, or a run
        folder or sweep of another config (e.g. other torch threads: the numbers would differ).
        Then the folder is this config's, and gets its config.yaml."""
        from bullet_transfer.core.io import OutputError
        from bullet_transfer.run.claim import claim_folder, read_record, refuse_other_config

        wording = {"this": "this sweep's config", "note": "; torch threads are part of it"}
        for s in self.seeds:
            link = self.folder.sweep_link(s)
            if link.exists() and not link.is_symlink():
                raise OutputError(f"{link} exists and is not a sweep link; choose another --out")
            run = self.folder.sweep_run(s)
            try:
                found = read_record(run.record)
            except OutputError:
                continue  # the run itself reports it
            refuse_other_config(found, self.cfg, run.path, **wording)
        claim_folder(self.folder, self.cfg, self.folder.sweep_record, kind="sweep", **wording)

    def write_record(self, finished: bool = False) -> None:
        """sweep.json, rewritten after every finished task so that it shows how far the sweep got."""
        from bullet_transfer.core.io import write_json

        runs = self.runs.values()
        write_json(self.folder.sweep_record, {
            "config_name": self.cfg.name, "config_hash": self.cfg.hash(), "seeds": list(self.seeds),
            **self.settings, "started_at": self.started_at, "finished": finished,
            "seconds": round(time.perf_counter() - self.t_start, 2), "runs": [r.to_dict() for r in runs],
            "failed": [r.seed for r in runs if r.status == "failed"],
            "report_seconds": self.report_seconds if finished else None, "tasks": self.submitted})

    def link(self, seed: int, ok: bool) -> None:
        """``seed_<s>`` points at a finished run's seed folder, and at nothing otherwise."""
        link = self.folder.sweep_link(seed)
        if link.is_symlink():
            link.unlink()
        if ok:
            os.symlink(self.folder.sweep_link_target(seed), link)

    def build_report(self) -> Path | None:
        """The aggregate report over the runs that finished (none: no report)."""
        report, t_report = None, time.perf_counter()
        ok = [self.folder.sweep_run(r.seed).path for r in self.runs.values() if r.status == "ok"]
        if ok:
            from bullet_transfer.report.build import build_report

            report = build_report(self.folder.path, reuse_figures_from=ok)
        self.report_seconds = round(time.perf_counter() - t_report, 2)
        return report

    # ------------------------------------------------------------------ the tasks
    def run_tasks(self) -> None:
        """Every run's tasks, until each run is ok or has failed its last attempt."""
        from tqdm import tqdm

        self.bar = tqdm(total=len(self.seeds), desc=f"sweep [{self.settings['backend']}]", unit="run",
                        disable=not self.progress, dynamic_ncols=True)
        with self.backend:
            while self.queue or self.inflight:
                self.submit_waiting()
                self.show()
                for handle in self.backend.wait(list(self.inflight)):
                    self.finish(handle)
                    self.write_record()
                    self.show()
        self.bar.close()

    def show(self) -> None:
        runs = self.runs.values()
        self.bar.set_postfix(running=len(self.inflight), failed=sum(r.status == "failed" for r in runs),
                             retrying=sum(r.status == "retrying" for r in runs), refresh=True)

    def submit_waiting(self) -> None:
        """Queued tasks to the backend, as many as it takes."""
        while self.queue and len(self.inflight) < self.backend.capacity:
            s, phase, retry = self.queue.pop(0)
            run = self.runs[s]
            run.status = "running"
            if run.attempts == 0 or retry:  # both phases of one try are one attempt
                run.attempts += 1
            t_submit = time.perf_counter()
            handle = self.backend.submit((self.cfg_dict, self.source, s, str(self.folder.sweep_run(s).path), phase))
            self.inflight[handle] = (s, phase, t_submit)
            self.submitted.append(f"{s}:{phase}")
            run.span = run.span or (t_submit - self.t_start, t_submit - self.t_start)

    def finish(self, handle: Any) -> None:
        """A finished task: a pretraining queues the run's rest, the rest finishes the run, a
        failure is retried or given up."""
        s, phase, t0 = self.inflight.pop(handle)
        res, run = self.backend.result(handle), self.runs[s]
        run.seconds += time.perf_counter() - t0
        run.span = (run.span[0], time.perf_counter() - self.t_start)
        if res.get("ok") and phase == "pretrain":
            run.status = "pending"
            self.queue.append((s, "rest", False))
        elif res.get("ok"):
            run.status, run.host, run.cpu = "ok", res.get("host"), res.get("cpu")
            self.link(s, True)
            self.bar.update(1)
        else:
            self.failed(run, phase, res)

    def failed(self, run: RunStatus, phase: str, res: dict[str, Any]) -> None:
        """Report a failed task on stderr (with the worker's traceback when giving up); retry
        the run from that phase while it has attempts left."""
        run.errors.append(res.get("error", "unknown error"))
        again = run.attempts < MAX_ATTEMPTS
        msg = (f"sweep: seed {run.seed} failed (attempt {run.attempts}/{MAX_ATTEMPTS}): "
               f"{run.errors[-1]}" + ("; retrying" if again else "; giving up"))
        tb = res.get("traceback")
        self.bar.write(msg + (f"\n{tb.rstrip()}" if tb and not again else ""), file=sys.stderr)
        if again:
            run.status = "retrying"
            self.queue.append((run.seed, phase, True))
        else:
            run.status = "failed"
            self.link(run.seed, False)
            self.bar.update(1)


def run_sweep(cfg, seeds: Sequence[int], out: str | Path, backend: str = "local", workers: int | None = None,
              cpus_per_run: int = 1, progress: bool = True, address: str | None = None,
              task: Task = attempt) -> SweepResult:
    """Run ``cfg`` once per seed into ``out`` (layout in the module docstring).

    ``local``: ``workers`` processes (default: the usable CPUs), each with
    ``learner.torch_threads = max(1, cpus // workers)``. ``ray``: one task per run with
    ``num_cpus=cpus_per_run`` and ``learner.torch_threads = cpus_per_run``; connects to
    ``address`` (default ``$RAY_ADDRESS``) or starts a local Ray with ``workers`` CPUs.
    ``task`` is what the workers run for each phase of a run (default :func:`attempt`); it
    is called as ``task(config_dict, source, seed, run_dir, phase)`` and must pickle by name.
    """
    from bullet_transfer.config import ConfigError, with_overrides

    if backend not in BACKENDS:
        raise ConfigError(f"--backend {backend!r}: expected one of {BACKENDS}")
    seeds = tuple(dict.fromkeys(int(s) for s in seeds))
    if not seeds:
        raise ConfigError("a sweep needs at least one seed")
    cpus = available_cpus()
    workers = cpus if workers is None else int(workers)
    if workers < 1:
        raise ConfigError(f"--workers {workers}: must be at least 1")
    if cpus_per_run < 1:
        raise ConfigError(f"--cpus-per-run {cpus_per_run}: must be at least 1")
    # RayNotInstalled here, before any output
    impl = make_backend(backend, workers, cpus, len(seeds), cfg.learner.torch_threads, cpus_per_run, address, task)
    cfg = with_overrides(cfg, {"learner.torch_threads": impl.threads})
    ray = backend == "ray"
    settings = {"backend": backend, "workers": workers, "cpus_per_run": cpus_per_run if ray else None,
                "torch_threads": impl.threads, "ray_address": impl.address if ray else None}
    return SweepDriver(cfg, seeds, RunFolder(out), impl, settings, progress).run()


def format_summary(res: SweepResult) -> str:
    lines = [f"sweep {res.out}: {sum(r.status == 'ok' for r in res.runs)}/{len(res.runs)} runs ok "
             f"in {res.seconds:.0f} s" + (f"; report at {res.report}" if res.report else "")]
    for r in res.runs:
        extra = f"  last error: {r.errors[-1]}" if r.status != "ok" and r.errors else ""
        retried = " (retried)" if r.status == "ok" and r.attempts > 1 else ""
        lines.append(f"  seed {r.seed}: {r.status}{retried}, {r.attempts} attempt(s), {r.seconds:.0f} s{extra}")
    if res.failed:
        lines.append(f"FAILED after retry: seeds {[r.seed for r in res.failed]} "
                     f"(details in {RunFolder(res.out).sweep_record})")
    return "\n".join(lines)

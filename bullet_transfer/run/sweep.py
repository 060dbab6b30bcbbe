"""``bullet-transfer sweep``: one complete run per seed, in parallel, on a local process pool or Ray.

Every run is a pure function (:func:`run_one`: config in, run folder out), so both backends
run exactly the same code and give the same numbers for a seed. Layout of a sweep folder::

    DIR/runs/seed_<s>/            the complete run folder of seed s (Runner with seeds=(s,))
    DIR/seed_<s> -> runs/seed_<s>/seed_<s>   relative symlink, so build_report(DIR) aggregates
    DIR/index.html, figures/, summary.*      the aggregate report over every finished seed
    DIR/config.yaml, DIR/sweep.json          the config, and per run: status, attempts, seconds,
                                             span in the sweep, host and CPU

A run is two tasks for the backend: its pretraining, then the rest, queued behind every
waiting pretraining (see run_sweep). A run that fails (an exception in either task, or its
worker dying) is reported and retried once by the sweep itself (not by the backend), so both
backends behave the same; a run that fails again is listed in the summary and
:func:`run_sweep` reports ``ok=False``.

Do not import torch, numpy or the simulator at module level here: a spawned worker imports
this module before its initializer limits the thread pools.
"""

from __future__ import annotations

import os
import sys
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bullet_transfer.run.workers import THREAD_ENV, available_cpus, init_worker, threads_per_worker, worker_env

BACKENDS = ("local", "ray")
MAX_ATTEMPTS = 2  # the first try and one retry
PHASES = ("pretrain", "rest")  # a run's two tasks, see run_sweep
FAIL_ENV = "BULLET_TRANSFER_SWEEP_FAIL_SEEDS"  # test hook, see _injected_failure
FAIL_MARKER = ".sweep_fail_injected"
SWEEP_FILE = "sweep.json"
RAY_HINT = "the ray backend needs Ray: pip install 'bullet-transfer[ray]'"


class RayNotInstalled(ImportError):
    """``--backend ray`` without Ray installed (the CLI turns it into exit status 2)."""


# ----------------------------------------------------------------------------- the run
def _injected_failure(seed: int, run_dir: Path) -> None:
    """Test hook: ``BULLET_TRANSFER_SWEEP_FAIL_SEEDS=1,3:always,4:crash`` makes seed 1 raise on
    its first attempt only (a marker file in its run folder remembers it failed), seed 3 raise
    on every attempt and seed 4 kill its worker process on every attempt. Unset in normal use."""
    spec = os.environ.get(FAIL_ENV, "")
    for item in filter(None, (s.strip() for s in spec.split(","))):
        s, _, mode = item.partition(":")
        if not s.isdigit() or int(s) != seed:
            continue
        marker = run_dir / FAIL_MARKER
        if mode in ("always", "crash") or not marker.exists():
            run_dir.mkdir(parents=True, exist_ok=True)
            marker.write_text(f"{os.getpid()}\n")
            if mode == "crash":
                os._exit(3)  # the worker process dies without a Python exception
            raise RuntimeError(f"injected failure for seed {seed} ({FAIL_ENV}={spec})")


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
    _injected_failure(seed, run_dir)
    t0 = time.perf_counter()
    runner = Runner(cfg, run_dir, seeds=(seed,), baselines=False, progress=False)
    record = runner.run(pretrain_only=phase == "pretrain")
    return {"seed": seed, "run_dir": str(run_dir), "config_hash": record.get("config_hash"),
            "seconds": round(time.perf_counter() - t0, 2), "pid": os.getpid(),
            "host": os.uname().nodename, "cpu": cpu_model()}


def _attempt(config_dict: dict, source: str, seed: int, out: str, phase: str = "all") -> dict[str, Any]:
    """run_one, with its exception turned into a picklable result (what the backends run)."""
    t0 = time.perf_counter()
    try:
        res = run_one(config_dict, source, seed, out, phase)
        return {"ok": True, **res}
    except Exception as exc:  # reported and retried by the driver
        return {"ok": False, "seed": seed, "error": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc(), "seconds": round(time.perf_counter() - t0, 2)}


# ----------------------------------------------------------------------------- backends
class _LocalBackend:
    """``workers`` spawned worker processes (pybullet and torch dislike fork), one
    single-worker ProcessPoolExecutor each: a worker that dies (killed, out of memory,
    segfault) breaks only its own pool, so only its own run fails that attempt; a fresh
    process takes its slot. Processes are reused from run to run."""

    name = "local"

    def __init__(self, workers: int, threads: int):
        self.workers, self.threads = workers, threads
        self.capacity = workers
        self._slots: list[Any] = [None] * workers
        self._slot_of: dict[Any, int] = {}  # future -> slot

    def __enter__(self) -> "_LocalBackend":
        self._env = worker_env({k: str(self.threads) for k in THREAD_ENV})
        self._env.__enter__()
        return self

    def _pool(self, i: int) -> Any:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        if self._slots[i] is None:
            self._slots[i] = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                                 initializer=init_worker, initargs=(self.threads,))
        return self._slots[i]

    def submit(self, args: tuple) -> Any:
        i = next(i for i in range(self.workers) if i not in self._slot_of.values())
        fut = self._pool(i).submit(_attempt, *args)
        self._slot_of[fut] = i
        return fut

    def wait(self, handles: list) -> list:
        from concurrent.futures import FIRST_COMPLETED, wait

        done, _ = wait(handles, return_when=FIRST_COMPLETED)
        return list(done)

    def result(self, handle: Any) -> dict[str, Any]:
        from concurrent.futures.process import BrokenProcessPool

        i = self._slot_of.pop(handle)
        try:
            return handle.result()
        except BrokenProcessPool:
            self._slots[i].shutdown(wait=False, cancel_futures=True)
            self._slots[i] = None
            return {"ok": False, "error": "worker process died (killed, out of memory or crashed)"}
        except Exception as exc:  # e.g. the result could not be unpickled
            return {"ok": False, "error": f"{type(exc).__name__}: {exc}"}

    def __exit__(self, *exc: Any) -> None:
        try:
            for pool in self._slots:
                if pool is not None:
                    pool.shutdown(wait=True, cancel_futures=True)
        finally:
            self._env.__exit__(*exc)


def import_ray():
    try:
        import ray
    except ImportError:
        raise RayNotInstalled(RAY_HINT) from None
    return ray


class _RayBackend:
    """Each run a Ray task with ``num_cpus=cpus_per_run``; Ray's own retries are off."""

    name = "ray"

    def __init__(self, workers: int, cpus_per_run: int, address: str | None):
        self.ray = import_ray()
        self.workers, self.cpus_per_run, self.address = workers, cpus_per_run, address
        self.capacity = 1 << 30  # everything is submitted; Ray schedules by num_cpus
        self._started = False

    def __enter__(self) -> "_RayBackend":
        ray = self.ray
        if not ray.is_initialized():
            if self.address:
                ray.init(address=self.address, log_to_driver=False)
            else:
                ray.init(num_cpus=self.workers, include_dashboard=False, log_to_driver=False)
            self._started = True
        env = {k: str(self.cpus_per_run) for k in THREAD_ENV}
        if os.environ.get(FAIL_ENV):
            env[FAIL_ENV] = os.environ[FAIL_ENV]
        self._task = ray.remote(_attempt).options(num_cpus=self.cpus_per_run, max_retries=0,
                                                  runtime_env={"env_vars": env})
        return self

    def submit(self, args: tuple) -> Any:
        return self._task.remote(*args)

    def wait(self, handles: list) -> list:
        done, _ = self.ray.wait(handles, num_returns=1)
        return done

    def result(self, handle: Any) -> dict[str, Any]:
        try:
            return self.ray.get(handle)
        except Exception as exc:  # worker crashed, node lost, ...
            return {"ok": False, "error": f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"}

    def __exit__(self, *exc: Any) -> None:
        if self._started:
            self.ray.shutdown()


# ----------------------------------------------------------------------------- the driver
@dataclass
class RunStatus:
    seed: int
    run_dir: str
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


def _check_layout(out: Path, cfg, seeds: Sequence[int]) -> None:
    """Refuse before launching anything: a seed_<s> entry that is not our link, or a run
    folder of another config (e.g. other torch threads: the numbers would differ)."""
    import json

    from bullet_transfer.config import ConfigError
    from bullet_transfer.core.io import OutputError

    for s in seeds:
        link = out / f"seed_{s}"
        if (link.exists() or link.is_symlink()) and not link.is_symlink():
            raise OutputError(f"{link} exists and is not a sweep link; choose another --out")
        rec = out / "runs" / f"seed_{s}" / "run.json"
        if rec.exists():
            try:
                h = json.loads(rec.read_text()).get("config_hash")
            except (OSError, ValueError):
                continue  # the run itself reports it
            if h != cfg.hash():
                raise ConfigError(f"{rec.parent} holds a run of another config (hash {h}, this sweep's "
                                  f"config is {cfg.hash()}; torch threads are part of it); choose another --out")


def _link(out: Path, seed: int, ok: bool) -> None:
    link = out / f"seed_{seed}"
    if link.is_symlink():
        link.unlink()
    if ok:
        os.symlink(Path("runs") / f"seed_{seed}" / f"seed_{seed}", link)


def run_sweep(cfg, seeds: Sequence[int], out: str | Path, backend: str = "local", workers: int | None = None,
              cpus_per_run: int = 1, progress: bool = True, address: str | None = None) -> SweepResult:
    """Run ``cfg`` once per seed into ``out`` (layout in the module docstring).

    ``local``: ``workers`` processes (default: the usable CPUs), each with
    ``learner.torch_threads = max(1, cpus // workers)``. ``ray``: one task per run with
    ``num_cpus=cpus_per_run`` and ``learner.torch_threads = cpus_per_run``; connects to
    ``address`` (default ``$RAY_ADDRESS``) or starts a local Ray with ``workers`` CPUs.
    """
    import yaml
    from tqdm import tqdm

    from bullet_transfer.config import ConfigError, with_overrides
    from bullet_transfer.core.io import write_json, write_text
    from bullet_transfer.pipeline.lock import RunLock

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
    if backend == "local":
        threads = threads_per_worker(workers, cpus, cfg.learner.torch_threads)
        impl: Any = _LocalBackend(min(workers, len(seeds)), threads)
    else:
        address = address if address is not None else (os.environ.get("RAY_ADDRESS") or None)
        threads = min(64, cpus_per_run)
        impl = _RayBackend(workers, cpus_per_run, address)  # RayNotInstalled before any output
    cfg = with_overrides(cfg, {"learner.torch_threads": threads})
    out = Path(out)
    cfg_dict, source = cfg.to_dict(), cfg.source
    runs = {s: RunStatus(s, str(Path("runs") / f"seed_{s}")) for s in seeds}
    started_at, t_start = time.strftime("%Y-%m-%dT%H:%M:%S"), time.perf_counter()
    report_seconds = 0.0
    submitted: list[str] = []  # "seed:phase" of every task, in the order handed to the backend

    def record(finished: bool = False) -> None:
        write_json(out / SWEEP_FILE, {
            "config_name": cfg.name, "config_hash": cfg.hash(), "seeds": list(seeds), "backend": backend,
            "workers": workers, "cpus_per_run": cpus_per_run if backend == "ray" else None,
            "torch_threads": threads, "ray_address": address if backend == "ray" else None,
            "started_at": started_at, "finished": finished, "seconds": round(time.perf_counter() - t_start, 2),
            "runs": [r.to_dict() for r in runs.values()],
            "failed": [r.seed for r in runs.values() if r.status == "failed"],
            "report_seconds": report_seconds if finished else None, "tasks": submitted})

    with RunLock(out):
        _check_layout(out, cfg, seeds)
        write_text(out / "config.yaml", f"# config hash {cfg.hash()}\n" + yaml.safe_dump(cfg_dict, sort_keys=False))
        record()
        # A run goes to the pool as two tasks: its pretraining (most of its time, and of unknown
        # length), then the rest (transfer, evaluation, identification, its report: seconds),
        # queued behind every pretraining still waiting. The long tasks start first and the
        # short ones fill the time a worker would otherwise sit idle while the last
        # pretraining finishes. Entries: (seed, phase, is a retry).
        queue: list[tuple[int, str, bool]] = [(s, PHASES[0], False) for s in seeds]
        inflight: dict[Any, tuple[int, str, float]] = {}
        bar = tqdm(total=len(seeds), desc=f"sweep [{backend}]", unit="run", disable=not progress,
                   dynamic_ncols=True)

        def show() -> None:
            bar.set_postfix(running=len(inflight), failed=sum(r.status == "failed" for r in runs.values()),
                            retrying=sum(r.status == "retrying" for r in runs.values()),
                            refresh=True)

        with impl:
            while queue or inflight:
                while queue and len(inflight) < impl.capacity:
                    s, phase, retry = queue.pop(0)
                    run = runs[s]
                    run.status = "running"
                    if run.attempts == 0 or retry:  # both phases of one try are one attempt
                        run.attempts += 1
                    t_submit = time.perf_counter()
                    handle = impl.submit((cfg_dict, source, s, str(out / run.run_dir), phase))
                    inflight[handle] = (s, phase, t_submit)
                    submitted.append(f"{s}:{phase}")
                    run.span = run.span or (t_submit - t_start, t_submit - t_start)
                show()
                for handle in impl.wait(list(inflight)):
                    s, phase, t0 = inflight.pop(handle)
                    res, run = impl.result(handle), runs[s]
                    run.seconds += time.perf_counter() - t0
                    run.span = (run.span[0], time.perf_counter() - t_start)
                    if res.get("ok") and phase == "pretrain":
                        run.status = "pending"
                        queue.append((s, "rest", False))
                    elif res.get("ok"):
                        run.status, run.host, run.cpu = "ok", res.get("host"), res.get("cpu")
                        _link(out, s, True)
                        bar.update(1)
                    else:
                        run.errors.append(res.get("error", "unknown error"))
                        again = run.attempts < MAX_ATTEMPTS
                        msg = (f"sweep: seed {s} failed (attempt {run.attempts}/{MAX_ATTEMPTS}): "
                               f"{run.errors[-1]}" + ("; retrying" if again else "; giving up"))
                        tb = res.get("traceback")
                        bar.write(msg + (f"\n{tb.rstrip()}" if tb and not again else ""), file=sys.stderr)
                        if again:
                            run.status = "retrying"
                            queue.append((s, phase, True))
                        else:
                            run.status = "failed"
                            _link(out, s, False)
                            bar.update(1)
                    record()
                    show()
        bar.close()
        report, t_report = None, time.perf_counter()
        if any(r.status == "ok" for r in runs.values()):
            from bullet_transfer.report.build import build_report

            report = build_report(out, reuse_figures_from=[out / r.run_dir for r in runs.values() if r.status == "ok"])
        report_seconds = round(time.perf_counter() - t_report, 2)
        record(finished=True)
    return SweepResult(out, list(runs.values()), report, round(time.perf_counter() - t_start, 2))


def format_summary(res: SweepResult) -> str:
    lines = [f"sweep {res.out}: {sum(r.status == 'ok' for r in res.runs)}/{len(res.runs)} runs ok "
             f"in {res.seconds:.0f} s" + (f"; report at {res.report}" if res.report else "")]
    for r in res.runs:
        extra = f"  last error: {r.errors[-1]}" if r.status != "ok" and r.errors else ""
        retried = " (retried)" if r.status == "ok" and r.attempts > 1 else ""
        lines.append(f"  seed {r.seed}: {r.status}{retried}, {r.attempts} attempt(s), {r.seconds:.0f} s{extra}")
    if res.failed:
        lines.append(f"FAILED after retry: seeds {[r.seed for r in res.failed]} (details in {res.out / SWEEP_FILE})")
    return "\n".join(lines)

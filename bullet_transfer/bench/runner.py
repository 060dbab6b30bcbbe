"""``bullet-transfer bench SUITE --out DIR``: every (grid, variant, seed) pretrained once, every
(scenario, method, seed) run on it, the table written. Layout of DIR::

    bench.json                          suite name, version, digest; seeds; per job: how it ended
    grids/<grid>/<variant>/seed_<s>/    a pretraining folder (checkpoint.pt, metrics.csv, estimator.pt)
    jobs/<scenario>/<method>/seed_<s>.json   one method on one robot: successes per task, env and
                                        gradient steps on the robot, wall seconds
    summary.json, summary.csv, index.html, figures/   bench/report.py

Every job is a task for the sweep backends (run/backends.py: a local pool by default, Ray when
asked); a scenario job is submitted as soon as its grid seed is pretrained. A job file whose key
(robot, grid config hash, method, plug-in version, episodes, seed) matches is not run again, and
a killed pretraining resumes where it stopped, so a killed bench re-run ends with the numbers of
an uninterrupted one. A job that fails is a row of the table with its error; the bench goes on.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bullet_transfer.bench.jobs import JOB_FORMAT, grid_job, scenario_config, scenario_job
from bullet_transfer.bench.suite import BenchMethod, Suite
from bullet_transfer.config import Config, ConfigError
from bullet_transfer.core import methods as method_names
from bullet_transfer.core.io import OutputError, write_json
from bullet_transfer.core.processes import available_cpus
from bullet_transfer.run.backends import make_backend
from bullet_transfer.run.claim import read_record

BENCH_FORMAT = 1


def run_bench_job(spec: dict[str, Any]) -> dict[str, Any]:
    """What a backend worker runs (top-level: it pickles by name)."""
    return grid_job(spec) if spec["kind"] == "grid" else scenario_job(spec)


def _key(data: Any) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _settings_beyond_the_grid(grid: Config, robot: dict[str, Any], method: dict[str, Any],
                              episodes: int) -> dict[str, Any]:
    """What a scenario job uses of its grid's config that the grid's own hash leaves out: the
    descriptor's settings, where the job runs the descriptor. Part of the job's key, so that a
    change of them re-runs it; every other job's key is as it was before they were."""
    ident = scenario_config(grid, robot, method, episodes).to_dict()["identification"]
    return {"descriptor": ident["descriptor"]} if "descriptor" in ident else {}


def _grid_key(spec: dict[str, Any]) -> str:
    """What a finished grid job's bench_done.json records: its config, variant and estimator flag."""
    return _key([spec["config"], spec["variant"], spec["estimator"]])


def _needs_estimator(method: BenchMethod) -> bool:
    if method.kind not in method_names.KINDS:
        return False
    from bullet_transfer.adapt.registry import make_method

    return bool(make_method(method.kind, method.target, method.options).needs_estimator)


@dataclass
class BenchResult:
    folder: Path
    summary: dict[str, Any]
    failed: list[str]
    seconds: float

    @property
    def ok(self) -> bool:
        return not self.failed


class BenchRunner:
    """One bench of ``suite`` over ``seeds`` with ``methods`` into ``out``."""

    def __init__(self, suite: Suite, out: str | Path, seeds: Sequence[int], methods: Sequence[BenchMethod],
                 backend: str = "local", workers: int | None = None, ray_address: str | None = None,
                 progress: bool = True, reuse_grids: dict[str, Path] | None = None):
        self.suite, self.out, self.seeds, self.methods = suite, Path(out), tuple(seeds), tuple(methods)
        self.reuse_grids, self.reused = dict(reuse_grids or {}), {}
        self.backend_name, self.ray_address, self.progress = backend, ray_address, progress
        self.workers = workers or available_cpus()
        self.status: dict[str, str] = {}
        self.errors: dict[str, str] = {}

    # ------------------------------------------------------------------ the folder
    def record_path(self) -> Path:
        return self.out / "bench.json"

    def claim(self) -> None:
        """Refuse a folder that holds another suite (or another version of this one)."""
        path = self.record_path()
        found = read_record(path, kind="bench")
        before = found.get("reused_grids") if found is not None else None
        self.reused = dict(before) if isinstance(before, dict) else {}
        if found is not None:
            if found.get("suite_digest") != self.suite.digest:
                raise ConfigError(f"{self.out} holds a bench of another suite (digest {found.get('suite_digest')}, "
                                  f"{self.suite.name} v{self.suite.version} is {self.suite.digest}); choose another --out")
        elif self.out.exists() and any(p.name not in (".lock",) for p in self.out.iterdir()):
            raise OutputError(f"{self.out} exists and is not a bench folder; choose another --out (nothing was written)")

    def write_record(self, finished: bool, seconds: float) -> None:
        write_json(self.record_path(), {
            "format": BENCH_FORMAT, "suite": self.suite.name, "version": self.suite.version,
            "suite_digest": self.suite.digest, "seeds": list(self.seeds), "methods": [m.name for m in self.methods],
            "backend": self.backend_name, "workers": self.workers, "finished": finished,
            "seconds": round(seconds, 2), "jobs": self.status, "errors": self.errors,
            **({"reused_grids": self.reused} if self.reused else {})})

    # ------------------------------------------------------------------ the jobs
    def grid_folder(self, grid: str, variant: str, seed: int) -> Path:
        return self.out / "grids" / grid / variant / f"seed_{seed}"

    def job_file(self, scenario: str, method: str, seed: int) -> Path:
        return self.out / "jobs" / scenario / method / f"seed_{seed}.json"

    def plan(self) -> tuple[dict[str, dict], dict[str, dict]]:
        """(grid jobs, scenario jobs) by id; a scenario job's ``after`` names its grid job."""
        grids, scenarios = {}, {}
        needs_est = {g: any(_needs_estimator(m) for m in self.methods if m.runs_on(g)) for g in self.suite.grids}
        identification = {g: c.to_dict(complete=True)["identification"] for g, c in self.suite.grids.items()}
        grid_hash = {g: c.hash() for g, c in self.suite.grids.items()}
        for sc in self.suite.scenarios:
            cfg = self.suite.grids[sc.grid]
            for m in self.methods:
                if not m.runs_on(sc.grid):
                    continue
                method = {**m.to_dict(), "kind": m.kind, "target": m.target,
                          "version": method_names.version(m.kind, m.target) if m.kind in method_names.KINDS else None}
                beyond = _settings_beyond_the_grid(cfg, sc.robot, method, self.suite.episodes)
                for seed in self.seeds:
                    gid = f"grid:{sc.grid}/{m.variant}/seed_{seed}"
                    if gid not in grids:
                        grids[gid] = {"kind": "grid", "config": cfg.to_dict(), "source": cfg.source, "seed": seed,
                                      "variant": m.variant, "folder": str(self.grid_folder(sc.grid, m.variant, seed)),
                                      "estimator": m.variant == "separate" and needs_est[sc.grid]}
                    key = _key({"format": JOB_FORMAT, "robot": sc.robot, "grid": grid_hash[sc.grid], "method": method,
                                "episodes": self.suite.episodes, "seed": seed, **beyond})
                    scenarios[f"{sc.name}/{m.name}/seed_{seed}"] = {
                        "kind": "scenario", "after": gid, "folder": grids[gid]["folder"], "robot": sc.robot,
                        "method": method, "episodes": self.suite.episodes, "key": key,
                        "identification": identification[sc.grid], "out": str(self.job_file(sc.name, m.name, seed))}
        return grids, scenarios

    def _done(self, job: dict[str, Any]) -> bool:
        path = Path(job["out"]) if job["kind"] == "scenario" else Path(job["folder"]) / "bench_done.json"
        try:
            found = json.loads(path.read_text())
        except (OSError, ValueError):
            return False
        want = job["key"] if job["kind"] == "scenario" else _grid_key(job)
        return isinstance(found, dict) and found.get("key") == want

    def execute(self, grids: dict[str, dict], scenarios: dict[str, dict]) -> None:
        """Runs every job not done yet; a scenario job once its grid job has finished."""
        from tqdm import tqdm

        todo = {j: s for j, s in {**grids, **scenarios}.items() if not self._done(s)}
        for j in {**grids, **scenarios}:
            self.status[j] = "cached" if j not in todo else "pending"
        waiting = {j: s for j, s in todo.items() if s["kind"] == "scenario"}
        # The longest pretrainings first (by budget), so that they do not end the bench alone.
        ready = sorted((j for j, s in todo.items() if s["kind"] == "grid"),
                       key=lambda j: -todo[j]["config"]["learner"]["max_env_steps"])
        ready += [j for j, s in waiting.items() if s["after"] not in todo]
        for j in ready:
            waiting.pop(j, None)
        backend = make_backend(self.backend_name, self.workers, available_cpus(), max(1, len(todo)), 1, 1,
                               self.ray_address, run_bench_job)
        bar = tqdm(total=len(todo), desc=f"bench {self.suite.name}", unit="job", disable=not self.progress,
                   dynamic_ncols=True)
        with backend:
            try:
                self._loop(backend, todo, ready, waiting, bar)
            except KeyboardInterrupt:
                from bullet_transfer.core.processes import kill_children

                kill_children()  # the workers ignore Ctrl-C; the pool's exit would wait for their jobs
                raise
        bar.close()

    def _loop(self, backend: Any, todo: dict[str, dict], ready: list[str], waiting: dict[str, dict], bar: Any) -> None:
        inflight: dict[Any, str] = {}
        while ready or inflight:
            while ready and len(inflight) < backend.capacity:
                j = ready.pop(0)
                inflight[backend.submit((todo[j],))] = j
            for handle in backend.wait(list(inflight)):
                j = inflight.pop(handle)
                self._finished(j, todo[j], backend.result(handle), ready, waiting, bar)

    def _finished(self, j: str, spec: dict, res: dict, ready: list[str], waiting: dict[str, dict], bar: Any) -> None:
        """Record job ``j``'s result; a finished grid job releases its scenario jobs (a failed one fails them)."""
        self.status[j] = "ok" if res.get("ok") else "failed"
        if not res.get("ok"):
            self.errors[j] = res.get("error", "unknown error")
        elif spec["kind"] == "grid":
            write_json(Path(spec["folder"]) / "bench_done.json",
                       {"key": _grid_key(spec), **res})
        for k in [k for k, s in waiting.items() if s["after"] == j]:
            waiting.pop(k)
            if res.get("ok"):
                ready.append(k)
            else:
                self.status[k], self.errors[k] = "failed", f"its grid {j} failed: {self.errors[j]}"
                bar.update(1)
        bar.update(1)

    def run(self) -> BenchResult:
        from bullet_transfer.bench.report import write_bench_report
        from bullet_transfer.pipeline.lock import RunLock

        from bullet_transfer.bench.reuse import adopt_grid_folders, check_reused

        t0 = time.perf_counter()
        reused = check_reused(self.reuse_grids, self.suite.grids, self.seeds)  # before anything is written
        with RunLock(self.out, holder="bench"):
            self.claim()
            adopt_grid_folders(reused, lambda grid, seed: self.grid_folder(grid, "separate", seed))
            self.reused.update({grid: str(path) for grid, path in self.reuse_grids.items()})
            grids, scenarios = self.plan()
            self.write_record(False, 0.0)
            self.execute(grids, scenarios)
            summary = write_bench_report(self.suite, self.out, self.seeds, self.methods, scenarios, self.errors)
            self.write_record(True, time.perf_counter() - t0)
        failed = sorted(self.errors)
        return BenchResult(self.out, summary, failed, time.perf_counter() - t0)

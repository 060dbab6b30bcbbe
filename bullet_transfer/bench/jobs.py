"""The two kinds of bench job, each a function of plain data that reads and writes only files,
so any worker process (local pool or Ray) can run it and a re-run gives the same numbers.

- :func:`grid_job`: pretrain one (grid, learner variant, seed) into its folder (resumable:
  ``pretrain_run(resume=True)`` ends with the numbers of an uninterrupted run) and, when a method
  needs it, train the online-identification estimator.
- :func:`scenario_job`: one method on one new robot with the seed's pretrained model, then the
  bench's evaluation of every task (deterministic, mean latents), written atomically to its
  job file. Gradient steps are counted by a hook on every torch optimizer of the process, so
  a method cannot under-report them (identifiers must show 0).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from bullet_transfer.config import Config, config_from_dict, with_overrides

JOB_FORMAT = 1


def grid_config(config: dict[str, Any], source: str, variant: str) -> Config:
    cfg = config_from_dict(config, source)
    return cfg if variant == "separate" else with_overrides(cfg, {"learner.variant": variant})


def grid_job(spec: dict[str, Any]) -> dict[str, Any]:
    """Pretrain ``spec['folder']``; returns {"ok": True, ...} or {"ok": False, "error": ...}."""
    from bullet_transfer.pipeline.estimator import run_estimator
    from bullet_transfer.pipeline.layout import SeedFolder
    from bullet_transfer.pipeline.pretrain import pretrain_run

    t0 = time.perf_counter()
    try:
        cfg = grid_config(spec["config"], spec["source"], spec["variant"])
        last = pretrain_run(cfg, spec["folder"], spec["seed"], resume=True, progress=False)
        if spec["estimator"] and not SeedFolder(spec["folder"]).estimator.is_file():
            run_estimator(spec["folder"])
    except Exception as exc:  # noqa: BLE001 - reported per job; the bench goes on with the others
        return {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
    return {"ok": True, "seconds": time.perf_counter() - t0, "env_steps": int(last.get("env_steps", 0))}


def scenario_config(grid: Config, robot: dict[str, Any], method: dict[str, Any], episodes: int,
                    identification: dict[str, Any] | None = None) -> Config:
    """The grid's config with the scenario's robot added; online identification scores as many
    first episodes per task as the bench evaluates. Every setting of ``grid`` is kept, also those
    its own run does not use, since the scenario's method may use them. ``identification``: the
    suite's grid file's section (every setting) in place of ``grid``'s, for a pretraining folder's
    config, whose config.yaml leaves out the settings its own run does not use (the descriptor's)."""
    data = grid.to_dict(complete=True)
    if identification is not None:
        data["identification"] = dict(identification)  # its top-level keys are set below
    data["hardware"] = [*data["hardware"], robot]
    data["identification"]["online_episodes"] = episodes
    if method["kind"] == "identifier":
        data["identification"]["methods"] = [method["target"]]
        data["identification"]["comparisons"] = []
        data["identification"]["method_options"] = {method["target"]: method["options"]} if method["options"] else {}
    return config_from_dict(data, f"{grid.source} + bench robot {robot['name']!r}")


class _StepCounter:
    """Counts optimizer steps of every torch optimizer while active."""

    def __enter__(self) -> "_StepCounter":
        from torch.optim.optimizer import register_optimizer_step_post_hook

        self.steps = 0
        self._handle = register_optimizer_step_post_hook(self._count)
        return self

    def _count(self, *_: Any) -> None:
        self.steps += 1

    def __exit__(self, *exc: Any) -> None:
        self._handle.remove()


def _evaluate(model, cfg: Config, profile, z_e, episodes: int, seed: int, correction=None) -> list[int]:
    from bullet_transfer.core import seeds
    from bullet_transfer.learn.evaluate import evaluate_cells
    from bullet_transfer.learn.latents import cell_latents

    z = cell_latents(model, len(cfg.pretrain.tasks), z_e.reshape(1, -1))
    ev = evaluate_cells(model, cfg, list(cfg.pretrain.tasks), [profile], z, episodes,
                        seed=seeds.new_hardware_eval(seed), correction=correction)
    return [int(k) for k in ev.success[:, 0].sum(-1)]


def _adapter_job(model, cfg, profile, method, seed, episodes, ctx) -> dict[str, Any]:
    import torch

    from bullet_transfer.adapt.registry import make_method, run_adapter

    # A variant's column is its own pretrained model with the paper's p_rho (no trainable z_e
    # there: oracle is given the true bias, no_hardware has none), so only its probes run.
    target = "none" if method["kind"] == "variant" else method["target"]
    adapter = make_method("adapter", target, {} if method["kind"] == "variant" else method["options"])
    before = {k: v.clone() for k, v in model.state_dict().items()}
    res = run_adapter(adapter, ctx)
    if adapter.freezes_pretrained and not all(torch.equal(before[k], v) for k, v in model.state_dict().items()):
        raise RuntimeError(f"adapter {method['target']!r} changed pretrained parameters")
    return {"env_steps": int(res.env_steps), "solved": bool(res.solved),
            "evaluate": (res.model or model, res.z_e, res.correction)}


def _identifier_job(model, cfg, profile, method, seed, episodes, ctx) -> dict[str, Any]:
    import torch

    from bullet_transfer.adapt.registry import make_identifiers, run_identifier

    found = run_identifier(make_identifiers(cfg)[0], ctx)
    details = found.details or {}
    if "first_successes" in details:  # online: z_e moves within the first episode; it scores itself
        return {"env_steps": int(details["first_env_steps"]), "successes": [int(k) for k in details["first_successes"]],
                "episodes": int(details["episodes"])}
    if not found.estimates:
        raise RuntimeError(f"identifier {method['target']!r} returned a curve but no Estimate: the bench scores "
                           f"the last estimate on every task")
    last = found.estimates[-1]
    return {"env_steps": int(last.env_steps),
            "evaluate": (model, torch.as_tensor(last.z_e, dtype=torch.float32).reshape(-1), None)}


def _sb3_job(model, cfg, profile, method, seed, episodes, ctx) -> dict[str, Any]:
    from bullet_transfer.pipeline.baselines.sb3 import from_scratch

    budget = int(method["options"].get("budget", cfg.transfer.max_env_steps))
    res = from_scratch(cfg, profile, seed, budget, check_every=budget, eval_episodes=episodes)
    rates = res["history"][-1]["success"]
    return {"env_steps": int(res["history"][-1]["env_steps"]), "successes": [round(r * episodes) for r in rates],
            "episodes": episodes}


RUNNERS = {"adapter": _adapter_job, "variant": _adapter_job, "identifier": _identifier_job, "baseline": _sb3_job}


def scenario_job(spec: dict[str, Any]) -> dict[str, Any]:
    """One (scenario, method, seed): returns its record (also written to ``spec['out']``)."""
    from bullet_transfer.adapt.base import AdaptContext
    from bullet_transfer.core import seeds
    from bullet_transfer.core.io import write_json
    from bullet_transfer.pipeline.artifacts import load_seed
    from bullet_transfer.pipeline.layout import SeedFolder
    from bullet_transfer.pipeline.validate import Expect, load_checked_estimator

    method, episodes = spec["method"], spec["episodes"]
    try:
        folder = SeedFolder(spec["folder"])
        model, grid, seed = load_seed(folder)
        model.requires_grad_(False)
        cfg = scenario_config(grid, spec["robot"], method, episodes, spec["identification"])
        profile = cfg.profile(spec["robot"]["name"])
        seeds.seed_everything(seed, cfg.learner.torch_threads)
        ctx = AdaptContext(model, cfg, profile, cfg.transfer.task, seed,
                           estimator_loader=lambda: load_checked_estimator(folder.estimator, Expect(grid, seed))[0],
                           options=dict(method["options"]))
        t0 = time.perf_counter()
        with _StepCounter() as counter:
            out = RUNNERS[method["kind"]](model, cfg, profile, method, seed, episodes, ctx)
        seconds = time.perf_counter() - t0
        if "evaluate" in out:
            ev_model, z_e, correction = out.pop("evaluate")
            out["successes"] = _evaluate(ev_model, cfg, profile, z_e, episodes, seed, correction)
            out["episodes"] = episodes
    except Exception as exc:  # noqa: BLE001 - a failing method is a row of the table, not the end of the bench
        return {"ok": False, "error": f"{type(exc).__name__}: {' '.join(str(exc).split())[:300]}", "key": spec["key"]}
    record = {"format": JOB_FORMAT, "key": spec["key"], "scenario": spec["robot"]["name"], "method": method["name"],
              "seed": seed, "tasks": list(cfg.pretrain.tasks), "successes": out["successes"],
              "episodes": out["episodes"], "env_steps": out["env_steps"], "grad_steps": counter.steps,
              "wall_seconds": round(seconds, 3)}
    write_json(Path(spec["out"]), record)
    return {"ok": True, **record}

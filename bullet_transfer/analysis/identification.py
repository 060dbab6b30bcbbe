"""Identification results over seeds: per new profile and method, success per task with a 95%
CI and the env steps spent on the new robot; the online claims and the no-shortcut claim.

Methods: every identifier of the config (``identification.methods``). One whose points are
scored (q pooling, CEM, most plug-ins) at its last estimate; one that measured its own episodes
(online) in the first episode on the robot (``<name>``) and in the second, estimate carried
over (``<name>_carried``). The CI is Wilson's on the episodes pooled over seeds (each episode
is a fresh robot).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from bullet_transfer.analysis.results import Claim
from bullet_transfer.config import Config
from bullet_transfer.config.identification import IdentificationConfig
from bullet_transfer.core.stats import wilson_interval
from bullet_transfer.pipeline.layout import SeedFolder
from bullet_transfer.pipeline.validate import Expect, load_checked_estimator, read_identification

# The identifiers a config runs when it names none (the schema's default).
DEFAULT_IDENTIFIERS = IdentificationConfig().methods


@dataclass(frozen=True)
class IdentificationResult:
    hardware: str
    method: str
    tasks: list[int]
    success: list[float]          # per task, pooled over seeds
    low: list[float]
    high: list[float]
    episodes: int                 # per task, over all seeds
    env_steps: list[int]          # per seed: experience on the new robot before the scored episodes end
    label: str = ""               # for the report (the identifier's ``label``)
    episode_measured: bool = False  # the identifier measured its own episodes (online): the online claims
    carried: bool = False         # ... in the second episode, with the first one's estimate carried over


def _pooled(hw: str, method: str, tasks: list[int], counts: Sequence[Sequence[int]], episodes: Sequence[int],
            env_steps: list[int], label: str, episode_measured: bool = False,
            carried: bool = False) -> IdentificationResult:
    k = [sum(c[i] for c in counts) for i in range(len(tasks))]
    n = sum(episodes)
    cis = [wilson_interval(ki, n) for ki in k]
    return IdentificationResult(hw, method, tasks, [ki / n for ki in k], [c[0] for c in cis], [c[1] for c in cis],
                                n, env_steps, label, episode_measured, carried)


def identification_results(cfg: Config, seed_dirs: Sequence[SeedFolder],
                           seeds: Sequence[int]) -> list[IdentificationResult]:
    """Every (new profile, method) whose identification file exists for every seed."""
    out = []
    for hw in cfg.new_hardware:
        paths = [sd.identification(hw) for sd in seed_dirs]
        if not all(p.is_file() for p in paths):
            continue
        docs = [read_identification(sd, hw, Expect(cfg, s)) for sd, s in zip(seed_dirs, seeds)]
        tasks = list(cfg.pretrain.tasks)
        for method in cfg.identification.names(comparisons=True):  # those every seed ran
            label = docs[0].get("labels", {}).get(method, method)
            last = [d["curves"][method][-1] for d in docs if d["curves"].get(method)]
            if len(last) == len(docs) and all("successes_per_task" in p for p in last):
                out.append(_pooled(hw, method, tasks, [p["successes_per_task"] for p in last],
                                   [p["episodes"] for p in last], [p["env_steps"] for p in last], label))
            own = [d.get(method) for d in docs]
            if all(isinstance(o, dict) and "first_successes" in o for o in own):
                out.append(_pooled(hw, method, own[0]["tasks"], [o["first_successes"] for o in own],
                                   [o["episodes"] for o in own], [o["first_env_steps"] for o in own],
                                   f"{label}, first episode", episode_measured=True))
                out.append(_pooled(hw, f"{method}_carried", own[0]["tasks"], [o["carried_successes"] for o in own],
                                   [o["episodes"] for o in own], [o["carried_env_steps"] for o in own],
                                   f"{label}, estimate carried over", episode_measured=True, carried=True))
    return out


def shortcut_r2(cfg: Config, seed_dirs: Sequence[SeedFolder], seeds: Sequence[int]) -> list[list[float]] | None:
    """Per seed, the no-shortcut test's R^2 after each step (None: no estimator was trained)."""
    if not all(sd.estimator.is_file() for sd in seed_dirs):
        return None
    return [load_checked_estimator(sd.estimator, Expect(cfg, s))[1]["shortcut_r2_per_step"]
            for sd, s in zip(seed_dirs, seeds)]


def identification_claims(cfg: Config, results: Sequence[IdentificationResult],
                          r2: list[list[float]] | None) -> list[Claim]:
    """Online identification solves every task under each new profile in the first episode,
    and with the estimate carried over; the estimate follows the robot, not the acted z_e."""
    target, out = cfg.claim_target, []
    for res in results:
        if not res.episode_measured:
            continue
        when = "in the second episode, estimate carried over" if res.carried else "in the first episode"
        method = res.method.removesuffix("_carried")
        # Several identifiers may measure their own episodes (online and descriptor side by side):
        # each claim names its own, but the schema's default identifier's keep the text every
        # earlier run has.
        who = "online identification" if method in DEFAULT_IDENTIFIERS else f"online identification by {method}"
        for i, t in enumerate(res.tasks):
            out.append(Claim(claim=f"{who}: task {t} solved under {res.hardware} {when} "
                                   f"(<= {max(res.env_steps)} env steps on the robot, nothing trained)",
                             value=res.success[i], low=res.low[i], high=res.high[i],
                             passed=bool(res.success[i] >= target),
                             detail=f"{res.episodes} fresh robots over all seeds"))
    if r2:
        last = [seq[-1] for seq in r2]
        threshold = cfg.identification.shortcut_min_r2
        out.append(Claim(claim=f"the online estimate reads the robot, not the z_e it acts with (R^2 against the true "
                               f"profile >= {threshold:g} at the last step, acting with another profile's z_e)",
                         value=min(last), low=None, high=None, passed=bool(min(last) >= threshold),
                         detail=f"last-step R^2 per seed: {[round(v, 3) for v in last]}"))
    return out

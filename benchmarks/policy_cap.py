"""What a perfect hardware estimate would score on a config's new robots: the policy's cap, against
which online identification's first episode (benchmarks/descriptor_robots.py) is measured.

For each new robot, success per task (deterministic policy, fixed z_e, ``--episodes`` per task) with
- the z_e of the pretrained profile named beside it (``new:pretrained``; one with the same sensor
  makes this the robot's true latent up to its drive), and that profile itself;
- the calibration map's z_e at the robot's TRUE bias (adapt/estimator.BiasToLatent: what online
  identification acts with once its bias estimate is exact).

    python benchmarks/policy_cap.py configs/husky_grid.yaml DIR/seed_0 diff_weak:diff0,diff_slow:diff0,husky_new:husky0

``--scale SPEED:TURN`` (repeatable) gives instead, per pair, the success with the pretrained profile's z_e
and every action clipped to the policy's range, scaled per axis and clipped again, as the
descriptor's drive fit sends it (adapt/drive_fit.py, ``compensate_up``): what a drive correction
from an exact drive estimate reaches (its own noise stream; ``--scale 1:1`` is the same rollout
unscaled). husky_grid's diff0-2 are weakened by a random 0-35 % per episode and axis, so the policy
knows 0.825 of their spec sheet (2.5 m/s, 4 rad/s): diff_slow (1.8 m/s, 4 rad/s) is 1.146 : 0.825
of it, diff_weak (gain 0.7) 1.179 : 1.179.

    python benchmarks/policy_cap.py configs/husky_grid.yaml DIR/seed_2 diff_slow:diff0 --scale 1:1 --scale 1.146:0.825

``--derive NAME=BASE:KEY=VALUE,...`` adds a robot no config names (benchmarks/derived_robots.py), e.g.
the bench's actuator scenarios on the mixed grid at diff0's bias:

    python benchmarks/policy_cap.py configs/mixed_extended.yaml DIR/seed_1 d0_g07:diff0
        --derive 'd0_g07=diff0:actuator.gain=0.7' --scale 1:1 --scale 1.429:1.429
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from bullet_transfer.adapt.estimator import BiasToLatent
from bullet_transfer.config import load_config
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.learn.evaluate import evaluate_cells
from bullet_transfer.learn.latents import cell_latents
from bullet_transfer.learn.rollout import run_episodes
from bullet_transfer.pipeline.artifacts import load_seed
from derived_robots import add_derive_argument, with_derived


class ScaledCommands(NavBatch):
    """A NavBatch whose commands are scaled per axis after the policy's clip (and clipped again)."""

    def __init__(self, *args, scale: tuple[float, float], **kwargs):
        super().__init__(*args, **kwargs)
        self.scale = np.asarray(scale, dtype=float)

    def step(self, actions):
        return super().step(np.clip(np.clip(np.asarray(actions, dtype=float), -1.0, 1.0) * self.scale, -1.0, 1.0))


def scaled_success(model, cfg, profile, latents: torch.Tensor, scale: tuple[float, float], episodes: int,
                   stream: int) -> list[float]:
    """Success per task of ``profile`` acting with ``latents[t]`` (deterministic), commands scaled."""
    row = []
    for t in range(len(cfg.pretrain.tasks)):
        batch = ScaledCommands(cfg, [profile] * episodes, rng=np.random.default_rng(stream), scale=scale)
        try:
            ro = run_episodes(model, batch, np.full(episodes, t), latents[t].expand(episodes, -1).contiguous(),
                              deterministic=True, seed=stream)
        finally:
            batch.close()
        row.append(float(ro.success.mean()))
    return row


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("seed_dir")
    ap.add_argument("pairs", help="comma-separated new:pretrained profile names")
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--scale", action="append", default=[], metavar="SPEED:TURN",
                    help="also with the commands scaled per axis (repeatable)")
    add_derive_argument(ap)
    args = ap.parse_args(argv)
    model, grid_cfg, seed = load_seed(args.seed_dir)
    by = {p.name: p for p in with_derived(load_config(args.config), args.derive).hardware}
    pretrained = [p.name for p in grid_cfg.pretrain_profiles]
    tasks = list(grid_cfg.pretrain.tasks)
    latents = cell_latents(model, len(tasks))  # (T, E, z_dim) at the pretrained means
    to_latent = BiasToLatent(model, list(grid_cfg.pretrain_profiles))
    stream = seed + 1000  # not the final evaluation's noise stream
    for pair in args.pairs.split(","):
        new, old = pair.split(":")
        if new not in by or old not in pretrained:
            raise SystemExit(f"policy_cap.py: {pair!r}: {new!r} must be a profile of {args.config} and "
                             f"{old!r} one of the pretrained {pretrained}")
        j = pretrained.index(old)
        if args.scale:
            for spec in args.scale:
                scale = tuple(float(x) for x in spec.split(":"))
                row = scaled_success(model, grid_cfg, by[new], latents[:, j], scale, args.episodes, stream)
                print(f"seed {seed} {new} with {old}'s z_e, commands x {scale[0]:g} : {scale[1]:g}: "
                      + " / ".join(f"{v:.3f}" for v in row), flush=True)
            continue
        both = latents[:, j:j + 1].expand(len(tasks), 2, -1).contiguous()
        res = evaluate_cells(model, grid_cfg, tasks, [by[new], by[old]], both, args.episodes, stream)
        s = res.success.mean(-1)
        print(f"{new} with {old}'s z_e: {np.round(s[:, 0], 3)}; {old} itself: {np.round(s[:, 1], 3)}", flush=True)
        p = by[new]
        z = to_latent(torch.tensor([p.sensor.bias], dtype=torch.float32), p.drive, p.body)
        res = evaluate_cells(model, grid_cfg, tasks, [p], cell_latents(model, len(tasks), z), args.episodes, stream)
        print(f"{new} with the map's z_e at its true bias: {np.round(res.success.mean(-1)[:, 0], 3)}", flush=True)


if __name__ == "__main__":
    main()

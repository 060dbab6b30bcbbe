"""The policy's cap on a new drive when its commands are scaled per axis: a new robot acting with a
pretrained profile's z_e (its true latent where the sensor is the same), each action clipped to
the policy's range, multiplied by (speed, turn) and clipped again, as the descriptor's drive fit
sends it (adapt/drive_fit.py, ``compensate_up``). Success per task, deterministic policy, no
identification: what a drive correction from an exact drive estimate reaches.

    python benchmarks/command_scale.py configs/husky_grid.yaml DIR/seed_2 diff_slow:diff0 --scale 1:1 --scale 1.146:0.825

husky_grid's diff0-2 are weakened by a random 0-35 % per episode and axis, so the policy knows
0.825 of their spec sheet (2.5 m/s, 4 rad/s): diff_slow (1.8 m/s, 4 rad/s) is 1.146 : 0.825 of
it, diff_weak (gain 0.7) 1.179 : 1.179.
"""

from __future__ import annotations

import argparse

import numpy as np

from bullet_transfer.config import load_config
from bullet_transfer.envs.nav_batch import NavBatch
from bullet_transfer.learn.latents import cell_latents
from bullet_transfer.learn.rollout import run_episodes
from bullet_transfer.pipeline.artifacts import load_seed


class ScaledCommands(NavBatch):
    """A NavBatch whose commands are scaled per axis after the policy's clip (and clipped again)."""

    def __init__(self, *args, scale: tuple[float, float], **kwargs):
        super().__init__(*args, **kwargs)
        self.scale = np.asarray(scale, dtype=float)

    def step(self, actions):
        return super().step(np.clip(np.clip(np.asarray(actions, dtype=float), -1.0, 1.0) * self.scale, -1.0, 1.0))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("seed_dir")
    ap.add_argument("pairs", help="comma-separated new:pretrained profile names")
    ap.add_argument("--scale", action="append", default=[], metavar="SPEED:TURN", help="repeatable; default 1:1")
    ap.add_argument("--episodes", type=int, default=500)
    args = ap.parse_args(argv)
    model, grid_cfg, seed = load_seed(args.seed_dir)
    by = {p.name: p for p in load_config(args.config).hardware}
    pretrained = [p.name for p in grid_cfg.pretrain_profiles]
    latents = cell_latents(model, len(grid_cfg.pretrain.tasks))  # (T, E, z_dim) at the pretrained means
    stream = seed + 1000  # not the final evaluation's noise stream
    for pair in args.pairs.split(","):
        new, old = pair.split(":")
        if new not in by or old not in pretrained:
            raise SystemExit(f"command_scale.py: {pair!r}: {new!r} must be a profile of {args.config} and "
                             f"{old!r} one of the pretrained {pretrained}")
        for spec in args.scale or ["1:1"]:
            scale = tuple(float(x) for x in spec.split(":"))
            row = []
            for t in range(len(grid_cfg.pretrain.tasks)):
                z = latents[t, pretrained.index(old)].expand(args.episodes, -1).contiguous()
                batch = ScaledCommands(grid_cfg, [by[new]] * args.episodes, rng=np.random.default_rng(stream),
                                       scale=scale)
                try:
                    ro = run_episodes(model, batch, np.full(args.episodes, t), z, deterministic=True, seed=stream)
                finally:
                    batch.close()
                row.append(ro.success.mean())
            print(f"seed {seed} {new} with {old}'s z_e, commands x {scale[0]:g} : {scale[1]:g}: "
                  + " / ".join(f"{s:.3f}" for s in row), flush=True)


if __name__ == "__main__":
    main()

"""Command line: ``bullet-transfer {pretrain,evaluate,...}``.

User errors (a bad config, checkpoint or output folder) print one clear line to stderr and
exit with status 2; no traceback.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bullet_transfer.config import ConfigError, load_config
from bullet_transfer.io import OutputError
from bullet_transfer.learn.checkpoint import CheckpointError

USER_ERRORS = (ConfigError, CheckpointError, OutputError)


def _pretrain(args: argparse.Namespace) -> int:
    from bullet_transfer.learn.pretrain import pretrain_run

    cfg = load_config(args.config)
    seed = cfg.seeds[0] if args.seed is None else args.seed
    row = pretrain_run(cfg, Path(args.out), seed, resume=args.resume, progress=not args.quiet)
    print(f"pretrain {cfg.name} seed {seed}: {row['env_steps']} env steps, "
          f"eval min success {row.get('eval_success_min', float('nan')):.3f}, solved={row.get('solved', False)}")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from bullet_transfer.evaluation_stage import evaluate_run

    summary = evaluate_run(Path(args.run_dir), episodes=args.episodes)
    print(summary)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bullet-transfer", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    pt = sub.add_parser("pretrain", help="pretrain on the config's task x hardware grid")
    pt.add_argument("config", help="config path or shipped name (paper, smoke, mixed)")
    pt.add_argument("--out", required=True, help="run folder (created)")
    pt.add_argument("--seed", type=int, default=None, help="default: the config's first seed")
    pt.add_argument("--resume", action="store_true", help="continue from the folder's checkpoint")
    pt.add_argument("--quiet", action="store_true", help="no progress bar")
    pt.set_defaults(func=_pretrain)

    ev = sub.add_parser("evaluate", help="success matrix of a pretrained run folder")
    ev.add_argument("run_dir")
    ev.add_argument("--episodes", type=int, default=None, help="per cell (default: config)")
    ev.set_defaults(func=_evaluate)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except USER_ERRORS as exc:
        print(f"bullet-transfer: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("bullet-transfer: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

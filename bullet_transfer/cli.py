"""Command line: ``bullet-transfer {pretrain,evaluate,...}``.

User errors (a bad config, checkpoint or output folder) print one clear line to stderr and
exit with status 2; no traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def _import_pybullet_quietly() -> None:
    """PyBullet's C module prints its build time to stderr when first imported; that line would
    precede every CLI message. The CLI imports it first, with fd 2 pointed at /dev/null (a
    library import of bullet_transfer leaves PyBullet's output alone)."""
    if "pybullet" in sys.modules:
        return
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            import pybullet  # noqa: F401
    finally:
        os.dup2(saved, 2)
        os.close(saved)


_import_pybullet_quietly()

import yaml  # noqa: E402

from bullet_transfer.config import (MAX_SEED, ConfigError, EvaluationConfig, load_config,  # noqa: E402
                                    with_overrides)
from bullet_transfer.core.io import OutputError, check_output_path  # noqa: E402
from bullet_transfer.core.errors import (CheckpointError, NonFiniteCheckpointError, PluginError,  # noqa: E402
                                         PluginNonFiniteError, WorkerFailure)

USER_ERRORS = (ConfigError, CheckpointError, OutputError, PluginError)


def parse_overrides(pairs: list[str] | None) -> dict[str, object]:
    """``--set learner.lr=3e-4`` -> {"learner.lr": 0.0003} (values parsed as YAML)."""
    out: dict[str, object] = {}
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set {pair!r}: expected KEY=VALUE")
        try:
            out[key.strip()] = yaml.safe_load(value)
        except yaml.YAMLError:
            raise ConfigError(f"--set {pair!r}: value is not valid YAML") from None
    return out


def _load(args: argparse.Namespace):
    cfg = load_config(args.config)
    overrides = parse_overrides(getattr(args, "set", None))
    return with_overrides(cfg, overrides) if overrides else cfg


def _out(text: str) -> Path:
    """--out as a Path: "" (the current folder) and a filesystem root are refused."""
    return check_output_path(text)


def _locked(path: str | Path, command: str):
    """The locks of the run folder ``command`` writes into (see pipeline.lock.lock_folders)."""
    from bullet_transfer.pipeline.lock import lock_folders

    return lock_folders(path, command)


def _pretrain(args: argparse.Namespace) -> int:
    out = _out(args.out)
    cfg = _load(args)  # before the learner (torch) is imported: a bad config is a quick error
    from bullet_transfer.pipeline.pretrain import pretrain_run
    from bullet_transfer.pipeline.tensorboard import require_tensorboard

    seed = cfg.seeds[0] if args.seed is None else args.seed
    if not 0 <= seed <= MAX_SEED:
        raise ConfigError(f"--seed {seed}: allowed [0, {MAX_SEED}]")
    if args.tensorboard:
        require_tensorboard()  # before the folder is locked or written
    with _locked(out, "pretrain"):
        row = pretrain_run(cfg, out, seed, resume=args.resume, progress=not args.quiet, tensorboard=args.tensorboard)
    print(f"pretrain {cfg.name} seed {seed}: {row['env_steps']} env steps, "
          f"eval min success {row.get('eval_success_min', float('nan')):.3f}, solved={row.get('solved', False)}")
    return 0


def _field_range(section, name: str) -> tuple[int, int]:
    """The allowed range of a config field (schema metadata): one source for CLI limits."""
    import dataclasses

    return next(f.metadata["range"] for f in dataclasses.fields(section) if f.name == name)


def _run_dir(path: str) -> Path:
    p = Path(path)
    if not p.is_dir():
        raise OutputError(f"{p}: run folder not found")
    return p


def _transfer(args: argparse.Namespace) -> int:
    run_dir = _run_dir(args.run_dir)
    with _locked(run_dir, "transfer"):
        return _transfer_seeds(args, run_dir)


def _transfer_seeds(args: argparse.Namespace, run_dir: Path) -> int:
    from bullet_transfer.pipeline.artifacts import load_seed, seed_folders
    from bullet_transfer.pipeline.transfer import run_transfer

    for sd in seed_folders(run_dir):
        _, cfg, _ = load_seed(sd)
        if args.hardware is not None and args.hardware not in [h.name for h in cfg.hardware]:
            raise ConfigError(f"--hardware {args.hardware[:80]!r}: unknown profile; defined: "
                              f"{[h.name for h in cfg.hardware]}")
        if args.task is not None and args.task not in cfg.pretrain.tasks:
            raise ConfigError(f"--task {args.task}: must be one of {list(cfg.pretrain.tasks)}")
        res = run_transfer(sd, args.hardware, args.task)
        print(f"{sd}: transfer to {res['hardware']} on task {res['task']}: solved={res['solved']} "
              f"after {res['env_steps']} env steps; z_e nearest {res['nearest_pretrained']}")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from bullet_transfer.analysis.aggregate import aggregate_run, format_summary
    from bullet_transfer.pipeline.artifacts import seed_folders
    from bullet_transfer.pipeline.evaluate import run_evaluation

    run_dir = _run_dir(args.run_dir)
    if args.episodes is not None:
        lo, hi = _field_range(EvaluationConfig, "episodes_per_cell")
        if not lo <= args.episodes <= hi:
            raise ConfigError(f"--episodes {args.episodes}: allowed [{lo}, {hi}] per cell")
    with _locked(run_dir, "evaluate"):
        for sd in seed_folders(run_dir):
            run_evaluation(sd, episodes=args.episodes)
        print(format_summary(aggregate_run(run_dir, episodes=args.episodes)))
    return 0


def _run(args: argparse.Namespace) -> int:
    out = _out(args.out)
    cfg = _load(args)  # before the learner (torch) is imported: a bad config is a quick error
    from bullet_transfer.core.processes import available_cpus
    from bullet_transfer.pipeline.layout import RunFolder
    from bullet_transfer.run.runner import Runner, parse_seeds

    seeds = parse_seeds(args.seeds) if args.seeds else None
    n_seeds = len(seeds or cfg.seeds)
    workers = args.workers if args.workers is not None else min(n_seeds, available_cpus())
    if workers < 1:
        raise ConfigError(f"--workers {workers}: must be at least 1")
    record = Runner(cfg, out, seeds, baselines=args.baselines, transfer_map=args.transfer_map,
                    progress=not args.quiet, workers=workers, tensorboard=args.tensorboard).run()
    print(f"run {cfg.name}: report at {RunFolder(args.out).index} "
          f"({record['last_run_seconds']:.0f} s this invocation)")
    return 0


def _report(args: argparse.Namespace) -> int:
    from bullet_transfer.report.build import build_report

    run_dir = _run_dir(args.run_dir)
    with _locked(run_dir, "report"):
        print(build_report(run_dir))
    return 0


def _sweep(args: argparse.Namespace) -> int:
    out = _out(args.out)
    cfg = _load(args)  # before the learner (torch) is imported: a bad config is a quick error
    from bullet_transfer.run.runner import parse_seeds
    from bullet_transfer.run.sweep import RayNotInstalled, format_summary, run_sweep

    seeds = parse_seeds(args.seeds) if args.seeds else cfg.seeds
    try:
        res = run_sweep(cfg, seeds, out, backend=args.backend, workers=args.workers,
                        cpus_per_run=args.cpus_per_run, progress=not args.quiet)
    except RayNotInstalled as exc:
        print(f"bullet-transfer: error: {exc}", file=sys.stderr)
        return 2
    print(format_summary(res))
    return 0 if res.ok else 1


def _bench(args: argparse.Namespace) -> int:
    out = _out(args.out)
    from bullet_transfer.bench.reuse import parse_reuse
    from bullet_transfer.bench.suite import load_suite, parse_method

    suite = load_suite(args.suite)  # before torch: a bad suite is a quick error
    reuse = parse_reuse(args.reuse_grid or [], suite.grids)
    if args.scenarios is not None:
        suite = suite.with_scenarios([s.strip() for s in args.scenarios.split(",") if s.strip()])
    from bullet_transfer.bench.runner import BenchRunner
    from bullet_transfer.run.runner import parse_seeds
    from bullet_transfer.run.sweep import RayNotInstalled

    methods = list(suite.methods)
    if args.methods:
        wanted = [m.strip() for m in args.methods.split(",") if m.strip()]
        unknown = [m for m in wanted if m not in [x.name for x in methods]]
        if unknown:
            raise ConfigError(f"--methods {','.join(unknown)}: not a method of suite {suite.name}; "
                              f"its methods: {[m.name for m in suite.methods]} (add others with --add-method)")
        methods = [m for m in methods if m.name in wanted]
    for spec in args.add_method or []:
        kind, _, target = spec.partition(":")
        if kind not in ("adapter", "identifier") or not target:
            raise ConfigError(f"--add-method {spec!r}: expected adapter:NAME or identifier:NAME")
        m = parse_method("--add-method", spec, {"name": f"{target}_{kind}" if any(
            x.name == target for x in methods) else target, kind: target}, suite.grids)
        methods.append(m)
    if any(m.kind == "baseline" for m in methods):
        try:
            import stable_baselines3  # noqa: F401
        except ImportError:
            raise ConfigError("the method sb3_scratch needs Stable-Baselines3: pip install 'bullet-transfer[sb3]', "
                              "or leave it out with --methods") from None
    seeds = parse_seeds(args.seeds) if args.seeds else (0,)
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers {args.workers}: must be at least 1")
    try:
        res = BenchRunner(suite, out, seeds, methods, backend=args.backend, workers=args.workers,
                          progress=not args.quiet, reuse_grids=reuse).run()
    except RayNotInstalled as exc:
        print(f"bullet-transfer: error: {exc}", file=sys.stderr)
        return 2
    n_cells = sum(len(r["cells"]) for r in res.summary["table"])
    print(f"bench {suite.name} v{suite.version}: {len(suite.scenarios)} scenarios x {len(methods)} methods "
          f"({n_cells} cells), seeds {list(seeds)}; table at {out / 'index.html'} ({res.seconds:.0f} s)")
    for job in res.failed:
        print(f"  failed: {job}", file=sys.stderr)
    return 0 if res.ok else 1


SIM_WORKERS_ENV = "BULLET_TRANSFER_SIM_WORKERS"
TENSORBOARD_HELP = ("also write pretraining's metrics as TensorBoard event files to seed_<s>/tensorboard/ "
                    "(pip install 'bullet-transfer[tensorboard]'; view: tensorboard --logdir OUT)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bullet-transfer", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    pt = sub.add_parser("pretrain", help="pretrain on the config's task x hardware grid")
    pt.add_argument("config", help="config path or shipped name (paper, smoke, mixed)")
    pt.add_argument("--out", required=True, help="run folder (created)")
    pt.add_argument("--seed", type=int, default=None, help="default: the config's first seed")
    pt.add_argument("--resume", action="store_true", help="continue from the folder's checkpoint")
    pt.add_argument("--quiet", action="store_true", help="no progress bar")
    pt.add_argument("--tensorboard", action="store_true", help=TENSORBOARD_HELP)
    pt.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config value")
    pt.set_defaults(func=_pretrain)

    tr = sub.add_parser("transfer", help="train a new hardware embedding with everything else frozen")
    tr.add_argument("run_dir", help="a pretrain folder, or a run folder with seed_* folders")
    tr.add_argument("--hardware", default=None, help="profile name (default: config transfer.hardware)")
    tr.add_argument("--task", type=int, default=None, help="training task (default: config transfer.task)")
    tr.set_defaults(func=_transfer)

    ev = sub.add_parser("evaluate", help="success matrices with confidence intervals")
    ev.add_argument("run_dir")
    ev.add_argument("--episodes", type=int, default=None, help="per cell (default: config)")
    ev.set_defaults(func=_evaluate)

    rn = sub.add_parser("run", help="pretrain, transfer, evaluate, identify, [baselines], report")
    rn.add_argument("config", help="config path or shipped name")
    rn.add_argument("--out", required=True, help="run folder, e.g. reports/paper")
    rn.add_argument("--seeds", default=None, help="e.g. 0-4 or 0,2 (default: the config's seeds)")
    rn.add_argument("--baselines", action="store_true", help="also run the baselines")
    rn.add_argument("--transfer-map", action="store_true", help="also transfer over a grid of unseen biases")
    rn.add_argument("--workers", type=int, default=None,
                    help="seeds run in parallel processes (default: min(seeds, CPU count)); 1: one after another")
    rn.add_argument("--quiet", action="store_true")
    rn.add_argument("--tensorboard", action="store_true", help=TENSORBOARD_HELP)
    rn.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config value")
    rn.set_defaults(func=_run)

    sw = sub.add_parser("sweep", help="one complete run per seed in parallel (local processes or Ray)")
    sw.add_argument("config", help="config path or shipped name")
    sw.add_argument("--out", required=True, help="sweep folder: runs/seed_<s>/, seed_<s> links, report")
    sw.add_argument("--seeds", default=None, help="e.g. 0-9 or 0,2 (default: the config's seeds)")
    sw.add_argument("--backend", choices=("local", "ray"), default="local",
                    help="local process pool (default) or Ray (pip install 'bullet-transfer[ray]')")
    sw.add_argument("--workers", type=int, default=None,
                    help="parallel runs (local) / CPUs of a locally started Ray (default: CPU count)")
    sw.add_argument("--cpus-per-run", type=int, default=1,
                    help="ray: num_cpus of each run's task, also its torch threads (default 1)")
    sw.add_argument("--quiet", action="store_true", help="no progress bar")
    sw.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config value")
    sw.set_defaults(func=_sweep)

    bn = sub.add_parser("bench", help="a benchmark suite: scenarios x methods on pretrained grids, one table")
    bn.add_argument("suite", help="suite path or shipped name (standard, smoke; configs/bench/)")
    bn.add_argument("--out", required=True, help="bench folder (created; a re-run resumes it)")
    bn.add_argument("--seeds", default=None, help="e.g. 0-2 (default: 0)")
    bn.add_argument("--methods", default=None, help="comma-separated: only these methods of the suite")
    bn.add_argument("--scenarios", default=None, help="comma-separated: only these scenarios of the suite "
                    "(the folder keeps the suite's digest: a later run can add the others)")
    bn.add_argument("--add-method", action="append", metavar="KIND:NAME",
                    help="also run a registered method, e.g. adapter:nearest or identifier:nearest (a plug-in)")
    bn.add_argument("--reuse-grid", action="append", metavar="GRID=RUN_DIR",
                    help="a finished run of the grid's config stands in for its pretraining (docs/bench.md)")
    bn.add_argument("--backend", choices=("local", "ray"), default="local",
                    help="local process pool (default) or Ray (pip install 'bullet-transfer[ray]')")
    bn.add_argument("--workers", type=int, default=None, help="parallel jobs (default: CPU count)")
    bn.add_argument("--quiet", action="store_true", help="no progress bar")
    bn.set_defaults(func=_bench)

    for command in (pt, tr, ev, rn, sw):
        command.add_argument("--sim-workers", type=int, default=None, metavar="N",
                             help="processes that step part of each batch's PyBullet clients and run whole "
                                  "profiles of evaluations, so one run uses several cores (same numbers for "
                                  f"any N; default: CPU count - 1, or ${SIM_WORKERS_ENV}; 0: all here)")

    rp = sub.add_parser("report", help="rebuild the report of a run folder from its artifacts")
    rp.add_argument("run_dir")
    rp.set_defaults(func=_report)
    return p


def _use_sim_workers(args: argparse.Namespace) -> None:
    """Simulation workers for this command: ``--sim-workers``, else $BULLET_TRANSFER_SIM_WORKERS,
    else the cores beyond this process's own. Each is a physics worker (sim/parallel.py: part of
    every batch's PyBullet clients) and an evaluation worker (learn/eval_workers.py: whole
    profiles of an evaluation). Seeds or sweep runs in parallel processes start with none, so
    they never oversubscribe the machine."""
    from bullet_transfer.core.processes import physics_workers_for
    from bullet_transfer.learn.eval_workers import set_eval_workers
    from bullet_transfer.sim.parallel import set_physics_workers

    n = getattr(args, "sim_workers", None)
    if n is None:
        env = os.environ.get(SIM_WORKERS_ENV, "").strip()
        if env and not env.isdigit():
            raise ConfigError(f"${SIM_WORKERS_ENV}={env!r}: must be a whole number >= 0")
        n = int(env) if env else physics_workers_for(1)
    if n < 0:
        raise ConfigError(f"--sim-workers {n}: must be at least 0")
    set_physics_workers(n)
    set_eval_workers(min(n, 1))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        _use_sim_workers(args)
        return args.func(args)
    except USER_ERRORS as exc:
        print(f"bullet-transfer: error: {exc}", file=sys.stderr)
        return 2
    except (NonFiniteCheckpointError, PluginNonFiniteError) as exc:  # NaN / inf in a file read back or a method's result
        print(f"bullet-transfer: error: {exc}", file=sys.stderr)
        return 3
    except FloatingPointError as exc:  # ppo.NonFiniteError: training diverged
        print(f"bullet-transfer: training stopped: {exc}", file=sys.stderr)
        return 3
    except WorkerFailure as exc:  # a worker process died twice under a stage
        print(f"bullet-transfer: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        from bullet_transfer.core.processes import kill_children

        kill_children()  # the workers ignore Ctrl-C; the physics workers end with this process
        print("bullet-transfer: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

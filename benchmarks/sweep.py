"""Sweep benchmarks, each side by side in one run.

    python benchmarks/sweep.py speedup [--seeds 0-3] [--repeats 3] [--episodes N]   # 1 vs 2 workers, paper config
    python benchmarks/sweep.py contention [--seeds 1] [--repeats 3]   # one run alone vs two at once
    python benchmarks/sweep.py grid                        # env steps to the target: 4x4 vs 8x8

``speedup`` runs the same local sweep (pretrain, transfer, evaluate, identify, report per
seed) with 1 and with 2 workers, ``--repeats`` times in alternating order, and prints the
wall times, where they went, and the ratios (target >= 1.7x on 2 cores). It checks that both
sides pretrained every seed for the same env steps. ``contention`` times one pretraining
alone and two copies of it at once (each in its own worker process, as a sweep runs them),
alternating, and prints how much slower a run gets when both cores are busy: the part of a
speed-up below 2x that no scheduling can recover. ``grid`` pretrains the paper's 4 x 4 grid
and the 8 x 8 grid (configs/grid8.yaml: 8 goals on a circle x 8 sensor biases) and prints the
env steps each needed to reach the success target (target: 8 x 8 < 4x the 4 x 4's).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from bullet_transfer.config import load_config, with_overrides
from bullet_transfer.core.io import read_csv
from bullet_transfer.pipeline.pretrain import pretrain_run
from bullet_transfer.pipeline.layout import RunFolder
from bullet_transfer.run.runner import parse_seeds
from bullet_transfer.run.sweep import run_sweep
from bullet_transfer.core.processes import process_pool


def timeline(out: Path) -> tuple[list[str], dict[int, int], float]:
    """Where a sweep's wall time went (each run's span and stage seconds, the aggregate
    report), each seed's pretraining env steps (to check both sides did the same work) and
    the sum of the runs' seconds."""
    rec = json.loads(RunFolder(out).sweep_record.read_text())
    lines, steps = [], {}
    for r in rec["runs"]:
        run_dir = out / r["run_dir"]
        stages = json.loads(RunFolder(run_dir).record.read_text())["stages"]
        steps[r["seed"]] = int(read_csv(RunFolder(run_dir).seed(r['seed']).metrics)[-1]["env_steps"])
        parts = ", ".join(f"{name.split('/', 1)[-1]} {st['seconds']:.1f}" for name, st in stages.items())
        start, end = r["span_s"]
        lines.append(f"  seed {r['seed']}: {start:6.1f} -> {end:6.1f} s ({r['seconds']:.1f} s busy; "
                     f"{steps[r['seed']]:,} pretraining env steps; stages: {parts})")
    lines.append(f"  aggregate report {rec['report_seconds']:.1f} s")
    return lines, steps, sum(r["seconds"] for r in rec["runs"])


def speedup(seeds: tuple[int, ...], episodes: int | None, repeats: int) -> None:
    # The paper config as it is (500 evaluation episodes per cell) unless --episodes says
    # otherwise (fewer keep the benchmark short; both sides get the same).
    cfg = load_config("paper")
    if episodes is not None:
        cfg = with_overrides(cfg, {"evaluation.episodes_per_cell": episodes})
    print(f"paper config, {cfg.evaluation.episodes_per_cell} evaluation episodes per cell", flush=True)
    ratios, corrected, reference = [], [], None
    for rep in range(repeats):
        walls, busy = {}, {}
        # Alternate the order, so that a drift of the machine's speed favours neither side.
        for workers in ((1, 2) if rep % 2 == 0 else (2, 1)):
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                res = run_sweep(cfg, seeds, Path(tmp) / "sweep", backend="local", workers=workers, progress=False)
                walls[workers] = time.perf_counter() - t0
                assert res.ok, res.failed
                lines, steps, busy[workers] = timeline(Path(tmp) / "sweep")
            reference = reference or steps
            assert steps == reference, f"the runs differ between sweeps: {steps} vs {reference}"
            print(f"repeat {rep + 1}: {len(seeds)} seeds, {workers} worker(s): {walls[workers]:.1f} s", flush=True)
            print("\n".join(lines), flush=True)
        ratios.append(walls[1] / walls[2])
        # The machine's speed drifts by tens of percent over minutes (shared host), so the same
        # runs take longer in one sweep than in the other. run_speed = sum of run seconds with
        # 2 workers / with 1 worker (> 1: the runs were slower in the 2-worker sweep, from drift
        # or from contention between the two); the ratio times run_speed is the speed-up the
        # sweep's scheduling gives at equal run speed (packing, start-up, serial report).
        run_speed = busy[2] / busy[1]
        corrected.append(ratios[-1] * run_speed)
        print(f"repeat {rep + 1}: speed-up 2 workers vs 1: {ratios[-1]:.2f}x; run seconds 2 workers / 1 worker "
              f"{run_speed:.3f}; packing {busy[2] / (2 * walls[2]):.3f}; at equal run speed {corrected[-1]:.2f}x",
              flush=True)
    print(f"speed-up over {repeats} repeat(s): median {statistics.median(ratios):.2f}x, min {min(ratios):.2f}x, "
          f"max {max(ratios):.2f}x (target >= 1.7x); at equal run speed: median {statistics.median(corrected):.2f}x, "
          f"min {min(corrected):.2f}x, max {max(corrected):.2f}x")


def _warm_up(_: int) -> None:
    import bullet_transfer.learn.ppo  # noqa: F401  (the imports, out of the timed part)

    time.sleep(1.0)  # long enough that each of the two workers gets one


def _timed_pretraining(seed: int) -> tuple[float, int]:
    cfg = load_config("paper")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        last = pretrain_run(cfg, Path(tmp), seed, progress=False)
        return time.perf_counter() - t0, last["env_steps"]


def contention(seed: int, repeats: int) -> None:
    ratios = []
    # Two spawned single-thread workers, as a local sweep with 2 workers has; started once and
    # warmed up, so the figures hold pretraining only (no interpreter start, no imports).
    with process_pool(2, threads=1) as pool:
        list(pool.map(_warm_up, [0, 1]))
        for rep in range(repeats):
            times: dict[str, list[float]] = {}
            for mode in (("alone", "together") if rep % 2 == 0 else ("together", "alone")):
                futs = [pool.submit(_timed_pretraining, seed) for _ in range(1 if mode == "alone" else 2)]
                res = [f.result() for f in futs]  # "alone": the other worker idles meanwhile
                assert len({steps for _, steps in res}) == 1, res
                times[mode] = [t for t, _ in res]
            ratios.append(statistics.mean(times["together"]) / times["alone"][0])
            print(f"repeat {rep + 1}: seed {seed} pretraining alone {times['alone'][0]:.1f} s; two at once "
                  f"{' and '.join(f'{t:.1f}' for t in times['together'])} s; ratio {ratios[-1]:.3f}", flush=True)
    print(f"slow-down of a run with both cores busy over {repeats} repeat(s): median {statistics.median(ratios):.3f} "
          f"(min {min(ratios):.3f}, max {max(ratios):.3f}); at steady machine speed a 2-worker speed-up "
          f"cannot exceed 2 / this")


def grid(seed: int) -> None:
    steps = {}
    for name in ("paper", "grid8"):
        cfg = load_config(name)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            last = pretrain_run(cfg, Path(tmp), seed, progress=False)
            wall = time.perf_counter() - t0
        steps[name] = last["env_steps"]
        print(f"{name}: {len(cfg.pretrain.tasks)}x{len(cfg.pretrain.hardware)} grid, {last['env_steps']:,} training "
              f"env steps (+{last.get('eval_env_steps', 0):,} in stopping-rule evaluations), {wall:.0f} s, "
              f"solved={last.get('solved', False)}, screen min {last.get('eval_success_min')}, "
              f"confirmed min {last.get('eval_confirmed_min', '-')} over {last.get('eval_confirmed_cells', 0)} cells",
              flush=True)
    print(f"8x8 / 4x4 env steps: {steps['grid8'] / steps['paper']:.2f}x (target < 4x)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("which", choices=["speedup", "contention", "grid"])
    ap.add_argument("--seeds", default=None, help="default: 0-3 (speedup), 1 (contention), 0 (grid)")
    ap.add_argument("--episodes", type=int, default=None,
                    help="evaluation episodes per cell (speedup; default: the config's own, 500)")
    ap.add_argument("--repeats", type=int, default=3, help="pairs, in alternating order (speedup, contention)")
    args = ap.parse_args()
    if args.which == "speedup":
        speedup(parse_seeds(args.seeds or "0-3"), args.episodes, args.repeats)
    elif args.which == "contention":
        contention(parse_seeds(args.seeds or "1")[0], args.repeats)
    else:
        grid(parse_seeds(args.seeds or "0")[0])


if __name__ == "__main__":
    main()

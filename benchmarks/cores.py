"""Old vs new, side by side: one command timed on another commit and on this checkout, in turn.

    python benchmarks/cores.py --old 9d59284 --rounds 2 -- run configs/paper.yaml
    python benchmarks/cores.py --old 9d59284 --rounds 2 --new-too "--sim-workers 0" -- run configs/paper.yaml
    python benchmarks/cores.py --old 9d59284 --rounds 1 --pytest
    python benchmarks/cores.py --old 9d59284 --rounds 2 --pytest --new-too "--dist worksteal"

The old commit is checked out in a temporary git worktree and run with PYTHONPATH pointing at
it; the new one is this checkout. Variants run in alternation (A B A B ...), because this
machine's speed drifts by 25-50 % within a session. A ``run`` command gets a fresh ``--out``
per variant and round; the script prints the wall seconds of each, the stage seconds from
run.json, and whether every number of summary.json (timings left out) equals the first
variant's. ``--pytest`` times the README's test command in each tree instead.

It also prints the CPU seconds (user + sys of the command and every process it waited for:
physics and evaluation workers, xdist workers). Half of that is the least wall time two cores
could take for the same work: a target below it needs less work, not more parallelism.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TEST_COMMAND = [sys.executable, "-m", "pytest", "-q", "-n", "auto", "-m", "not slow"]


def _numbers(d):
    """summary.json without what may differ between equal runs (timings, paths, provenance; the
    config hash, which changes when the schema gains a field, even one left at its default)."""
    if isinstance(d, dict):
        return {k: _numbers(v) for k, v in d.items()
                if "second" not in k and "wall" not in k
                and k not in ("provenance", "links", "generated_at", "config_hash")}
    if isinstance(d, list):
        return [_numbers(x) for x in d]
    return d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", required=True, help="git ref of the old version")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--new-too", default=None, metavar="ARGS",
                    help="also time the new version with these extra arguments (e.g. '--sim-workers 0'; "
                         "with --pytest, pytest's)")
    ap.add_argument("--pytest", action="store_true", help="time the README's test command instead")
    ap.add_argument("command", nargs="*", help="bullet-transfer arguments, e.g. run configs/paper.yaml")
    args = ap.parse_args()
    if not args.pytest and not args.command:
        ap.error("give a bullet-transfer command after --, or --pytest")
    work = Path(tempfile.mkdtemp(prefix="cores-bench-"))
    old_tree = work / "old"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(old_tree), args.old],
                   check=True, capture_output=True)
    variants = [("old " + args.old, old_tree, []), ("new", ROOT, [])]
    if args.new_too:
        variants.append((f"new {args.new_too}", ROOT, shlex.split(args.new_too)))
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; "
          f"command: {'pytest (README)' if args.pytest else ' '.join(args.command)}", flush=True)
    rows, reference = [], None
    try:
        for rnd in range(args.rounds):
            for label, tree, extra in variants:
                env = {**os.environ, "PYTHONPATH": str(tree), "MPLBACKEND": "Agg"}
                env.pop("BULLET_TRANSFER_SIM_WORKERS", None)
                out = work / f"{label.replace(' ', '_')}_{rnd}"
                cmd = ([*TEST_COMMAND, *extra] if args.pytest else
                       [sys.executable, "-m", "bullet_transfer.cli", *args.command, *extra, "--out", str(out), "--quiet"])
                t0, cpu0 = time.perf_counter(), _children_cpu()
                proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
                wall, cpu = time.perf_counter() - t0, _children_cpu() - cpu0
                if proc.returncode != 0:
                    sys.exit(f"{label}: exit {proc.returncode}\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
                stages, same = {}, "-"
                if not args.pytest:
                    record = json.loads((out / "run.json").read_text())
                    stages = {k.split("/", 1)[-1]: v["seconds"] for k, v in record["stages"].items()}
                    numbers = _numbers(json.loads((out / "summary.json").read_text()))
                    reference = numbers if reference is None else reference
                    same = "yes" if numbers == reference else "NO"
                else:
                    stages = {"result": proc.stdout.strip().splitlines()[-1]}
                rows.append((rnd, label, wall, cpu, same, stages))
                print(f"round {rnd} | {label} | {wall:.1f} s wall | {cpu:.1f} CPU s | numbers as the first: {same} "
                      f"| {stages}", flush=True)
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old_tree)], capture_output=True)
    print("\n| variant | wall s (each round) | mean | ratio to old | CPU s (mean) | CPU / 2 |")
    print("|---|---|---:|---:|---:|---:|")
    means: dict[str, tuple[float, float]] = {}
    for _, label, *_ in rows:
        if label not in means:
            mine = [(w, c) for _, lab, w, c, *_ in rows if lab == label]
            means[label] = (sum(w for w, _ in mine) / len(mine), sum(c for _, c in mine) / len(mine))
    base = next(iter(means.values()))[0]
    for label, (m, c) in means.items():
        walls = ", ".join(f"{w:.1f}" for _, lab, w, *_ in rows if lab == label)
        print(f"| {label} | {walls} | {m:.1f} | {m / base:.2f} | {c:.1f} | {c / 2:.1f} |")


def _children_cpu() -> float:
    """User + sys seconds of every child process this one has waited for so far."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


if __name__ == "__main__":
    main()

"""A sweep on a 2-node Ray cluster on this machine survives losing a node (issue #19).

    python benchmarks/ray_node_kill.py [--seeds 0-2] [--episodes 8] [--kill-after 2]
                                       [--kill-at checkpoint|start] [--out DIR]

One command, everything started and stopped by it:

1. a local sweep of the smoke config (``--backend local --workers 2``, one torch thread per
   run) over ``--seeds``: the reference numbers;
2. a Ray head node (``ray start --head --port=<free> --num-cpus=1 --include-dashboard=false``)
   and a second node (``ray start --address=127.0.0.1:<port> --num-cpus=1``, resource tag
   ``victim``), each with its own ``--temp-dir`` and in its own session, the second joining
   through loopback (Ray still advertises both nodes under this machine's address);
3. the same sweep with ``--backend ray --cpus-per-run 1`` against that address
   (``RAY_ADDRESS``), as a separate process (the driver attaches to the head node's raylet);
4. as soon as a run's task has been running on the second node for ``--kill-after`` seconds
   (a process of that node's session titled ``ray::run_task``; its run is the one whose
   ``.lock`` it holds open) and, with ``--kill-at checkpoint`` (the default), that run has
   written its first pretraining checkpoint, so that the retry resumes a pretraining half
   done: SIGKILL to the second node's process groups (its raylet, agents and the worker
   running the run);
5. waits for the sweep to finish (the driver retries the lost run on the head node), then
   compares every value of the aggregate summary.json, of each run's own summary.json and of
   each seed's pretraining metrics.csv (less its timing columns) with the local sweep's, and prints
   wall time, the retries seen (sweep.json) and whether the numbers are identical.

Both nodes are stopped in a ``finally`` block by SIGKILL to their own process groups (not
``ray stop``, which stops every Ray process on the machine, other users' included), and
their temp dirs are removed. Exit status 0 only if every run completed, at least one run was
retried after the node kill, and the numbers are identical.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bullet_transfer.run.runner import parse_seeds

RAY = str(Path(sys.executable).with_name("ray")) if Path(sys.executable).with_name("ray").exists() else "ray"
CLI = [sys.executable, "-c", "import sys; from bullet_transfer.cli import main; sys.exit(main())"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sweep_cmd(seeds: str, episodes: int, out: Path, *backend: str) -> list[str]:
    return [*CLI, "sweep", "smoke", "--seeds", seeds, "--workers", "2", "--quiet",
            "--set", f"evaluation.episodes_per_cell={episodes}", "--out", str(out), *backend]


def session_processes(sid: int) -> dict[int, tuple[int, str]]:
    """pid -> (process group, title) of every live process in session ``sid``. A node's
    raylet, log monitor and agents share the process group of its ``ray start``; each worker
    the raylet starts gets a process group of its own, in the same session."""
    found = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            fields = stat[stat.rindex(")") + 2:].split()  # state, ppid, pgrp, ...
            if int(fields[3]) != sid or fields[0] == "Z":
                continue
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except (OSError, ValueError, IndexError):
            continue
        found[int(entry)] = (int(fields[2]), cmd)
    return found


class Node:
    """One ``ray start`` node in its own session (so that killing the session's process
    groups kills that node, its workers included, and nothing else) and its own temp dir."""

    def __init__(self, name: str, args: list[str], temp_dir: Path):
        self.name, self.temp_dir = name, temp_dir
        cmd = [RAY, "start", *args, "--num-cpus=1",
               f"--temp-dir={temp_dir}", "--disable-usage-stats"]
        log = open(temp_dir.parent / f"{name}_start.log", "w")
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        self.sid = proc.pid  # the session leader exits once the node is up; its session stays
        try:
            rc = proc.wait(timeout=120)
            log.close()
            if rc != 0:
                raise RuntimeError(f"{' '.join(cmd)} exited {rc}: {(temp_dir.parent / f'{name}_start.log').read_text()}")
            if not any("raylet" in c for _, c in session_processes(self.sid).values()):
                raise RuntimeError(f"{name}: no raylet in session {self.sid}")
        except BaseException:
            proc.kill()
            self.kill()  # whatever of the node did start
            raise

    def kill(self) -> int:
        """SIGKILL to every process group of the node's session (the raylet's first); the
        number of processes they held."""
        procs = session_processes(self.sid)
        for pgid in sorted({g for g, _ in procs.values()}, key=lambda g: g != self.sid):
            try:
                os.killpg(pgid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        return len(procs)


def run_of(pid: int) -> int | None:
    """The seed whose run folder lock (``runs/seed_<s>/.lock``) process ``pid`` holds open."""
    try:
        fds = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return None
    for fd in fds:
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        m = re.search(r"/runs/seed_(\d+)/\.lock$", target)
        if m:
            return int(m.group(1))
    return None


def has_checkpoint(out: Path, seed: int | None) -> bool:
    return seed is not None and (out / "runs" / f"seed_{seed}" / f"seed_{seed}" / "checkpoint.pt").exists()


def read_record(out: Path) -> dict[str, Any]:
    try:
        return json.loads((out / "sweep.json").read_text())
    except (OSError, ValueError):
        return {"runs": [], "tasks": []}


def metrics(path: Path) -> list[dict[str, str]]:
    """metrics.csv without its timing columns (wall, simulation and update seconds)."""
    with open(path, newline="") as fh:
        return [{k: v for k, v in row.items() if not k.endswith("_seconds")} for row in csv.DictReader(fh)]


def flatten(x: Any, path: str = "") -> dict[str, Any]:
    if isinstance(x, dict):
        return {k: v for key, val in x.items() for k, v in flatten(val, f"{path}.{key}").items()}
    if isinstance(x, list):
        return {k: v for i, val in enumerate(x) for k, v in flatten(val, f"{path}[{i}]").items()}
    return {path: x}


def compare(a: Path, b: Path) -> tuple[int, list[str]]:
    """Number of numeric leaves compared, and every leaf (any type) that differs."""
    fa, fb = flatten(json.loads(a.read_text())), flatten(json.loads(b.read_text()))
    diff = [f"{k}: {fa.get(k, '<missing>')!r} vs {fb.get(k, '<missing>')!r}"
            for k in sorted(set(fa) | set(fb)) if fa.get(k, object()) != fb.get(k, object())]
    numbers = sum(isinstance(v, (int, float)) and not isinstance(v, bool) for v in fa.values())
    return numbers, diff


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="0-2")
    ap.add_argument("--episodes", type=int, default=8, help="evaluation.episodes_per_cell (both sweeps)")
    ap.add_argument("--kill-at", choices=("checkpoint", "start"), default="checkpoint",
                    help="kill once the victim's run has a pretraining checkpoint, or regardless")
    ap.add_argument("--kill-after", type=float, default=2.0,
                    help="seconds a run's task must have run on the second node before the kill")
    ap.add_argument("--out", help="keep the sweeps here (default: a temp dir, removed)")
    args = ap.parse_args()

    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="ray_node_kill_"))
    root.mkdir(parents=True, exist_ok=True)
    local_out, ray_out = root / "local", root / "ray"
    t_all = time.perf_counter()

    print(f"local sweep, seeds {args.seeds} ...", flush=True)
    t0 = time.perf_counter()
    subprocess.run(sweep_cmd(args.seeds, args.episodes, local_out, "--backend", "local"), check=True)
    t_local = time.perf_counter() - t0

    nodes: list[Node] = []
    sweep = None
    killed: dict[str, Any] = {}
    try:
        port = free_port()
        tmp = Path(tempfile.mkdtemp(prefix="ray_nodes_", dir="/tmp"))  # short: Ray's socket paths
        (tmp / "head").mkdir()
        (tmp / "victim").mkdir()
        t0 = time.perf_counter()
        nodes.append(Node("head", ["--head", f"--port={port}", "--include-dashboard=false"], tmp / "head"))
        nodes.append(Node("victim", [f"--address=127.0.0.1:{port}", '--resources={"victim": 1}'], tmp / "victim"))
        head, victim = nodes
        print(f"cluster up in {time.perf_counter() - t0:.1f} s: head session {head.sid}, "
              f"second node session {victim.sid}, GCS 127.0.0.1:{port}", flush=True)

        env = {**os.environ, "RAY_ADDRESS": f"127.0.0.1:{port}"}
        err_path = root / "ray_sweep.stderr"
        t0 = time.perf_counter()
        with open(err_path, "w") as err:
            sweep = subprocess.Popen(sweep_cmd(args.seeds, args.episodes, ray_out, "--backend", "ray",
                                               "--cpus-per-run", "1"), env=env, stderr=err)
            seen: dict[int, float] = {}  # pid of a ray::run_task worker on the victim -> first seen
            while sweep.poll() is None:
                now = time.perf_counter()
                if killed:  # how long until the driver has recorded the lost run (sweep.json)
                    if "detected_s" not in killed and any(r["errors"] for r in read_record(ray_out)["runs"]):
                        killed["detected_s"] = round(now - t0 - killed["at_s"], 1)
                    time.sleep(0.2)
                    continue
                running = [p for p, (_, c) in session_processes(victim.sid).items()
                           if c.startswith("ray::run_task")]
                seen = {p: seen.get(p, now) for p in running}
                ready = [p for p, t in seen.items() if now - t >= args.kill_after
                         and (args.kill_at == "start" or has_checkpoint(ray_out, run_of(p)))]
                if ready:
                    seed = run_of(ready[0])
                    n = victim.kill()
                    killed = {"at_s": round(now - t0, 1), "task_pid": ready[0], "processes": n,
                              "seed": seed,
                              "checkpoints": {s: has_checkpoint(ray_out, s) for s in parse_seeds(args.seeds)}}
                    print(f"killed the second node at {killed['at_s']} s into the sweep (SIGKILL to the process "
                          f"groups of its session {victim.sid}: {n} processes, among them the worker pid "
                          f"{ready[0]} running seed {seed}, whose checkpoint on disk: "
                          f"{'yes' if has_checkpoint(ray_out, seed) else 'no'})",
                          flush=True)
                time.sleep(0.2)
            rc = sweep.wait()
        t_ray = time.perf_counter() - t0
    finally:
        if sweep is not None and sweep.poll() is None:
            sweep.kill()
        for node in nodes:
            node.kill()
        if nodes:
            shutil.rmtree(nodes[0].temp_dir.parent, ignore_errors=True)

    stderr = err_path.read_text()
    rec = read_record(ray_out)
    retried = [r for r in rec["runs"] if r["attempts"] > 1]
    numbers, diff = compare(local_out / "summary.json", ray_out / "summary.json")
    for s in parse_seeds(args.seeds):  # each run's own summary.json, and its pretraining metrics
        run_summary = Path("runs") / f"seed_{s}" / "summary.json"
        n, d = compare(local_out / run_summary, ray_out / run_summary)
        numbers, diff = numbers + n, diff + [f"{run_summary}{x}" for x in d]
        a, b = (metrics(out / f"seed_{s}" / "metrics.csv") for out in (local_out, ray_out))
        numbers += sum(len(row) for row in a)
        diff += [f"seed_{s}/metrics.csv row {i + 1} differs" for i in range(max(len(a), len(b)))
                 if i >= len(a) or i >= len(b) or a[i] != b[i]]
    ok_runs = sum(r["status"] == "ok" for r in rec["runs"])
    print(f"\nray sweep exit status {rc}: {ok_runs}/{len(rec['runs'])} runs ok in {t_ray:.0f} s "
          f"(local sweep {t_local:.0f} s, all {time.perf_counter() - t_all:.0f} s)")
    if not killed:
        print("the second node was never killed (no run's task ran on it long enough)")
    else:
        print(f"the driver had recorded the lost run {killed.get('detected_s', '?')} s after the kill "
              f"(sweep.json); tasks in the order handed out: {', '.join(rec['tasks'])}")
    for r in retried:
        ckpt = "a" if killed.get("checkpoints", {}).get(r["seed"]) else "no"
        print(f"  seed {r['seed']}: {r['attempts']} attempts, {r['status']} ({ckpt} pretraining checkpoint on "
              f"disk at the kill); errors: {[e[:120] for e in r['errors']]}")
    for line in stderr.splitlines():
        if line.startswith("sweep: seed"):
            print(f"  stderr: {line if len(line) <= 160 else line[:120] + ' ... ' + line[-30:]}")
    print(f"summary.json, runs/seed_<s>/summary.json and seed_<s>/metrics.csv (less its timing columns): "
          f"{numbers} values compared, "
          + ("identical to the local sweep" if not diff else f"{len(diff)} values differ:"))
    for d in diff[:20]:
        print(f"  {d}")
    again = sorted({t for t in rec["tasks"] if rec["tasks"].count(t) > 1})
    print(f"RESULT node_killed={bool(killed)} detected_s={killed.get('detected_s')} retries={len(retried)} "
          f"retried_tasks={','.join(again) or '-'} runs_ok={ok_runs}/{len(rec['runs'])} identical={not diff} "
          f"ray_sweep_s={t_ray:.0f} total_s={time.perf_counter() - t_all:.0f}")
    if not args.out:
        shutil.rmtree(root, ignore_errors=True)
    return 0 if rc == 0 and killed and retried and not diff and ok_runs == len(rec["runs"]) else 1


if __name__ == "__main__":
    sys.exit(main())

"""Where a pytest run's time goes, test by test: a pytest plugin that records each test's start,
end and CPU (its process's own and that of the children it waited for), one JSON file per xdist
worker, and a summary of them (per-worker busy time, the tests with the most wall time beyond
their CPU, the files by CPU).

    PYTHONPATH=benchmarks TIMELINE_DIR=/tmp/tl python -m pytest -q -n 2 -m "not slow" -p pytest_timeline
    python benchmarks/pytest_timeline.py /tmp/tl

CPU of processes a test does not wait for (Ray's, a fork server's workers) is not counted.
"""

from __future__ import annotations

import json
import os
import resource
import sys
import time
from collections import defaultdict
from pathlib import Path

import pytest

_rows: list[tuple] = []


def _cpu() -> tuple[float, float]:
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime, children.ru_utime + children.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    t0, (own0, kids0) = time.time(), _cpu()
    yield
    own1, kids1 = _cpu()
    _rows.append((os.environ.get("PYTEST_XDIST_WORKER", "main"), item.nodeid, t0, time.time(), own1 - own0, kids1 - kids0))


def pytest_sessionfinish(session):
    folder = Path(os.environ.get("TIMELINE_DIR", "."))
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"timeline_{os.environ.get('PYTEST_XDIST_WORKER', 'main')}.json").write_text(json.dumps(_rows))


def summarize(folder: Path, top: int = 15) -> None:
    rows = [r for f in sorted(folder.glob("timeline_*.json")) for r in json.loads(f.read_text())]
    if not rows:
        raise SystemExit(f"{folder}: no timeline_*.json (run pytest with -p pytest_timeline first)")
    start, end = min(r[2] for r in rows), max(r[3] for r in rows)
    print(f"span {end - start:.1f} s; tests' wall {sum(r[3] - r[2] for r in rows):.1f} s, CPU in process "
          f"{sum(r[4] for r in rows):.1f} s, in children waited for {sum(r[5] for r in rows):.1f} s")
    for worker in sorted({r[0] for r in rows}):
        mine = [r for r in rows if r[0] == worker]
        print(f"  {worker}: {len(mine)} tests, busy {sum(r[3] - r[2] for r in mine):.1f} s")
    print("most wall time beyond their CPU:")
    for r in sorted(rows, key=lambda r: (r[4] + r[5]) - (r[3] - r[2]))[:top]:
        print(f"  {r[3] - r[2]:6.2f} s wall, {r[4]:5.2f} + {r[5]:5.2f} s CPU  {r[1]}")
    by_file: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0, 0])
    for r in rows:
        entry = by_file[r[1].split("::")[0]]
        entry[0] += r[3] - r[2]
        entry[1] += r[4] + r[5]
        entry[2] += 1
    print("files by CPU:")
    for name, (wall, cpu, n) in sorted(by_file.items(), key=lambda kv: -kv[1][1])[:top]:
        print(f"  {cpu:6.1f} s CPU, {wall:6.1f} s wall, {n:4d} tests  {name}")


if __name__ == "__main__":
    summarize(Path(sys.argv[1] if len(sys.argv) > 1 else "."))

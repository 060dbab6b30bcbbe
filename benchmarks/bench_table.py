"""Print a bench folder's results as Markdown, for benchmarks/RESULTS.md:

    python benchmarks/bench_table.py /work/runs/bench_standard

Three tables, all read from DIR/summary.json:
1. the scenario x method table (pooled success; bold: best of the row; the worst task below 0.95 flagged);
2. per family and split: the winner, its IQM [95% CI] and its median env steps, next to the paper's p_rho;
3. per method: the mean success over every scenario it ran, and its median env steps and gradient steps.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def _cell(c: dict | None) -> str:
    if c is None:
        return "-"
    if "error" in c:
        return "failed"
    text = f"{c['success']:.3f}"
    return f"**{text}**" if c["best"] else text


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("bench_dir")
    args = p.parse_args()
    s = json.loads((Path(args.bench_dir) / "summary.json").read_text())
    methods = [m["name"] for m in s["methods"]]
    print(f"Suite {s['suite']} v{s['version']} (digest {s['suite_digest']}), seeds {s['seeds']}, "
          f"{s['episodes']} episodes per task and seed.\n")
    print("| scenario | family | split | " + " | ".join(methods) + " |")
    print("|---|---|---|" + "---:|" * len(methods))
    for r in s["table"]:
        print(f"| {r['scenario']} | {r['family']} | {r['split'][:6]} | "
              + " | ".join(_cell(r["cells"].get(m)) for m in methods) + " |")
    print("\n| family | split | scenarios | winner | its IQM [95% CI] | its env steps | p_rho IQM | p_rho env steps |")
    print("|---|---|---:|---|---|---:|---:|---:|")
    for f in s["families"]:
        w = f["methods"].get(f["winner"]) if f["winner"] else None
        pr = f["methods"].get("p_rho")
        won = (f"{f['winner']} | {w['iqm']:.3f} [{w['iqm_low']:.3f}, {w['iqm_high']:.3f}] | {w['env_steps']:,.0f}"
               if w else "none: nothing succeeds | - | -")
        print(f"| {f['family']} | {f['split'][:6]} | {len(f['scenarios'])} | {won} | "
              + (f"{pr['iqm']:.3f} | {pr['env_steps']:,.0f} |" if pr else "- | - |"))
    print("\n| method | scenarios run | mean success | cells >= 0.95 | median env steps | median gradient steps | failed |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for m in methods:
        cells = [r["cells"][m] for r in s["table"] if m in r["cells"]]
        ok = [c for c in cells if "success" in c]
        print(f"| {m} | {len(cells)} | {np.mean([c['success'] for c in ok]):.3f} | "
              f"{sum(c['success'] >= s['target'] for c in ok)} | {np.median([c['env_steps'] for c in ok]):,.0f} | "
              f"{np.median([c['grad_steps'] for c in ok]):,.0f} | {len(cells) - len(ok)} |")


if __name__ == "__main__":
    main()

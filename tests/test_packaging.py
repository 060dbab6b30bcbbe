"""The package works as installed: URDFs, configs and the summary schema are found from any working directory."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PROBE = """
import json, pybullet
import bullet_transfer
from bullet_transfer.config import load_config
from bullet_transfer.sim.robots import urdf_path
from bullet_transfer.sim.world import BatchedWorld
from bullet_transfer.report.schema import SCHEMA_VERSION, summary_schema
paths = [urdf_path("holonomic.urdf"), urdf_path("differential.urdf")]
for drive in ("holonomic", "differential"):
    BatchedWorld(drive, 2, timestep=0.05, substeps=2, solver_iterations=10).close()
print(json.dumps({"module": bullet_transfer.__file__, "urdfs": paths,
                  "configs": [load_config(n).name for n in ("paper", "smoke", "mixed")],
                  "schema_version": [SCHEMA_VERSION, summary_schema()["properties"]["schema_version"]["const"]]}))
"""


def test_urdfs_and_configs_resolve_outside_the_checkout(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.run([sys.executable, "-c", PROBE], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["configs"] == ["paper", "smoke", "mixed"]
    assert out["schema_version"] == [1, 1]  # summary.json's schema ships as package data, at the version written
    assert all(Path(p).is_file() for p in out["urdfs"])
    # (the CI venv may live inside the checkout: compare with the source folders themselves)
    installed = ROOT / "bullet_transfer" not in Path(out["module"]).resolve().parents
    if os.environ.get("CI"):
        # CI installs non-editable: everything must come from site-packages, not the checkout.
        assert installed, out
    if installed:
        assert all(ROOT / "urdf" not in Path(p).resolve().parents for p in out["urdfs"]), out

"""``bullet-transfer sweep``: local process pool and Ray give the same runs; failed runs are retried
once and reported (real PyBullet, smoke config, 2 seeds; ~70 s on 2 cores)."""

from __future__ import annotations

import csv
import json
import os
import shutil
import sys
from pathlib import Path

import pytest

from bullet_transfer.analysis.aggregate import aggregate_run
from bullet_transfer.cli import main
from bullet_transfer.pipeline.layout import RunFolder
from bullet_transfer.run import sweep as sw
from bullet_transfer.core.processes import threads_per_worker
from sweep_faults import FAILED_ONCE, inject_failures

TIMING = {"wall_seconds", "sim_seconds", "update_seconds"}
ARGS = ["smoke", "--seeds", "0-1", "--workers", "2", "--quiet", "--set", "evaluation.episodes_per_cell=8"]


def _metrics(seed_dir: Path) -> list[dict[str, str]]:
    with open(seed_dir / "metrics.csv", newline="") as fh:
        return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(fh)]


def _pretrain_success(seed_dir: Path):
    return json.loads((seed_dir / "evaluation" / "summary.json").read_text())["pretrain_success"]


def _sweep_json(out: Path) -> dict:
    return json.loads(RunFolder(out).sweep_record.read_text())


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    """2-worker local sweep, seeds 0-1, where seed 1 raises in its worker on its first attempt."""
    out = tmp_path_factory.mktemp("sweep") / "local"
    with pytest.MonkeyPatch.context() as mp:
        inject_failures(mp, once=(1,))
        # Size threads as on a 2-core machine (1 torch thread per worker) whatever the host,
        # so the config matches the Ray sweep below (1 CPU per run) on any CI runner.
        mp.setattr(sw, "available_cpus", lambda: 2)
        rc = main(["sweep", *ARGS, "--backend", "local", "--out", str(out)])
    assert rc == 0
    return out


def test_local_sweep_layout_and_retry(local_sweep):
    out = local_sweep
    rec = _sweep_json(out)
    assert rec["backend"] == "local" and rec["workers"] == 2 and rec["torch_threads"] == 1
    assert rec["seeds"] == [0, 1] and rec["finished"] and rec["failed"] == []
    runs = {r["seed"]: r for r in rec["runs"]}
    assert runs[0]["status"] == "ok" and runs[0]["attempts"] == 1 and runs[0]["errors"] == []
    # seed 1 failed inside its worker once, was reported and retried, and then completed
    assert runs[1]["status"] == "ok" and runs[1]["attempts"] == 2
    assert "injected failure" in runs[1]["errors"][0]
    assert (out / "runs" / "seed_1" / FAILED_ONCE).exists()
    for s in (0, 1):
        link = out / f"seed_{s}"
        assert link.is_symlink() and os.readlink(link) == os.path.join("runs", f"seed_{s}", f"seed_{s}")
        assert (out / "runs" / f"seed_{s}" / "index.html").exists()  # each run is a complete run folder
        assert (link / "checkpoint.pt").exists() and (link / "evaluation" / "cells.npz").exists()
        assert runs[s]["seconds"] > 0
        start, end = runs[s]["span_s"]  # first task's start to last task's end, inside the sweep
        assert 0 <= start < end <= rec["seconds"] and 0 < runs[s]["seconds"] <= end - start + 0.01
        assert runs[s]["host"] == os.uname().nodename and runs[s]["cpu"]
    assert 0 < rec["report_seconds"] < rec["seconds"]
    assert (out / "index.html").exists()
    agg = aggregate_run(out)
    assert agg.seeds == [0, 1] and agg.config_hash == rec["config_hash"]
    summary = json.loads((out / "summary.json").read_text())
    assert all(c["n_seeds"] == 2 for c in summary["cells"])


def test_sweep_summary_links_every_run_summary(local_sweep):
    """The aggregate summary.json links sweep.json and each seed's own run summary; all of them
    fit the summary schema, and each run's summary holds its one seed."""
    from bullet_transfer.report.schema import validate_summary

    out = local_sweep
    summary = json.loads((out / "summary.json").read_text())
    validate_summary(summary)
    links = summary["links"]
    assert links["sweep"] == "sweep.json" and (out / links["sweep"]).is_file()
    assert links["runs"] == [{"seed": s, "summary": f"runs/seed_{s}/summary.json"} for s in (0, 1)]
    for run in links["runs"]:
        one = json.loads((out / run["summary"]).read_text())
        validate_summary(one)
        assert one["seeds"] == [run["seed"]] and one["config_hash"] == summary["config_hash"]
        assert "runs" not in one.get("links", {})
    assert all((out / p).is_file() for p in links["identification"]["new"])


def test_ray_sweep_matches_local(local_sweep, tmp_path):
    if not os.environ.get("CI"):
        pytest.importorskip("ray")  # in CI the ray extra is installed and this must run
    import ray

    out = tmp_path / "ray"
    try:
        # --workers 2: the local Ray gets 2 CPUs; each run one CPU (and one torch thread)
        rc = main(["sweep", *ARGS, "--backend", "ray", "--cpus-per-run", "1", "--out", str(out)])
    finally:
        ray.shutdown()
    assert rc == 0
    rec, ref = _sweep_json(out), _sweep_json(local_sweep)
    assert rec["backend"] == "ray" and rec["cpus_per_run"] == 1 and rec["torch_threads"] == 1
    assert rec["config_hash"] == ref["config_hash"]
    assert [r["status"] for r in rec["runs"]] == ["ok", "ok"]
    for s in (0, 1):
        a, b = local_sweep / f"seed_{s}", out / f"seed_{s}"
        assert _metrics(a) == _metrics(b), f"seed {s}: metrics differ between local and ray"
        assert _pretrain_success(a) == _pretrain_success(b)
    assert aggregate_run(out).seeds == [0, 1]


def test_always_failing_run_is_reported_and_exits_nonzero(local_sweep, tmp_path, monkeypatch, capsys):
    # Reuse the finished local sweep: seed 0 resumes (every stage already done), seed 5 always
    # raises, seed 6 always kills its worker process (which must not take seed 0 down with it).
    out = tmp_path / "sweep"
    shutil.copytree(local_sweep, out, symlinks=True)
    inject_failures(monkeypatch, always=(5,), crash=(6,))
    monkeypatch.setattr(sw, "available_cpus", lambda: 2)
    args = ["smoke", "--seeds", "0,5-6", "--workers", "2", "--quiet", "--set", "evaluation.episodes_per_cell=8"]
    rc = main(["sweep", *args, "--out", str(out)])
    assert rc == 1
    text = capsys.readouterr()
    assert "seed 5 failed (attempt 1/2)" in text.err and "seed 5 failed (attempt 2/2)" in text.err
    assert "seed 6 failed (attempt 2/2): worker process died" in text.err
    assert "FAILED after retry: seeds [5, 6]" in text.out
    rec = _sweep_json(out)
    runs = {r["seed"]: r for r in rec["runs"]}
    assert rec["failed"] == [5, 6]
    for s in (5, 6):
        assert runs[s]["status"] == "failed" and runs[s]["attempts"] == 2 and len(runs[s]["errors"]) == 2
    assert runs[0]["status"] == "ok" and runs[0]["attempts"] == 1
    # Pretrainings first: seed 6's starts before any run's short remaining stages, whichever
    # task ends first (3 seeds, 2 workers); each run's stages after it come as a second task.
    assert rec["tasks"][:3] == ["0:pretrain", "5:pretrain", "6:pretrain"], rec["tasks"]
    assert rec["tasks"].count("0:rest") == 1 and "5:rest" not in rec["tasks"]
    for s in (5, 6):
        assert not (out / f"seed_{s}").exists() and not (out / f"seed_{s}").is_symlink()
    assert (out / "seed_0" / "evaluation" / "cells.npz").exists() and (out / "index.html").exists()
    assert _metrics(out / "seed_0") == _metrics(local_sweep / "seed_0")
    assert aggregate_run(out).seeds == [0, 1]  # seed 1 of the earlier sweep is still linked


def test_ray_backend_without_ray_is_a_clear_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    out = tmp_path / "x"
    rc = main(["sweep", "smoke", "--seeds", "0", "--backend", "ray", "--out", str(out)])
    assert rc == 2
    assert "pip install 'bullet-transfer[ray]'" in capsys.readouterr().err
    assert not out.exists()


def test_threads_share_out_the_cores():
    assert threads_per_worker(2, 2) == 1
    assert threads_per_worker(1, 16) == 1  # the config's count (default 1), not all cores
    assert threads_per_worker(4, 16, wanted=8) == 4  # lowered so 4 workers fit 16 cores
    assert threads_per_worker(4, 16, wanted=2) == 2
    assert threads_per_worker(32, 16, wanted=4) == 1
    assert threads_per_worker(1, 256, wanted=64) == 64  # the config's maximum


def test_bad_arguments_are_user_errors(tmp_path, capsys):
    assert main(["sweep", "smoke", "--seeds", "0", "--workers", "0", "--out", str(tmp_path / "w")]) == 2
    assert "--workers" in capsys.readouterr().err


@pytest.mark.parametrize("held", ["sweep", "run", "folder"])
def test_folder_of_another_config_is_refused_before_anything_runs(tmp_path, capsys, held):
    out = RunFolder(tmp_path / "sweep")
    if held == "sweep":
        out.path.mkdir()
        out.sweep_record.write_text(json.dumps({"config_hash": "0123456789abcdef"}))
    elif held == "run":
        out.sweep_run(0).path.mkdir(parents=True)
        out.sweep_run(0).record.write_text(json.dumps({"config_hash": "0123456789abcdef"}))
    else:
        out.sweep_link(0).mkdir(parents=True)  # a folder where the sweep's link would go
    rc = main(["sweep", "smoke", "--seeds", "0", "--workers", "1", "--quiet", "--out", str(out)])
    assert rc == 2
    err = capsys.readouterr().err
    if held == "folder":
        assert "is not a sweep link" in err
    else:
        assert f"holds a {held} of another config (hash 0123456789abcdef, this sweep's config is" in err
        assert "torch threads are part of it" in err
    assert not out.config_file.exists()  # refused before anything was written
    assert held == "sweep" or not out.sweep_record.exists()


def test_claim_folder_writes_the_config_once_and_refuses_another(tmp_path):
    import yaml

    from bullet_transfer.config import ConfigError, config_from_dict, load_config, with_overrides
    from bullet_transfer.core.io import OutputError
    from bullet_transfer.run.claim import claim_folder

    cfg = load_config("smoke")
    folder = RunFolder(tmp_path)
    assert claim_folder(folder, cfg, folder.record) is None  # a new folder
    text = folder.config_file.read_text()
    assert text.startswith(f"# config hash {cfg.hash()}\n")
    assert config_from_dict(yaml.safe_load(text)).hash() == cfg.hash()
    folder.record.write_text(json.dumps({"config_hash": cfg.hash(), "stages": {}}))
    folder.config_file.write_text("# kept\n")
    assert claim_folder(folder, cfg, folder.record) == {"config_hash": cfg.hash(), "stages": {}}
    assert folder.config_file.read_text() == "# kept\n"  # written once, never again
    other = with_overrides(cfg, {"learner.torch_threads": 2})
    with pytest.raises(ConfigError, match=f"holds a run of another config .hash {cfg.hash()}, this config is"):
        claim_folder(folder, other, folder.record)
    folder.record.write_text("[1, 2")
    with pytest.raises(OutputError, match="unreadable run record"):
        claim_folder(folder, cfg, folder.record)

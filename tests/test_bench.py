"""The benchmark (``bullet-transfer bench``): the smoke suite end to end with a plug-in column,
a bench SIGKILLed mid-way and re-run ends with the numbers of an uninterrupted one, bad suites
get one line and exit 2, the interpolation/extrapolation split, and body.mass_scale."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from bullet_transfer.bench.jobs import scenario_config
from bullet_transfer.bench.report import validate_bench_summary
from bullet_transfer.bench.runner import BenchRunner
from bullet_transfer.bench.split import in_hull, split_of
from bullet_transfer.bench.suite import BenchMethod, load_suite
from bullet_transfer.cli import main
from bullet_transfer.config import config_from_dict, load_config, with_overrides

# The variant and SB3 columns of the smoke suite run in .ci/run's `bench smoke`; here one pretraining per bench.
SMOKE = ["smoke", "--methods", "p_rho,online", "--add-method", "adapter:nearest", "--quiet", "--workers", "2"]
NUMBERS = ("scenario", "method", "seed", "task", "successes", "episodes", "env_steps", "grad_steps", "error")


def _cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "bullet_transfer.cli", "bench", *args]


def _numbers(out: Path) -> list[tuple]:
    return [tuple(r[k] for k in NUMBERS) for r in json.loads((out / "summary.json").read_text())["rows"]]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bench") / "ref"
    assert main(["bench", *SMOKE, "--out", str(out)]) == 0
    return out


def test_smoke_bench_writes_table_rows_and_figures_with_a_plugin_column(reference):
    summary = json.loads((reference / "summary.json").read_text())
    validate_bench_summary(summary)
    methods = [m["name"] for m in summary["methods"]]
    assert methods == ["p_rho", "online", "nearest"]  # the entry-point plug-in is a column
    suite = load_suite("smoke")
    assert len(summary["rows"]) == len(suite.scenarios) * len(methods) * 2  # 2 tasks, 1 seed, no failure
    assert all(r["error"] is None for r in summary["rows"])
    by_method = {m: [r for r in summary["rows"] if r["method"] == m] for m in methods}
    assert all(r["grad_steps"] == 0 for r in by_method["online"] + by_method["nearest"])  # nothing trained
    assert all(r["env_steps"] == 12 for r in by_method["online"])  # the first episode: 12 steps in smoke
    assert all(r["grad_steps"] > 0 for r in by_method["p_rho"])  # the paper's p_rho takes Adam steps
    for cell_row in summary["table"]:
        assert set(cell_row["cells"]) == set(methods)
        assert sum(c["best"] for c in cell_row["cells"].values()) >= 1
    assert {(f["family"], f["split"]) for f in summary["families"]} == {
        ("sensor_bias", "interpolation"), ("sensor_bias", "extrapolation"), ("latency", "extrapolation")}
    page = (reference / "index.html").read_text()
    assert "nearest" in page and "bias_out" in page and "IQM" in page
    csv_lines = (reference / "summary.csv").read_text().splitlines()
    assert len(csv_lines) == len(summary["rows"]) + 1 and csv_lines[0].startswith("scenario,family,split")
    for fig in ("bench_iqm.png", "bench_profiles.png", "bench_success_vs_env_steps.png"):
        assert (reference / "figures" / fig).read_bytes()[:4] == b"\x89PNG"


def test_a_rerun_runs_nothing_and_gives_the_same_table(reference, tmp_path, capsys):
    before = _numbers(reference)
    record_before = json.loads((reference / "bench.json").read_text())
    assert main(["bench", *SMOKE, "--out", str(reference)]) == 0
    record = json.loads((reference / "bench.json").read_text())
    assert set(record["jobs"].values()) == {"cached"}
    assert record["suite_digest"] == record_before["suite_digest"]
    assert _numbers(reference) == before


def test_sigkilled_bench_resumes_with_the_numbers_of_an_uninterrupted_one(reference, tmp_path):
    out = tmp_path / "killed"
    proc = subprocess.Popen(_cmd(*SMOKE, "--out", str(out)), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 240
    try:
        while time.time() < deadline and proc.poll() is None:
            if len(list((out / "jobs").rglob("seed_0.json"))) >= 2:
                break
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL, "the bench finished before the kill: the test proves nothing"
    assert not (out / "summary.json").exists()
    done = len(list((out / "jobs").rglob("seed_0.json")))
    assert main(["bench", *SMOKE, "--out", str(out)]) == 0
    record = json.loads((out / "bench.json").read_text())
    assert list(record["jobs"].values()).count("cached") >= done  # what the killed bench finished is kept
    assert _numbers(out) == _numbers(reference)


def test_the_ray_backend_gives_the_local_numbers(reference, tmp_path):
    """The online column on Ray equals the local reference's online rows: a job's numbers depend
    on its seed and scenario, not on the other columns beside it or where it ran."""
    if not os.environ.get("CI"):
        pytest.importorskip("ray")  # in CI the ray extra is installed and this must run
    import ray

    few = ["smoke", "--methods", "online", "--quiet", "--workers", "2"]  # one pretraining, three jobs
    try:
        assert main(["bench", *few, "--backend", "ray", "--out", str(tmp_path / "ray")]) == 0
    finally:
        ray.shutdown()
    assert json.loads((tmp_path / "ray" / "bench.json").read_text())["backend"] == "ray"
    local = [row for row in _numbers(reference) if row[1] == "online"]
    assert local and _numbers(tmp_path / "ray") == local


def test_ctrl_c_is_one_line_exit_130_and_leaves_no_process(tmp_path):
    """SIGINT to the process group (a terminal's Ctrl-C) early: with three processes up (the bench,
    the resource tracker and the fork server, which may still be importing torch while the first
    worker is asked of it; core/processes.py), or the workers too."""
    proc = subprocess.Popen(_cmd(*SMOKE, "--out", str(tmp_path / "b")), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True,
                            # as a terminal starts it: a shell's background job (nohup, &) inherits
                            # an ignored SIGINT, and Python then installs no Ctrl-C handler
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))

    def group() -> list[str]:
        return subprocess.run(["pgrep", "-g", str(proc.pid)], capture_output=True, text=True).stdout.split()

    deadline = time.time() + 120
    while len(group()) < 3 and proc.poll() is None and time.time() < deadline:
        time.sleep(0.1)
    time.sleep(1.0)
    assert proc.poll() is None, "the bench ended before its workers started"
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert [ln for ln in err.splitlines() if ln.strip() and "pybullet build time" not in ln] == \
        ["bullet-transfer: interrupted"], err
    deadline = time.time() + 10
    while group() and time.time() < deadline:
        time.sleep(0.2)
    assert not group(), "processes of the bench are left"


def _suite(tmp_path: Path, edit: str, old: str | None = None) -> Path:
    text = (Path(load_suite("smoke").source)).read_text()
    text = text.replace(old, edit) if old else text + edit
    path = tmp_path / "suite.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("old, new, message", [
    ("grid: smoke, base: new, robot: {sensor: {latency: 1}}", "grid: nowhere, base: new, robot: {sensor: {latency: 1}}",
     "key 'scenarios[2] (late_1).grid': one of the suite's grids ['smoke']"),
    ("robot: {sensor: {latency: 1}}", "robot: {sensor: {latencyy: 1}}", "latencyy"),
    ("{name: online, identifier: online}", "{name: online, identifier: onlline}", "unknown identifier 'onlline'"),
    ("split: interpolation, grid: smoke, base: new, robot: {sensor: {bias: [0.3, 0.0]}}",
     "split: interpolation, grid: smoke, base: new, robot: {sensor: {bias: [0.3, 0.2]}}",
     "'interpolation' contradicts grid 'smoke': the robot is extrapolation (sensor.bias [0.3, 0.2] is outside"),
    ("split: extrapolation, grid: smoke, base: new, robot: {sensor: {latency: 1}}",
     "split: interpolation, grid: smoke, base: new, robot: {sensor: {latency: 1}}", "sensor.latency 1 is outside"),
    ("{name: no_hardware, variant: no_hardware}", "{name: no_hardware, variant: no_hardwar}", "one of ['no_hardware', 'oracle']"),
])
def test_a_bad_suite_is_one_line_and_exit_2(tmp_path, old, new, message):
    suite = _suite(tmp_path, new, old)
    res = subprocess.run(_cmd(str(suite), "--out", str(tmp_path / "out"), "--quiet"), capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("bullet-transfer: error: ") and message in lines[0], lines
    assert str(suite) in lines[0] or "--methods" in lines[0]
    assert not (tmp_path / "out").exists()  # nothing written


def test_cli_method_selection_errors_are_one_line(tmp_path, capsys):
    for args, message in ((["--methods", "p_rho,nope"], "--methods nope: not a method of suite smoke"),
                          (["--add-method", "adapterr:nearest"], "expected adapter:NAME or identifier:NAME"),
                          (["--add-method", "adapter:nopenope"], "unknown adapter 'nopenope'"),
                          (["--workers", "0"], "--workers 0: must be at least 1"),
                          (["--scenarios", "bias_in,nope"], "--scenarios nope: not a scenario of suite smoke"),
                          (["--scenarios", ","], "--scenarios (none): not a scenario of suite smoke")):
        assert main(["bench", "smoke", "--out", str(tmp_path / "o"), *args]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists()


def test_some_scenarios_plan_the_full_suites_jobs_for_them_and_keep_its_digest(tmp_path):
    """--scenarios runs a part of a suite: the same job keys (a later run of the whole suite in the
    folder reuses them) and the same digest (the folder is the suite's)."""
    suite = load_suite("smoke")
    part = suite.with_scenarios(["late_1", "bias_in"])
    assert [sc.name for sc in part.scenarios] == ["bias_in", "late_1"] and part.digest == suite.digest
    methods = list(suite.methods[:3])
    full = BenchRunner(suite, tmp_path / "b", [0, 1], methods, progress=False).plan()
    some = BenchRunner(part, tmp_path / "b", [0, 1], methods, progress=False).plan()
    assert some[1] and set(some[1]) == {j for j in full[1] if j.split("/")[0] in ("bias_in", "late_1")}
    assert all(some[1][j] == full[1][j] for j in some[1]) and some[0] == full[0]


def test_a_finished_run_of_the_grid_stands_in_for_its_pretraining(reference, tmp_path, capsys):
    """--reuse-grid: the reference bench's grid folder is a run folder of the smoke config (seed_0
    below it); a second bench copies it, trains nothing, and gives the same rows."""
    source = reference / "grids" / "smoke" / "separate"
    out = tmp_path / "reused"
    few = ["smoke", "--methods", "online", "--quiet", "--workers", "2", "--out", str(out)]
    assert main(["bench", *few, "--reuse-grid", f"smoke={source}"]) == 0
    seed = out / "grids" / "smoke" / "separate" / "seed_0"
    for name in ("checkpoint.pt", "metrics.csv", "estimator.pt"):
        assert (seed / name).read_bytes() == (source / "seed_0" / name).read_bytes(), name
    record = json.loads((out / "bench.json").read_text())
    assert record["reused_grids"] == {"smoke": str(source)}
    assert _numbers(out) == [row for row in _numbers(reference) if row[1] == "online"]
    assert main(["bench", *few]) == 0  # a rerun without the option keeps the record of where it came from
    assert json.loads((out / "bench.json").read_text())["reused_grids"] == {"smoke": str(source)}
    capsys.readouterr()
    # Refused, nothing written: another config's run, an unknown grid, a folder without the seed.
    other = tmp_path / "other"
    shutil.copytree(source, other)
    payload = torch.load(other / "seed_0" / "checkpoint.pt", weights_only=True)
    payload["provenance"]["config_hash"] = "0" * 16
    torch.save(payload, other / "seed_0" / "checkpoint.pt")
    for spec, message in ((f"smoke={other}", "is of config 0000000000000000 seed 0"),
                          (f"paper={source}", "expected GRID=RUN_DIR with GRID one of ['smoke']"),
                          (f"smoke={tmp_path}", "has no checkpoint.pt and metrics.csv")):
        assert main(["bench", *few[:-1], str(tmp_path / "refused"), "--reuse-grid", spec]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, err
        assert not (tmp_path / "refused").exists()


def test_the_sb3_column_without_stable_baselines3_is_one_line_before_anything_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # import stable_baselines3 -> ImportError
    assert main(["bench", "smoke", "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "pip install 'bullet-transfer[sb3]'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_a_bench_folder_of_another_suite_is_refused(reference, tmp_path):
    suite = _suite(tmp_path, "episodes: 17", "episodes: 16")
    code = main(["bench", str(suite), "--out", str(reference), "--quiet"])
    assert code == 2
    assert json.loads((reference / "bench.json").read_text())["suite"] == "smoke"  # untouched


def test_pooled_ci_brackets_the_rate_and_widens_with_seed_spread():
    import numpy as np

    from bullet_transfer.bench.results import pooled_ci

    n = np.full((3, 4), 100.0)
    alike = np.full((3, 4), 80.0)
    apart = np.array([[60.0] * 4, [80.0] * 4, [100.0] * 4])
    rate, lo, hi = pooled_ci(alike, n, np.random.default_rng(0))
    assert rate == 0.8 and lo < 0.8 < hi and hi - lo < 0.1
    rate2, lo2, hi2 = pooled_ci(apart, n, np.random.default_rng(0))
    assert rate2 == 0.8 and hi2 - lo2 > 2 * (hi - lo)  # the seeds disagree: a wider interval
    assert pooled_ci(np.full((1, 2), 100.0), np.full((1, 2), 100.0), np.random.default_rng(0))[1] < 1.0  # Wilson


# ----------------------------------------------------------------------------- split
def test_hull_and_split_follow_what_the_grid_spans():
    triangle = [(0, 0), (1, 0), (0, 1)]
    assert in_hull((0.5, 0.5), triangle) and in_hull((0.2, 0.2), triangle) and in_hull((0, 0), triangle)
    assert not in_hull((0.8, 0.8), triangle) and not in_hull((-0.1, 0.5), triangle)
    assert in_hull((0.3, 0.0), [(0, 0), (0.6, 0)]) and not in_hull((0.3, 0.1), [(0, 0), (0.6, 0)])
    cfg = load_config("mixed_extended")
    pre = cfg.pretrain_profiles
    assert split_of(cfg.profile("diff_new"), pre) == ("interpolation", [])
    split, why = split_of(cfg.profile("diff_out_a"), pre)
    assert split == "extrapolation" and "hull" in why[0]
    split, why = split_of(cfg.profile("diff_heading"), pre)
    assert split == "extrapolation" and why == ["sensor.heading_bias 0.15 is outside the grid's 0"]


def test_the_standard_suite_meets_its_acceptance_shape():
    suite = load_suite("standard")
    assert len(suite.scenarios) >= 20 and len(suite.methods) >= 6
    families = {}
    for sc in suite.scenarios:
        families.setdefault(sc.family, []).append(sc.split)
    assert all(len(splits) >= 2 for splits in families.values())
    assert {"interpolation", "extrapolation"} <= set(families["sensor_bias"]) | set(families["drive"])
    for f in ("noise", "heading_bias", "scale_error", "latency", "dropout", "drift", "actuator", "body", "dynamics"):
        assert f in families


# ----------------------------------------------------------------------------- body.mass_scale
def test_mass_scale_changes_the_differential_robots_motion_and_no_old_hash():
    import numpy as np

    from bullet_transfer.config import config_from_dict
    from bullet_transfer.envs.nav_batch import NavBatch

    cfg = load_config("mixed_extended")
    assert cfg.hash() == load_config("mixed_extended").hash()
    data = cfg.to_dict()
    heavy = {**data["hardware"][3], "name": "heavy", "body": {"urdf": "differential.urdf", "mass_scale": 8.0}}
    plain = {**data["hardware"][3], "name": "plain", "body": {"urdf": "differential.urdf"}}
    data["hardware"] = [*data["hardware"], heavy, plain]
    cfg2 = config_from_dict(data)
    assert "mass_scale" not in cfg2.to_dict()["hardware"][-1]["body"]  # 1.0 leaves the key (and hash) out
    paths = {}
    for name in ("heavy", "plain"):
        batch = NavBatch(cfg2, [cfg2.profile(name)] * 2, rng=np.random.default_rng(0))
        try:
            batch.reset(np.array([0, 0]))
            for _ in range(5):
                batch.step(np.ones((2, 2), dtype=np.float32))
            paths[name] = batch.true_pose.copy()
        finally:
            batch.close()
    assert not np.allclose(paths["heavy"], paths["plain"], atol=1e-3)


def test_a_descriptor_job_takes_its_grid_files_descriptor_settings_and_only_its_key_follows_them(tmp_path):
    """A pretraining folder's config.yaml leaves out the descriptor's settings (its own run does
    not use them), so a scenario job builds its config from the suite's grid config as the file
    has it; a change of them re-runs the descriptor's jobs and no other."""
    suite = load_suite("smoke")
    methods = [BenchMethod("online", "identifier", "online", {}, None),
               BenchMethod("descriptor", "identifier", "descriptor", {}, None)]
    base = suite.grids["smoke"]
    anchored = with_overrides(base, {"identification.descriptor.anchor": "profile"})
    assert anchored.hash() == base.hash()  # the grid's own run does not use the setting

    def planned(grid):
        bench = dataclasses.replace(suite, grids={"smoke": grid})
        return BenchRunner(bench, tmp_path / "bench", [0], methods, progress=False).plan()[1]

    plain, changed = planned(base), planned(anchored)
    assert plain.keys() == changed.keys() and any("/descriptor/" in j for j in plain)
    for job in plain:
        assert (plain[job]["key"] == changed[job]["key"]) == ("/online/" in job), job
    spec = changed[next(j for j in changed if "/descriptor/" in j)]
    folder_config = config_from_dict(base.to_dict(), "a pretraining folder's config.yaml")  # pruned, as written
    assert folder_config.identification.descriptor.anchor == "hull"
    cfg = scenario_config(folder_config, spec["robot"], spec["method"], spec["episodes"], spec["identification"])
    assert cfg.identification.methods == ("descriptor",) and cfg.identification.descriptor.anchor == "profile"

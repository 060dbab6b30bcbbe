"""A robot body or sensor the testbed cannot run is refused up front; a body edited after a run
is noticed (issue 30): the body's files in the config hash, calibration on a better sensor,
readings never clipped where a bias can reach, reset options, URDF paths that are not files,
and no PyBullet banner from the physics workers. The hostile URDF bodies themselves:
tests/test_urdf_bodies.py (HOSTILE)."""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from bullet_transfer.adapt.calibration import transfer_calibrated
from bullet_transfer.adapt.estimator import load_estimator
from bullet_transfer.adapt.sensor_fit import noise_gain
from bullet_transfer.config import ConfigError, SensorConfig, TaskConfig, load_config, with_overrides
from bullet_transfer.envs.gym_env import NavEnv
from bullet_transfer.envs.nav_batch import POSITION_LIMIT, NavBatch
from bullet_transfer.learn.evaluate import evaluate_cells
from bullet_transfer.learn.latents import cell_latents
from bullet_transfer.pipeline.artifacts import load_seed
from bullet_transfer.run.runner import Runner

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "bullet_transfer.cli"]
# Two pretraining iterations: these tests check what a run does, not how well it learns.
QUICK = ["--quiet", "--set", "evaluation.episodes_per_cell=8", "--set", "identification.methods=[q_pooling]",
         "--set", "learner.max_env_steps=1536"]


def _field_range(cls, name):
    return next(f.metadata["range"] for f in dataclasses.fields(cls) if f.name == name)


# ----------------------------------------------------------------------------- a body edited after a run
def _body_config(tmp: Path) -> Path:
    shutil.copy(ROOT / "urdf" / "differential.urdf", tmp / "mybody.urdf")
    data = yaml.safe_load((ROOT / "configs" / "smoke.yaml").read_text())
    new = next(h for h in data["hardware"] if h["name"] == "new")
    new.update(drive="differential", body={"urdf": "mybody.urdf"})
    (tmp / "cfg.yaml").write_text(yaml.safe_dump(data))
    return tmp / "cfg.yaml"


def test_an_edited_body_is_a_new_config_run_rebuilds_and_report_refuses_the_stale_folder(tmp_path, monkeypatch,
                                                                                          capsys):
    """In process through the CLI's main (relative paths, from the config's folder); the CLI's
    one-line errors in a real process are tests/test_hostile_input.py's."""
    from bullet_transfer.cli import main

    monkeypatch.chdir(tmp_path)
    cfg_file = _body_config(tmp_path)
    before = load_config(cfg_file).hash()
    assert main(["run", str(cfg_file), "--out", "run", *QUICK]) == 0, capsys.readouterr().err
    urdf = tmp_path / "mybody.urdf"
    urdf.write_text(urdf.read_text().replace('<mass value="6.0"/>', '<mass value="7.0"/>'))
    assert load_config(cfg_file).hash() != before  # the URDF's bytes are part of the hash
    capsys.readouterr()
    code, err = main(["report", "run"]), capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and "written for another config" in lines[0], err
    code, err = main(["run", str(cfg_file), "--out", "run", *QUICK]), capsys.readouterr().err
    assert code == 0, err
    assert "a robot body file of this config changed" in err
    record = yaml.safe_load((tmp_path / "run" / "run.json").read_text())
    quick = {"evaluation.episodes_per_cell": 8, "identification.methods": ["q_pooling"],  # QUICK's overrides
             "learner.max_env_steps": 1536}
    assert record["config_hash"] == with_overrides(load_config(cfg_file), quick).hash()
    assert main(["report", "run"]) == 0


def test_a_config_without_body_files_hashes_its_values_alone():
    import hashlib
    import json

    cfg = load_config("paper")
    blob = json.dumps(cfg.to_dict(), sort_keys=True, separators=(",", ":"))
    assert cfg.hash() == hashlib.sha256(blob.encode()).hexdigest()[:16]


# ----------------------------------------------------------------------------- a better sensor
def test_noise_matching_never_amplifies_a_quieter_sensor():
    pre = np.diag([0.5, 0.5])
    assert noise_gain(np.zeros((2, 2)), pre, 0.25) is None        # noiseless: no gain at all
    assert noise_gain(1e-6 * np.eye(2), pre, 0.25) is None
    k = noise_gain(np.diag([0.25, 0.25]), pre, 0.25)               # quieter by 2x: matched (gain sqrt 2 <= 2)
    np.testing.assert_allclose(k @ np.diag([0.25, 0.25]) @ k.T, pre, atol=1e-12)
    mixed = np.diag([2.0, 0.01])                                   # noisier along x, 50x quieter along y
    k = noise_gain(mixed, pre, 0.25)
    np.testing.assert_allclose(k @ mixed @ k.T, np.diag([0.5, 0.01]), atol=1e-12)
    assert np.abs(np.linalg.eigvals(k)).max() <= 1.0 + 1e-12      # shrinks, never amplifies
    noisier = np.array([[1.0, 0.3], [0.3, 0.8]])                   # noisier everywhere: exactly pretrained
    k = noise_gain(noisier, pre, 0.25)
    np.testing.assert_allclose(k @ noisier @ k.T, pre, atol=1e-12)


@pytest.fixture(scope="module")
def smoke_run(shared_smoke_run):
    """The smoke config with 8 evaluation episodes per cell, finished (tests/conftest.py)."""
    return shared_smoke_run


@pytest.mark.parametrize("variance", [0.0, 1e-6])
def test_calibration_solves_a_noiseless_and_a_near_noiseless_sensor(smoke_run, variance):
    model, cfg, seed = load_seed(smoke_run / "seed_0")
    est, _ = load_estimator(smoke_run / "seed_0" / "estimator.pt")
    base = cfg.profile(cfg.transfer.hardware)
    quiet = dataclasses.replace(base, name="quiet", sensor=dataclasses.replace(
        base.sensor, covariance=((variance, 0.0), (0.0, variance))))
    res = transfer_calibrated(model, cfg, quiet, cfg.transfer.task, seed=2, estimator=est)
    assert res.correction is None or res.correction.gain is None or np.abs(res.correction.gain).max() <= 1.0
    ev = evaluate_cells(model, cfg, [cfg.transfer.task], [quiet],
                        cell_latents(model, len(cfg.pretrain.tasks), res.embedding.mean.detach())[:1], 64, seed=5,
                        correction=res.correction)
    assert ev.success_rate[0, 0] >= 0.95, ev.success_rate


# ----------------------------------------------------------------------------- readings and the clip
def test_the_observation_clip_lies_beyond_every_reading_near_the_start_and_goals():
    bias = max(abs(v) for v in _field_range(SensorConfig, "bias"))
    goal = max(abs(v) for v in _field_range(TaskConfig, "goal"))
    std = math.sqrt(max(abs(v) for v in _field_range(SensorConfig, "covariance")))
    assert bias + goal + 6 * std < POSITION_LIMIT


def test_a_bias_at_the_edge_of_the_schema_is_read_unclipped():
    cfg = load_config("smoke")
    base = cfg.profile(cfg.transfer.hardware)
    far = dataclasses.replace(base, sensor=dataclasses.replace(base.sensor, bias=(100.0, -100.0)))
    batch = NavBatch(cfg, [far] * 4, rng=np.random.default_rng(0))
    try:
        obs = batch.reset(np.zeros(4, dtype=int))
    finally:
        batch.close()
    np.testing.assert_allclose(obs[:, :2].mean(0), [100.0, -100.0], atol=3.0)


# ----------------------------------------------------------------------------- smaller
@pytest.mark.parametrize("options, match", [("task", "options must be a dict"), ({"tsak": 1}, "unknown reset option"),
                                            ([("task", 1)], "options must be a dict")])
def test_bad_reset_options_are_a_value_error_before_anything_changes(options, match):
    env = NavEnv("smoke", task=0)
    try:
        env.reset(seed=0)
        with pytest.raises(ValueError, match=match):
            env.reset(options=options)
        assert env.task == 0
        env.reset(options={"task": 1})
        assert env.task == 1
    finally:
        env.close()


def _urdf_config(tmp: Path, urdf: str) -> Path:
    data = yaml.safe_load((ROOT / "configs" / "smoke.yaml").read_text())
    new = next(h for h in data["hardware"] if h["name"] == "new")
    new.update(drive="differential", body={"urdf": urdf})
    (tmp / "cfg.yaml").write_text(yaml.safe_dump(data))
    return tmp / "cfg.yaml"


def test_urdf_paths_that_are_not_files_say_what_they_are(tmp_path):
    os.mkfifo(tmp_path / "fifo.urdf")
    (tmp_path / "dir.urdf").mkdir()
    os.symlink(tmp_path / "fifo.urdf", tmp_path / "link.urdf")
    for name, what in (("fifo.urdf", "is a FIFO"), ("dir.urdf", "is a directory"), ("link.urdf", "is a FIFO")):
        with pytest.raises(ConfigError, match=f"URDF '{name}' {what}, not a regular file"):
            load_config(_urdf_config(tmp_path, name))


def test_a_huge_urdf_is_named_once(tmp_path):
    (tmp_path / "big.urdf").write_bytes(b" " * (16 * 2**20 + 1))
    with pytest.raises(ConfigError) as err:
        load_config(_urdf_config(tmp_path, "big.urdf"))
    msg = str(err.value)
    assert "larger than 16 MiB" in msg and msg.count("profile 'new'") == 1 and msg.count("body.urdf") == 1, msg


def test_a_run_prints_no_pybullet_banner_and_leaves_no_process_after_it_exits(tmp_path):
    """The physics worker imports PyBullet quietly; every process the run started (physics worker,
    helper, resource tracker) is gone once it exits normally."""
    import time

    proc = subprocess.Popen([*CLI, "run", "smoke", "--out", str(tmp_path / "run"), "--sim-workers", "1", *QUICK],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert "pybullet build time" not in err, err
    deadline = time.time() + 10
    while time.time() < deadline:
        left = subprocess.run(["pgrep", "-g", str(proc.pid)], capture_output=True, text=True).stdout.split()
        if not left:
            break
        time.sleep(0.2)
    assert not left, f"processes of the run are left: {left}"


# ----------------------------------------------------------------------------- a killed worker
def _summary_numbers(run: Path) -> dict:
    sys.path.insert(0, str(Path(__file__).parent))
    from test_pipeline import _numbers

    import json

    return dict(_numbers(json.loads((run / "summary.json").read_text())))


def test_a_killed_physics_worker_is_one_line_the_stage_is_retried_and_the_numbers_are_identical(tmp_path):
    """SIGKILL of the physics worker mid-run (smoke starts one for the online evaluation):
    one line naming the worker and the stage, the run retried once as a sweep's runs are, and
    the same numbers as an uninterrupted run."""
    import time

    # 256 robots per task for the online evaluation: a stage that keeps the worker busy for a
    # while, so the kill lands inside it (with 32 the stages after it could be all that was left).
    args = ["run", "smoke", "--quiet", "--sim-workers", "1", "--set", "evaluation.episodes_per_cell=8",
            "--set", "learner.max_env_steps=1536", "--set", "identification.online_episodes=256"]
    clean = subprocess.run([*CLI, *args, "--out", str(tmp_path / "clean")], capture_output=True, text=True,
                           timeout=300)
    assert clean.returncode == 0, clean.stderr
    proc = subprocess.Popen([*CLI, *args, "--out", str(tmp_path / "killed")], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    killed = None
    deadline = time.time() + 240
    while killed is None and proc.poll() is None and time.time() < deadline:
        found = subprocess.run(["pgrep", "-P", str(proc.pid), "-f", "bullet_transfer.sim.parallel import _main"],
                               capture_output=True, text=True).stdout.split()
        if found:
            time.sleep(0.3)  # mid-stage
            os.kill(int(found[0]), 9)
            killed = int(found[0])
        time.sleep(0.1)
    _, err = proc.communicate(timeout=300)
    assert killed is not None, "no physics worker was started"
    assert proc.returncode == 0, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "physics worker physics-0" in lines[0] and "in stage seed_0/" in lines[0] \
        and lines[0].endswith("retrying"), err
    assert _summary_numbers(tmp_path / "killed") == _summary_numbers(tmp_path / "clean")


def test_ctrl_c_with_workers_alive_is_one_line_exit_130_and_leaves_no_process(tmp_path):
    """SIGINT to the whole process group (as a terminal's Ctrl-C) while two seed workers run:
    the workers ignore it, the parent kills them, prints one line and exits 130."""
    import signal
    import time

    # A pretraining that cannot finish before the interrupt (success 1.0 is out of reach in its
    # budget): the smoke run alone can end within the 2 s waited below.
    proc = subprocess.Popen([*CLI, "run", "smoke", "--out", str(tmp_path / "run"), "--quiet", "--seeds", "0-1",
                             "--workers", "2", "--set", "learner.success_target=1.0",
                             "--set", "learner.max_env_steps=300000"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            # as a terminal starts it: a shell's background job (nohup, &) inherits
                            # an ignored SIGINT, and Python then installs no Ctrl-C handler
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))

    def group() -> list[str]:
        return subprocess.run(["pgrep", "-g", str(proc.pid)], capture_output=True, text=True).stdout.split()

    # the run, multiprocessing's resource tracker and fork server (core/processes.py), 2 workers
    deadline = time.time() + 120
    while len(group()) < 5 and proc.poll() is None and time.time() < deadline:
        time.sleep(0.1)
    assert proc.poll() is None, "the run ended before its workers started"
    time.sleep(2.0)  # the workers are past their start-up, inside their stages
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert [ln for ln in err.splitlines() if ln.strip()] == ["bullet-transfer: interrupted"], err
    deadline = time.time() + 10
    while group() and time.time() < deadline:
        time.sleep(0.2)
    assert not group(), "processes of the run are left"

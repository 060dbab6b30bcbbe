"""Transfer, evaluation, baselines and the runner on the smoke config (real PyBullet)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from bullet_transfer.analysis.aggregate import aggregate_run, expected_nearest
from bullet_transfer.cli import main
from bullet_transfer.config import ConfigError, load_config, with_overrides
from bullet_transfer.pipeline.artifacts import load_seed
from bullet_transfer.pipeline.evaluate import run_evaluation
from bullet_transfer.pipeline.transfer import run_transfer
from bullet_transfer.core.io import OutputError, read_csv
from bullet_transfer.pipeline.pretrain import pretrain_run
from bullet_transfer.adapt.paper import transfer
from bullet_transfer.run import runner as runner_module
from bullet_transfer.run.runner import RunLock, Runner, parse_seeds
from bullet_transfer.sim import parallel


TIMING = {"wall_seconds", "sim_seconds", "update_seconds"}


@pytest.fixture(scope="module")
def smoke():
    return with_overrides(load_config("smoke"), {"evaluation.episodes_per_cell": 16})


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory, smoke):
    run_dir = tmp_path_factory.mktemp("run")
    Runner(smoke, run_dir, seeds=(0,), baselines=True, progress=False).run()
    return run_dir


def test_transfer_leaves_every_pretrained_parameter_bit_identical(finished_run, smoke):
    model, cfg, seed = load_seed(finished_run / "seed_0")
    before = {k: v.clone() for k, v in model.state_dict().items()}
    res = transfer(model, cfg, cfg.profile(cfg.transfer.hardware), cfg.transfer.task, seed=3)
    assert res.env_steps > 0 and res.embedding.mean.shape == (1, cfg.learner.z_hw_dim)
    for k, v in model.state_dict().items():
        assert torch.equal(before[k], v), k
    assert all(not p.requires_grad for p in model.parameters())


def test_run_writes_every_stage_and_claims(finished_run):
    record = json.loads((finished_run / "run.json").read_text())
    assert {"seed_0/pretrain", "seed_0/estimator", "seed_0/transfer/new", "seed_0/evaluate", "seed_0/identify/new", "baselines",
            "report"} <= set(record["stages"])
    assert (finished_run / "index.html").exists()
    agg = aggregate_run(finished_run)
    names = [c.claim for c in agg.claims]
    assert any("pretraining cells" in n for n in names) and any("zero-shot" in n for n in names)
    res = json.loads((finished_run / "seed_0" / "transfer" / "new" / "result.json").read_text())
    assert res["pretrained_frozen"] and set(res["distance_to_pretrained"]) == {"clean", "shifted"}


def test_combined_id_baseline_has_no_zero_shot_path(finished_run):
    rows = {r["name"]: r for r in json.loads((finished_run / "baselines" / "summary.json").read_text())["baselines"]}
    assert set(rows) == {"ours (separate embeddings)", "combined", "no_hardware", "oracle", "finetune"}
    # Task 1 ("north") under the new robot: the combined embedding trained on task 0 drives east.
    assert rows["combined"]["success"][1] < 0.5 <= rows["ours (separate embeddings)"]["success"][1]


def test_rerun_trains_nothing_and_redraws_nothing(finished_run, smoke):
    ckpt = finished_run / "seed_0" / "checkpoint.pt"
    pngs = {p: p.stat().st_mtime_ns for p in (finished_run / "figures").glob("*.png")}
    ck_mtime = ckpt.stat().st_mtime_ns
    before = json.loads((finished_run / "run.json").read_text())["stages"]
    Runner(smoke, finished_run, seeds=(0,), baselines=True, progress=False).run()
    after = json.loads((finished_run / "run.json").read_text())["stages"]
    assert ckpt.stat().st_mtime_ns == ck_mtime
    for name in before:
        if name != "report":
            assert after[name] == before[name], name
    assert pngs and all(p.stat().st_mtime_ns == t for p, t in pngs.items())


def test_comparison_identifiers_run_only_with_baselines_and_join_a_finished_run_later(tmp_path, smoke, finished_run):
    """Seeds in worker processes (workers=2), which must see --baselines as the parent does. The
    baselines' model variants then pretrain in the same pool, beside the seeds: the numbers of
    ``finished_run``'s baselines stage, which pretrained them in one process."""
    cfg = smoke
    out = tmp_path / "run"
    Runner(cfg, out, seeds=(0, 1), progress=False, workers=2).run()
    idents = [out / f"seed_{s}" / "identification" / "new.json" for s in (0, 1)]
    assert all(set(json.loads(p.read_text())["curves"]) == {"online", "transfer"} for p in idents)
    assert set(json.loads((out / "summary.json").read_text())["identification"]["new"]) == {"online", "online_carried"}
    trained = [(out / f"seed_{s}" / "checkpoint.pt").stat().st_mtime_ns for s in (0, 1)]
    Runner(cfg, out, seeds=(0, 1), baselines=True, progress=False, workers=2).run()  # now with --baselines
    assert all(set(json.loads(p.read_text())["curves"]) == {"q_pooling", "cem", "online", "transfer"} for p in idents)
    assert not list(idents[0].parent.glob("*.corrupt-*"))  # incomplete, not damaged: nothing moved aside
    assert set(json.loads((out / "summary.json").read_text())["identification"]["new"]) == {
        "q_pooling", "cem", "online", "online_carried"}
    # only identification (and the baselines) were added
    assert [(out / f"seed_{s}" / "checkpoint.pt").stat().st_mtime_ns for s in (0, 1)] == trained
    for v in ("combined", "no_hardware", "oracle"):
        a, b = (d / "baselines" / v / "seed_0" for d in (finished_run, out))
        assert _metrics_without_timing(a / "metrics.csv") == _metrics_without_timing(b / "metrics.csv"), v
        with np.load(a / "evaluation" / "cells.npz") as ea, np.load(b / "evaluation" / "cells.npz") as eb:
            assert all(np.array_equal(ea[k], eb[k]) for k in ea.files), v
    rows = [json.loads((d / "baselines" / "summary.json").read_text())["baselines"] for d in (finished_run, out)]
    assert rows[0] == rows[1]


def test_second_process_on_same_folder_is_refused(tmp_path, smoke):
    with RunLock(tmp_path):
        with pytest.raises(OutputError, match="in use by another"):
            Runner(smoke, tmp_path, progress=False).run()
    assert not (tmp_path / "run.json").exists()  # the first holder's folder is untouched


def test_run_folder_of_another_config_is_refused(finished_run, smoke):
    other = with_overrides(smoke, {"learner.lr": 0.01})
    with pytest.raises(ConfigError, match="another config"):
        Runner(other, finished_run, progress=False).run()


@pytest.mark.parametrize("kind", ["file", "unwritable"])
def test_bad_output_folder_is_a_clear_cli_error(tmp_path, kind, capsys):
    if kind == "file":
        out = tmp_path / "afile"
        out.write_text("keep me")
    else:
        if os.geteuid() == 0:
            out = Path("/proc/bullet-transfer-out")  # not writable even for root
        else:
            ro = tmp_path / "ro"
            ro.mkdir(mode=0o500)
            out = ro / "run"
    code, err = main(["run", "smoke", "--out", str(out), "--quiet"]), capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err and "output folder" in err
    if kind == "file":
        assert out.read_text() == "keep me"


def test_pretrain_refuses_to_overwrite_a_checkpoint_without_resume(tmp_path, capsys):
    (tmp_path / "checkpoint.pt").write_bytes(b"earlier work")
    code, err = main(["pretrain", "smoke", "--out", str(tmp_path), "--quiet"]), capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and "--resume" in err
    assert (tmp_path / "checkpoint.pt").read_bytes() == b"earlier work"


def test_run_seeds_in_parallel_workers_match_one_after_another(tmp_path, smoke, monkeypatch):
    seq, par = tmp_path / "seq", tmp_path / "par"
    smoke = with_overrides(smoke, {"physics.bodies_per_client": 16})  # 4 worlds a batch: 2 go to a physics worker
    Runner(smoke, seq, seeds=(0, 1), progress=False, workers=1).run()
    # The freed cores taken (run/freed_cores.py) as in a run with a real budget: the seed left
    # alone moves its batches onto a physics worker, whenever that happens.
    monkeypatch.setattr(runner_module, "ASIDE_MIN_BUDGET", 0)
    monkeypatch.setattr(parallel, "_wanted", 1)
    try:
        record = Runner(smoke, par, seeds=(0, 1), progress=False, workers=2).run()
    finally:
        parallel.shutdown()  # any this process started (the seed workers' end with the pool)
    assert {f"seed_{s}/{st}" for s in (0, 1) for st in ("pretrain", "estimator", "evaluate", "identify/new")} \
        <= set(record["stages"])
    for s in (0, 1):
        a = [{k: v for k, v in r.items() if k not in TIMING} for r in read_csv(seq / f"seed_{s}" / "metrics.csv")]
        b = [{k: v for k, v in r.items() if k not in TIMING} for r in read_csv(par / f"seed_{s}" / "metrics.csv")]
        assert a == b
        ea = np.load(seq / f"seed_{s}" / "evaluation" / "cells.npz")
        eb = np.load(par / f"seed_{s}" / "evaluation" / "cells.npz")
        assert all(np.array_equal(ea[k], eb[k]) for k in ea.files)
    assert (par / "index.html").exists()


def test_unfinished_or_missing_checkpoint_is_a_clear_error(tmp_path, capsys):
    code, err = main(["transfer", str(tmp_path)]), capsys.readouterr().err
    assert code == 2 and "no pretrained checkpoint" in err


def test_parse_seeds():
    assert parse_seeds("0-4") == (0, 1, 2, 3, 4)
    assert parse_seeds("3,1,3") == (3, 1)
    with pytest.raises(ConfigError):
        parse_seeds("a-b")


def test_expected_nearest_follows_the_biases():
    assert expected_nearest(load_config("paper"), "sensor4") == "sensor3"


TIMING_COLUMNS = {"wall_seconds", "sim_seconds", "update_seconds"}


def _metrics_without_timing(path: Path) -> list[dict[str, str]]:
    import csv

    with open(path, newline="") as fh:
        return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in csv.DictReader(fh)]


def _pretrain_args(out: Path, *extra: str) -> list[str]:
    return ["pretrain", "smoke", "--out", str(out), "--seed", "2", "--quiet", *extra]


def _pretrain_cmd(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "bullet_transfer.cli", *_pretrain_args(out, *extra)]


@pytest.fixture(scope="module")
def uninterrupted_pretraining(tmp_path_factory) -> Path:
    """The pretraining the killed ones resume towards, once for the module, in this process."""
    out = tmp_path_factory.mktemp("full") / "run"
    assert main(_pretrain_args(out)) == 0
    return out


KILL_AFTER_ROWS = (1, 4)


@pytest.fixture(scope="module")
def killed_and_resumed(tmp_path_factory) -> tuple[Path, dict[int, int]]:
    """One pretraining SIGKILLed once it has written each of KILL_AFTER_ROWS metrics rows, the
    second kill in the ``--resume`` of what the first left, then resumed to the end. Returns
    (its folder, {kill point: the rows it had when killed})."""
    import signal
    import time

    run = tmp_path_factory.mktemp("killed") / "run"
    metrics, rows_at_kill = run / "metrics.csv", {}
    for i, kill_after_rows in enumerate(KILL_AFTER_ROWS):
        proc = subprocess.Popen(_pretrain_cmd(run, *(["--resume"] if i else [])), stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            if metrics.exists() and len(metrics.read_text().splitlines()) > kill_after_rows:
                break
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)
        assert proc.wait() == -signal.SIGKILL, "the pretraining ended before the kill: the test proves nothing"
        rows_at_kill[kill_after_rows] = len(_metrics_without_timing(metrics))
    subprocess.run(_pretrain_cmd(run, "--resume"), check=True, capture_output=True, timeout=300)
    return run, rows_at_kill


@pytest.mark.parametrize("kill_after_rows", KILL_AFTER_ROWS)
def test_sigkill_mid_pretraining_then_resume_gives_identical_metrics(kill_after_rows, killed_and_resumed,
                                                                     uninterrupted_pretraining):
    run, rows_at_kill = killed_and_resumed
    assert rows_at_kill[kill_after_rows] >= kill_after_rows
    assert _metrics_without_timing(run / "metrics.csv") == _metrics_without_timing(
        uninterrupted_pretraining / "metrics.csv")


def test_drive_type_cluster_measures():
    from types import SimpleNamespace

    from bullet_transfer.analysis.aggregate import drive_cluster_margin, drive_linear_gap

    cfg = load_config("mixed")  # pretrain grid: holo0-2, diff0-2
    def model(means):
        return SimpleNamespace(hw_embedding=SimpleNamespace(mean=torch.tensor(means, dtype=torch.float32)))
    # Two tight clusters 10 apart: both measures positive.
    tight = model([[0, 0], [0, 1], [1, 0], [10, 0], [10, 1], [11, 0]])
    assert drive_cluster_margin(tight, cfg) == pytest.approx(9.0 - np.sqrt(2), abs=1e-5)
    assert drive_linear_gap(tight, cfg) == pytest.approx(9.0, abs=1e-5)
    # Long clusters side by side: separable by a plane, but not "clusters" by distance.
    long = model([[0, 0], [0, 5], [0, 10], [2, 0], [2, 5], [2, 10]])
    assert drive_cluster_margin(long, cfg) < 0 < drive_linear_gap(long, cfg)
    # Interleaved: neither.
    mixed = model([[0, 0], [2, 0], [4, 0], [1, 0], [3, 0], [5, 0]])
    assert drive_linear_gap(mixed, cfg) < 0


# --------------------------------------------------------------------------- layout and pinned numbers
def test_finished_run_folder_holds_exactly_what_layout_declares(finished_run, smoke):
    from bullet_transfer.pipeline.baselines.variants import VARIANT_BASELINES
    from bullet_transfer.pipeline.layout import RunFolder
    from bullet_transfer.report.build import FIGURES

    optional_maps = {"transfer_map.png", "transfer_map_paper.png", "transfer_map_finetune.png"}
    drawn = set(FIGURES) - optional_maps
    expected = RunFolder(finished_run).expected_files(
        seeds=(0,), new_hardware=smoke.new_hardware, identified=smoke.new_hardware, figures=drawn,
        baselines=VARIANT_BASELINES, estimator=True)
    actual = {str(p.relative_to(finished_run)) for p in finished_run.rglob("*") if p.is_file()}
    assert actual == expected, {"undeclared": sorted(actual - expected), "missing": sorted(expected - actual)}


PINNED = Path(__file__).with_name("pinned_numbers.json")


# Not results: hashes, provenance, the layout's version and the paths of linked files.
METADATA = ("config_hash", "provenance", "schema_version", "links")


def _numbers(doc, path=""):
    """Every number and string of a summary, by its path (METADATA left out)."""
    if isinstance(doc, dict):
        for k in sorted(doc):
            if k not in METADATA:
                yield from _numbers(doc[k], f"{path}.{k}")
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _numbers(v, f"{path}[{i}]")
    else:
        yield path, doc


def _as_first_pinned(summary: dict) -> dict:
    """summary.json laid out as when the digests were first pinned (e6ec43e), so one digest per
    CPU type keeps guarding the same numbers: without the identification rows and the method
    column of ``cells``, q pooling under its old key ``inference``. Every value since is in the
    pinned value list (PINNED's ``values``), which names a value that moves."""
    doc = json.loads(json.dumps(summary))
    doc["cells"] = [{k: v for k, v in c.items() if k != "method"} for c in doc["cells"] if c["stage"] != "identification"]
    for methods in doc.get("identification", {}).values():
        if "q_pooling" in methods:
            methods["inference"] = methods.pop("q_pooling")
    return doc


def test_smoke_numbers_match_the_pinned_digest(finished_run):
    """Refactors must not move numbers: the smoke run's summary and baselines numbers hash to the
    digest recorded for this CPU type and torch version (torch's CPU kernels round per CPU type,
    so a digest is valid on one type only). Where the CPU type also has its value list pinned,
    the first values that moved are named. A feature that adds numbers re-pins after checking
    that every earlier value is unchanged (an unrecorded type is skipped with its digest)."""
    import hashlib

    from bullet_transfer.pipeline.provenance import cpu_model

    summary, baselines = (json.loads((finished_run / name).read_text()) for name in ("summary.json", "baselines/summary.json"))
    key = f"{cpu_model()} | torch {torch.__version__}"
    pins = json.loads(PINNED.read_text())
    values = [[[k, v] for k, v in _numbers(d)] for d in (summary, baselines)]
    blob = json.dumps([list(_numbers(d)) for d in (_as_first_pinned(summary), baselines)], sort_keys=True)
    digest = hashlib.sha256(blob.encode()).hexdigest()[:16]
    if key not in pins:
        pytest.skip(f"no digest pinned for {key!r}; this machine's is {digest}: add it to {PINNED.name}")
    pin = pins[key]
    if "values" in pin:
        pinned = json.loads((PINNED.parent / pin["values"]).read_text())
        for doc_name, now, then in zip(("summary.json", "baselines/summary.json"), values, pinned):
            now_d, then_d = dict(map(tuple, now)), dict(map(tuple, then))
            moved = [f"{p}: {then_d.get(p)!r} -> {now_d.get(p)!r}" for p in sorted(set(now_d) | set(then_d))
                     if now_d.get(p) != then_d.get(p)]
            assert not moved, f"smoke numbers moved on {key!r} in {doc_name}: " + "; ".join(moved[:5]) + \
                (f" (and {len(moved) - 5} more)" if len(moved) > 5 else "")
    assert digest == pin["digest"], f"smoke numbers moved on {key!r}: digest {digest}, pinned {pin['digest']}"


def test_finished_runs_summary_fits_its_schema_and_links_what_ran(finished_run):
    """summary.json of a complete run (baselines and identification included) validates against
    the shipped JSON Schema, carries its version, and every linked file exists."""
    from bullet_transfer.report.schema import SCHEMA_VERSION, validate_summary

    summary = json.loads((finished_run / "summary.json").read_text())
    validate_summary(summary)
    assert summary["schema_version"] == SCHEMA_VERSION
    links = summary["links"]
    assert links["baselines"] == "baselines/summary.json"
    assert links["identification"] == {"new": ["seed_0/identification/new.json"]}
    assert set(links["identification"]) == set(summary["identification"])
    assert "transfer_map" not in links and "sweep" not in links and "runs" not in links  # not run here
    for rel in [links["baselines"], *links["identification"]["new"]]:
        assert (finished_run / rel).is_file(), rel


@pytest.mark.parametrize("damage", ["no cells", "success above 1", "unknown version", "undocumented key",
                                    "absolute link", "cell without episodes"])
def test_damaged_summary_fails_its_schema(finished_run, damage):
    import copy

    from jsonschema import ValidationError

    from bullet_transfer.report.schema import validate_summary

    doc = copy.deepcopy(json.loads((finished_run / "summary.json").read_text()))
    if damage == "no cells":
        del doc["cells"]
    elif damage == "success above 1":
        doc["cells"][0]["success"] = 1.5
    elif damage == "unknown version":
        doc["schema_version"] = 99
    elif damage == "undocumented key":
        doc["extra"] = 1
    elif damage == "absolute link":
        doc["links"]["baselines"] = str(finished_run / "baselines" / "summary.json")
    else:
        del doc["cells"][-1]["episodes_per_seed"]
    with pytest.raises(ValidationError):
        validate_summary(doc)


# --------------------------------------------------------------------------- online identification, adapter
def test_online_estimate_follows_the_robot_not_the_latent_it_acts_with(finished_run):
    """Acting with the OTHER profile's z_e, the estimate ends nearer the true profile's z_e
    (an estimator that read the action would end at the acted one)."""
    import numpy as np

    from bullet_transfer.envs.nav_batch import NavBatch
    from bullet_transfer.adapt.estimator import load_estimator
    from bullet_transfer.adapt.estimator import BiasToLatent, centroid_prior
    from bullet_transfer.adapt.online import run_online

    model, cfg, _ = load_seed(finished_run / "seed_0")
    est, payload = load_estimator(finished_run / "seed_0" / "estimator.pt")
    profiles, n = list(cfg.pretrain_profiles), 16
    hw = model.hw_embedding.mean.detach()
    for true, acted in ((0, 1), (1, 0)):
        batch = NavBatch(cfg, [profiles[true]] * n, rng=np.random.default_rng(7))
        try:
            ro = run_online(model, batch, np.zeros(n, dtype=int), model.task_embedding.mean.detach()[[0] * n], est,
                            BiasToLatent(model, profiles), centroid_prior(profiles, [profiles[true].drive] * n, 1.0),
                            cfg.estimator.diff_accel_limit, acting_z_e=hw[[acted] * n])
        finally:
            batch.close()
        to_true = (ro.estimate[-1] - hw[true]).norm(dim=1)
        to_acted = (ro.estimate[-1] - hw[acted]).norm(dim=1)
        assert (to_true < to_acted).float().mean() >= 0.9, (true, to_true, to_acted)
    assert payload["shortcut_r2_per_step"][-1] > payload["shortcut_r2_per_step"][0]


def test_calibration_adapter_trains_only_per_hardware_parameters(finished_run):
    from bullet_transfer.adapt.calibration import transfer_calibrated
    from bullet_transfer.adapt.estimator import load_estimator

    model, cfg, seed = load_seed(finished_run / "seed_0")
    est, _ = load_estimator(finished_run / "seed_0" / "estimator.pt")
    before = {k: v.clone() for k, v in model.state_dict().items()}
    est_before = {k: v.clone() for k, v in est.state_dict().items()}
    far = cfg.profile(cfg.transfer.hardware)
    res = transfer_calibrated(model, cfg, far, cfg.transfer.task, seed=1, estimator=est)
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())
    assert all(torch.equal(est_before[k], v) for k, v in est.state_dict().items())
    assert not any(p.requires_grad for p in model.parameters())
    assert res.env_steps >= cfg.transfer.identify_episodes * cfg.episode_length
    assert np.asarray(res.correction.offset).shape == (2,) and res.embedding.mean.shape == (1, cfg.learner.z_hw_dim)
    # transfer.min_iterations: at least that many probes, a policy-gradient step between two,
    # even when the first probe already passes (the mixed grids set 3).
    three = with_overrides(cfg, {"transfer.min_iterations": 3, "transfer.max_env_steps": 10**6})
    res3 = transfer_calibrated(model, three, far, cfg.transfer.task, seed=1, estimator=est)
    probes = [h for h in res3.history if "probe_success" in h]
    assert len(probes) >= 3 and res3.env_steps > res.env_steps
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())

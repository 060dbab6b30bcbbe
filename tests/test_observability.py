"""What a user watches and records: provenance's git checkout, TensorBoard event files, live
per-seed progress with several workers, and the report's profile x task matrix (issue #17)."""

from __future__ import annotations

import subprocess

import pytest

from bullet_transfer.config import load_config
from bullet_transfer.pipeline import provenance as P


# --------------------------------------------------------------------------- provenance
def _git(path, *args):
    subprocess.run(["git", "-C", str(path), *args], check=True, capture_output=True)


def test_provenance_records_the_checkout_the_command_runs_from(tmp_path, monkeypatch):
    repo = tmp_path / "checkout"
    repo.mkdir()
    _git(repo, "init", "-q")
    (repo / "f.txt").write_text("a\n")
    _git(repo, "add", "f.txt")
    _git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "one")
    head = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    monkeypatch.setattr(P, "PACKAGE_DIR", tmp_path / "site-packages")  # as after a plain pip install .
    monkeypatch.chdir(repo)
    prov = P.provenance(load_config("smoke"), seed=0)
    assert (prov["git_commit"], prov["git_dirty"], prov["git_source"]) == (head, False, "working directory")
    assert "git_note" not in prov
    (repo / "f.txt").write_text("b\n")
    P._git_state.cache_clear()
    assert P.git_state()["git_dirty"] is True and P.git_commit() == f"{head}-dirty"


def test_provenance_says_plainly_when_there_is_no_checkout(tmp_path, monkeypatch):
    monkeypatch.setattr(P, "PACKAGE_DIR", tmp_path / "site-packages")
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path))
    monkeypatch.chdir(tmp_path)
    prov = P.provenance(load_config("smoke"), seed=0)
    assert prov["git_commit"] is None and prov["git_dirty"] is None
    assert prov["git_note"] == P.NO_CHECKOUT and "no git checkout" in prov["git_note"]
    assert P.git_commit() == P.NO_CHECKOUT
    assert P.describe_git({"git_commit": "abc"}) == "abc" and P.describe_git(None) == "unknown"


# --------------------------------------------------------------------------- TensorBoard
SHORT = ["--set", "learner.max_env_steps=3000", "--quiet"]  # 4 iterations of 768 env steps


def test_pretrain_tensorboard_event_files_hold_every_metrics_column(tmp_path):
    pytest.importorskip("tensorboard")
    import csv

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from bullet_transfer.cli import main
    from bullet_transfer.learn.metrics import tensorboard_tag

    out = tmp_path / "pre"
    assert main(["pretrain", "smoke", "--out", str(out), "--seed", "0", "--tensorboard", *SHORT]) == 0
    rows = list(csv.DictReader(open(out / "metrics.csv", newline="")))
    files = list((out / "tensorboard").glob("events.out.tfevents.*"))
    assert len(rows) == 4 and len(files) == 1
    acc = EventAccumulator(str(out / "tensorboard"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {t.split("/")[0] for t in tags} == {"train", "losses", "embedding", "eval"}
    for column in rows[0]:
        tag = tensorboard_tag(column)
        if tag is None:
            continue
        filled = [r for r in rows if r[column] != ""]
        events = acc.Scalars(tag)
        assert [e.step for e in events] == [int(r["env_steps"]) for r in filled], column
        if column not in ("solved",):
            assert [e.value for e in events] == pytest.approx([float(r[column]) for r in filled], rel=1e-5), column
    assert len(acc.Scalars("train/success_mean")) == 4 and len(acc.Scalars("eval/success_min")) == 2
    assert "embedding/task0/mean0" in tags and "losses/policy_loss" in tags


def test_resumed_pretraining_purges_events_past_the_checkpoint(tmp_path, monkeypatch):
    """Killed after TensorBoard wrote iteration 3 but before its checkpoint: the resumed run
    writes 3 and 4 again, and TensorBoard reads each step once, as the uninterrupted run's."""
    pytest.importorskip("tensorboard")
    import csv

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from bullet_transfer.config import with_overrides
    from bullet_transfer.pipeline import pretrain as PT

    cfg = with_overrides(load_config("smoke"), {"learner.max_env_steps": 3000})
    original = PT._MetricsAndCheckpoint.__call__

    def killed_at_3(self, row, trainer):
        if trainer.iteration == 3:
            raise KeyboardInterrupt
        return original(self, row, trainer)

    monkeypatch.setattr(PT._MetricsAndCheckpoint, "__call__", killed_at_3)
    with pytest.raises(KeyboardInterrupt):
        PT.pretrain_run(cfg, tmp_path, 0, progress=False, tensorboard=True)
    monkeypatch.setattr(PT._MetricsAndCheckpoint, "__call__", original)
    PT.pretrain_run(cfg, tmp_path, 0, resume=True, progress=False, tensorboard=True)
    rows = list(csv.DictReader(open(tmp_path / "metrics.csv", newline="")))
    acc = EventAccumulator(str(tmp_path / "tensorboard"))
    acc.Reload()
    assert len(list((tmp_path / "tensorboard").glob("events.out.tfevents.*"))) == 2
    events = acc.Scalars("train/success_mean")
    assert [e.step for e in events] == [int(r["env_steps"]) for r in rows] and len(rows) == 4
    assert [e.value for e in events] == pytest.approx([float(r["train_success_mean"]) for r in rows])


def test_tensorboard_asked_for_but_missing_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys):
    from bullet_transfer.cli import main
    from bullet_transfer.pipeline import tensorboard

    monkeypatch.setattr(tensorboard, "tensorboard_installed", lambda: False)
    for cmd in (["pretrain", "smoke", "--out", str(tmp_path / "p")], ["run", "smoke", "--out", str(tmp_path / "r")]):
        assert main([*cmd, "--tensorboard", "--quiet"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err == ["bullet-transfer: error: " + tensorboard.INSTALL_HINT]
    assert not (tmp_path / "p").exists() and not (tmp_path / "r").exists()


# --------------------------------------------------------------------------- live progress
def test_two_workers_send_live_progress_of_both_seeds(tmp_path, capsys):
    from bullet_transfer.config import with_overrides
    from bullet_transfer.run.runner import Runner

    cfg = with_overrides(load_config("smoke"), {"evaluation.episodes_per_cell": 8})
    runner = Runner(cfg, tmp_path / "run", seeds=(0, 1), workers=2, progress=True)
    runner.run()
    lines = runner.seed_lines
    assert lines is not None and set(lines.received) == {0, 1}
    n_stages = len([st for st in runner.stages() if st.seed == 0])
    for seed in (0, 1):
        # a start per stage, a row per pretraining iteration, the end
        assert lines.received[seed] >= n_stages + 2, lines.received
        last = lines.latest[seed]
        assert last["done"] and last["env_steps"] > 0 and last["stages"] == n_stages and 0 <= last["success"] <= 1
    err = capsys.readouterr().err
    for seed in (0, 1):
        assert f"seed {seed}: stage 1/{n_stages} pretrain, pretraining " in err
        assert f"seed {seed}: stage {n_stages}/{n_stages} identify/new" in err
    assert "train success" in err


def test_seed_lines_are_silent_when_quiet():
    import io

    from bullet_transfer.run.progress import SeedLines

    buf = io.StringIO()
    lines = SeedLines([3, 5], enabled=False, file=buf)
    lines.update({"seed": 3, "stage": "seed_3/pretrain", "index": 1, "stages": 4})
    lines.update({"seed": 3, "env_steps": 768, "max_env_steps": 30000, "success": 0.25, "eval_min": None})
    lines.update({"seed": 9, "stage": "x"})  # not one of the run's seeds: ignored
    lines.close()
    assert buf.getvalue() == "" and lines.received == {3: 2, 5: 0}
    assert lines.line(3) == "seed 3: stage 1/4 pretrain, pretraining 768/30,000 env steps, train success 0.25"
    assert lines.line(5) == "seed 5: waiting for a worker"
    lines.update({"seed": 3, "env_steps": 1536, "max_env_steps": 30000, "success": 0.5, "eval_min": 0.75})
    lines.update({"seed": 3, "env_steps": 2304, "max_env_steps": 30000, "success": 0.625})
    lines.update({"seed": 3, "stage": "seed_3/transfer/new", "index": 2, "stages": 4})
    assert lines.line(3) == ("seed 3: stage 2/4 transfer/new, pretrained in 2,304 env steps, train success 0.62, "
                             "worst eval cell 0.75")
    lines.update({"seed": 3, "done": True})
    assert lines.line(3).startswith("seed 3: done, pretrained in 2,304 env steps")


# --------------------------------------------------------------------------- report: several new profiles
def _three_profile_config():
    from bullet_transfer.config import config_from_dict

    data = load_config("smoke").to_dict()
    data["hardware"] = list(data["hardware"]) + [
        {"name": n, "drive": "holonomic", "sensor": {"bias": list(b), "covariance": [[0.05, 0.0], [0.0, 0.05]]}}
        for n, b in (("new_b", (0.3, 0.0)), ("new c&d", (0.9, 0.1)))]
    data["transfer"]["also_hardware"] = ["new_b", "new c&d"]
    data["evaluation"]["episodes_per_cell"] = 8
    return config_from_dict(data, "smoke + two new profiles")


@pytest.fixture(scope="module")
def three_profile_run(tmp_path_factory):
    from bullet_transfer.run.runner import Runner

    cfg = _three_profile_config()
    out = tmp_path_factory.mktemp("profiles") / "run"
    Runner(cfg, out, seeds=(0,), progress=False).run()
    return cfg, out


def test_report_opens_with_the_profile_by_task_matrix(three_profile_run):
    import json
    import re

    cfg, out = three_profile_run
    page = (out / "index.html").read_text()
    matrix = page[page.index('<section class="matrix"'):page.index("</section>", page.index('<section class="matrix"'))]
    assert page.index('id="matrix"') < page.index('id="summary"')  # before the claims
    rows = re.findall(r"<tr><th>(.*?)</th>(.*?)</tr>", matrix[matrix.index("<tbody>"):])
    assert [r[0] for r in rows] == ["new", "new_b", "new c&amp;d"]
    cells = json.loads((out / "summary.json").read_text())["cells"]
    for (hw, tds), name in zip(rows, ("new", "new_b", "new c&d")):
        tds = re.findall(r'<td class="([^"]*)">(.*?)</td>', tds)
        assert len(tds) == 2  # tasks 0 and 1
        for (cls, text), task in zip(tds, (0, 1)):
            c = next(c for c in cells if c["stage"] == "transfer" and c["hardware"] == name and c["task_id"] == task)
            assert text.startswith(f"{c['success']:.3f} [{c['low']:.3f}, {c['high']:.3f}]")
            assert ("trained" in cls.split()) == (task == cfg.transfer.task) == ("&#9733;" in text)
    assert "task 0: east (trained)" in matrix


def test_fig5_is_drawn_for_every_new_profile(three_profile_run):
    from urllib.parse import quote

    from bullet_transfer.pipeline.layout import RunFolder
    from bullet_transfer.report.figure_names import figure_captions

    cfg, out = three_profile_run
    captions = figure_captions(cfg)
    fig5 = ["fig5_transfer_trajectories.png", "fig5_transfer_trajectories_new_b.png",
            "fig5_transfer_trajectories_new c&d.png"]
    assert [n for n in captions if n.startswith("fig5")] == fig5
    assert "(new c&d)" in captions[fig5[2]] and "(new)" in captions[fig5[0]]
    drawn = {p.name for p in (out / "figures").iterdir() if not p.name.startswith(".")}
    not_run = {"baselines.png", "transfer_map.png", "transfer_map_paper.png", "transfer_map_finetune.png"}
    assert {n for n in drawn if n.endswith(".png")} == {n for n in captions if n.endswith(".png")} - not_run
    assert drawn <= set(captions)
    expected = RunFolder(out).expected_files(seeds=(0,), new_hardware=cfg.new_hardware, identified=cfg.new_hardware,
                                             figures=drawn, estimator=True)
    assert {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()} == expected
    page = (out / "index.html").read_text()
    for name in fig5:
        assert f'src="figures/{quote(name)}"' in page
    # each profile's figure shows its own trajectories
    assert len({(out / "figures" / n).read_bytes() for n in fig5}) == 3

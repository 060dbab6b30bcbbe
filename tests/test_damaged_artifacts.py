"""Damaged and foreign artifacts of a run folder x {run, report, evaluate, transfer} (issue 19,
items 1, 3 and 8).

One small smoke run is built per test session (per xdist worker) and copied for every case.
Every command runs in process through ``bullet_transfer.cli.main``. Outcomes:

- ``run``: rebuilds what is damaged or foreign (moved aside as ``<name>.corrupt-<time>``) and
  everything after it; its summary.json then equals the undamaged run's.
- ``report``, ``evaluate``, ``transfer``: exit 2 with one line ``bullet-transfer: error: <file>:
  <what>`` when the command reads the artifact; exit 0 when it does not read it (or writes it
  anew, as ``evaluate`` does the evaluation). Never a traceback.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from bullet_transfer.cli import main
from bullet_transfer.config import config_from_dict
from bullet_transfer.pipeline.validate import image_intact

# The smoke config made cheaper still: every stage takes well under a second, so that a case
# whose rebuild starts at pretraining costs a few seconds.
SETTINGS = ("evaluation.episodes_per_cell=8", "evaluation.bootstrap_reps=50", "learner.max_env_steps=1536",
            "transfer.max_env_steps=1536", "identification.inference_rounds=2", "identification.cem_iterations=2",
            "identification.cem_population=8", "identification.eval_episodes=8", "identification.online_episodes=8",
            "estimator.rounds=1", "estimator.episodes_per_round=64")
SETS = [a for kv in SETTINGS for a in ("--set", kv)]
S = "seed_0"
CKPT, METRICS, EST = f"{S}/checkpoint.pt", f"{S}/metrics.csv", f"{S}/estimator.pt"
EMB, RESULT, HISTORY = (f"{S}/transfer/new/{f}" for f in ("embedding.pt", "result.json", "history.csv"))
CELLS, EVAL_SUMMARY, IDENT = f"{S}/evaluation/cells.npz", f"{S}/evaluation/summary.json", f"{S}/identification/new.json"
RECORD = "run.json"


@pytest.fixture(scope="session")
def reference(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("damaged-reference") / "run"
    assert main(["run", "smoke", "--out", str(out), "--quiet", *SETS]) == 0
    return out


@pytest.fixture(scope="session")
def other_run(tmp_path_factory) -> Path:
    """A pretraining folder of another config with the same names (4 episodes per cell), evaluated."""
    out = tmp_path_factory.mktemp("damaged-other") / "pretrain"
    other = ["--set", "evaluation.episodes_per_cell=4"]
    assert main(["pretrain", "smoke", "--out", str(out), "--quiet", *SETS, *other]) == 0
    assert main(["evaluate", str(out)]) == 0
    return out


# ----------------------------------------------------------------------------- damage
def _truncate(rel: str, keep: float = 0.5):
    def damage(run: Path, other: Path) -> None:
        p = run / rel
        p.write_bytes(p.read_bytes()[: int(p.stat().st_size * keep)])
    return damage


def _write(rel: str, data: bytes):
    return lambda run, other: (run / rel).write_bytes(data)


def _prepend(rel: str, data: bytes):
    return lambda run, other: (run / rel).write_bytes(data + (run / rel).read_bytes())


def _json(rel: str, edit: Callable[[dict], object]):
    def damage(run: Path, other: Path) -> None:
        doc = json.loads((run / rel).read_text())
        new = edit(doc)
        (run / rel).write_text(json.dumps(doc if new is None else new))
    return damage


def _npz(edit: Callable[[dict], None]):
    def damage(run: Path, other: Path) -> None:
        with np.load(run / CELLS) as npz:
            arrays = {k: npz[k] for k in npz.files}
        edit(arrays)
        with open(run / CELLS, "wb") as fh:
            np.savez(fh, **arrays)
    return damage


def _torch(rel: str, edit: Callable[[dict], None]):
    def damage(run: Path, other: Path) -> None:
        payload = torch.load(run / rel, weights_only=True)
        edit(payload)
        torch.save(payload, run / rel)
    return damage


def _copy_from_other(rel_other: str, rel: str):
    return lambda run, other: shutil.copyfile(other / rel_other, run / rel)


def _set(d: dict, key: str, value) -> None:
    d[key] = value


def _nan_first(state: dict) -> None:
    name = next(k for k, v in state.items() if v.is_floating_point())
    state[name].view(-1)[0] = float("nan")


def _other_transfer_hardware(payload: dict) -> None:
    """The checkpoint's config with its new profile renamed: another config whose transfer target differs."""
    cfg = payload["config"]
    for hw in cfg["hardware"]:
        if hw["name"] == "new":
            hw["name"] = "other"
    cfg["transfer"]["hardware"] = "other"
    payload["provenance"]["config_hash"] = config_from_dict(cfg, "test").hash()


def _one_episode_evaluation(run: Path, other: Path) -> None:
    """What the old ``evaluate --episodes 1`` left: the run's evaluation replaced by a 1-episode one."""
    assert main(["evaluate", str(run), "--episodes", "1"]) == 0
    for name in ("cells.npz", "summary.json"):
        shutil.copyfile(run / S / "evaluation" / "episodes_1" / name, run / S / "evaluation" / name)
    shutil.rmtree(run / S / "evaluation" / "episodes_1")


def _only_pretraining(run: Path, other: Path) -> None:
    """`pretrain` then `report`: nothing after pretraining in the folder."""
    for rel in (EST, f"{S}/transfer", f"{S}/evaluation", f"{S}/identification", "index.html", "summary.json",
                "summary.csv", "figures"):
        p = run / rel
        shutil.rmtree(p) if p.is_dir() else p.unlink()


def _stray_transfer_folder(run: Path, other: Path) -> None:
    stray = run / S / "transfer" / "bogus"
    stray.mkdir()
    (stray / "result.json").write_text("[1]")
    (stray / "embedding.pt").write_bytes(b"junk")
    (run / S / "transfer" / "notes.txt").write_text("not a profile")


def _leftover_tmp(run: Path, other: Path) -> None:
    for rel in (CKPT, CELLS, RESULT, "index.html", "figures/x.png"):
        p = run / rel
        (p.parent / f".{p.name}.deadbeef.tmp").write_bytes(b"\x00half a file")


def _figure(run: Path) -> Path:
    return sorted((run / "figures").glob("*.png"))[0]


def _truncated_figure(run: Path, other: Path) -> None:
    p = _figure(run)
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def _record_without_config(run: Path, other: Path) -> None:
    (run / RECORD).write_text("[]")
    (run / "config.yaml").unlink()


# ----------------------------------------------------------------------------- the table
@dataclass(frozen=True)
class Case:
    id: str
    file: str                      # the file the error must name
    damage: Callable[[Path, Path], None]
    evaluate: int = 2              # expected exit codes
    transfer: int = 0
    report: int = 2
    run: int = 0                   # 0: rebuilt, summary equals the undamaged run's (3: NaN weights)
    moved: bool = True             # run moves the file aside


READ_BY_ALL = {"evaluate": 2, "transfer": 2}

CASES = [
    # cells.npz (evaluate writes it anew, transfer does not read it)
    Case("cells-truncated", CELLS, _truncate(CELLS, 0.3), evaluate=0),
    Case("cells-empty", CELLS, _write(CELLS, b""), evaluate=0),
    Case("cells-text", CELLS, _write(CELLS, b"success: 1.0\n"), evaluate=0),
    Case("cells-missing-key", CELLS, _npz(lambda a: a.pop("pretrain_distance")), evaluate=0),
    Case("cells-wrong-shape", CELLS, _npz(lambda a: _set(a, "pretrain_success", a["pretrain_success"][..., :7])),
         evaluate=0),
    Case("cells-object-array", CELLS, _npz(lambda a: _set(a, "pretrain_tasks", np.array([0, 1], dtype=object))),
         evaluate=0),
    Case("cells-nan", CELLS, _npz(lambda a: a["pretrain_distance"].__setitem__((0, 0, 0), np.nan)), evaluate=0),
    Case("cells-float-success", CELLS, _npz(lambda a: _set(a, "transfer_new_success",
                                                         a["transfer_new_success"].astype(float))), evaluate=0),
    Case("cells-unexpected-array", CELLS, _npz(lambda a: _set(a, "transfer_other_success", a["pretrain_success"])),
         evaluate=0),
    Case("cells-swapped-labels", CELLS, _npz(lambda a: _set(a, "pretrain_hardware", a["pretrain_hardware"][::-1])),
         evaluate=0),
    Case("cells-no-provenance", CELLS, _npz(lambda a: a.pop("provenance")), evaluate=0),
    Case("cells-of-another-run", CELLS, _copy_from_other("evaluation/cells.npz", CELLS), evaluate=0),
    Case("evaluation-of-1-episode", CELLS, _one_episode_evaluation, evaluate=0),
    # evaluation/summary.json
    Case("eval-summary-truncated", EVAL_SUMMARY, _truncate(EVAL_SUMMARY), evaluate=0),
    Case("eval-summary-list", EVAL_SUMMARY, _write(EVAL_SUMMARY, b"[1]"), evaluate=0),
    Case("eval-summary-of-another-run", EVAL_SUMMARY, _copy_from_other("evaluation/summary.json", EVAL_SUMMARY),
         evaluate=0),
    # transfer/new/result.json (read by evaluate's aggregate; transfer writes it anew)
    Case("result-truncated", RESULT, _truncate(RESULT)),
    Case("result-list", RESULT, _write(RESULT, b"[1]")),
    Case("result-no-env-steps", RESULT, _json(RESULT, lambda d: d.pop("env_steps") and None)),
    Case("result-nan-z", RESULT, _json(RESULT, lambda d: _set(d, "z_e", [float("nan"), 0.0]))),
    Case("result-other-hardware", RESULT, _json(RESULT, lambda d: _set(d, "hardware", "clean"))),
    Case("result-other-config", RESULT, _json(RESULT, lambda d: _set(d["provenance"], "config_hash", "0" * 16))),
    Case("result-other-seed", RESULT, _json(RESULT, lambda d: _set(d["provenance"], "seed", 3))),
    # transfer/new/history.csv (read by report only)
    Case("history-truncated", HISTORY, _truncate(HISTORY, 0.6), evaluate=0),
    Case("history-text", HISTORY, _write(HISTORY, b"hello\n"), evaluate=0),
    # transfer/new/embedding.pt (read by evaluate)
    Case("embedding-truncated", EMB, _truncate(EMB)),
    Case("embedding-no-num-ids", EMB, _torch(EMB, lambda p: p.pop("num_ids"))),
    Case("embedding-wrong-dim", EMB, _torch(EMB, lambda p: p.update(
        dim=3, state={"mean": torch.zeros(1, 3), "log_std": torch.zeros(1, 3)}))),
    Case("embedding-unexpected-state-key", EMB, _torch(EMB, lambda p: _set(p["state"], "bogus", torch.zeros(1)))),
    Case("embedding-a-checkpoint-format", EMB, _torch(EMB, lambda p: _set(p, "format", "bullet-transfer/skill-model"))),
    Case("embedding-nan", EMB, _torch(EMB, lambda p: _nan_first(p["state"])), evaluate=3, report=3, run=3),
    Case("embedding-other-hardware", EMB, _torch(EMB, lambda p: _set(p, "hardware", "shifted"))),
    # checkpoint.pt (read by every command)
    Case("checkpoint-truncated", CKPT, _truncate(CKPT), **READ_BY_ALL),
    Case("checkpoint-text", CKPT, _write(CKPT, b"not a checkpoint"), **READ_BY_ALL),
    Case("checkpoint-of-another-config", CKPT, _copy_from_other("checkpoint.pt", CKPT), **READ_BY_ALL),
    Case("checkpoint-other-transfer-hardware", CKPT, _torch(CKPT, _other_transfer_hardware), **READ_BY_ALL),
    Case("checkpoint-nan", CKPT, _torch(CKPT, lambda p: _nan_first(p["model"])), evaluate=3, transfer=3, report=3,
         run=3),
    Case("checkpoint-other-seed", CKPT, _torch(CKPT, lambda p: (_set(p, "seed", 1), _set(p["provenance"], "seed", 1))),
         **READ_BY_ALL),
    # metrics.csv (read by report; run pretrains again)
    Case("metrics-ff-fe", METRICS, _prepend(METRICS, b"\xff\xfe"), evaluate=0),
    Case("metrics-truncated", METRICS, _truncate(METRICS), evaluate=0),
    Case("metrics-empty", METRICS, _write(METRICS, b""), evaluate=0),
    Case("metrics-of-another-run", METRICS, _write(METRICS, b"iteration,env_steps,train_success_mean\n1,768,0.5\n"),
         evaluate=0),
    # estimator.pt (read by evaluate's aggregate)
    Case("estimator-truncated", EST, _truncate(EST)),
    Case("estimator-nan", EST, _torch(EST, lambda p: _nan_first(p["state"])), evaluate=3, report=3, run=3),
    Case("estimator-other-config", EST, _torch(EST, lambda p: _set(p["provenance"], "config_hash", "0" * 16))),
    # identification/new.json (read by evaluate's aggregate; item 8: never "not run")
    Case("identification-truncated", IDENT, _truncate(IDENT)),
    Case("identification-list", IDENT, _write(IDENT, b"[1]")),
    Case("identification-no-curves", IDENT, _json(IDENT, lambda d: d.pop("curves") and None)),
    # run.json (read by every command)
    Case("record-list", RECORD, _write(RECORD, b"[]"), **READ_BY_ALL),
    Case("record-no-stages", RECORD, _json(RECORD, lambda d: d.pop("stages") and None), **READ_BY_ALL),
    Case("record-truncated", RECORD, _truncate(RECORD), **READ_BY_ALL),
    Case("record-list-no-config", RECORD, _record_without_config, run=2, **READ_BY_ALL),
    # the report's own files: redrawn / rewritten (item 8)
    Case("figure-truncated", "figures", _truncated_figure, evaluate=0, report=0, moved=False),
    Case("figure-hashes-garbage", "figures/.hashes.json", _write("figures/.hashes.json", b"[1]"), evaluate=0,
         report=0, moved=False),
    Case("summary-truncated", "summary.json", _truncate("summary.json"), evaluate=0, report=0, moved=False),
    # not damage: ignored or rebuilt
    Case("stray-transfer-folder", f"{S}/transfer/bogus", _stray_transfer_folder, evaluate=0, report=0, moved=False),
    Case("leftover-tmp-files", CKPT, _leftover_tmp, evaluate=0, report=0, moved=False),
    Case("pretrain-then-report", CELLS, _only_pretraining, evaluate=0, moved=False),
]
COMMANDS = ("run", "report", "evaluate", "transfer")


def _argv(command: str, run: Path) -> list[str]:
    if command == "run":
        return ["run", "smoke", "--out", str(run), "--quiet", *SETS]
    return [command, str(run)]


def _summary(run: Path) -> dict:
    return json.loads((run / "summary.json").read_text())


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_damaged_or_foreign_artifact(case, command, reference, other_run, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(reference, run, symlinks=True)
    case.damage(run, other_run)
    capsys.readouterr()
    code = main(_argv(command, run))
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert code == getattr(case, command), err
    if code in (2, 3):  # 3: NaN or inf weights, a diverged training in every command, run too (item 5)
        prefix = "bullet-transfer: error: " if code == 2 else "bullet-transfer: "
        assert err.startswith(prefix) and len(err.strip().splitlines()) == 1, err
        assert f"{run / case.file}:" in err, err
        return
    if command == "run":
        assert _summary(run) == _summary(reference)
        assert not [p for p in run.rglob(".*.tmp")]
        corrupt = [p.name for p in run.rglob("*.corrupt-*")]
        assert bool(corrupt) == case.moved, corrupt
        if case.moved:
            assert "rebuilding seed_0/" in err or "rebuilding run record" in err, err
    if command in ("run", "report"):
        assert all(image_intact(p) for p in (run / "figures").glob("*.png"))
        assert _summary(run) == _summary(reference)


def test_evaluate_with_other_settings_writes_beside_the_runs_evaluation(reference, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(reference, run, symlinks=True)
    before = {p: (run / S / "evaluation" / p).read_bytes() for p in ("cells.npz", "summary.json")}
    assert main(["evaluate", str(run), "--episodes", "1"]) == 0
    assert "pretraining success" in capsys.readouterr().out
    for name, data in before.items():
        assert (run / S / "evaluation" / name).read_bytes() == data, name
    beside = json.loads((run / S / "evaluation" / "episodes_1" / "summary.json").read_text())
    assert beside["episodes_per_cell"] == 1
    assert main(["report", str(run)]) == 0
    assert _summary(run) == _summary(reference)
    assert {c["episodes_per_seed"] for c in _summary(run)["cells"]} == {8}


def test_pretrain_folder_then_report_is_one_line(other_run, tmp_path, capsys):
    folder = tmp_path / "pretrain"
    shutil.copytree(other_run, folder)
    shutil.rmtree(folder / "evaluation")
    capsys.readouterr()
    assert main(["report", str(folder)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"bullet-transfer: error: {folder / 'evaluation' / 'cells.npz'}: not found"), err


def test_run_moves_a_damaged_artifact_aside_and_keeps_it(reference, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(reference, run, symlinks=True)
    (run / CELLS).write_bytes(b"garbage")
    assert main(_argv("run", run)) == 0
    aside = list((run / S / "evaluation").glob("cells.npz.corrupt-*"))
    assert len(aside) == 1 and aside[0].read_bytes() == b"garbage"
    with np.load(run / CELLS) as new, np.load(reference / CELLS) as old:
        assert new.files == old.files
        for k in new.files:
            assert np.array_equal(new[k], old[k], equal_nan=new[k].dtype.kind == "f"), k

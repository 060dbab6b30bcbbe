"""Issue 19, items 4-7: every command that writes into a run folder takes its lock, NaN weights
in a file read back end every command with the NaN message and exit 3, and unbounded inputs
(seeds, episodes, grid size, names, --out) are refused at load with one line, exit 2, nothing
on disk touched."""

from __future__ import annotations

import copy
import hashlib
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml

from bullet_transfer.cli import main as cli_main
from bullet_transfer.config import ConfigError, config_from_dict
from bullet_transfer.config.load import MAX_GRID_CELLS, MAX_NAME_LENGTH, MAX_SEEDS
from bullet_transfer.core.io import OutputError, prepare_output_dir
from bullet_transfer.pipeline.lock import folders_to_lock, lock_folders

ROOT = Path(__file__).resolve().parents[1]
SMOKE = yaml.safe_load((ROOT / "configs" / "smoke.yaml").read_text())
CLI = [sys.executable, "-m", "bullet_transfer.cli"]
FAST = ["--quiet", "--set", "evaluation.episodes_per_cell=8"]


def _one_line_error(err: str, *words: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err, err
    assert len(lines) == 1 and lines[0].startswith("bullet-transfer: error: "), err
    for w in words:
        assert w in lines[0], err
    return lines[0]


def _snapshot(folder: Path, lock: bool = True) -> dict[str, str]:
    """Every file under ``folder`` (the lock file too, unless ``lock`` is False: a command that
    takes the lock writes its pid there) -> a hash of its bytes."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and (lock or p.name != ".lock")}


@pytest.fixture(scope="module")
def finished_run(shared_smoke_run) -> Path:
    """``run smoke`` with FAST's settings (tests/conftest.py); tests change only copies of it."""
    return shared_smoke_run


@pytest.fixture
def run_copy(finished_run, tmp_path) -> Path:
    dst = tmp_path / "run"
    shutil.copytree(finished_run, dst)
    return dst


# ----------------------------------------------------------------------------- item 4: the lock
HOLD = ("import fcntl, os, sys\n"
        "f = open(sys.argv[1], 'a+')\n"
        "fcntl.flock(f, fcntl.LOCK_EX)\n"
        "f.seek(0); f.truncate(); f.write(f'{os.getpid()} {sys.argv[2]}\\n'); f.flush()\n"
        "print('held', flush=True)\n"
        "sys.stdin.read()\n")


class _Holder:
    """A live process holding ``folder/.lock`` (as a paused ``run`` would) until closed."""

    def __init__(self, folder: Path, command: str = "run"):
        self.proc = subprocess.Popen([sys.executable, "-c", HOLD, str(folder / ".lock"), command],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert self.proc.stdout.readline().strip() == "held"

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=30)


WRITERS = {  # command -> argv, given the run folder
    "pretrain-resume-into-seed": lambda r: ["pretrain", "smoke", "--out", str(r / "seed_0"), "--resume", *FAST],
    "pretrain-resume-into-run": lambda r: ["pretrain", "smoke", "--out", str(r), "--resume", *FAST],
    "transfer-run": lambda r: ["transfer", str(r)],
    "transfer-seed": lambda r: ["transfer", str(r / "seed_0")],
    "evaluate-run": lambda r: ["evaluate", str(r), "--episodes", "1"],
    "evaluate-seed": lambda r: ["evaluate", str(r / "seed_0")],
    "report": lambda r: ["report", str(r)],
    "run": lambda r: ["run", "smoke", "--out", str(r), *FAST],
}


@pytest.mark.parametrize("command", sorted(WRITERS))
def test_commands_refuse_a_folder_whose_lock_a_live_process_holds(run_copy, command, capsys):
    holder = _Holder(run_copy)
    try:
        before = _snapshot(run_copy)
        code = cli_main(WRITERS[command](run_copy))
        err = capsys.readouterr().err
        assert code == 2, err
        line = _one_line_error(err, "in use", str(run_copy))
        if command != "run":  # `run` keeps its own wording (tests/test_hostile_input.py)
            assert f"`bullet-transfer run` (process {holder.proc.pid}) holds" in line, line
            assert f"`{command.split('-')[0]}`" in line, line
        assert _snapshot(run_copy) == before  # nothing written, the holder's lock file included
    finally:
        holder.close()
    with lock_folders(run_copy, "report"):  # released with its process: never a stale lock
        pass


def test_report_of_a_running_folder_via_subprocess_says_run_in_progress(run_copy):
    holder = _Holder(run_copy)
    try:
        proc = subprocess.run([*CLI, "report", str(run_copy)], capture_output=True, text=True, timeout=120)
    finally:
        holder.close()
    assert proc.returncode == 2, proc.stderr
    _one_line_error(proc.stderr, "`bullet-transfer run` (process", "`report`")


def test_a_report_holding_the_lock_is_named_as_the_report(run_copy):
    """The lock file says which command holds it: a report is not described as a run."""
    holder = _Holder(run_copy, "report")
    try:
        proc = subprocess.run([*CLI, "evaluate", str(run_copy)], capture_output=True, text=True, timeout=120)
    finally:
        holder.close()
    assert proc.returncode == 2, proc.stderr
    line = _one_line_error(proc.stderr, f"`bullet-transfer report` (process", "`evaluate`")
    assert "run is in progress" not in line, line


def test_pretrain_into_a_locked_standalone_folder_is_refused(tmp_path, capsys):
    out = tmp_path / "pre"
    out.mkdir()
    holder = _Holder(out)
    try:
        assert cli_main(["pretrain", "smoke", "--out", str(out), *FAST]) == 2
    finally:
        holder.close()
    _one_line_error(capsys.readouterr().err, "`bullet-transfer run` (process", "`pretrain`")
    assert sorted(p.name for p in out.iterdir()) == [".lock"]  # no checkpoint, no metrics


def _mark(folder: Path, record: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / record).write_text("{}\n")
    return folder


def test_folders_to_lock_covers_the_run_and_sweep_above(tmp_path):
    run = _mark(tmp_path / "run", "run.json")
    (run / "seed_0").mkdir()
    sweep = _mark(tmp_path / "sweep", "sweep.json")
    inner = _mark(sweep / "runs" / "seed_3", "run.json")
    (inner / "seed_3").mkdir()
    os.symlink(Path("runs") / "seed_3" / "seed_3", sweep / "seed_3")
    alone = tmp_path / "alone"
    assert folders_to_lock(run) == [run]
    assert folders_to_lock(run / "seed_0") == [run]  # no lock file inside a seed folder
    assert folders_to_lock(inner) == [sweep.resolve(), inner]
    assert folders_to_lock(inner / "seed_3") == [sweep.resolve(), inner.resolve()]
    assert folders_to_lock(sweep / "seed_3") == [sweep.resolve(), inner.resolve()]  # through the link
    assert folders_to_lock(sweep) == [sweep]
    assert folders_to_lock(alone) == [alone]


def test_a_held_sweep_lock_stops_a_command_on_one_of_its_runs(tmp_path, capsys):
    sweep = _mark(tmp_path / "sweep", "sweep.json")
    inner = _mark(sweep / "runs" / "seed_0", "run.json")
    holder = _Holder(sweep)
    try:
        with pytest.raises(OutputError, match="`bullet-transfer run` \\(process"):
            with lock_folders(inner / "seed_0", "transfer"):
                pass
    finally:
        holder.close()
    assert not (inner / ".lock").exists()  # refused at the outer lock, before the inner one


# ----------------------------------------------------------------------------- item 5: NaN weights
def _poison(path: Path, key: str, value: float = float("nan")) -> None:
    payload = torch.load(path, weights_only=True)
    state = payload[key]
    name = next(k for k, v in state.items() if v.is_floating_point())
    state[name].view(-1)[0] = value
    torch.save(payload, path)


NAN_CASES = {  # (file under the run folder, payload key, command argv)
    "checkpoint-nan/transfer": ("seed_0/checkpoint.pt", "model", lambda r: ["transfer", str(r)]),
    "checkpoint-nan/evaluate": ("seed_0/checkpoint.pt", "model", lambda r: ["evaluate", str(r)]),
    "checkpoint-nan/report": ("seed_0/checkpoint.pt", "model", lambda r: ["report", str(r)]),
    "checkpoint-nan/run": ("seed_0/checkpoint.pt", "model", lambda r: ["run", "smoke", "--out", str(r), *FAST]),
    "checkpoint-inf/transfer": ("seed_0/checkpoint.pt", "model", lambda r: ["transfer", str(r / "seed_0")]),
    "checkpoint-nan-optimizer/pretrain-resume": (
        "seed_0/checkpoint.pt", "optimizers",
        lambda r: ["pretrain", "smoke", "--out", str(r / "seed_0"), "--resume", *FAST]),
    "embedding-nan/evaluate": ("seed_0/transfer/new/embedding.pt", "state", lambda r: ["evaluate", str(r)]),
}


@pytest.mark.parametrize("case", sorted(NAN_CASES))
def test_nan_weights_in_a_file_read_back_exit_3_in_every_command(run_copy, case, capsys):
    rel, key, argv = NAN_CASES[case]
    target = run_copy / rel
    if key == "optimizers":  # an unfinished checkpoint whose Adam state went NaN
        payload = torch.load(target, weights_only=True)
        payload["finished"] = False
        state = payload["optimizers"]["policy"]["state"]
        next(iter(state.values()))["exp_avg"].view(-1)[0] = float("nan")
        torch.save(payload, target)
    else:
        _poison(target, key, float("inf") if "inf" in case else float("nan"))
    code = cli_main(argv(run_copy))
    err = capsys.readouterr().err
    assert code == 3, err
    _one_line_error(err, "is not finite", str(target))


def test_nan_estimator_is_refused_on_load(run_copy):
    from bullet_transfer.adapt.estimator import load_estimator
    from bullet_transfer.learn.checkpoint import NonFiniteCheckpointError

    _poison(run_copy / "seed_0" / "estimator.pt", "state")
    with pytest.raises(NonFiniteCheckpointError, match="estimator parameter .* is not finite"):
        load_estimator(run_copy / "seed_0" / "estimator.pt")


def test_nan_checkpoint_via_subprocess_has_no_traceback(run_copy):
    _poison(run_copy / "seed_0" / "checkpoint.pt", "model")
    proc = subprocess.run([*CLI, "transfer", str(run_copy)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 3, proc.stderr
    _one_line_error(proc.stderr, "is not finite", "checkpoint.pt")


# ----------------------------------------------------------------------------- items 6, 7: limits
def _smoke(**changes) -> dict:
    data = copy.deepcopy(SMOKE)
    for path, value in changes.items():
        node = data
        *parents, last = path.split("__")
        for p in parents:
            node = node[int(p)] if p.isdigit() else node[p]
        node[int(last) if last.isdigit() else last] = value
    return data


def _many_tasks(n: int) -> list[dict]:
    return [{"name": f"t{i}", "goal": [1.0, 0.0], "episode_length": 12} for i in range(n)]


def _many_hardware(n: int) -> list[dict]:
    return SMOKE["hardware"] + [{"name": f"h{i}", "drive": "holonomic"} for i in range(n - len(SMOKE["hardware"]))]


BAD_LIMITS = {  # name -> (config dict, key in the message, words in the message)
    "seeds-1001": (_smoke(seeds=list(range(MAX_SEEDS + 1))), "seeds", "at most 1000"),
    "tasks-65": (_smoke(tasks=_many_tasks(65)), "tasks", "at most 64"),
    "tasks-10000": (_smoke(tasks=_many_tasks(10_000)), "tasks", "10000 items"),
    "hardware-65": (_smoke(hardware=_many_hardware(65)), "hardware", "at most 64"),
    "grid-33x33": (_smoke(tasks=_many_tasks(33), hardware=_many_hardware(33)), "tasks", "1089 cells"),
    "zero-shot-list-5000": (_smoke(transfer__zero_shot_tasks=[1] * 5000), "transfer.zero_shot_tasks", "at most"),
    "hardware-name-65": (_smoke(hardware__2__name="n" * 65, transfer__hardware="n" * 65), "hardware[2].name",
                         "65 characters"),
    "hardware-name-300": (_smoke(hardware__2__name="n" * 300, transfer__hardware="n" * 300), "hardware[2].name",
                          "300 characters"),
    "hardware-name-64-emoji": (_smoke(hardware__2__name="\U0001f916" * 64, transfer__hardware="\U0001f916" * 64),
                               "hardware[2].name", "256 UTF-8 bytes"),
    "task-name-300": (_smoke(tasks__0__name="t" * 300), "tasks[0].name", "300 characters"),
    "config-name-100": (_smoke(name="c" * 100), "name", "100 characters"),
    "hardware-name-escape": (_smoke(hardware__2__name="new\x1b[31m", transfer__hardware="new\x1b[31m"),
                             "hardware[2].name", "control"),
    "hardware-name-newline": (_smoke(hardware__2__name="ne\nw", transfer__hardware="ne\nw"), "hardware[2].name",
                              "control"),
    "hardware-name-tab": (_smoke(hardware__2__name="ne\tw", transfer__hardware="ne\tw"), "hardware[2].name",
                          "control"),
    "hardware-name-bidi-override": (_smoke(hardware__2__name="new\u202e", transfer__hardware="new\u202e"),
                                    "hardware[2].name", "control"),
    "hardware-name-del": (_smoke(hardware__2__name="new\x7f", transfer__hardware="new\x7f"), "hardware[2].name",
                          "control"),
    "task-name-nul": (_smoke(tasks__1__name="no\x00rth"), "tasks[1].name", "control"),
    "config-name-bell": (_smoke(name="smoke\x07"), "name", "control"),
    "pretrain-hardware-escape": (_smoke(pretrain__hardware=["clean", "\x1b[2J"]), "pretrain.hardware[1]", "control"),
}


@pytest.mark.parametrize("case", sorted(BAD_LIMITS))
def test_limits_are_checked_at_load(case):
    data, key, words = BAD_LIMITS[case]
    start = time.perf_counter()
    with pytest.raises(ConfigError) as exc:
        config_from_dict(data, "bad.yaml")
    assert time.perf_counter() - start < 2.0  # refused before anything is built from a huge list
    msg = str(exc.value)
    assert f"key '{key}'" in msg and words in msg and "\n" not in msg and "\x1b" not in msg, msg


@pytest.mark.parametrize("case", ["tasks-65", "grid-33x33", "hardware-name-300", "hardware-name-escape"])
def test_limits_via_cli_exit_2_and_create_nothing(tmp_path, case, capsys):
    bad, out = tmp_path / "bad.yaml", tmp_path / "out"
    bad.write_text(yaml.safe_dump(BAD_LIMITS[case][0]), encoding="utf-8")
    assert cli_main(["pretrain", str(bad), "--out", str(out), "--quiet"]) == 2
    _one_line_error(capsys.readouterr().err, BAD_LIMITS[case][1])
    assert not out.exists()


def test_names_at_the_limits_are_accepted():
    ok = "n" * MAX_NAME_LENGTH
    cfg = config_from_dict(_smoke(hardware__2__name=ok, transfer__hardware=ok, tasks__0__name="é" * 64,
                                  seeds=list(range(MAX_SEEDS))))
    assert cfg.new_hardware == (ok,) and len(cfg.seeds) == MAX_SEEDS
    config_from_dict(_smoke(tasks=_many_tasks(32), hardware=_many_hardware(32)))  # exactly MAX_GRID_CELLS
    assert 32 * 32 == MAX_GRID_CELLS


BAD_ARGS = {  # argv (OUT: a fresh path under tmp) -> words of the one-line error
    "seeds-huge-range": (["run", "smoke", "--out", "OUT", "--seeds", "1-99999999999"], "--seeds"),
    "seeds-too-many": (["run", "smoke", "--out", "OUT", "--seeds", "0-1000"], "1001 seeds; at most 1000"),
    "seeds-too-many-near-max": (["run", "smoke", "--out", "OUT", "--seeds", "0-4294967295"], "at most 1000"),
    "seeds-reversed": (["run", "smoke", "--out", "OUT", "--seeds", "5-3"], "low-high"),
    "seeds-5000-digits": (["run", "smoke", "--out", "OUT", "--seeds", "9" * 5000], "--seeds"),
    "sweep-seeds-huge": (["sweep", "smoke", "--out", "OUT", "--seeds", "0-99999999999"], "--seeds"),
    "episodes-negative": (["evaluate", "RUN", "--episodes", "-5"], "--episodes -5: allowed [1, 1000000]"),
    "episodes-zero": (["evaluate", "RUN", "--episodes", "0"], "--episodes 0"),
    "episodes-huge": (["evaluate", "RUN", "--episodes", "10000000"], "--episodes 10000000"),
    "out-empty-run": (["run", "smoke", "--out", ""], "is empty"),
    "out-empty-pretrain": (["pretrain", "smoke", "--out", ""], "is empty"),
    "out-empty-sweep": (["sweep", "smoke", "--out", ""], "is empty"),
    "out-blank": (["run", "smoke", "--out", "  "], "is empty"),
    "out-root": (["run", "smoke", "--out", "/"], "root of the filesystem"),
    "out-root-dotdot": (["pretrain", "smoke", "--out", "/tmp/../.."], "root of the filesystem"),
    "out-root-double-slash": (["sweep", "smoke", "--out", "//"], "root of the filesystem"),
    "transfer-hardware-huge-name": (["transfer", "RUN", "--hardware", "x" * 5000], "unknown profile"),
}


@pytest.mark.parametrize("case", sorted(BAD_ARGS))
def test_unbounded_arguments_exit_2_in_one_line_and_touch_nothing(finished_run, tmp_path, case, capsys,
                                                                   monkeypatch):
    argv, words = BAD_ARGS[case]
    monkeypatch.chdir(tmp_path)
    before, root_before = _snapshot(finished_run, lock=False), sorted(os.listdir("/"))
    argv = [str(tmp_path / "out") if a == "OUT" else str(finished_run) if a == "RUN" else a for a in argv]
    assert cli_main(argv) == 2
    _one_line_error(capsys.readouterr().err, words)
    assert list(tmp_path.iterdir()) == []  # --out "" would have written here
    assert sorted(os.listdir("/")) == root_before and _snapshot(finished_run, lock=False) == before


def test_out_at_the_filesystem_root_of_the_current_folder(monkeypatch, capsys):
    monkeypatch.chdir("/")
    root_before = sorted(os.listdir("/"))
    assert cli_main(["run", "smoke", "--out", ".", *FAST]) == 2
    _one_line_error(capsys.readouterr().err, "root of the filesystem")
    with pytest.raises(OutputError, match="root of the filesystem"):
        prepare_output_dir(Path.cwd().anchor)
    assert sorted(os.listdir("/")) == root_before


def test_limits_via_subprocess_have_no_traceback(tmp_path):
    proc = subprocess.run([*CLI, "run", "smoke", "--out", str(tmp_path / "o"), "--seeds", "1-99999999999"],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    _one_line_error(proc.stderr, "--seeds")
    assert os.listdir(tmp_path) == []

"""Hostile input: random and mutated configs, crafted checkpoints, unusable output folders and a
second process on a busy run folder. Every one must end in a clear user error (ConfigError /
CheckpointError / OutputError, CLI exit status 2, one line, no traceback), never a crash, and
must never destroy what is already on disk."""

from __future__ import annotations

import copy
import errno
import json
import math
import os
import pickle
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from bullet_transfer.core import io as bt_io
from bullet_transfer.cli import main as cli_main
from bullet_transfer.config import Config, ConfigError, config_from_dict, load_config
from bullet_transfer.core.io import OutputError, atomic_write, prepare_output_dir, write_text
from bullet_transfer.learn.checkpoint import VERSION

ROOT = Path(__file__).resolve().parents[1]
SMOKE_TEXT = (ROOT / "configs" / "smoke.yaml").read_text()
SMOKE = yaml.safe_load(SMOKE_TEXT)
CLI = [sys.executable, "-m", "bullet_transfer.cli"]
FAST = ["--set", "evaluation.episodes_per_cell=8"]
IN_PROCESS = settings(max_examples=200, deadline=None, database=None,
                      suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
VIA_CLI = settings(max_examples=6, deadline=None, database=None,
                   suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


# ----------------------------------------------------------------------------- strategies
# (ints over 4300 digits cannot even be repr()'d by hypothesis; test_values_that_used_to_crash... has them)
HUGE = st.sampled_from([10**400, -10**400, 10**4000, 2**64, -(2**63) - 1, 1e308, -1e308, 5e-324])
scalars = st.one_of(
    st.none(), st.booleans(), st.integers(), HUGE,
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=30),  # includes unicode, NUL, surrogates-free code points
    st.sampled_from(["", " ", "clean", "new", "holonomic", "differential", "..", "a/b", "\x00",
                     "√ωŝ", "\U0001f916", "1e400", "nan", ".inf", "yes", "~"]),
)
values = st.recursive(
    scalars,
    lambda kids: st.one_of(st.lists(kids, max_size=5),
                           st.dictionaries(st.one_of(st.text(max_size=12), st.integers(), st.none(),
                                                     st.sampled_from(sorted(SMOKE))), kids, max_size=5)),
    max_leaves=25,
)


def _paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path (a tuple of dict keys / list indices) into ``node``, the root excluded."""
    out: list[tuple] = []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else []
    for k, v in items:
        out.append(prefix + (k,))
        out += _paths(v, prefix + (k,))
    return out


SMOKE_PATHS = _paths(SMOKE)


def _get(node: Any, path: tuple) -> Any:
    for k in path:
        node = node[k]
    return node


@st.composite
def mutated_smoke(draw) -> dict:
    """configs/smoke.yaml with 1-3 mutations: delete, retype, rename, re-nest, move."""
    data = copy.deepcopy(SMOKE)
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(data)
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent, last = _get(data, path[:-1]), path[-1]
        op = draw(st.sampled_from(["delete", "replace", "rename", "wrap", "unwrap", "move"]))
        if op == "delete":
            del parent[last]
        elif op == "replace":
            parent[last] = draw(values)
        elif op == "rename" and isinstance(parent, dict):
            parent[draw(st.sampled_from([str(last).upper(), str(last) + "_", "", " ", 0, None]))] = parent.pop(last)
        elif op == "wrap":  # wrong nesting: one level too deep
            parent[last] = draw(st.sampled_from([[parent[last]], {"value": parent[last]}, {last: parent[last]}]))
        elif op == "unwrap":  # wrong nesting: the first child instead of the container
            v = parent[last]
            if isinstance(v, dict) and v:
                parent[last] = next(iter(v.values()))
            elif isinstance(v, list) and v:
                parent[last] = v[0]
        elif op == "move":  # a subtree pasted at another (random) place
            target = draw(st.sampled_from(SMOKE_PATHS))
            try:
                tparent = _get(data, target[:-1])
                tparent[target[-1]] = copy.deepcopy(parent[last])
            except (KeyError, IndexError, TypeError):
                pass
    return data


@st.composite
def mutated_smoke_text(draw) -> str:
    """Line-level damage to the YAML text: duplicated keys, re-indented lines, dropped lines."""
    lines = SMOKE_TEXT.splitlines()
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(0, len(lines) - 1))
        op = draw(st.sampled_from(["duplicate", "indent", "dedent", "drop", "garble"]))
        if op == "duplicate":
            lines.insert(draw(st.integers(0, len(lines))), lines[i])
        elif op == "indent":
            lines[i] = "  " + lines[i]
        elif op == "dedent":
            lines[i] = lines[i].lstrip()
        elif op == "drop":
            del lines[i]
        else:
            j = draw(st.integers(0, len(lines[i])))
            lines[i] = lines[i][:j] + draw(st.text(max_size=4)) + lines[i][j:]
    return "\n".join(lines) + "\n"


def _error_lines(stderr: str) -> list[str]:
    """stderr without pybullet's import banner (printed by its C module, not ours)."""
    return [line for line in stderr.splitlines() if not line.startswith("pybullet build time")]


def _assert_one_line_error(stderr: str, *words: str) -> None:
    lines = _error_lines(stderr)
    assert "Traceback" not in stderr, stderr
    assert len(lines) == 1 and lines[0].startswith("bullet-transfer: error: "), stderr
    for w in words:
        assert w in lines[0], stderr


def _only_config_errors(fn) -> Config | None:
    """Call ``fn``: a valid Config or ConfigError, anything else fails the test."""
    try:
        cfg = fn()
    except ConfigError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg, msg
        assert len(msg) < 20_000, "error message is unbounded"
        return None
    assert isinstance(cfg, Config)
    # A config that loads is fully usable: it hashes and round-trips through its dict.
    assert len(cfg.hash()) == 16
    assert config_from_dict(cfg.to_dict(), cfg.source) == cfg
    return cfg


def _yaml_file(text: str) -> Path:
    fd, name = tempfile.mkstemp(suffix=".yaml", prefix="hostile-")
    with os.fdopen(fd, "w", encoding="utf-8", errors="surrogatepass") as fh:
        fh.write(text)
    return Path(name)


def _load_text(text: str) -> Config | None:
    path = _yaml_file(text)
    try:
        return _only_config_errors(lambda: load_config(path))
    finally:
        path.unlink()


def _dump(data: Any) -> str:
    try:
        return yaml.safe_dump(data, allow_unicode=True, sort_keys=False)
    except (yaml.YAMLError, ValueError):  # e.g. an int of 5000 digits cannot even be printed
        assume(False)
        raise


# ----------------------------------------------------------------------------- configs in process
@IN_PROCESS
@given(values)
def test_random_documents_only_raise_config_error(doc):
    _only_config_errors(lambda: config_from_dict(doc, "fuzz.yaml"))


@IN_PROCESS
@given(mutated_smoke())
def test_mutated_smoke_only_raises_config_error(data):
    _only_config_errors(lambda: config_from_dict(data, "fuzz.yaml"))


@settings(max_examples=60, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(mutated_smoke().map(_dump), mutated_smoke_text(), values.map(_dump),
                 st.text(max_size=200)))
def test_load_config_on_damaged_files_only_raises_config_error(text):
    _load_text(text)


@pytest.mark.parametrize("text,words", [
    ("[" * 20_000 + "]" * 20_000, "nested too deeply"),
    ("a: " + "{b: " * 5_000 + "1" + "}" * 5_000, "nested too deeply"),
    (SMOKE_TEXT.replace("observation_window: 3", "observation_window: " + "9" * 5_000), "not valid YAML"),
    (SMOKE_TEXT + "name: other\n", "duplicate key"),
    (SMOKE_TEXT.replace("  epochs: 2\n", "  epochs: 2\n  epochs: 200\n"), "duplicate key"),
    ("name: !!python/object/apply:os.system ['echo pwned']\n", "not valid YAML"),
    ("name: &a [*a]\n", "expected a non-empty string"),
])
def test_specific_hostile_files(text, words):
    path = _yaml_file(text)
    try:
        with pytest.raises(ConfigError, match=words):
            load_config(path)
    finally:
        path.unlink()


def test_billion_laughs_alias_bomb_fails_fast():
    levels = "".join(f"  - &l{i} [" + ",".join([f"*l{i - 1}"] * 9 if i else ["x"] * 9) + "]\n" for i in range(10))
    path = _yaml_file(SMOKE_TEXT.replace("name: smoke\n", "name:\n" + levels))  # 9**10 leaves if expanded
    try:
        t0 = time.perf_counter()
        with pytest.raises(ConfigError, match="'name': expected a non-empty string") as err:
            load_config(path)
        assert time.perf_counter() - t0 < 5 and len(str(err.value)) < 2_000
    finally:
        path.unlink()


@pytest.mark.parametrize("path,value,key", [
    (("learner", "lr"), 10**400, "learner.lr"),               # int too large for a float
    (("observation_window",), 10**5000, "observation_window"),  # int too long for repr()
    (("name",), 10**5000, "name"),
    (("seeds",), [-1], "seeds[0]"),                            # numpy refuses negative seeds
    (("seeds",), [2**64], "seeds[0]"),                         # torch refuses seeds >= 2**64
    (("hardware", 2, "name"), "../escape", "hardware[2].name"),  # a profile name is a folder name
    (("hardware", 2, "name"), "a\x00b", "hardware[2].name"),
], ids=["float-overflow", "int-5000-digits", "str-5000-digits", "negative-seed", "seed-2**64",
        "name-dotdot-slash", "name-nul"])
def test_values_that_used_to_crash_the_loader(path, value, key):
    data = copy.deepcopy(SMOKE)
    _get(data, path[:-1])[path[-1]] = value
    if key.startswith("hardware[2]"):
        data["transfer"]["hardware"] = value
    with pytest.raises(ConfigError, match=re.escape(f"bad.yaml: key '{key}': ")):
        config_from_dict(data, "bad.yaml")


def test_missing_and_unreadable_files():
    with pytest.raises(ConfigError, match="file not found"):
        load_config("/nonexistent/dir/cfg.yaml")
    with pytest.raises(ConfigError, match="cannot read file"):
        load_config("bad\x00name.yaml")
    with pytest.raises(ConfigError, match="cannot read file"):
        load_config(ROOT / "configs")  # a folder
    path = _yaml_file("")
    path.write_bytes(b"name: \xff\xfe\n")
    try:
        with pytest.raises(ConfigError, match="cannot read file"):
            load_config(path)
    finally:
        path.unlink()


# ----------------------------------------------------------------------------- configs via the CLI
def _invalid_mutation(data: dict) -> dict:
    try:
        config_from_dict(data, "probe")
    except ConfigError:
        return data
    assume(False)
    raise AssertionError


@VIA_CLI
@given(st.one_of(mutated_smoke().map(_invalid_mutation).map(_dump), st.just("name: [unclosed\n"),
                 st.just(SMOKE_TEXT + "name: twice\n")))
def test_cli_pretrain_rejects_bad_configs_cleanly(text):
    with tempfile.TemporaryDirectory() as tmp:
        bad, out = Path(tmp) / "bad.yaml", Path(tmp) / "run"
        bad.write_text(text, encoding="utf-8", errors="surrogatepass")
        proc = subprocess.run([*CLI, "pretrain", str(bad), "--out", str(out), "--quiet"],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2, proc.stderr
        _assert_one_line_error(proc.stderr)
        assert not out.exists()


# ----------------------------------------------------------------------------- checkpoints
class _Marker:
    """Unpickling this calls ``open(path, "w")``: code execution with a visible side effect."""

    def __init__(self, path: str):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def _evil_run_dir(tmp_path: Path, raw: bool) -> tuple[Path, Path]:
    import torch

    run, marker = tmp_path / "run", tmp_path / "PWNED"
    run.mkdir()
    payload = {"format": "bullet-transfer/skill-model", "version": VERSION, "finished": True,
               "x": _Marker(str(marker))}
    if raw:  # plain pickle (the legacy torch format)
        (run / "checkpoint.pt").write_bytes(pickle.dumps(payload))
    else:
        torch.save(payload, run / "checkpoint.pt")
    return run, marker


def test_code_execution_payload_is_refused_via_cli(tmp_path):
    run, marker = _evil_run_dir(tmp_path, raw=False)
    proc = subprocess.run([*CLI, "transfer", str(run)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    _assert_one_line_error(proc.stderr, "refused", "checkpoint.pt")
    assert not marker.exists()


@pytest.mark.parametrize("raw", [False, True], ids=["torch-zip", "raw-pickle"])
def test_code_execution_payload_is_refused_in_process(tmp_path, raw, capsys):
    from bullet_transfer.learn.checkpoint import CheckpointError, load_payload

    run, marker = _evil_run_dir(tmp_path, raw)
    with pytest.raises(CheckpointError, match="refused"):
        load_payload(run / "checkpoint.pt")
    assert cli_main(["evaluate", str(run)]) == 2
    assert "refused" in capsys.readouterr().err
    assert not marker.exists()


@pytest.fixture(scope="module")
def good_checkpoint_bytes(tmp_path_factory) -> bytes:
    """A real (untrained) checkpoint of the smoke model."""
    from bullet_transfer.learn.checkpoint import save_checkpoint
    from bullet_transfer.learn.networks import SkillModel
    from bullet_transfer.learn.ppo import model_spec

    cfg = load_config("smoke")
    path = tmp_path_factory.mktemp("ck") / "checkpoint.pt"
    save_checkpoint(path, SkillModel(model_spec(cfg)), {"seed": 0, "config": cfg.to_dict(), "finished": True})
    return path.read_bytes()


def _bad_checkpoint(kind: str, path: Path, good: bytes) -> None:
    import torch

    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "truncated":
        path.write_bytes(good[: len(good) // 2])
    elif kind == "one-byte-short":
        path.write_bytes(good[:-1])
    elif kind == "garbage":
        path.write_bytes(os.urandom(4096))
    elif kind == "text":
        path.write_text("this is not a checkpoint\n")
    elif kind == "tensor":
        torch.save(torch.zeros(3), path)
    elif kind == "other-format":
        torch.save({"format": "someone-else", "version": 1}, path)
    elif kind == "future-version":
        torch.save({"format": "bullet-transfer/skill-model", "version": 99}, path)
    elif kind == "spec-mismatch":
        torch.save({"format": "bullet-transfer/skill-model", "version": VERSION, "spec": [1], "model": {}}, path)
    elif kind == "old-version":  # a folder written before the layered package (checkpoint version 1)
        torch.save({"format": "bullet-transfer/skill-model", "version": 1, "spec": {}, "model": {}}, path)
    elif kind == "directory":
        path.mkdir()
    else:
        raise AssertionError(kind)


BAD_CHECKPOINTS = {
    "empty": "not a readable checkpoint", "truncated": "not a readable checkpoint",
    "one-byte-short": "not a readable checkpoint", "garbage": "checkpoint", "text": "not a readable checkpoint",
    "tensor": "not a bullet-transfer checkpoint", "other-format": "not a bullet-transfer checkpoint",
    "future-version": "version 99 is not supported", "spec-mismatch": "does not match the model",
    "directory": "checkpoint", "old-version": "version 1 is not supported",
}


@pytest.mark.parametrize("kind", sorted(BAD_CHECKPOINTS))
def test_damaged_checkpoint_is_a_clear_cli_error(tmp_path, kind, good_checkpoint_bytes, capsys):
    run = tmp_path / "run"
    run.mkdir()
    _bad_checkpoint(kind, run / "checkpoint.pt", good_checkpoint_bytes)
    code = cli_main(["transfer", str(run)])  # the CLI entry point, in process (subprocesses are slow)
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("bullet-transfer: error: ") and err.count("\n") == 1, err
    assert BAD_CHECKPOINTS[kind] in err and "checkpoint.pt" in err, err


def test_damaged_checkpoint_via_subprocess_has_no_traceback(tmp_path, good_checkpoint_bytes):
    run = tmp_path / "run"
    run.mkdir()
    _bad_checkpoint("truncated", run / "checkpoint.pt", good_checkpoint_bytes)
    proc = subprocess.run([*CLI, "evaluate", str(run)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    _assert_one_line_error(proc.stderr, "not a readable checkpoint")


# ----------------------------------------------------------------------------- output folders
@pytest.mark.parametrize("kind", ["under-proc", "missing-parent-under-proc", "is-a-file", "under-a-file"])
def test_unusable_output_folder(tmp_path, kind, capsys):
    keep = tmp_path / "afile"
    keep.write_text("keep me")
    out = {"under-proc": Path("/proc/bullet-transfer-out"),
           "missing-parent-under-proc": Path("/proc/no/such/parent/run"),
           "is-a-file": keep, "under-a-file": keep / "run"}[kind]
    with pytest.raises(OutputError, match=re.escape(str(out))):
        prepare_output_dir(out)
    assert cli_main(["pretrain", "smoke", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bullet-transfer: error: ") and str(out) in err and "output folder" in err, err
    assert keep.read_text() == "keep me"
    assert not (tmp_path / "afile.run").exists()


def test_unusable_output_folder_via_subprocess(tmp_path):
    out = Path("/proc/no/such/parent/run")
    proc = subprocess.run([*CLI, "pretrain", "smoke", "--out", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    _assert_one_line_error(proc.stderr, str(out), "output folder")


def test_full_disk_is_refused_and_keeps_existing_files(tmp_path, monkeypatch):
    import shutil
    from collections import namedtuple

    earlier = tmp_path / "metrics.csv"
    earlier.write_text("iteration\n1\n")
    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(10**9, 10**9 - 4096, 4096))
    with pytest.raises(OutputError, match=re.escape(str(tmp_path)) + ".*KiB free"):
        prepare_output_dir(tmp_path)
    assert cli_main(["pretrain", "smoke", "--out", str(tmp_path), "--quiet", "--resume"]) == 2
    assert earlier.read_text() == "iteration\n1\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.csv"]  # no probe, no lock, no tmp


@pytest.mark.parametrize("err", [errno.ENOSPC, errno.EIO, errno.EDQUOT])
def test_write_failure_mid_file_keeps_the_old_file(tmp_path, err):
    target = tmp_path / "result.json"
    write_text(target, '{"old": true}\n')

    def fail_half_way(fh):
        fh.write(b'{"new": ')
        raise OSError(err, os.strerror(err))

    with pytest.raises(OutputError, match=re.escape(f"cannot write {target}")):
        atomic_write(target, fail_half_way)
    assert json.loads(target.read_text()) == {"old": True}
    assert [p.name for p in tmp_path.iterdir()] == ["result.json"]  # the temporary file is gone


def test_output_path_with_nul_byte_is_an_output_error():
    with pytest.raises(OutputError, match="cannot write to output folder"):
        prepare_output_dir("bad\x00dir")


# ----------------------------------------------------------------------------- one folder, two runs
def test_second_run_on_a_busy_folder_is_refused(tmp_path):
    out = tmp_path / "run"
    first = subprocess.Popen([*CLI, "run", "smoke", "--out", str(out), "--quiet", *FAST],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 120
        while not ((out / ".lock").exists() and (out / "run.json").exists()):
            assert first.poll() is None, first.communicate()
            assert time.time() < deadline, "first run never took the lock"
            time.sleep(0.02)
        # Paused while it holds the lock, so that it is still running whatever the second's speed.
        os.kill(first.pid, signal.SIGSTOP)
        try:
            second = subprocess.run([*CLI, "run", "smoke", "--out", str(out), "--quiet", *FAST],
                                    capture_output=True, text=True, timeout=120)
            assert first.poll() is None, "the first run ended before the second started: test is vacuous"
        finally:
            os.kill(first.pid, signal.SIGCONT)
        assert second.returncode == 2, second.stderr
        _assert_one_line_error(second.stderr, "in use", str(out))
        _, stderr = first.communicate(timeout=300)
        assert first.returncode == 0, stderr
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    assert (out / "index.html").exists()
    record = json.loads((out / "run.json").read_text())
    assert "report" in record["stages"] and math.isfinite(record["last_run_seconds"])

"""An open testbed (issue: plug in your own method, drive a transferred robot from Python):
methods by name with entry points, a broken plug-in as one line, the Python API with
Gymnasium's RecordVideo and SB3's evaluate_policy, and no string dispatch on method names."""

from __future__ import annotations

import json
import re
import sys
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest
import torch

from bullet_transfer.adapt import register_adapter
from bullet_transfer.adapt.registry import check_methods, make_adapter, make_identifiers, method_class
from bullet_transfer.config import ConfigError, load_config, with_overrides
from bullet_transfer.core import methods
from bullet_transfer.core.errors import PluginError
from bullet_transfer.run.runner import Runner

TESTS = Path(__file__).resolve().parent
PACKAGE = TESTS.parent / "bullet_transfer"
QUICK = ["--set", "evaluation.episodes_per_cell=8", "--set", "identification.online_episodes=8",
         "--set", "identification.eval_episodes=8", "--set", "learner.max_env_steps=1536"]  # 2 iterations


@pytest.fixture
def cli(tmp_path, monkeypatch, capsys):
    """The CLI's main in this process, from ``tmp_path`` with tests/ importable (the plug-ins of
    tests/plugins_broken.py): (exit code, stderr). The CLI's one-line errors in a real process
    are tests/test_hostile_input.py's."""
    from bullet_transfer.cli import main

    monkeypatch.syspath_prepend(str(TESTS))
    monkeypatch.chdir(tmp_path)

    def run(*args: str) -> tuple[int, str]:
        capsys.readouterr()
        code = main(list(args))
        return code, capsys.readouterr().err

    return run


# ----------------------------------------------------------------------------- registry
def test_builtins_resolve_to_classes_of_their_kind():
    for kind in methods.KINDS:
        for name in methods.BUILTIN[kind]:
            cls = method_class(kind, name)
            assert callable(getattr(cls, "adapt" if kind == "adapter" else "identify"))


def test_the_example_plugin_is_found_by_its_entry_points():
    """.ci/run installs examples/plugin_nearest; its two entry points make 'nearest' a name."""
    groups = {g: {ep.name for ep in metadata.entry_points(group=g)} for g in methods.ENTRY_POINT_GROUPS.values()}
    assert "nearest" in groups["bullet_transfer.adapters"], "pip install ./examples/plugin_nearest"
    assert "nearest" in groups["bullet_transfer.identifiers"]
    assert methods.version("adapter", "nearest") == "bt-nearest 0.2.0"
    cfg = with_overrides(load_config("smoke"), {"transfer.adapter": "nearest", "transfer.adapter_options": {"episodes": 4}})
    assert make_adapter(cfg).episodes == 4
    cfg = with_overrides(load_config("smoke"), {"identification.methods": ["q_pooling", "nearest"],
                                                "identification.method_options": {"nearest": {"episodes": 5}}})
    assert [getattr(i, "episodes", None) for i in make_identifiers(cfg)] == [None, 5]
    assert cfg.to_dict()["identification"]["method_options"] == {"nearest": {"episodes": 5}}
    other = with_overrides(cfg, {"identification.method_options": {"nearest": {"episodes": 6}}})
    assert other.hash() != cfg.hash()


def test_a_registered_class_and_a_reference_are_methods_and_hashed_with_their_options():
    register_adapter("mine_for_test", "plugins_broken:Raises")
    try:
        cfg = with_overrides(load_config("smoke"), {"transfer.adapter": "mine_for_test"})
        assert cfg.transfer.adapter == "mine_for_test"
    finally:
        methods.unregister("adapter", "mine_for_test")
    ref = with_overrides(load_config("smoke"), {"transfer.adapter": "plugins_broken:Raises"})
    a = with_overrides(load_config("smoke"), {"transfer.adapter": "nearest", "transfer.adapter_options": {"episodes": 4}})
    b = with_overrides(a, {"transfer.adapter_options": {"episodes": 5}})
    assert len({ref.hash(), a.hash(), b.hash(), load_config("smoke").hash()}) == 4
    assert b.to_dict()["transfer"]["adapter_options"] == {"episodes": 5}


@pytest.mark.parametrize("override, match", [
    ({"transfer.adapter": "magic"}, "unknown adapter 'magic'"),
    ({"identification.methods": ["q_pooling", "nope"]}, "unknown identifier 'nope'"),
    ({"identification.comparisons": ["nope"]}, "unknown identifier 'nope'"),
    ({"identification.comparisons": ["cem", "cem"]}, "identification.comparisons.*at most once"),
    ({"transfer.adapter_options": {"episodes": 4}}, "takes no options"),
    ({"transfer.adapter": "nearest", "transfer.adapter_options": {"bad key": 1}}, "Python identifier"),
    ({"transfer.adapter": "nearest", "transfer.adapter_options": {"episodes": {"deep": 1}}}, "expected a number"),
    ({"transfer.adapter": "finetune"}, "baseline"),
    ({"identification.method_options": {"nearest": {"episodes": 4}}}, "not one of identification.methods"),
    ({"identification.method_options": {"cem": {"x": 1}}}, "built-in identifier 'cem' takes no options"),
    ({"identification.method_options": {"cem": 3}}, "expected a mapping of option names"),
])
def test_a_bad_method_in_a_config_is_a_config_error(override, match):
    with pytest.raises(ConfigError, match=match):
        with_overrides(load_config("smoke"), override)


@pytest.mark.parametrize("name, match", [
    ("plugins_unimportable:Anything", "cannot load.*ModuleNotFoundError"),
    ("plugins_broken:NotAnAdapter", "is not an adapter class"),
    ("plugins_broken:Missing", "cannot load"),
    ("plugins_broken:TrainsEverything", "freezes_pretrained"),
])
def test_a_plugin_that_cannot_be_used_is_refused_before_anything_runs(name, match, tmp_path, cli):
    sys.path.insert(0, str(TESTS))
    try:
        with pytest.raises(PluginError, match=match):
            check_methods(with_overrides(load_config("smoke"), {"transfer.adapter": name}))
    finally:
        sys.path.remove(str(TESTS))
    code, err = cli("run", "smoke", "--out", str(tmp_path / "out"), "--quiet", "--set", f"transfer.adapter={name}")
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("bullet-transfer: error:") and name.split(":")[1] in lines[0] \
        or "plugins_unimportable" in lines[0], err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("adapter, code, match", [
    ("plugins_broken:Raises", 2, "raised RuntimeError: the robot is on fire"),
    ("plugins_broken:WrongType", 2, "returned dict, not an Adaptation"),
    ("plugins_broken:NaNLatent", 3, "non-finite z_e"),
])
def test_a_plugin_that_fails_in_the_run_is_one_line_and_loses_nothing(adapter, code, match, tmp_path, cli):
    out = tmp_path / "out"
    exit_code, err = cli("run", "smoke", "--out", str(out), "--quiet", "--set", f"transfer.adapter={adapter}", *QUICK)
    assert exit_code == code, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and adapter in lines[0] and re.search(match, lines[0]), err
    record = json.loads((out / "run.json").read_text())
    assert "seed_0/pretrain" in record["stages"] and (out / "seed_0" / "checkpoint.pt").is_file()
    assert not (out / "seed_0" / "transfer" / "new" / "result.json").exists()


def test_a_non_finite_identifier_estimate_exits_3(tmp_path, cli):
    code, err = cli("run", "smoke", "--out", str(tmp_path / "out"), "--quiet", *QUICK,
                    "--set", "identification.methods=[q_pooling, plugins_broken:NaNIdentifier]")
    assert code == 3, err
    assert "plugins_broken:NaNIdentifier" in err and "non-finite z_e" in err


# ----------------------------------------------------------------------------- the example plug-in in a run
@pytest.fixture(scope="module")
def plugin_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("plugin") / "run"
    cfg = with_overrides(load_config("smoke"), {"evaluation.episodes_per_cell": 16, "transfer.adapter": "nearest",
                                                "transfer.adapter_options": {"episodes": 8},
                                                "identification.methods": ["q_pooling", "cem", "online", "nearest"],
                                                "identification.method_options": {"nearest": {"episodes": 6}}})
    Runner(cfg, out, seeds=(0,), progress=False).run()
    return out


def test_the_plugins_rows_appear_in_summary_json_csv_and_the_report(plugin_run):
    from bullet_transfer.core.io import read_csv
    from bullet_transfer.report.schema import validate_summary

    doc = json.loads((plugin_run / "summary.json").read_text())
    validate_summary(doc)
    transfer_rows = [c for c in doc["cells"] if c["stage"] == "transfer"]
    assert transfer_rows and all(c["method"] == "nearest" for c in transfer_rows)
    assert set(doc["identification"]["new"]) == {"q_pooling", "cem", "online", "online_carried", "nearest"}
    csv = read_csv(plugin_run / "summary.csv")
    assert {(r["stage"], r["method"]) for r in csv} >= {("transfer", "nearest"), ("identification", "nearest"),
                                                        ("identification", "q_pooling")}
    html = (plugin_run / "index.html").read_text()
    assert "nearest pretrained sensor (plug-in)" in html and "q pooling (last round)" in html
    result = json.loads((plugin_run / "seed_0" / "transfer" / "new" / "result.json").read_text())
    assert result["adapter"] == "nearest" and result["nearest_profile"] in ("clean", "shifted")
    assert result["env_steps"] == 8 * load_config("smoke").episode_length
    assert doc["identification"]["new"]["nearest"]["env_steps"] == [6 * load_config("smoke").episode_length]


# ----------------------------------------------------------------------------- no string dispatch
def test_no_string_dispatch_on_method_names_outside_the_registry():
    """Which method runs is decided by the registry (core/methods.py, adapt/registry.py), never by
    comparing a config value with a method's name elsewhere."""
    names = [n for kind in methods.KINDS for n in methods.BUILTIN[kind]] + ["inference"]
    pattern = re.compile(r"""(==|!=|\bin)\s*\(?\s*["'](%s)["']|["'](%s)["']\s*(==|!=)""" % ("|".join(names), "|".join(names)))
    allowed = {PACKAGE / "core" / "methods.py", PACKAGE / "adapt" / "registry.py"}
    found = [f"{p.relative_to(PACKAGE)}:{i}: {line.strip()}" for p in sorted(PACKAGE.rglob("*.py")) if p not in allowed
             for i, line in enumerate(p.read_text().splitlines(), 1) if pattern.search(line)]
    assert not found, "\n".join(found)
    assert pattern.search('if cfg.transfer.adapter == "calibration":')  # the pattern itself catches one


def test_learn_holds_the_learner_only():
    modules = {p.stem for p in (PACKAGE / "learn").glob("*.py")} - {"__init__"}
    assert modules == {"networks", "latents", "rollout", "losses", "ppo", "stopping", "metrics", "evaluate",
                       "eval_workers", "checkpoint", "grid", "lagged", "adam"}, modules

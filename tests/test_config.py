"""Config loading: the shipped files encode the paper, and bad files fail with a clear message."""

from __future__ import annotations

import copy
import dataclasses
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from bullet_transfer.config import ConfigError, config_from_dict, load_config, with_overrides

ROOT = Path(__file__).resolve().parents[1]


def test_paper_config_encodes_tables_ii_and_iii():
    cfg = load_config(ROOT / "configs" / "paper.yaml")
    assert [t.goal for t in cfg.tasks] == [(3.5, 3.5), (-3.5, 3.5), (-3.5, -3.5), (3.5, -3.5)]
    biases = {h.name: h.sensor.bias for h in cfg.hardware}
    assert biases == {"sensor0": (0.0, 0.0), "sensor1": (1.0, 0.0), "sensor2": (0.0, 1.0),
                      "sensor3": (1.0, 1.0), "sensor4": (0.75, 0.75)}
    assert all(h.sensor.covariance == ((0.5, 0.0), (0.0, 0.5)) for h in cfg.hardware)
    assert cfg.pretrain.tasks == (0, 1, 2, 3)
    assert cfg.pretrain.hardware == ("sensor0", "sensor1", "sensor2", "sensor3")
    assert cfg.transfer.hardware == "sensor4" and cfg.transfer.task == 0
    assert cfg.transfer.zero_shot_tasks == (1, 2, 3)


@pytest.mark.parametrize("name", ["paper", "smoke", "mixed", "mixed4", "grid8", "husky_grid_heading", "mixed_drive_range",
                                  "husky_grid_gains"])
def test_shipped_configs_load_by_name(name):
    cfg = load_config(name)
    assert cfg.name == name
    assert len(cfg.hash()) == 16


def test_husky_grid_heading_is_husky_grid_with_two_heading_biased_robots():
    base, heading = load_config("husky_grid"), load_config("husky_grid_heading")
    extra = {p.name: p for p in heading.hardware if p.name not in {q.name for q in base.hardware}}
    assert set(extra) == {"husky_heading", "diff_weak_heading"}
    assert all(p.sensor.heading_bias == 0.15 for p in extra.values())
    assert dataclasses.replace(extra["husky_heading"].sensor, heading_bias=0.0) == base.profile("husky_new").sensor
    assert extra["husky_heading"].body == base.profile("husky_new").body
    assert extra["diff_weak_heading"].actuator == base.profile("diff_weak").actuator
    assert [p for p in heading.hardware if p.name not in extra] == list(base.hardware)
    assert heading.pretrain == base.pretrain and heading.learner == base.learner
    assert heading.evaluation == base.evaluation and heading.identification == base.identification


def test_husky_grid_gains_is_husky_grid_with_the_drive_as_two_profiles_per_sensor():
    """Only the pretrained differential robots differ from husky_grid: each of its three sensors at
    gain 1.0 and at 0.75, drawn per episode by only 0-10 %; the Huskies, the new robots, the tasks
    and the descriptor's settings but its drive reference and the heading refit (off here, as when
    its numbers were measured) are husky_grid's, and so is its stopping rule (0.95, margin 0.02);
    its claims are judged at that target, husky_grid's at 0.9."""
    base, gains = load_config("husky_grid"), load_config("husky_grid_gains")
    assert gains.identification.descriptor.drive.reference == "latent"
    assert gains.tasks == base.tasks and gains.identification == dataclasses.replace(
        base.identification, descriptor=dataclasses.replace(
            base.identification.descriptor, drive=dataclasses.replace(base.identification.descriptor.drive,
                                                                      reference="latent", heading_refit=False)))
    assert gains.transfer == base.transfer
    diff = [p for p in gains.pretrain_profiles if p.body is None]
    assert [p.name for p in diff] == ["diff0", "diffw0", "diff1", "diffw1", "diff2", "diffw2"]
    for p in diff:
        old = base.profile(p.name.replace("w", ""))
        assert p.sensor == old.sensor and p.body is None
        assert p.actuator == dataclasses.replace(old.actuator, gain=0.75 if "w" in p.name else 1.0,
                                                 speed_jitter=0.1, turn_jitter=0.1)
    assert [p for p in gains.pretrain_profiles if p.body is not None] == [p for p in base.pretrain_profiles if p.body is not None]
    assert [p for p in gains.hardware if p.name not in {q.name for q in gains.pretrain_profiles}] == \
        [p for p in base.hardware if p.name not in {q.name for q in base.pretrain_profiles}]
    L = gains.learner
    assert (L.episodes_per_iter, L.z_hw_dim, L.max_env_steps) == (16 * 36, 4, 12_000_000)
    assert (L.success_target, L.eval_margin, L.eval_min_train_success) == (0.95, 0.02, 0.9)
    assert dataclasses.replace(L, episodes_per_iter=384, z_hw_dim=3) == base.learner
    assert gains.claim_target == 0.95 and base.claim_target == 0.9  # its claims at its stopping target


def test_mixed_drive_range_is_mixed_extended_with_drawn_drives_and_the_benchs_actuator_robots():
    """Only the pretrained differential robots' drives differ from mixed_extended (0.7-1.4 x the
    spec sheet, drawn per episode), and the three robots it adds are bench standard's actuator
    scenarios on the mixed grid, setting for setting."""
    from bullet_transfer.bench.suite import load_suite

    base, drawn = load_config("mixed_extended"), load_config("mixed_drive_range")
    assert drawn.tasks == base.tasks and drawn.pretrain == base.pretrain and drawn.learner == base.learner
    for old, new in zip(base.pretrain_profiles, drawn.pretrain_profiles):
        assert new.sensor == old.sensor and new.body == old.body
        if new.drive == "differential":
            a = new.actuator
            assert (a.gain, a.speed_jitter, a.turn_jitter) == (1.4, 0.5, 0.5) and a.max_speed == old.actuator.max_speed
            assert (a.gain * (1 - a.speed_jitter), a.gain) == pytest.approx((0.7, 1.4))
        else:
            assert new.actuator == old.actuator
    added = [p for p in drawn.hardware if p.name not in {q.name for q in base.hardware}]
    assert [p.name for p in added] == ["diff_weak", "diff_strong", "diff_slow"]
    assert drawn.transfer.also_hardware == (*base.transfer.also_hardware, "diff_weak", "diff_strong", "diff_slow")
    bench = {s.name: s.robot for s in load_suite("standard").scenarios}
    for profile, scenario in zip(added, ("gain_0.7", "gain_1.4", "speed_2.0")):
        assert dataclasses.asdict(profile) == {**bench[scenario], "name": profile.name, "body": None}
    dc, bc = drawn.identification.descriptor, base.identification.descriptor
    assert dc == dataclasses.replace(bc, drive=dataclasses.replace(bc.drive, reference="episode_mean"))


def test_mixed4_is_the_mixed_grid_with_a_fourth_differential_sensor_around_diff_new():
    """Everything but the grid is mixed.yaml's. In mixed.yaml diff_new, bias (0.5, 0.5), is on the
    edge of the differential sensors' triangle (weight 0 on (0, 0)); mixed4's square has it inside."""
    mixed, four = load_config("mixed"), load_config("mixed4")
    assert four.profile("diff3").sensor.bias == (1.0, 1.0)
    assert four.pretrain.hardware == (*mixed.pretrain.hardware, "diff3")
    assert four.learner.episodes_per_iter == 16 * len(four.pretrain.tasks) * len(four.pretrain.hardware)

    def without_diff3(cfg):
        d = cfg.to_dict()
        d.pop("name")
        d["hardware"] = [h for h in d["hardware"] if h["name"] != "diff3"]
        d["pretrain"]["hardware"] = [h for h in d["pretrain"]["hardware"] if h != "diff3"]
        d["learner"].pop("episodes_per_iter")
        return d

    assert without_diff3(four) == without_diff3(mixed)
    corners = {p.sensor.bias for p in four.pretrain_profiles if p.drive == "differential"}
    assert corners == {(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)}
    x, y = four.profile("diff_new").sensor.bias
    assert min((1 - x) * (1 - y), x * (1 - y), (1 - x) * y, x * y) > 0  # bilinear weights: inside
    assert 1 - x - y == 0  # in mixed.yaml's triangle its weight on (0, 0) is 0: on the edge


def test_hash_ignores_path_but_not_values(tmp_path):
    a = load_config("smoke")
    p = tmp_path / "copy.yaml"
    p.write_text((ROOT / "configs" / "smoke.yaml").read_text())
    assert load_config(p).hash() == a.hash()
    assert with_overrides(a, {"learner.lr": 0.5}).hash() != a.hash()


def _smoke() -> dict:
    return yaml.safe_load((ROOT / "configs" / "smoke.yaml").read_text())


def _mutate(path: str, value, delete: bool = False) -> dict:
    data = copy.deepcopy(_smoke())
    node = data
    keys = path.split(".")
    for k in keys[:-1]:
        node = node[int(k)] if isinstance(node, list) else node[k]
    last = int(keys[-1]) if isinstance(node, list) else keys[-1]
    if delete:
        del node[last]
    else:
        node[last] = value
    return data


BAD_CASES = [
    # (mutation, key named in the message, words the message must contain)
    (("hardware.0.sensor.covariance", [[0.5, 0.2], [0.0, 0.5]]), "hardware[0].sensor.covariance", "symmetric"),
    (("hardware.0.sensor.covariance", [[0.5, 0.0], [0.0, -0.5]]), "hardware[0].sensor.covariance", "semi-definite"),
    (("hardware.0.sensor.covariance", [[0.5, 0.0]]), "hardware[0].sensor.covariance", "2 items"),
    (("hardware.1.drive", "tracked"), "hardware[1].drive", "holonomic"),
    (("hardware.0.sensor.dropout", 1.5), "hardware[0].sensor.dropout", "allowed [0, 0.95]"),
    (("hardware.0.sensor.latency", -1), "hardware[0].sensor.latency", "allowed [0, 20]"),
    (("hardware.0.sensor.latency", 1.5), "hardware[0].sensor.latency", "integer"),
    (("hardware.0.sensor.heading_std", 0.1), "hardware[0].sensor.heading_bias", "constant heading"),
    (("tasks.0.goal", [1.0, "north"]), "tasks[0].goal[1]", "number"),
    (("tasks.1.episode_length", 99), "tasks", "episode_length"),
    (("tasks.0.success_radius", float("nan")), "tasks[0].success_radius", "finite"),
    (("learner.lr", -1.0), "learner.lr", "allowed"),
    (("learner.gamma", True), "learner.gamma", "number"),
    (("learner.log_q_clip", [5.0, -10.0]), "learner.log_q_clip", "below"),
    (("learner.learning_rate", 0.1), "learner.learning_rate", "unknown key"),
    (("pretrain.hardware", ["clean", "ghost"]), "pretrain.hardware[1]", "unknown hardware"),
    (("pretrain.tasks", [0, 7]), "pretrain.tasks[1]", "out of range"),
    (("transfer.hardware", "clean"), "transfer.hardware", "must not be in the pretraining grid"),
    (("transfer.hardware", None, True), "transfer.hardware", "required"),
    (("hardware.2.name", "clean"), "hardware", "duplicate"),
    (("observation_window", 0), "observation_window", "allowed [1, 100]"),
    (("seeds", []), "seeds", "at least one seed"),
]


@pytest.mark.parametrize("mutation,key,words", BAD_CASES, ids=[c[1] + ":" + c[2] for c in BAD_CASES])
def test_bad_config_names_file_key_and_allowed_values(mutation, key, words):
    data = _mutate(*mutation)
    with pytest.raises(ConfigError) as err:
        config_from_dict(data, "bad.yaml")
    msg = str(err.value)
    assert msg.startswith("bad.yaml: "), msg
    assert f"'{key}'" in msg, msg
    assert words in msg, msg


@pytest.mark.parametrize("text,words", [
    ("name: [unclosed", "not valid YAML"),
    ("just a string", "expected a mapping"),
    ("", "expected a mapping"),
])
def test_unreadable_files_fail_cleanly(tmp_path, text, words):
    p = tmp_path / "broken.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=words):
        load_config(p)


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_config(tmp_path / "nope.yaml")


def test_config_is_frozen():
    cfg = load_config("smoke")
    with pytest.raises(Exception):
        cfg.name = "other"  # type: ignore[misc]


def test_cli_exits_2_without_traceback(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(_mutate("learner.clip", 7.0)))
    proc = subprocess.run([sys.executable, "-m", "bullet_transfer.cli", "pretrain", str(bad),
                           "--out", str(tmp_path / "run")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "learner.clip" in proc.stderr and "allowed [0.01, 1]" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "run").exists()


def test_every_schema_field_has_a_docstring():
    """schema.py is what a newcomer reads: every field says what it is, in the line after it."""
    import ast

    from bullet_transfer.config import identification, schema

    missing = []
    classes = [n for mod in (schema, identification)
               for n in ast.parse(open(mod.__file__, encoding="utf-8").read()).body if isinstance(n, ast.ClassDef)]
    for cls in classes:
        body = cls.body
        for i, node in enumerate(body):
            if isinstance(node, ast.AnnAssign):
                nxt = body[i + 1] if i + 1 < len(body) else None
                if not (isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
                        and isinstance(nxt.value.value, str)):
                    missing.append(f"{cls.name}.{node.target.id}")
    assert not missing, missing


@pytest.mark.parametrize("key,value,expected", [
    ("identification.cem_population", 1, "identification.cem_population"),
    ("identification.cem_elite_fraction", 0.0, "allowed [0.01, 1]"),
    ("transfer.probe_episodes", 0, "transfer.probe_episodes"),
    ("learner.value_coef", -1.0, "learner.value_coef"),
    ("learner.position_scale", 0.0, "learner.position_scale"),
    ("evaluation.max_batch", 0, "evaluation.max_batch"),
    ("evaluation.claim_target", 1.5, "allowed [0, 1]"),
])
def test_knobs_that_change_results_are_validated(key, value, expected):
    with pytest.raises(ConfigError, match=re.escape(expected)):
        with_overrides(load_config("smoke"), {key: value})


def test_knobs_that_change_results_are_in_the_hash():
    base = load_config("smoke")
    for key, value in {"identification.cem_iterations": 3, "transfer.embedding_epochs": 2,
                       "learner.value_coef": 0.25, "evaluation.max_batch": 64,
                       "evaluation.claim_target": 0.9}.items():
        assert with_overrides(base, {key: value}).hash() != base.hash(), key


def test_claims_follow_the_stopping_target_unless_they_have_their_own():
    """Unset, the claims' bar is learner.success_target and the hash is that of every config
    before the field; husky_grid trains to 0.95 and keeps its claims at 0.9."""
    base = load_config("smoke")
    assert base.evaluation.claim_target is None and base.claim_target == base.learner.success_target
    assert "claim_target" not in base.to_dict()["evaluation"]
    assert with_overrides(base, {"evaluation.claim_target": None}).hash() == base.hash()
    assert with_overrides(base, {"evaluation.claim_target": 0.8}).claim_target == 0.8
    grid = load_config("husky_grid")
    assert (grid.learner.success_target, grid.claim_target) == (0.95, 0.9)


def test_unknown_adapter_is_one_clear_line_and_exit_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    data = yaml.safe_load(Path(load_config("smoke").source).read_text())
    data["transfer"]["adapter"] = "magic"
    bad.write_text(yaml.safe_dump(data))
    proc = subprocess.run([sys.executable, "-m", "bullet_transfer.cli", "pretrain", str(bad), "--out",
                           str(tmp_path / "out")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "transfer.adapter" in lines[0] and "calibration" in lines[0], proc.stderr


def test_calibration_without_online_identification_still_trains_the_estimator(tmp_path):
    """The estimator stage runs when any method needs it: here the adapter, not an identifier."""
    from bullet_transfer.pipeline.layout import RunFolder
    from bullet_transfer.pipeline.stages import seed_stages

    cfg = with_overrides(load_config("smoke"), {"transfer.adapter": "calibration",
                                                "identification.methods": ["q_pooling", "cem"]})
    stages = {st.name: st for st in seed_stages(cfg, RunFolder(tmp_path), 0, progress=False)}
    assert "seed_0/estimator" in stages and "seed_0/estimator" in stages["seed_0/transfer/new"].after
    paper = with_overrides(cfg, {"transfer.adapter": "none"})
    assert "seed_0/estimator" not in {st.name for st in seed_stages(paper, RunFolder(tmp_path), 0, progress=False)}


def test_the_old_online_switch_names_its_replacement():
    with pytest.raises(ConfigError, match="identification.methods"):
        with_overrides(load_config("smoke"), {"identification.online": False})

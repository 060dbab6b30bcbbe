"""A benchmark suite: pretraining grids, named new robots (scenarios) and the methods run on them.

A suite is a versioned YAML file (shipped ones in ``configs/bench/``; docs/bench.md)::

    suite: standard                  # name and version: cite both (and the suite hash)
    version: 1
    episodes: 100                    # evaluation episodes per task, seed and (scenario, method)
    grids: {paper: paper, mixed: mixed_extended}     # name -> a config (shipped name or path)
    families: {sensor_bias: "constant offset of the position sensor", ...}
    methods:
      - {name: p_rho, adapter: none}           # or identifier: NAME, variant: no_hardware|oracle,
      - {name: sb3_scratch, baseline: sb3_scratch, grids: [paper]}   # grids: where it runs
    scenarios:
      - {name: bias_out, family: sensor_bias, split: extrapolation, grid: paper,
         base: sensor4, robot: {sensor: {bias: [1.5, 1.5]}}}

A scenario's robot is its ``base`` profile of the grid's config (optional) with ``robot``
merged over it, in the config's hardware format, validated as a config is. Its stated split
must be the one :func:`bullet_transfer.bench.split.split_of` finds. Every error names the file,
the key and what is allowed (a :class:`ConfigError`: one line, exit 2).
"""

from __future__ import annotations

import copy
import hashlib
import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import yaml

from bullet_transfer.bench.split import SPLITS, split_of
from bullet_transfer.config import Config, ConfigError, config_from_dict, load_config, resolve_config_path
from bullet_transfer.core import methods as method_names

METHOD_KINDS = ("adapter", "identifier", "variant", "baseline")
VARIANT_METHODS = ("no_hardware", "oracle")
BASELINE_METHODS = ("sb3_scratch",)
SUITE_KEYS = {"suite", "version", "description", "episodes", "grids", "families", "methods", "scenarios"}
SCENARIO_KEYS = {"name", "family", "split", "grid", "base", "robot", "note"}
MAX_SCENARIOS, MAX_METHODS = 500, 64


@dataclass(frozen=True)
class BenchMethod:
    """One column of the table: ``kind`` (adapter, identifier, variant, baseline) and ``target``
    (the registered method, the learner variant run with the paper's probe, or the baseline)."""

    name: str
    kind: str
    target: str
    options: dict[str, Any] = field(default_factory=dict, compare=False, hash=False)
    grids: tuple[str, ...] | None = None   # None: every grid

    def runs_on(self, grid: str) -> bool:
        return self.grids is None or grid in self.grids

    @property
    def variant(self) -> str:
        """The learner variant whose pretrained model this method uses."""
        return self.target if self.kind == "variant" else "separate"

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, self.kind: self.target, "options": self.options,
                "grids": None if self.grids is None else list(self.grids)}


@dataclass(frozen=True)
class Scenario:
    name: str
    family: str
    split: str
    grid: str
    robot: dict[str, Any] = field(compare=False, hash=False)   # the full profile, config format
    beyond: tuple[str, ...] = ()                               # why it is extrapolation
    note: str = ""


@dataclass(frozen=True)
class Suite:
    name: str
    version: int
    source: str
    episodes: int
    grids: dict[str, Config] = field(compare=False, hash=False)
    families: dict[str, str] = field(compare=False, hash=False)
    methods: tuple[BenchMethod, ...] = ()
    scenarios: tuple[Scenario, ...] = ()
    description: str = ""
    digest: str = ""

    def method(self, name: str) -> BenchMethod:
        return next(m for m in self.methods if m.name == name)

    def with_scenarios(self, names: list[str]) -> "Suite":
        """Only the scenarios named, in the suite's order. The digest stays the suite's, so a
        bench folder run for some scenarios can be completed later with the others."""
        known = [sc.name for sc in self.scenarios]
        unknown = [n for n in names if n not in known]
        if unknown or not names:
            raise ConfigError(f"--scenarios {','.join(unknown) or '(none)'}: not a scenario of suite {self.name}; "
                              f"its scenarios: {known}")
        return replace(self, scenarios=tuple(sc for sc in self.scenarios if sc.name in names))


def _fail(src: str, key: str, msg: str):
    raise ConfigError(f"{src}: key '{key}': {msg}")


def _name(src: str, key: str, value: Any) -> str:
    if not isinstance(value, str) or not value or len(value) > 64 or not all(c.isalnum() or c in "_-." for c in value):
        _fail(src, key, f"a name of 1-64 letters, digits, '_', '-' or '.' (got {value!r})")
    return value


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else copy.deepcopy(v)
    return out


def _grids(src: str, raw: Any, folder: Path) -> dict[str, Config]:
    if not isinstance(raw, dict) or not raw:
        _fail(src, "grids", "a mapping of grid name -> config (a shipped name such as paper, or a path)")
    out = {}
    for name, ref in raw.items():
        _name(src, f"grids.{name}", name)
        if not isinstance(ref, str):
            _fail(src, f"grids.{name}", f"a config name or path (got {ref!r})")
        path = folder / ref if (folder / ref).is_file() else resolve_config_path(ref)
        if not path.is_file():
            _fail(src, f"grids.{name}", f"config {ref!r} not found (a shipped name: paper, mixed_extended, "
                                        f"husky_grid, ...; or a path relative to the suite)")
        out[name] = load_config(path)
    return out


def parse_method(src: str, key: str, raw: Any, grids: dict[str, Config]) -> BenchMethod:
    """One method entry (a mapping), its target resolved: an unknown one is an error here."""
    if not isinstance(raw, dict) or "name" not in raw:
        _fail(src, key, "a mapping with 'name' and one of " + ", ".join(METHOD_KINDS))
    name = _name(src, f"{key}.name", raw["name"])
    kinds = [k for k in METHOD_KINDS if k in raw]
    unknown = set(raw) - {"name", "options", "grids", *METHOD_KINDS}
    if len(kinds) != 1 or unknown:
        _fail(src, key, f"exactly one of {list(METHOD_KINDS)} besides name, options, grids"
                        + (f" (unknown keys: {sorted(unknown)})" if unknown else ""))
    kind, target = kinds[0], raw[kinds[0]]
    if kind == "variant" and target not in VARIANT_METHODS:
        _fail(src, f"{key}.variant", f"one of {list(VARIANT_METHODS)} (got {target!r})")
    if kind == "baseline" and target not in BASELINE_METHODS:
        _fail(src, f"{key}.baseline", f"one of {list(BASELINE_METHODS)} (got {target!r})")
    if kind in method_names.KINDS:
        try:
            method_names.target(kind, target) if isinstance(target, str) else None
        except KeyError as exc:
            _fail(src, f"{key}.{kind}", exc.args[0])
        if not isinstance(target, str):
            _fail(src, f"{key}.{kind}", f"a method name (got {target!r})")
    options = raw.get("options") or {}
    if not isinstance(options, dict):
        _fail(src, f"{key}.options", "a mapping of keyword arguments")
    only = raw.get("grids")
    if only is not None:
        if not isinstance(only, list) or not only or any(g not in grids for g in only):
            _fail(src, f"{key}.grids", f"a list of the suite's grids {list(grids)} (got {only!r})")
        only = tuple(only)
    return BenchMethod(name, kind, target, dict(options), only)


def _scenario(src: str, key: str, raw: Any, grids: dict[str, Config], families: dict[str, str]) -> Scenario:
    if not isinstance(raw, dict):
        _fail(src, key, "a mapping with name, family, split, grid and robot (or base)")
    extra = set(raw) - SCENARIO_KEYS
    if extra:
        _fail(src, key, f"unknown keys {sorted(extra)}; allowed: {sorted(SCENARIO_KEYS)}")
    name = _name(src, f"{key}.name", raw.get("name"))
    key = f"{key} ({name})"
    if raw.get("family") not in families:
        _fail(src, f"{key}.family", f"one of the suite's families {sorted(families)} (got {raw.get('family')!r})")
    if raw.get("grid") not in grids:
        _fail(src, f"{key}.grid", f"one of the suite's grids {sorted(grids)} (got {raw.get('grid')!r})")
    if raw.get("split") not in SPLITS:
        _fail(src, f"{key}.split", f"one of {list(SPLITS)} (got {raw.get('split')!r})")
    cfg = grids[raw["grid"]]
    data = cfg.to_dict()
    profiles = {h["name"]: h for h in data["hardware"]}
    if name in profiles:
        _fail(src, f"{key}.name", f"{name!r} is already a profile of grid {raw['grid']!r}")
    base = raw.get("base")
    if base is not None and base not in profiles:
        _fail(src, f"{key}.base", f"a profile of grid {raw['grid']!r}: {sorted(profiles)} (got {base!r})")
    over = raw.get("robot") or {}
    if not isinstance(over, dict) or (base is None and "drive" not in over):
        _fail(src, f"{key}.robot", "a mapping in the config's hardware format (with drive, unless base is given)")
    robot = _merge(profiles[base] if base else {}, {k: v for k, v in over.items() if k != "name"})
    robot["name"] = name
    data["hardware"] = [*data["hardware"], robot]
    try:
        scfg = config_from_dict(data, f"{src}: {key}.robot")
    except ConfigError as exc:
        raise ConfigError(str(exc).replace("key 'hardware", "key 'robot").replace(
            f"[{len(data['hardware']) - 1}]", "", 1)) from None
    found, beyond = split_of(scfg.profile(name), cfg.pretrain_profiles)
    if found != raw["split"]:
        why = "; ".join(beyond) if beyond else "every value lies within what the grid's pretrained profiles span"
        _fail(src, f"{key}.split", f"{raw['split']!r} contradicts grid {raw['grid']!r}: the robot is {found} ({why})")
    return Scenario(name, raw["family"], found, raw["grid"], scfg.to_dict()["hardware"][-1], tuple(beyond),
                    str(raw.get("note", "")))


def suite_path(name_or_path: str | Path) -> Path:
    """A path, or the name of a shipped suite ('standard' -> configs/bench/standard.yaml)."""
    p = Path(name_or_path)
    return resolve_config_path(p if p.suffix in (".yaml", ".yml") or p.exists() else f"bench/{name_or_path}")


def load_suite(name_or_path: str | Path) -> Suite:
    path = suite_path(name_or_path)
    src = str(path)
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{src}: suite not found (shipped: standard, smoke)") from None
    except (OSError, ValueError, yaml.YAMLError) as exc:
        raise ConfigError(f"{src}: cannot read the suite ({' '.join(str(exc).split())[:200]})") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{src}: a suite is a mapping with keys {sorted(SUITE_KEYS)}")
    if set(raw) - SUITE_KEYS:
        _fail(src, sorted(set(raw) - SUITE_KEYS)[0], f"unknown key; allowed: {sorted(SUITE_KEYS)}")
    name = _name(src, "suite", raw.get("suite"))
    version = raw.get("version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        _fail(src, "version", f"a whole number >= 1 (got {version!r})")
    episodes = raw.get("episodes", 100)
    if not isinstance(episodes, int) or isinstance(episodes, bool) or not 1 <= episodes <= 100_000:
        _fail(src, "episodes", f"allowed [1, 100000] (got {episodes!r})")
    families = raw.get("families")
    if not isinstance(families, dict) or not families:
        _fail(src, "families", "a mapping of family name -> description")
    grids = _grids(src, raw.get("grids"), path.parent)
    methods_raw, scen_raw = raw.get("methods"), raw.get("scenarios")
    if not isinstance(methods_raw, list) or not 1 <= len(methods_raw) <= MAX_METHODS:
        _fail(src, "methods", f"a list of 1-{MAX_METHODS} methods")
    if not isinstance(scen_raw, list) or not 1 <= len(scen_raw) <= MAX_SCENARIOS:
        _fail(src, "scenarios", f"a list of 1-{MAX_SCENARIOS} scenarios")
    methods = tuple(parse_method(src, f"methods[{i}]", m, grids) for i, m in enumerate(methods_raw))
    scenarios = tuple(_scenario(src, f"scenarios[{i}]", s, grids, families) for i, s in enumerate(scen_raw))
    for what, items in (("methods", methods), ("scenarios", scenarios)):
        names = [x.name for x in items]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            _fail(src, what, f"names must be unique; repeated: {dup}")
    digest = hashlib.sha256(json.dumps({
        "raw": raw, "grids": {g: c.hash() for g, c in grids.items()}}, sort_keys=True, default=str).encode()).hexdigest()[:16]
    return Suite(name, version, src, episodes, grids, {str(k): str(v) for k, v in families.items()}, methods,
                 scenarios, str(raw.get("description", "")), digest)

"""Loading a config: YAML -> the frozen dataclasses of :mod:`.schema`, validated on load.

Every value is checked when the file is read, so a bad config fails before any simulation
starts. A failure raises :class:`ConfigError`, whose message names the file, the key (as a
dotted path such as ``hardware[2].sensor.covariance``) and what is allowed; the CLI turns it
into exit status 2 without a traceback. The generic :func:`_build` walks the schema's type
hints and checks each field's ``range`` / ``choices`` metadata.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import reprlib
import types
import typing
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from bullet_transfer.core import methods

from .body import resolve_bodies
from .schema import MAX_SEED, Config


def _config_dir() -> Path:
    """configs/ of a checkout, or the copy installed as the package bullet_transfer.configs."""
    repo = Path(__file__).resolve().parents[2] / "configs"
    if repo.is_dir():
        return repo
    from importlib.util import find_spec
    # A data-only folder is a namespace package: take its one location on disk.
    spec = find_spec("bullet_transfer.configs")
    if spec is None or not spec.submodule_search_locations:
        return repo
    return Path(next(iter(spec.submodule_search_locations)))


class ConfigError(ValueError):
    """A config file (or a value in it) is invalid. The message is meant for the user."""


# Size limits, checked before anything is built from a list (a hostile file with 10,000 tasks
# reached 15 GB). Not tuning knobs: no valid experiment comes near them, no result depends on them.
MAX_SEEDS = 1000
"""Seeds of one config or one ``--seeds`` range."""
MAX_ITEMS = {"seeds": MAX_SEEDS, "tasks": 64, "hardware": 64}
"""Items of these lists; any other list of a config holds at most MAX_LIST_ITEMS."""
MAX_LIST_ITEMS = 1000
MAX_GRID_CELLS = 1024
"""tasks x hardware: the evaluation grid of a run."""
MAX_NAME_LENGTH = 64
"""Characters of any string of a config (names, choices)."""
MAX_NAME_BYTES = 200
"""UTF-8 bytes of a hardware name: a file name (identification/<name>.json) holds 255."""
_type_hints = functools.lru_cache(maxsize=None)(typing.get_type_hints)  # per class: most of a load's cost


def _fail(src: str, key: str, msg: str) -> typing.NoReturn:
    raise ConfigError(f"{src}: key '{key or '<root>'}': {msg}")


_SHOW = reprlib.Repr()
_SHOW.maxlevel, _SHOW.maxstring, _SHOW.maxother = 3, 80, 80
_SHOW.maxlist = _SHOW.maxtuple = _SHOW.maxdict = _SHOW.maxset = 6


def _show(value: Any) -> str:
    """repr() for messages, bounded: a value from a hostile file may be huge (an int of
    thousands of digits, whose repr() raises) or an exponentially shared YAML alias tree."""
    try:
        return _SHOW.repr(value)
    except Exception:  # noqa: BLE001 - e.g. int too long for str()
        return f"<{type(value).__name__}>"


def _check_range(src: str, key: str, value: float, meta: dict[str, Any]) -> None:
    lo, hi = meta.get("range", (None, None))
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        lo_s = "-inf" if lo is None else f"{lo:g}"
        hi_s = "inf" if hi is None else f"{hi:g}"
        _fail(src, key, f"{_show(value)} is out of range; allowed [{lo_s}, {hi_s}]")
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        _fail(src, key, f"{_show(value)} is not allowed; choose one of {list(choices)}")


def _build(tp: Any, value: Any, src: str, key: str, meta: dict[str, Any]) -> Any:
    """Convert plain YAML data into ``tp``, checking types and per-field constraints."""
    origin = typing.get_origin(tp)
    if origin in (types.UnionType, typing.Union) and type(None) in typing.get_args(tp):  # X | None
        if value is None:
            return None
        (inner,) = (a for a in typing.get_args(tp) if a is not type(None))
        return _build(inner, value, src, key, meta)
    if meta.get("options") or meta.get("method_options"):
        return _options_field(value, src, key, per_method=bool(meta.get("method_options")))
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            _fail(src, key, f"expected a mapping, got {type(value).__name__}")
        hints = _type_hints(tp)
        fields = {f.name: f for f in dataclasses.fields(tp) if f.name != "source"}
        unknown = sorted({k if isinstance(k, str) and k.isprintable() else _show(k) for k in value}
                         - set(fields))
        for k in unknown:
            if f"{key}.{k}" in REPLACED_KEYS:
                _fail(src, f"{key}.{k}", REPLACED_KEYS[f"{key}.{k}"])
        if unknown:
            _fail(src, f"{key}.{unknown[0]}" if key else unknown[0],
                  f"unknown key; allowed keys: {sorted(fields)}")
        kwargs = {}
        for name, f in fields.items():
            sub = f"{key}.{name}" if key else name
            if name in value:
                kwargs[name] = _build(hints[name], value[name], src, sub, dict(f.metadata))
            elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                _fail(src, sub, "required key is missing")
        return tp(**kwargs)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            _fail(src, key, f"expected a list, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            limit = MAX_ITEMS.get(key, MAX_LIST_ITEMS)
            if len(value) > limit:  # before building any item
                _fail(src, key, f"{len(value)} items; at most {limit} allowed")
            return tuple(_build(args[0], v, src, f"{key}[{i}]", meta) for i, v in enumerate(value))
        if len(value) != len(args):
            _fail(src, key, f"expected a list of {len(args)} items, got {len(value)}")
        return tuple(_build(a, v, src, f"{key}[{i}]", meta) for i, (a, v) in enumerate(zip(args, value)))
    if tp is bool:
        if not isinstance(value, bool):
            _fail(src, key, f"expected true or false, got {_show(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            _fail(src, key, f"expected an integer, got {_show(value)}")
        _check_range(src, key, value, meta)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            _fail(src, key, f"expected a number, got {_show(value)}")
        try:
            finite = math.isfinite(value)
        except OverflowError:  # an int too large for a float
            finite = False
        if not finite:
            _fail(src, key, f"expected a finite number, got {_show(value)}")
        _check_range(src, key, float(value), meta)
        return float(value)
    if tp is str:
        if not isinstance(value, str) or not value.strip():
            _fail(src, key, f"expected a non-empty string, got {_show(value)}")
        limit = meta.get("max_length", MAX_NAME_LENGTH)  # a path (body.urdf) may be longer than a name
        if len(value) > limit:
            _fail(src, key, f"{_show(value)} is {len(value)} characters long; at most {limit} allowed")
        if not value.isprintable():  # control characters would reach folder names and terminals
            _fail(src, key, f"{_show(value)} contains a control or non-printable character")
        _check_range(src, key, value, meta)
        if "method" in meta:
            try:
                methods.check_name(meta["method"], value)
            except KeyError as exc:
                _fail(src, key, exc.args[0])
        return value
    raise TypeError(f"unsupported config type {tp!r} at {key}")  # a schema bug, not user input


def _check_methods(cfg: Config, src: str) -> None:
    """The methods a config names (core/methods.py), beyond each name resolving to one."""
    if cfg.transfer.adapter in methods.BASELINE_ONLY:  # freezes_pretrained = False, known without importing it
        _fail(src, "transfer.adapter", f"{cfg.transfer.adapter!r} trains every network, so it is not a transfer of "
                                       f"the pretrained model: it runs as a baseline (--baselines) and in the "
                                       f"transfer map (transfer_map.compare_finetune)")
    if cfg.transfer.adapter_options and methods.is_builtin("adapter", cfg.transfer.adapter):
        _fail(src, "transfer.adapter_options", f"the built-in adapter {cfg.transfer.adapter!r} takes no options "
                                               f"(its settings are transfer.* fields)")
    for name, _ in cfg.identification.method_options:
        where = f"identification.method_options.{_show(name)}"
        if name not in (named := cfg.identification.names(comparisons=True)):
            _fail(src, where, f"not one of identification.methods or .comparisons {list(named)}")
        if methods.is_builtin("identifier", name):
            _fail(src, where, f"the built-in identifier {name!r} takes no options (its settings are identification.* fields)")
    if cfg.identification.descriptor.body == "fitted" and not cfg.identification.descriptor.drive.gains:
        _fail(src, "identification.descriptor.body", "'fitted' reads the body with the drive fit: set drive.gains")
    for key, names in (("methods", cfg.identification.methods), ("comparisons", cfg.identification.comparisons)):
        if len(set(names)) != len(names):
            _fail(src, f"identification.{key}", "each identifier at most once")


def _check_semantics(cfg: Config) -> None:
    """Cross-field rules that a single field's range cannot express."""
    src = cfg.source
    if not cfg.tasks:
        _fail(src, "tasks", "at least one task is required")
    if len(cfg.tasks) * len(cfg.hardware) > MAX_GRID_CELLS:
        _fail(src, "tasks", f"{len(cfg.tasks)} tasks x {len(cfg.hardware)} hardware profiles = "
                            f"{len(cfg.tasks) * len(cfg.hardware)} cells; at most {MAX_GRID_CELLS} allowed")
    lengths = {t.episode_length for t in cfg.tasks}
    if len(lengths) != 1:
        # Rollouts are episode-synchronous: every slot of a batch ends at the same step.
        _fail(src, "tasks", f"all tasks must share one episode_length, got {sorted(lengths)}")
    names = [h.name for h in cfg.hardware]
    for i, n in enumerate(names):
        # A profile name becomes a folder / file name (transfer/<name>/, identification/<name>.json).
        if n.strip() in (".", "..") or any(c in n for c in "/\\\0"):
            _fail(src, f"hardware[{i}].name", f"{_show(n)} cannot be used as a file name "
                                              f"(no '/', '\\', NUL, '.' or '..')")
        if len(n.encode("utf-8")) > MAX_NAME_BYTES:
            _fail(src, f"hardware[{i}].name", f"{_show(n)} is too long for a file name "
                                              f"({len(n.encode('utf-8'))} UTF-8 bytes; at most {MAX_NAME_BYTES})")
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        _fail(src, "hardware", f"duplicate hardware name {dup!r}")
    for i, hw in enumerate(cfg.hardware):
        cov = np.asarray(hw.sensor.covariance, dtype=float)
        k = f"hardware[{i}].sensor.covariance"
        if not np.allclose(cov, cov.T, atol=1e-12):
            _fail(src, k, f"must be symmetric, got {cov.tolist()}")
        if np.linalg.eigvalsh(cov).min() < -1e-12:
            _fail(src, k, f"must be positive semi-definite, got eigenvalues "
                          f"{np.linalg.eigvalsh(cov).round(4).tolist()}")
        if hw.drive == "holonomic" and (hw.sensor.heading_bias or hw.sensor.heading_std):
            _fail(src, f"hardware[{i}].sensor.heading_bias",
                  "a holonomic robot keeps a constant heading; heading bias/noise must be 0")
    for gk, grid_tasks, grid_hw in (("pretrain", cfg.pretrain.tasks, cfg.pretrain.hardware),):
        if not grid_tasks or not grid_hw:
            _fail(src, gk, "needs at least one task and one hardware profile")
        for j, t in enumerate(grid_tasks):
            if not 0 <= t < len(cfg.tasks):
                _fail(src, f"{gk}.tasks[{j}]", f"task index {t} out of range [0, {len(cfg.tasks) - 1}]")
        if len(set(grid_tasks)) != len(grid_tasks) or len(set(grid_hw)) != len(grid_hw):
            _fail(src, gk, "tasks and hardware in the grid must be unique")
        for j, h in enumerate(grid_hw):
            if h not in names:
                _fail(src, f"{gk}.hardware[{j}]", f"unknown hardware {h!r}; defined: {names}")
    if cfg.transfer.hardware not in names:
        _fail(src, "transfer.hardware", f"unknown hardware {cfg.transfer.hardware!r}; defined: {names}")
    for k, h in [("transfer.hardware", cfg.transfer.hardware)] + [
            (f"transfer.also_hardware[{j}]", h) for j, h in enumerate(cfg.transfer.also_hardware)]:
        if h not in names:
            _fail(src, k, f"unknown hardware {_show(h)}; defined: {names}")
        if h in cfg.pretrain.hardware:
            _fail(src, k, "a transfer profile must not be in the pretraining grid")
    for k, t in [("transfer.task", cfg.transfer.task)] + [
            (f"transfer.zero_shot_tasks[{j}]", t) for j, t in enumerate(cfg.transfer.zero_shot_tasks)]:
        if t not in cfg.pretrain.tasks:
            _fail(src, k, f"task {t} must be one of the pretrained tasks {list(cfg.pretrain.tasks)}")
    if cfg.transfer_map.low > cfg.transfer_map.high:
        _fail(src, "transfer_map.low", f"{cfg.transfer_map.low} must not exceed high {cfg.transfer_map.high}")
    if len(cfg.transfer_map.axis()) > 41:
        _fail(src, "transfer_map.step", "grid too fine: at most 41 points per axis")
    _check_methods(cfg, src)
    lo, hi = cfg.learner.log_q_clip
    if lo >= hi:
        _fail(src, "learner.log_q_clip", f"lower bound {lo} must be below upper bound {hi}")
    if not cfg.seeds:
        _fail(src, "seeds", "at least one seed is required")
    for j, s in enumerate(cfg.seeds):
        if not 0 <= s <= MAX_SEED:  # numpy and torch refuse negative / overlong seeds
            _fail(src, f"seeds[{j}]", f"{_show(s)} is out of range; allowed [0, {MAX_SEED}]")


MAX_OPTIONS = 32
REPLACED_KEYS = {"identification.online": "replaced by identification.methods: list the identifiers to run "
                                          "(default [q_pooling, cem, online]; leave out online for none)"}
"""Keys of older configs, with what replaced them."""


def _options_field(value: Any, src: str, key: str, per_method: bool) -> tuple:
    """A method's options (transfer.adapter_options), or each method's (identification.method_options)."""
    if not per_method:
        return _options(value, src, key)
    if not isinstance(value, dict):
        _fail(src, key, f"expected a mapping of identifier names to their options, got {type(value).__name__}")
    return tuple(sorted((str(name), _options(opts, src, f"{key}.{name}")) for name, opts in value.items()))


def _options(value: Any, src: str, key: str) -> tuple[tuple[str, Any], ...]:
    """A method's options: a mapping of names to numbers, booleans, strings or lists of them,
    kept as sorted (name, value) pairs (hashable; lists become tuples)."""
    if not isinstance(value, dict):
        _fail(src, key, f"expected a mapping of option names to values, got {type(value).__name__}")
    if len(value) > MAX_OPTIONS:
        _fail(src, key, f"{len(value)} options; at most {MAX_OPTIONS} allowed")
    out = []
    for name, v in value.items():
        if not isinstance(name, str) or not name.isidentifier():
            _fail(src, key, f"option name {_show(name)} must be a Python identifier (it is a keyword argument)")
        sub = f"{key}.{name}"
        if isinstance(v, list):
            if len(v) > MAX_LIST_ITEMS:
                _fail(src, sub, f"{len(v)} items; at most {MAX_LIST_ITEMS} allowed")
            out.append((name, tuple(_option_scalar(x, src, f"{sub}[{i}]") for i, x in enumerate(v))))
        else:
            out.append((name, _option_scalar(v, src, sub)))
    return tuple(sorted(out))


def _option_scalar(v: Any, src: str, key: str) -> Any:
    if isinstance(v, bool) or v is None:
        return v
    if isinstance(v, int):
        return _build(int, v, src, key, {})
    if isinstance(v, float):
        return _build(float, v, src, key, {})
    if isinstance(v, str):
        return _build(str, v, src, key, {})
    _fail(src, key, f"expected a number, boolean, string or list of them, got {type(v).__name__}")


def config_from_dict(data: Any, source: str = "<memory>") -> Config:
    cfg = _build(Config, data, source, "", {})
    cfg = dataclasses.replace(cfg, source=source)
    _check_semantics(cfg)
    return dataclasses.replace(cfg, hardware=resolve_bodies(source, cfg.hardware, _fail))  # URDFs: config/body.py


def resolve_config_path(name_or_path: str | Path) -> Path:
    """Accept a path, or the bare name of a shipped config ('paper' -> configs/paper.yaml)."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    return _config_dir() / f"{name_or_path}.yaml"


class _UniqueKeyLoader(yaml.SafeLoader):
    """safe_load, except that a key given twice in one mapping is an error instead of the
    last value silently winning (``lr: 0.1`` ... ``lr: 0.001``)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = self.construct_object(key_node, deep=deep)
            try:
                dup = key in seen
                seen.add(key)
            except TypeError:  # unhashable; the base class reports it
                continue
            if dup:
                raise yaml.constructor.ConstructorError(
                    "while constructing a mapping", node.start_mark,
                    f"found duplicate key {_show(key)}", key_node.start_mark)
        return super().construct_mapping(node, deep=deep)


def _yaml_reason(exc: yaml.YAMLError) -> str:
    """PyYAML's multi-line message (with a source excerpt) as one line."""
    if isinstance(exc, yaml.MarkedYAMLError):
        what = "; ".join(p for p in (exc.context, exc.problem) if p) or type(exc).__name__
        mark = exc.problem_mark or exc.context_mark
        return what + (f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else "")
    return " ".join(str(exc).split())


def load_config(name_or_path: str | Path) -> Config:
    path = resolve_config_path(name_or_path)
    src = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{src}: file not found") from None
    except (OSError, ValueError) as exc:  # ValueError: undecodable bytes, NUL in the path
        raise ConfigError(f"{src}: cannot read file ({exc})") from None
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        raise ConfigError(f"{src}: not valid YAML ({_yaml_reason(exc)})") from None
    except RecursionError:
        raise ConfigError(f"{src}: structure nested too deeply") from None
    except ValueError as exc:  # e.g. an integer literal of more than 4300 digits
        raise ConfigError(f"{src}: not valid YAML ({exc})") from None
    try:
        return config_from_dict(data, src)
    except RecursionError:
        raise ConfigError(f"{src}: structure nested too deeply") from None


def with_overrides(cfg: Config, overrides: dict[str, Any]) -> Config:
    """Return a copy with dotted keys replaced (``learner.lr=3e-4``), re-validated."""
    data = cfg.to_dict(complete=True)
    for dotted, value in overrides.items():
        node = data
        parts = dotted.split(".")
        for p in parts[:-1]:
            if not isinstance(node, dict) or p not in node:
                raise ConfigError(f"{cfg.source}: override '{dotted}': unknown key '{p}'")
            node = node[p]
        if dotted in REPLACED_KEYS:
            raise ConfigError(f"{cfg.source}: override '{dotted}': {REPLACED_KEYS[dotted]}")
        if not isinstance(node, dict) or parts[-1] not in node:
            raise ConfigError(f"{cfg.source}: override '{dotted}': unknown key '{parts[-1]}'")
        node[parts[-1]] = value
    return config_from_dict(data, f"{cfg.source} (with overrides)")

"""Methods by name: register, resolve, construct and call them, with every plug-in's failure
turned into one line that names it.

``register_adapter(name, cls)`` / ``register_identifier(name, cls)`` add a method in this
process; an installed package adds one with an entry point in the group
``bullet_transfer.adapters`` / ``bullet_transfer.identifiers`` (no edit here); a config may
also name a class directly as ``package.module:Class``. The name table itself is torch-free
(core/methods.py), so the config loader checks names before the learner is imported; this
module imports the classes and checks what they are and what they return.
"""

from __future__ import annotations

import hashlib
import importlib
import json
from importlib import metadata
from typing import Any

import numpy as np
import torch

from bullet_transfer.config import Config
from bullet_transfer.config.schema import options_dict
from bullet_transfer.core import methods
from bullet_transfer.core.errors import PluginError, PluginNonFiniteError
from bullet_transfer.envs.correction import ObservationCorrection
from bullet_transfer.adapt.base import Adaptation, AdaptContext, Adapter, Estimate, Identification, Identifier
from bullet_transfer.learn.networks import GaussianEmbedding

# Keys of a transfer's result.json that the stage writes (pipeline/transfer.py), not an adapter.
RESERVED_DETAILS = frozenset({"hardware", "task", "env_steps", "solved", "iterations", "z_e", "z_e_std",
                              "distance_to_pretrained", "nearest_pretrained", "pretrained_frozen", "adapter",
                              "provenance"})
_PROTOCOL = {"adapter": (Adapter, "adapt"), "identifier": (Identifier, "identify")}


def register_adapter(name: str, cls: type | str) -> None:
    """``transfer.adapter: NAME`` then constructs ``cls(**transfer.adapter_options)``."""
    methods.register("adapter", name, cls)


def register_identifier(name: str, cls: type | str) -> None:
    """``identification.methods: [..., NAME]`` then runs ``cls(**identification.method_options[NAME])``
    on every new robot."""
    methods.register("identifier", name, cls)


def _label(kind: str, name: str) -> str:
    return f"{kind} {name!r}" if methods.is_builtin(kind, name) else f"plug-in {kind} {name!r}"


def method_class(kind: str, name: str) -> type:
    """The class ``name`` stands for, imported and checked: PluginError naming it otherwise."""
    try:
        tgt = methods.target(kind, name)
    except KeyError as exc:
        raise PluginError(exc.args[0]) from None
    try:
        if isinstance(tgt, metadata.EntryPoint):
            cls = tgt.load()
        elif isinstance(tgt, str):
            module, _, attr = tgt.partition(":")
            cls = importlib.import_module(module)
            for part in attr.split("."):
                cls = getattr(cls, part)
        else:
            cls = tgt
    except Exception as exc:  # noqa: BLE001 - any failure of someone else's import is one line
        raise PluginError(f"{_label(kind, name)}: cannot load {tgt if isinstance(tgt, str) else getattr(tgt, 'value', tgt)}"
                          f" ({type(exc).__name__}: {exc})") from None
    protocol, verb = _PROTOCOL[kind]
    if not isinstance(cls, type) or not callable(getattr(cls, verb, None)):
        raise PluginError(f"{_label(kind, name)}: {cls!r} is not an {kind} class (it needs a method {verb}(ctx))")
    return cls


def _construct(kind: str, name: str, options: dict[str, Any]) -> Any:
    cls = method_class(kind, name)
    try:
        obj = cls(**options)
    except Exception as exc:  # noqa: BLE001
        raise PluginError(f"{_label(kind, name)}: {cls.__name__}(**{options}) failed ({type(exc).__name__}: {exc})") from None
    protocol, _ = _PROTOCOL[kind]
    if not isinstance(obj, protocol):
        required = ("needs_estimator", "freezes_pretrained") if kind == "adapter" else ("needs_estimator",)
        missing = [a for a in required if not hasattr(obj, a)]
        raise PluginError(f"{_label(kind, name)}: {cls.__name__} is not an {kind} (missing {missing})")
    obj.name = name
    return obj


def make_adapter(cfg: Config, name: str | None = None) -> Adapter:
    """The config's adapter (or ``name``, a built-in, with no options), constructed."""
    if name is None:
        return _construct("adapter", cfg.transfer.adapter, options_dict(cfg.transfer.adapter_options))
    return _construct("adapter", name, {})


def make_method(kind: str, name: str, options: dict[str, Any] | None = None) -> Any:
    """Method ``name`` of ``kind`` (adapter, identifier) constructed with ``options``, outside any
    config (the benchmark's columns)."""
    return _construct(kind, name, dict(options or {}))


def make_identifiers(cfg: Config, comparisons: bool = False) -> list[Identifier]:
    """Every identifier of ``identification.methods`` (with ``comparisons``, --baselines: also
    ``identification.comparisons``), constructed with its ``method_options``."""
    return [_construct("identifier", n, cfg.identification.options_of(n))
            for n in cfg.identification.names(comparisons)]


def check_methods(cfg: Config) -> None:
    """Resolve and construct every method a config names (PluginError naming the first that
    fails), and refuse an adapter that trains the pretrained networks as the transfer."""
    adapter = make_adapter(cfg)
    if not adapter.freezes_pretrained:
        raise PluginError(f"{_label('adapter', cfg.transfer.adapter)} trains the pretrained networks "
                          f"(freezes_pretrained = False); it can run as a baseline, not as transfer.adapter")
    make_identifiers(cfg, comparisons=True)


def needs_estimator(cfg: Config) -> bool:
    """Whether any method of ``cfg`` (comparisons included: the stages do not depend on
    --baselines) reads the online-identification estimator."""
    return bool(make_adapter(cfg).needs_estimator or
                any(i.needs_estimator for i in make_identifiers(cfg, comparisons=True)))


def eval_seed_offset(identifier: Identifier) -> int:
    """Where the scoring seeds of an identifier's curve points start (core/seeds.py): the
    built-ins' own, or one derived from a plug-in's name (beyond every built-in's)."""
    own = getattr(identifier, "eval_seed_offset", None)
    if own is not None and methods.is_builtin("identifier", identifier.name):
        return int(own)
    return 1000 + int(hashlib.sha256(identifier.name.encode()).hexdigest()[:6], 16) % 100_000 * 100


def _call(kind: str, name: str, fn, ctx: AdaptContext):
    if methods.is_builtin(kind, name):
        return fn(ctx)  # our own errors keep their types (exit codes, messages)
    try:
        return fn(ctx)
    except (KeyboardInterrupt, PluginError, PluginNonFiniteError):
        raise
    except Exception as exc:  # noqa: BLE001 - a plug-in's failure is one line naming it
        raise PluginError(f"plug-in {kind} {name!r} raised {type(exc).__name__}: {exc}") from None


def _finite(kind: str, name: str, what: str, values) -> None:
    for v in values:
        if not np.all(np.isfinite(np.asarray(v, dtype=float))):
            raise PluginNonFiniteError(f"{_label(kind, name)} returned a non-finite {what}")


def run_adapter(adapter: Adapter, ctx: AdaptContext) -> Adaptation:
    """``adapter.adapt(ctx)``, its result checked: an Adaptation with a one-id embedding of
    z_e's size, finite numbers, a correction of the right type."""
    name = adapter.name
    res = _call("adapter", name, adapter.adapt, ctx)
    dim = ctx.model.spec.z_hw_dim
    if not isinstance(res, Adaptation):
        raise PluginError(f"{_label('adapter', name)} returned {type(res).__name__}, not an Adaptation")
    if not isinstance(res.embedding, GaussianEmbedding) or tuple(res.embedding.mean.shape) != (1, dim):
        raise PluginError(f"{_label('adapter', name)}: Adaptation.embedding must be a one-id GaussianEmbedding "
                          f"of z_e's size {dim} (adapt.latent_distribution(mean, std) makes one)")
    if res.correction is not None and not isinstance(res.correction, ObservationCorrection):
        raise PluginError(f"{_label('adapter', name)}: Adaptation.correction must be an ObservationCorrection or None")
    if not isinstance(res.env_steps, (int, np.integer)) or res.env_steps < 0:
        raise PluginError(f"{_label('adapter', name)}: Adaptation.env_steps must be a whole number >= 0")
    clash = sorted(set(res.details) & RESERVED_DETAILS)
    if clash:
        raise PluginError(f"{_label('adapter', name)}: Adaptation.details may not set {clash} (the stage writes them)")
    try:
        json.dumps(res.details, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise PluginError(f"{_label('adapter', name)}: Adaptation.details is not finite JSON ({exc})") from None
    _finite("adapter", name, "z_e", [res.embedding.mean.detach().numpy(), res.embedding.log_std.detach().numpy()])
    if res.correction is not None:
        _finite("adapter", name, "observation correction", res.correction.arrays())
    return res


def run_identifier(identifier: Identifier, ctx: AdaptContext) -> Identification:
    name = identifier.name
    res = _call("identifier", name, identifier.identify, ctx)
    dim = ctx.model.spec.z_hw_dim
    if not isinstance(res, Identification) or not all(isinstance(e, Estimate) for e in res.estimates):
        raise PluginError(f"{_label('identifier', name)} returned {type(res).__name__}, not an Identification "
                          f"of Estimate objects")
    if res.curve is None and not res.estimates:
        raise PluginError(f"{_label('identifier', name)} returned no estimate")
    for e in res.estimates:
        z = torch.as_tensor(e.z_e).detach().reshape(-1)
        if z.numel() != dim:
            raise PluginError(f"{_label('identifier', name)}: an estimate has {z.numel()} numbers; z_e has {dim}")
        _finite("identifier", name, "z_e", [z.numpy()] + ([] if e.z_e_std is None else
                                                          [torch.as_tensor(e.z_e_std).detach().numpy()]))
    return res

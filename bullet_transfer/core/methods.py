"""The names of the methods that act on a new robot, torch-free, so a config can be checked
before the learner is imported.

Two kinds: an **adapter** trains something robot-specific (``transfer.adapter``) and an
**identifier** reads the robot's stream without a gradient step (``identification.methods``).
A name resolves, in this order, to a built-in, a class registered in this process
(``bullet_transfer.adapt.register_adapter``), an installed package's entry point (groups
``bullet_transfer.adapters`` / ``bullet_transfer.identifiers``), or is itself a reference
``package.module:Class``. Targets are ``module:Class`` strings (as Gymnasium registers envs)
until something needs the class: ``bullet_transfer.adapt.registry`` imports and checks it.
"""

from __future__ import annotations

import re
from importlib import metadata
from typing import Any

KINDS = ("adapter", "identifier")
ENTRY_POINT_GROUPS = {"adapter": "bullet_transfer.adapters", "identifier": "bullet_transfer.identifiers"}

BUILTIN: dict[str, dict[str, str]] = {
    "adapter": {
        "none": "bullet_transfer.adapt.paper:PaperAdapter",              # the paper's p_rho
        "calibration": "bullet_transfer.adapt.calibration:CalibrationAdapter",
        "finetune": "bullet_transfer.adapt.finetune:FinetuneAdapter",
    },
    "identifier": {
        "q_pooling": "bullet_transfer.adapt.search:QPoolingIdentifier",
        "cem": "bullet_transfer.adapt.search:CEMIdentifier",
        "online": "bullet_transfer.adapt.online:OnlineIdentifier",
        "descriptor": "bullet_transfer.adapt.online:DescriptorIdentifier",
    },
}

# The built-ins other code compares against by role: the paper's method (the default adapter, and
# the map beside another adapter's) and the fine-tune-everything baseline.
PAPER_ADAPTER = "none"
FINETUNE_ADAPTER = "finetune"
BASELINE_ONLY = frozenset({FINETUNE_ADAPTER})
"""Built-in adapters that train the shared networks (freezes_pretrained = False): baselines, not a
transfer.adapter. Known without importing them, so the config loader refuses one in a quick line."""

_registered: dict[str, dict[str, Any]] = {kind: {} for kind in KINDS}
_REFERENCE = re.compile(r"^[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*:[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*$")
_NAME = re.compile(r"^[a-z][a-z0-9_]*$")


def _kind(kind: str) -> str:
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    return kind


def is_reference(name: str) -> bool:
    """``package.module:Class``: a method named by where its class lives."""
    return bool(_REFERENCE.match(name))


def register(kind: str, name: str, target: Any) -> None:
    """Make ``name`` resolve to ``target`` (a class or a ``module:Class`` string) in this process.
    Processes started by ``run --workers`` or a sweep do not see it: use an entry point there."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(f"{kind} name {name!r}: use lower-case letters, digits and '_' (a config value)")
    if name in BUILTIN[_kind(kind)]:
        raise ValueError(f"{kind} name {name!r} is a built-in; choose another name")
    _registered[kind][name] = target


def unregister(kind: str, name: str) -> None:
    _registered[_kind(kind)].pop(name, None)


def _entry_points(kind: str) -> dict[str, metadata.EntryPoint]:
    return {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUPS[kind])}


def names(kind: str) -> list[str]:
    """Every name of ``kind`` known now: built-ins, registered, installed entry points."""
    return [*BUILTIN[_kind(kind)], *_registered[kind], *(n for n in _entry_points(kind) if n not in BUILTIN[kind])]


def is_builtin(kind: str, name: str) -> bool:
    return name in BUILTIN[_kind(kind)]


def target(kind: str, name: str) -> Any:
    """What ``name`` stands for: a ``module:Class`` string, a registered class or an EntryPoint.
    KeyError (with the known names) when it is none of them."""
    if name in BUILTIN[_kind(kind)]:
        return BUILTIN[kind][name]
    if name in _registered[kind]:
        return _registered[kind][name]
    eps = _entry_points(kind)
    if name in eps:
        return eps[name]
    if is_reference(name):
        return name
    raise KeyError(f"unknown {kind} {name!r}; known: {names(kind)} (or a reference package.module:Class)")


def check_name(kind: str, name: str) -> None:
    """KeyError (with a message for the user) for a name that resolves to nothing."""
    target(kind, name)


def version(kind: str, name: str) -> str | None:
    """The version of the distribution a plug-in comes from (None: a built-in, or code that no
    installed distribution provides). Part of the config hash: a new plug-in release is a new
    experiment."""
    if name in BUILTIN[_kind(kind)]:
        return None
    tgt = target(kind, name)
    if isinstance(tgt, metadata.EntryPoint):
        return None if tgt.dist is None else f"{tgt.dist.name} {tgt.dist.version}"
    module = tgt.split(":")[0] if isinstance(tgt, str) else getattr(tgt, "__module__", "")
    top = module.split(".")[0]
    dists = metadata.packages_distributions().get(top, [])
    if not dists:
        return None
    try:
        return f"{dists[0]} {metadata.version(dists[0])}"
    except metadata.PackageNotFoundError:
        return None

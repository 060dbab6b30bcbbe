"""What besides its values makes a config a different experiment: the plug-in methods it names
(their distributions' versions) and the robot body files it names (their bytes). Both enter
``Config.hash()`` only where present, so a config of built-ins and shipped bodies hashes its
values alone."""

from __future__ import annotations

from typing import Any

from bullet_transfer.core import methods
from bullet_transfer.sim.bodies import find_urdf


def plugin_versions(cfg: Any) -> dict[str, str | None]:
    """``kind:name`` -> the plug-in's distribution and version, for every method of ``cfg`` that
    is not a built-in (none: an empty mapping)."""
    named = [("adapter", cfg.transfer.adapter), *(("identifier", m) for m in cfg.identification.names(comparisons=True))]
    return {f"{kind}:{name}": methods.version(kind, name) for kind, name in named
            if not methods.is_builtin(kind, name)}


def body_files(cfg: Any) -> dict[str, str]:
    """Profile name -> the fingerprint of its URDF and meshes (config/urdf_checks.py), for every
    profile that names its own body: a body edited after a run is a new config."""
    from .urdf_checks import body_fingerprint

    out = {}
    for hw in cfg.hardware:
        if hw.body is not None:
            path = find_urdf(hw.body.urdf)
            out[hw.name] = body_fingerprint(path) if path is not None else "missing"
    return out

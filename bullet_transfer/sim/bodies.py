"""Body descriptions: which URDF a robot is, which of its joints drive it, its friction.

A :class:`Body` is what the robot classes of :mod:`.robots` (one per drive kind) need to load
and drive a URDF. The two shipped robots are the two entries of :data:`DEFAULT_BODIES`; a
hardware profile that names its own body (``config/body.py``) becomes a :class:`Body` too, so
every robot goes through the same code. Pure Python: no PyBullet client is needed here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

__all__ = ["Body", "DEFAULT_BODIES", "find_urdf"]


@dataclass(frozen=True)
class Body:
    """One robot body (all lengths in m of the scaled body; None: measured from the loaded URDF)."""

    drive: str
    """holonomic (planar joints x, y, yaw on a fixed root) or differential (wheels on the ground)."""
    urdf: str
    """The URDF: an absolute path, a shipped file (``urdf/``) or a file of ``pybullet_data``."""
    planar_joints: tuple[str, str, str] = ("x_joint", "y_joint", "yaw_joint")
    """holonomic: the prismatic x, prismatic y and yaw joints."""
    left_wheels: tuple[str, ...] = ("left_wheel_joint",)
    """differential: the continuous joints of the left side (all get the left wheel speed)."""
    right_wheels: tuple[str, ...] = ("right_wheel_joint",)
    """differential: the continuous joints of the right side."""
    casters: tuple[str, ...] = ("caster_joint",)
    """differential: joints whose child links slide on the ground (they get caster_friction)."""
    wheel_radius: float | None = None
    """differential: None measures the first left wheel's collision cylinder (or sphere)."""
    track: float | None = None
    """differential: lateral distance of the left and right wheels; None: from the joint origins."""
    wheel_torque: float | None = None
    """differential: N m per wheel motor; None: each wheel joint's effort limit in the URDF."""
    start_height: float | None = None
    """Height of the root link frame at reset; None: holonomic 0, differential at rest on its wheels."""
    scale: float = 1.0
    """PyBullet's globalScaling of the URDF."""
    wheel_friction: float = 1.0
    """Lateral friction of the wheel links."""
    caster_friction: float = 0.03
    """Lateral friction of the caster links. A small sliding friction stands in for a swivel
    caster's rolling resistance (0.01-0.05 typical). Fully frictionless (0.0) lets the iterative
    solver leak the chassis' pitch load into the wheel motors: measured creep of 1.8 cm and
    0.05 rad over 10 s at a zero command; >= 0.02 removes it completely."""
    ground_friction: float = 1.0
    """Lateral friction of the ground this body drives on (PyBullet multiplies it with each link's)."""
    mass_scale: float = 1.0
    """Every link's mass (and inertia) times this: a payload, or a heavier build of the same robot."""


DEFAULT_BODIES = {
    "holonomic": Body(drive="holonomic", urdf="holonomic.urdf", left_wheels=(), right_wheels=(), casters=()),
    "differential": Body(drive="differential", urdf="differential.urdf"),
}
"""The shipped robots: the body of a profile that names none."""


def shipped_urdf_dir() -> Path:
    """Folder of the URDFs shipped with the package (``bullet_transfer.urdf``), else the
    repository's top-level ``urdf/`` (running from a source checkout)."""
    try:
        from importlib.util import find_spec

        spec = find_spec("bullet_transfer.urdf")
        if spec is not None and spec.submodule_search_locations:
            return Path(next(iter(spec.submodule_search_locations)))
    except (ImportError, ValueError):
        pass
    return Path(__file__).resolve().parents[2] / "urdf"


def find_urdf(name: str, base_dir: str | Path | None = None) -> Path | None:
    """Where URDF ``name`` is: an absolute path as it is; a relative one in ``base_dir`` (the
    config file's folder), then among the shipped URDFs, then in ``pybullet_data``. None: nowhere."""
    p = Path(name)
    if p.is_absolute():
        return p if p.is_file() else None
    candidates = [Path(base_dir) / p] if base_dir is not None else []
    candidates.append(shipped_urdf_dir() / p)
    try:
        import pybullet_data

        candidates.append(Path(pybullet_data.getDataPath()) / p)
    except ImportError:  # pragma: no cover - pybullet always ships it
        pass
    return next((c.resolve() for c in candidates if c.is_file()), None)

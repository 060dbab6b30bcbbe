"""Schema of a robot body (``hardware[i].body``) and its checks at load.

A profile without ``body`` drives its drive's shipped body (sim/bodies.py ``DEFAULT_BODIES``:
urdf/holonomic.urdf, urdf/differential.urdf); one with ``body`` names its own URDF. The URDF
is parsed and checked here with xml.etree (config/urdf_checks.py), then loaded once by PyBullet
in a scratch DIRECT client (sim/probe.py), so a body the testbed cannot drive is refused while
the config is read. The drive kind is the profile's ``drive``.
"""

from __future__ import annotations

import dataclasses
import stat
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from bullet_transfer.sim.bodies import DEFAULT_BODIES, Body, find_urdf
from bullet_transfer.sim.probe import BodyError, probe_body

from .urdf_checks import body_fingerprint, check_urdf_tree

from .identification import _rng

MAX_URDF_BYTES = 16 * 2**20
"""A URDF larger than this is refused before it is parsed (not a tuning knob)."""


@dataclass(frozen=True)
class BodyConfig:
    """A robot body from a URDF. Lengths in m of the scaled body; a length left out (null) is
    measured from the URDF when it is loaded."""

    urdf: str = field(metadata={"max_length": 4096})
    """The URDF file: a path relative to the config file, an absolute path, a shipped URDF
    (holonomic.urdf, differential.urdf) or a file inside pybullet_data (husky/husky.urdf).
    A file found beside the config is recorded by its absolute path."""
    planar_joints: tuple[str, str, str] = ("x_joint", "y_joint", "yaw_joint")
    """holonomic: the prismatic x and y joints and the yaw joint (continuous or revolute)."""
    left_wheels: tuple[str, ...] = ("left_wheel_joint",)
    """differential: the continuous wheel joints of the left side (a skid steer lists several)."""
    right_wheels: tuple[str, ...] = ("right_wheel_joint",)
    """differential: the continuous wheel joints of the right side."""
    casters: tuple[str, ...] = ("caster_joint",)
    """differential: joints whose child links slide on the ground (caster_friction); [] for none."""
    wheel_radius: float | None = field(default=None, metadata=_rng(1e-3, 10.0))
    """differential: wheel radius; null: the first left wheel's collision cylinder or sphere."""
    track: float | None = field(default=None, metadata=_rng(1e-3, 100.0))
    """differential: left-right wheel distance in the kinematics; null: from the wheel joints'
    origins. A skid steer's wheels scrub sideways as it turns, so its effective track is wider
    than its geometric one: measure it (command a yaw rate, compare the turn). pybullet_data's
    Husky turns as commanded with 1.75 (geometric 0.571; README "Your own robot")."""
    wheel_torque: float | None = field(default=None, metadata=_rng(1e-3, 1e5))
    """differential: N m per wheel motor; null: each wheel joint's effort limit in the URDF."""
    start_height: float | None = field(default=None, metadata=_rng(-10.0, 10.0))
    """Height of the URDF's root link frame at reset; null: 0 (holonomic), at rest on the
    wheels (differential)."""
    scale: float = field(default=1.0, metadata=_rng(0.01, 100.0))
    """PyBullet's globalScaling of the whole URDF."""
    wheel_friction: float = field(default=1.0, metadata=_rng(0.0, 10.0))
    """differential: lateral friction of the wheel links."""
    caster_friction: float = field(default=0.03, metadata=_rng(0.0, 10.0))
    """differential: lateral friction of the caster links (0.0 lets the shipped robot creep)."""
    ground_friction: float = field(default=1.0, metadata=_rng(0.0, 10.0))
    """Lateral friction of the ground this body drives on (multiplied with each link's)."""
    mass_scale: float = field(default=1.0, metadata=_rng(0.05, 20.0))
    """Every link's mass and inertia times this (a payload or a heavier build); 1.0 leaves the
    URDF's masses, and such a body's config dict and hash leave the key out."""


def sim_body(drive: str, body: BodyConfig | None) -> Body:
    """The sim layer's description of a profile's body (its drive's shipped one for None)."""
    if body is None:
        return DEFAULT_BODIES[drive]
    kw = {f.name: getattr(body, f.name) for f in dataclasses.fields(BodyConfig)}
    if drive == "holonomic":
        kw.update(left_wheels=(), right_wheels=(), casters=())
    return Body(drive=drive, **kw)


Fail = Callable[[str, str, str], Any]

# Joint types each role accepts (the URDF's <joint type=...>).
_ROLES = {
    "holonomic": (("planar_joints", ("prismatic",), ("prismatic",), ("continuous", "revolute")),),
    "differential": (("left_wheels", ("continuous",)), ("right_wheels", ("continuous",)), ("casters", None)),
}


def resolve_bodies(src: str, hardware: tuple, fail: Fail) -> tuple:
    """The profiles with each named body checked against its URDF (see :func:`resolve_body`)."""
    return tuple(hw if hw.body is None else dataclasses.replace(
        hw, body=resolve_body(src, f"hardware[{i}].body", hw.name, hw.drive, hw.body, fail))
        for i, hw in enumerate(hardware))


def resolve_body(src: str, key: str, profile: str, drive: str, body: BodyConfig, fail: Fail) -> BodyConfig:
    """Check ``body`` against its URDF (``fail(src, key, message)`` raises); returns it with a
    URDF found beside the config file recorded by its absolute path."""
    base = Path(src).parent if Path(src).is_file() else None
    path = find_urdf(body.urdf, base)
    where = f"profile {profile!r}"
    if path is None:
        odd = _not_a_file(body.urdf, base)
        fail(src, f"{key}.urdf", f"{where}: URDF {body.urdf!r} " + (f"is {odd}, not a regular file" if odd else
                                 "not found (looked beside the config, among the shipped URDFs and in pybullet_data)"))
    root = _urdf_root(src, f"{key}.urdf", where, path, fail)
    check_urdf_tree(root, path, lambda msg: fail(src, f"{key}.urdf", f"{where}: {msg}"))
    joints = _urdf_joints(root)
    for role, *types in _ROLES[drive]:
        names = getattr(body, role)
        if role in ("left_wheels", "right_wheels") and not names:
            fail(src, f"{key}.{role}", f"{where}: at least one wheel joint is required")
        for j, name in enumerate(names):
            allowed = types[j] if len(types) > 1 else types[0]
            _check_joint(src, f"{key}.{role}[{j}]", where, path, joints, name, allowed, fail)
            if role != "casters" and drive == "differential" and body.wheel_torque is None \
                    and not joints[name][1] > 0:
                fail(src, f"{key}.{role}[{j}]", f"{where}: wheel joint {name!r} has no effort limit in "
                                                f"{path.name}; set {key}.wheel_torque")
    absolute = Path(body.urdf).is_absolute() or base is None or not (base / body.urdf).is_file()
    resolved = body if absolute else dataclasses.replace(body, urdf=str(path))
    try:  # PyBullet loads it once, as a run would, before anything is trained
        probe_body(sim_body(drive, resolved), body_fingerprint(path))
    except BodyError as exc:
        fail(src, f"{key}.urdf", f"{where}: {path.name}: {exc}")
    return resolved


def _not_a_file(name: str, base: Path | None) -> str | None:
    """What a URDF path that exists but is not a regular file is (None: it does not exist)."""
    for p in ([base / name] if base is not None and not Path(name).is_absolute() else []) + [Path(name)]:
        try:
            mode = p.stat().st_mode
        except OSError:
            continue
        return "a directory" if stat.S_ISDIR(mode) else "a FIFO" if stat.S_ISFIFO(mode) else "a device or socket"
    return None


def _check_joint(src, key, where, path, joints, name, allowed, fail) -> None:
    if name not in joints:
        known = sorted(joints)
        fail(src, key, f"{where}: joint {name!r} is not in {path.name} (its joints: "
                       f"{known[:12]}{' ...' if len(known) > 12 else ''})")
    if allowed is not None and joints[name][0] not in allowed:
        fail(src, key, f"{where}: joint {name!r} of {path.name} is {joints[name][0]}; "
                       f"this role needs {' or '.join(allowed)}")


def _urdf_root(src: str, key: str, where: str, path: Path, fail: Fail) -> ET.Element:
    """The parsed URDF (one line, naming the file, for one that is too large, unreadable or not XML)."""
    try:
        size = path.stat().st_size
    except OSError as exc:
        fail(src, key, f"{where}: cannot read {path} ({exc})")
    if size > MAX_URDF_BYTES:
        fail(src, key, f"{where}: {path} is larger than {MAX_URDF_BYTES // 2**20} MiB; not a URDF")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        fail(src, key, f"{where}: {path} is not valid XML ({exc})")
    except (OSError, ValueError) as exc:
        fail(src, key, f"{where}: cannot read {path} ({exc})")
    if root.tag != "robot":
        fail(src, key, f"{where}: {path} is not a URDF (its root element is <{root.tag}>, not <robot>)")
    return root


def _urdf_joints(root: ET.Element) -> dict[str, tuple[str, float]]:
    """``{joint name: (type, effort limit or 0)}`` of a parsed URDF."""
    joints = {}
    for j in root.findall("joint"):  # not a <transmission>'s <joint name=...> reference
        if j.get("name") is None or j.get("type") is None:
            continue
        limit = j.find("limit")
        try:
            effort = float(limit.get("effort", 0.0)) if limit is not None else 0.0
        except ValueError:
            effort = 0.0
        joints[j.get("name")] = (j.get("type"), effort)
    return joints

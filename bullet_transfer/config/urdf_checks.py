"""What a URDF must be before PyBullet may load it, and a fingerprint of its files for the
config hash. Parsed with xml.etree (no PyBullet client); config/body.py then loads the body
once in a scratch DIRECT client (sim/probe.py) and checks what PyBullet measured.

Refused with one line each (a hostile or careless file, found by trying them):
- meshes that are not regular files (a FIFO, /dev/zero: PyBullet would read forever), missing
  or over ``MAX_MESH_BYTES``;
- more than ``MAX_LINKS`` links, not exactly one root link, a joint whose parent or child
  link does not exist;
- a non-finite number anywhere PyBullet reads one (origins, axes, limits, inertia, geometry);
- a link mass <= 0 or above ``MAX_MASS``, negative or non-finite inertia, a zero joint axis,
  a geometry size <= 0.
"""

from __future__ import annotations

import hashlib
import math
import os
import stat
import xml.etree.ElementTree as ET
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable

MAX_LINKS = 256
"""Links of one URDF (the shipped robots have 4-5, pybullet_data's Husky 10); not a tuning knob."""
MAX_MESH_BYTES = 64 * 2**20
"""One mesh file; larger is refused before PyBullet reads it."""
MAX_MASS = 1e5
"""kg of one link."""

Fail = Callable[[str], Any]  # raises with a message about the URDF

# Numeric attributes PyBullet reads: element path -> attribute -> how many numbers.
_NUMBERS = {"origin": {"xyz": 3, "rpy": 3}, "axis": {"xyz": 3}, "mass": {"value": 1},
            "inertia": {k: 1 for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")},
            "limit": {"effort": 1, "velocity": 1, "lower": 1, "upper": 1},
            "cylinder": {"radius": 1, "length": 1}, "sphere": {"radius": 1}, "box": {"size": 3},
            "mesh": {"scale": 3}, "dynamics": {"damping": 1, "friction": 1}}


def _numbers(text: str, count: int) -> list[float] | None:
    try:
        values = [float(v) for v in text.split()]
    except ValueError:
        return None
    return values if len(values) == count else None


def mesh_path(filename: str, urdf: Path) -> Path:
    """Where a <mesh filename> points: ``package://pkg/...`` and relative names beside the URDF."""
    name = filename[len("package://"):].split("/", 1)[-1] if filename.startswith("package://") else filename
    name = name[len("file://"):] if name.startswith("file://") else name
    p = Path(name)
    return p if p.is_absolute() else urdf.parent / p


def check_urdf_tree(root: ET.Element, path: Path, fail: Fail) -> None:
    """The checks of the module docstring on a parsed URDF ``root`` (``fail(message)`` raises)."""
    links = [lk.get("name") for lk in root.findall("link")]
    if len(links) > MAX_LINKS:
        fail(f"{path.name} has {len(links)} links; at most {MAX_LINKS} allowed")
    joints = root.findall("joint")
    children = set()
    for j in joints:
        for end in ("parent", "child"):
            el = j.find(end)
            name = None if el is None else el.get("link")
            if name not in links:
                fail(f"joint {j.get('name')!r} of {path.name}: its {end} link {name!r} does not exist")
        children.add(j.find("child").get("link"))
    roots = [lk for lk in links if lk not in children]
    if len(roots) != 1:
        fail(f"{path.name} must have exactly one root link (a link no joint has as its child); it has "
             f"{len(roots)}: {roots[:6]}")
    for el in root.iter():
        for attr, count in _NUMBERS.get(el.tag, {}).items():
            text = el.get(attr)
            if text is None:
                continue
            values = _numbers(text, count)
            if values is None:  # not numbers at all (a xacro leftover in pybullet_data's Husky): PyBullet's call
                continue
            if not all(math.isfinite(v) for v in values):
                fail(f"{path.name}: <{el.tag} {attr}={text[:40]!r}> must be {count} finite number(s)")
            _check_value(el.tag, attr, values, path, fail)
    for j in joints:
        axis = j.find("axis")
        if axis is not None and j.get("type") in ("revolute", "continuous", "prismatic"):
            v = _numbers(axis.get("xyz", "1 0 0"), 3) or [0.0]
            if math.hypot(*v) < 1e-9:
                fail(f"joint {j.get('name')!r} of {path.name}: its axis is zero")
    for mesh in root.iter("mesh"):
        _check_mesh(mesh.get("filename", ""), path, fail)


def _check_value(tag: str, attr: str, values: list[float], path: Path, fail: Fail) -> None:
    v = values[0]
    if tag == "mass" and not 0.0 < v <= MAX_MASS:
        fail(f"{path.name}: link mass {v:g} is out of range; allowed (0, {MAX_MASS:g}] kg")
    if tag == "inertia" and attr in ("ixx", "iyy", "izz") and not 0.0 <= v <= MAX_MASS * 1e4:
        fail(f"{path.name}: inertia {attr}={v:g} is out of range; allowed [0, {MAX_MASS * 1e4:g}]")
    if tag in ("cylinder", "sphere", "box") and not all(0.0 < x <= 1e3 for x in values):
        fail(f"{path.name}: <{tag} {attr}> {values} must be > 0 and at most 1000 m")
    if tag == "limit" and attr in ("effort", "velocity") and v < 0:
        fail(f"{path.name}: joint limit {attr}={v:g} must be >= 0")


def _check_mesh(filename: str, urdf: Path, fail: Fail) -> None:
    p = mesh_path(filename, urdf)
    try:
        st = os.stat(p)  # follows a symlink: what PyBullet would open
    except OSError:
        fail(f"{urdf.name}: mesh {filename[:200]!r} not found (looked at {p})")
    if not stat.S_ISREG(st.st_mode):
        fail(f"{urdf.name}: mesh {filename[:200]!r} is not a regular file")
    if st.st_size > MAX_MESH_BYTES:
        fail(f"{urdf.name}: mesh {filename[:200]!r} is larger than {MAX_MESH_BYTES // 2**20} MiB")


def body_fingerprint(path: str | Path) -> str:
    """A digest of a URDF's bytes and of every mesh it names (their bytes): a body edited after a
    run makes a new config hash. Memoised per (file, size, mtime)."""
    p = Path(path)
    st = p.stat()
    return _fingerprint(str(p), st.st_size, st.st_mtime_ns)


@lru_cache(maxsize=64)
def _fingerprint(path: str, size: int, mtime_ns: int) -> str:
    p = Path(path)
    data = p.read_bytes()
    h = hashlib.sha256(data)
    try:
        root = ET.fromstring(data)
    except ET.ParseError:
        return h.hexdigest()[:16]
    for name in sorted({m.get("filename", "") for m in root.iter("mesh")}):
        mp = mesh_path(name, p)
        h.update(name.encode())
        if mp.is_file():
            h.update(hashlib.sha256(mp.read_bytes()).digest())
    return h.hexdigest()[:16]

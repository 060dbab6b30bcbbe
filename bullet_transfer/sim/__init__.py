"""Physics layer: PyBullet robots and a batched world."""

import os
import sys


def _import_pybullet_quietly() -> None:
    """PyBullet's C module prints its build time to stderr when first imported; that line
    would precede every CLI message. Import it once with fd 2 pointed at /dev/null."""
    if "pybullet" in sys.modules:
        return
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            import pybullet  # noqa: F401
    finally:
        os.dup2(saved, 2)
        os.close(saved)


_import_pybullet_quietly()

from .robots import DifferentialRobot, HolonomicRobot, joint_name_map, urdf_path
from .world import DEFAULT_PHYSICS, BatchedWorld

__all__ = [
    "BatchedWorld",
    "DEFAULT_PHYSICS",
    "DifferentialRobot",
    "HolonomicRobot",
    "joint_name_map",
    "urdf_path",
]

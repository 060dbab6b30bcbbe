"""Physics layer: PyBullet robots and a batched world."""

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

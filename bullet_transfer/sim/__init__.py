"""Physics layer: PyBullet robots and a batched world. Imports no other project module."""

from .client import direct_client
from .robots import DifferentialRobot, HolonomicRobot, joint_name_map, urdf_path
from .world import BatchedWorld

__all__ = ["BatchedWorld", "DifferentialRobot", "HolonomicRobot", "direct_client", "joint_name_map", "urdf_path"]

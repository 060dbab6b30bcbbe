"""Physics layer: body descriptions, PyBullet robots and a batched world. Imports no other project module."""

from .bodies import DEFAULT_BODIES, Body, find_urdf
from .client import direct_client
from .robots import DifferentialRobot, HolonomicRobot, joint_name_map, urdf_path
from .world import BatchedWorld

__all__ = ["BatchedWorld", "Body", "DEFAULT_BODIES", "DifferentialRobot", "HolonomicRobot", "direct_client",
           "find_urdf", "joint_name_map", "urdf_path"]

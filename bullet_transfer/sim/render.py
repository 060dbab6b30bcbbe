"""Top-down frames of a PyBullet world, rendered by TinyRenderer (on the CPU: works in DIRECT
mode, no display, no OpenGL).

Nothing here touches the physics: goal markers are visual-only bodies (a visual shape, no
collision shape, no mass), tinting changes only visual colours, and the camera reads the
state as it is. A world that never renders never gets a marker, so its numbers are those of a
run without rendering, bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pybullet

__all__ = ["GOAL_RGBA", "ROBOT_RGBA", "TopDownScene", "add_marker", "place_marker", "render_top_down", "tint", "view_of"]

GOAL_RGBA = (0.85, 0.15, 0.15, 1.0)
ROBOT_RGBA = (0.15, 0.15, 0.2, 1.0)
# Camera height above the ground (m): far above a field of a few metres, so the perspective
# is nearly orthographic (TinyRenderer draws nothing through an orthographic matrix).
_CAMERA_HEIGHT = 50.0
_DEPTH = 10.0  # near / far planes this far either side of the ground
_PARKED = (1.0e3, 1.0e3)  # where an unused marker waits, far outside any view
_MARKER_HEIGHT = 0.004  # a flat disc just above the ground


def render_top_down(client, center: Sequence[float], extent: float, width: int, height: int) -> np.ndarray:
    """A (height, width, 3) uint8 frame looking straight down at ``center`` (x, y), +x to the
    right and +y up, showing ``extent`` metres either side of it across the width."""
    width, height = int(width), int(height)
    if width < 1 or height < 1 or not extent > 0:
        raise ValueError(f"frame size must be positive and extent > 0, got {width}x{height}, {extent}")
    cx, cy = float(center[0]), float(center[1])
    view = client.computeViewMatrix([cx, cy, _CAMERA_HEIGHT], [cx, cy, 0.0], [0.0, 1.0, 0.0])
    half_y = float(extent) * height / width
    fov = math.degrees(2.0 * math.atan(half_y / _CAMERA_HEIGHT))
    proj = client.computeProjectionMatrixFOV(fov, width / height, _CAMERA_HEIGHT - _DEPTH, _CAMERA_HEIGHT + _DEPTH)
    _, _, rgba, _, _ = client.getCameraImage(width, height, view, proj, shadow=0,
                                             renderer=pybullet.ER_TINY_RENDERER,
                                             flags=pybullet.ER_NO_SEGMENTATION_MASK)
    return np.ascontiguousarray(np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3])


def add_marker(client, radius: float, rgba: Sequence[float] = GOAL_RGBA) -> int:
    """A visual-only flat disc of ``radius`` (no collision shape, no mass), parked out of view."""
    shape = client.createVisualShape(pybullet.GEOM_CYLINDER, radius=float(radius), length=2 * _MARKER_HEIGHT,
                                     rgbaColor=list(rgba))
    return client.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=shape,
                                  basePosition=[*_PARKED, _MARKER_HEIGHT])


def place_marker(client, body: int, xy: Sequence[float] | None) -> None:
    """Move a marker to ``xy`` on the ground (None: out of view)."""
    x, y = _PARKED if xy is None else (float(xy[0]), float(xy[1]))
    client.resetBasePositionAndOrientation(body, [x, y, _MARKER_HEIGHT], [0.0, 0.0, 0.0, 1.0])


def tint(client, body: int, rgba: Sequence[float]) -> None:
    """Colour every visual of ``body`` (visual only: the dynamics do not change)."""
    for link in range(-1, client.getNumJoints(body)):
        client.changeVisualShape(body, link, rgbaColor=list(rgba))


class TopDownScene:
    """A fixed top-down camera over one client, with goal markers (one per (radius, colour),
    made on first use and parked out of view while unused)."""

    def __init__(self, client, center: Sequence[float], extent: float, width: int = 160, height: int = 160):
        self.client, self.center, self.extent = client, (float(center[0]), float(center[1])), float(extent)
        self.width, self.height = int(width), int(height)
        self._markers: dict[tuple, list[int]] = {}

    def set_goals(self, goals: Sequence[tuple[Sequence[float], float, Sequence[float]]]) -> None:
        """Show exactly these goals: (x, y), radius, rgba each."""
        used: dict[tuple, int] = {}
        for xy, radius, rgba in goals:
            key = (round(float(radius), 9), tuple(float(c) for c in rgba))
            pool = self._markers.setdefault(key, [])
            k = used.get(key, 0)
            if k == len(pool):
                pool.append(add_marker(self.client, radius, rgba))
            place_marker(self.client, pool[k], xy)
            used[key] = k + 1
        for key, pool in self._markers.items():
            for body in pool[used.get(key, 0):]:
                place_marker(self.client, body, None)

    def frame(self) -> np.ndarray:
        return render_top_down(self.client, self.center, self.extent, self.width, self.height)


def view_of(points: Sequence[Sequence[float]], margin: float) -> tuple[tuple[float, float], float]:
    """(center, extent) of a square view holding every (x, y) of ``points`` with ``margin``."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    lo, hi = p.min(axis=0), p.max(axis=0)
    center = (lo + hi) / 2.0
    return (float(center[0]), float(center[1])), float(max(hi - lo) / 2.0 + margin)

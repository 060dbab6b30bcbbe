"""Where a new robot lies relative to its grid's pretrained hardware: interpolation or extrapolation.

CARL's split, for hardware: a robot is **interpolation** when its drive and body are among the
pretrained profiles and every hardware value lies within what the pretrained profiles of that
drive and body span (its sensor bias inside their convex hull, every other value within their
[min, max]); otherwise **extrapolation**, with the reasons listed. A value every pretrained
profile shares (noise 0.5 I, no latency) has a zero-width range: any other value of it is
extrapolation. The suite states each scenario's split and the loader checks it with
:func:`split_of`, so a scenario cannot claim to interpolate what the grid never varied.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from bullet_transfer.config import BodyConfig, HardwareProfile
from bullet_transfer.sim.bodies import DEFAULT_BODIES

SPLITS = ("interpolation", "extrapolation")
_EPS = 1e-9
_BODY_DEFAULTS = BodyConfig(urdf="-")


def _body_value(name: str) -> Callable[[HardwareProfile], float]:
    return lambda p: float(getattr(p.body or _BODY_DEFAULTS, name))


FEATURES: dict[str, Callable[[HardwareProfile], float]] = {
    "sensor.covariance[0][0]": lambda p: float(p.sensor.covariance[0][0]),
    "sensor.covariance[0][1]": lambda p: float(p.sensor.covariance[0][1]),
    "sensor.covariance[1][1]": lambda p: float(p.sensor.covariance[1][1]),
    "sensor.heading_bias": lambda p: float(p.sensor.heading_bias),
    "sensor.heading_std": lambda p: float(p.sensor.heading_std),
    "sensor.scale_error": lambda p: float(p.sensor.scale_error),
    "sensor.drift_std": lambda p: float(p.sensor.drift_std),
    "sensor.dropout": lambda p: float(p.sensor.dropout),
    "sensor.latency": lambda p: float(p.sensor.latency),
    "actuator.max_speed": lambda p: float(p.actuator.max_speed),
    "actuator.max_turn_rate": lambda p: float(p.actuator.max_turn_rate) if p.drive == "differential" else 0.0,
    "actuator.gain": lambda p: float(p.actuator.gain),
    "actuator.speed_jitter": lambda p: float(p.actuator.speed_jitter),
    "actuator.turn_jitter": lambda p: float(p.actuator.turn_jitter),
    "body.mass_scale": _body_value("mass_scale"),
    "body.ground_friction": _body_value("ground_friction"),
    "body.wheel_friction": lambda p: _body_value("wheel_friction")(p) if p.drive == "differential" else 0.0,
}
"""Every numeric hardware value a scenario may vary, by its config key (the bias is 2-D: hull)."""


def body_key(p: HardwareProfile) -> str:
    """Which body a profile drives: its URDF (the drive's shipped one without ``body``)."""
    return p.body.urdf if p.body is not None else DEFAULT_BODIES[p.drive].urdf


def _cross(o, a, b) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def in_hull(point: Sequence[float], points: Sequence[Sequence[float]]) -> bool:
    """Whether a 2-D point lies in the convex hull of ``points`` (edges included)."""
    pts = sorted({(float(x), float(y)) for x, y in points})
    q = (float(point[0]), float(point[1]))
    if len(pts) == 1:
        return abs(q[0] - pts[0][0]) < _EPS and abs(q[1] - pts[0][1]) < _EPS
    lower: list = []
    for p in pts:  # Andrew's monotone chain
        while len(lower) >= 2 and _cross(lower[-2], lower[-1], p) <= _EPS:
            lower.pop()
        lower.append(p)
    upper: list = []
    for p in reversed(pts):
        while len(upper) >= 2 and _cross(upper[-2], upper[-1], p) <= _EPS:
            upper.pop()
        upper.append(p)
    hull = lower[:-1] + upper[:-1]
    if len(hull) == 2:  # collinear: on the segment
        a, b = hull
        within = min(a[0], b[0]) - _EPS <= q[0] <= max(a[0], b[0]) + _EPS and \
            min(a[1], b[1]) - _EPS <= q[1] <= max(a[1], b[1]) + _EPS
        return abs(_cross(a, b, q)) < _EPS and within
    return all(_cross(hull[i], hull[(i + 1) % len(hull)], q) >= -_EPS for i in range(len(hull)))


def split_of(profile: HardwareProfile, pretrained: Sequence[HardwareProfile]) -> tuple[str, list[str]]:
    """(split, reasons): the reasons name every value outside what the grid spans."""
    reasons: list[str] = []
    ref = [p for p in pretrained if p.drive == profile.drive]
    if not ref:
        return "extrapolation", [f"drive {profile.drive!r} is not in the grid"]
    same_body = [p for p in ref if body_key(p) == body_key(profile)]
    if not same_body:
        reasons.append(f"body {body_key(profile)!r} is not in the grid")
    else:
        ref = same_body
    if not in_hull(profile.sensor.bias, [p.sensor.bias for p in ref]):
        reasons.append(f"sensor.bias {list(profile.sensor.bias)} is outside the pretrained biases' hull")
    for key, value in FEATURES.items():
        lo, hi = min(value(p) for p in ref), max(value(p) for p in ref)
        v = value(profile)
        if not lo - _EPS <= v <= hi + _EPS:
            span = f"{lo:g}" if lo == hi else f"[{lo:g}, {hi:g}]"
            reasons.append(f"{key} {v:g} is outside the grid's {span}")
    return ("extrapolation" if reasons else "interpolation"), reasons

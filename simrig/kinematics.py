"""Ground-truth kinematics of the rig's arm, for tests, benchmarks and the calibrated baseline.

The daemon's controller never uses this: it learns its mappings. Joint angles
follow the RAPL-II convention documented in docs/protocols/crsplus.md: waist
about the vertical (0 forward, CCW positive), shoulder elevation from the
horizontal, elbow and wrist pitch relative to the previous link.
"""

from __future__ import annotations

import math

import numpy as np

from simrig.scene import ArmBuild

GRASP_POINT_FROM_WRIST_MM = 150.0  # the middle of the finger pads


class Unreachable(ValueError):
    """No posture puts the grasp point there."""


def world_to_arm(point_mm: np.ndarray, platform_pose: tuple[float, float, float], arm: ArmBuild) -> np.ndarray:
    """A world point in the arm's frame: origin on the waist axis at shoulder height."""
    x, y, heading = platform_pose
    c, s = math.cos(heading), math.sin(heading)
    dx, dy = point_mm[0] - x, point_mm[1] - y
    px, py = c * dx + s * dy, -s * dx + c * dy
    return np.array([px - arm.waist_x_mm, py, point_mm[2] - arm.shoulder_height_mm])


def grasp_posture(point_arm_mm: np.ndarray, arm: ArmBuild, reach_mm: float = GRASP_POINT_FROM_WRIST_MM,
                  wrist_roll_deg: float = 0.0) -> list[float]:
    """Joint angles (deg) that put the grasp point at a point, gripper pointing down, elbow up."""
    dx, dy, dz = (float(v) for v in point_arm_mm)
    waist = math.degrees(math.atan2(dy, dx))
    rw = math.hypot(dx, dy)
    dz = dz + reach_mm
    a, b = arm.upper_arm_mm, arm.forearm_mm
    d2 = rw * rw + dz * dz
    cos_e = (d2 - a * a - b * b) / (2 * a * b)
    if not -1.0 <= cos_e <= 1.0:
        raise Unreachable(f"point {point_arm_mm.tolist()} is out of the arm's reach")
    elbow = -math.acos(cos_e)
    shoulder = math.atan2(dz, rw) + math.atan2(b * math.sin(-elbow), a + b * math.cos(elbow))
    shoulder_deg, elbow_deg = math.degrees(shoulder), math.degrees(elbow)
    return [waist, shoulder_deg, elbow_deg, -90.0 - (shoulder_deg + elbow_deg), wrist_roll_deg]


def grasp_point_arm_mm(joints_deg: list[float], arm: ArmBuild,
                       reach_mm: float = GRASP_POINT_FROM_WRIST_MM) -> np.ndarray:
    """Forward kinematics of the grasp point in the arm frame."""
    w, s, e, pitch = (math.radians(v) for v in joints_deg[:4])
    r = arm.upper_arm_mm * math.cos(s) + arm.forearm_mm * math.cos(s + e) + reach_mm * math.cos(s + e + pitch)
    z = arm.upper_arm_mm * math.sin(s) + arm.forearm_mm * math.sin(s + e) + reach_mm * math.sin(s + e + pitch)
    return np.array([r * math.cos(w), r * math.sin(w), z])


__all__ = ["Unreachable", "grasp_point_arm_mm", "grasp_posture", "world_to_arm"]

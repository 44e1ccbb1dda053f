"""The rig's build written out as a calibration for ``bench.baselines.Calibration``.

``calibration_of(scene)`` is what a user would measure by hand on the real robot, but
exact: both cameras' intrinsics, distortion and pose on the platform as
``simrig.camera_model`` images them, and the arm's geometry as ``simrig.world`` builds it.
Only the calibrated baseline reacher uses it; the learned controller is never given it.

Conventions carried over from ``camera_model`` (and checked by tests/test_baselines.py):
the principal point is the image centre in OpenCV pixel coordinates
(``width / 2 - 0.5``); the renderer's own half-pixel offset is corrected inside the rig
(``CameraModel.distortion_maps``), so it is not part of the calibration; ``k1`` is the
radial coefficient in normalised coordinates, 0 when the scene turns lens distortion off;
the pose is read off the camera's rotation matrix, so a camera turned on its mount
(``Rig.rotate_camera``) or a changed lens is written out as it now is when its
``CameraModel`` is passed in.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from simrig.camera_model import CameraModel
from simrig.kinematics import GRASP_POINT_FROM_WRIST_MM
from simrig.scene import ArmBuild, Scene

log = logging.getLogger(__name__)

SIDES = ("left", "right")
# The grasp point sits this far short of the finger tips: the middle of the finger pads
# (simrig.world.PAD_LENGTH_MM / 2; the world module is not imported here because it needs PyBullet).
_GRASP_SHORT_OF_TIP_MM = ArmBuild().wrist_to_tip_mm - GRASP_POINT_FROM_WRIST_MM


def camera_pose_angles(rotation: np.ndarray) -> tuple[float, float, float]:
    """(yaw, tilt down, roll) in degrees of a camera -> platform rotation, in the calibration's
    convention: rotation = M(yaw, tilt) @ Rz(roll) with M the level camera's axes."""
    forward = rotation[:, 2]
    yaw = math.degrees(math.atan2(forward[1], forward[0]))
    tilt = math.degrees(math.asin(max(-1.0, min(1.0, -forward[2]))))
    level_right = np.cross(forward, [0.0, 0.0, 1.0])
    level_right /= np.linalg.norm(level_right)
    level_down = np.cross(forward, level_right)
    right = rotation[:, 0]
    roll = math.degrees(math.atan2(float(right @ level_down), float(right @ level_right)))
    return yaw, tilt, roll


def camera_calibration(camera: CameraModel) -> dict[str, Any]:
    """One camera's table: intrinsics, distortion and pose as this model images them now."""
    yaw, tilt, roll = camera_pose_angles(camera.rotation_platform())
    cx, cy = camera.principal_point
    return {
        "width": int(camera.width),
        "height": int(camera.height),
        "focal_px": float(camera.focal_px),
        "cx": float(cx),
        "cy": float(cy),
        "k1": float(camera.k1),
        "position_mm": [float(v) for v in camera.position_platform_mm()],
        "yaw_deg": yaw,
        "tilt_down_deg": tilt,
        "roll_deg": roll,
    }


def calibration_of(scene: Scene, cameras: Mapping[str, CameraModel] | None = None) -> dict[str, Any]:
    """The scene's exact build as a calibration dict (mm, degrees, pixels).

    ``cameras`` (e.g. ``rig.world.cameras``) writes out those camera models, perturbations
    included, instead of the scene's unperturbed build: a re-measured calibration.
    """
    models = cameras if cameras is not None else {
        side: CameraModel(scene.cameras, side, distortion=scene.realism.lens_distortion) for side in SIDES
    }
    log.debug("calibration of the scene (seed %d) with %s cameras", scene.seed,
              "the given" if cameras is not None else "its unperturbed")
    arm = scene.arm
    result: dict[str, Any] = {side: camera_calibration(models[side]) for side in SIDES}
    result["arm"] = {
        "waist_x_mm": float(arm.waist_x_mm),
        "waist_y_mm": 0.0,  # the URDF puts the waist on the platform's centre line
        "shoulder_height_mm": float(arm.shoulder_height_mm),
        "upper_arm_mm": float(arm.upper_arm_mm),
        "forearm_mm": float(arm.forearm_mm),
        "grasp_from_wrist_mm": float(arm.wrist_to_tip_mm - _GRASP_SHORT_OF_TIP_MM),
    }
    return result


__all__ = ["calibration_of", "camera_calibration", "camera_pose_angles"]

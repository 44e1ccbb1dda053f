"""The rig's pinhole-plus-distortion camera model, shared by the renderer and the ground truth.

Image coordinates follow OpenCV: the centre of pixel (0, 0) is (0, 0), u to the
right, v down. A camera frame has x right, y down, z along the optical axis.
Radial distortion is one coefficient ``k1`` in normalised coordinates
(x_d = x_u (1 + k1 r_u^2)); rendering undistorts by a precomputed remap so that
``project`` and the rendered pixels agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TypeGuard

import cv2
import numpy as np

from simrig.scene import CameraBuild


def rot_x(deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z_rad(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@dataclass
class CameraPerturbation:
    rot_x_deg: float = 0.0  # about the camera's own x axis (tilt)
    rot_y_deg: float = 0.0  # about the camera's own y axis (pan)
    hfov_deg: float | None = None  # a changed lens
    moved_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the mount moved, in the platform's frame


class CameraModel:
    """One of the two cameras: mount on the platform, intrinsics, distortion, perturbations."""

    def __init__(self, build: CameraBuild, side: str, distortion: bool = True) -> None:
        if side not in ("left", "right"):
            raise ValueError(f"camera side must be left or right, got {side!r}")
        self.build = build
        self.side = side
        self.distortion = distortion
        self.perturbation = CameraPerturbation()
        self.width, self.height = build.width, build.height
        self._maps: tuple[np.ndarray, np.ndarray] | None = None
        self._maps_key: tuple | None = None

    # -- geometry --------------------------------------------------------
    @property
    def hfov_deg(self) -> float:
        return self.perturbation.hfov_deg or self.build.hfov_deg

    @property
    def focal_px(self) -> float:
        return (self.width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def principal_point(self) -> tuple[float, float]:
        return self.width / 2.0 - 0.5, self.height / 2.0 - 0.5

    @property
    def k1(self) -> float:
        return self.build.distortion_k1 if self.distortion else 0.0

    def position_platform_mm(self) -> np.ndarray:
        y = self.build.baseline_mm / 2.0 * (1.0 if self.side == "left" else -1.0)
        return np.array([self.build.baseline_x_mm, y, self.build.height_mm]) + np.asarray(self.perturbation.moved_mm)

    def rotation_platform(self) -> np.ndarray:
        """Columns: the camera's x (right), y (down), z (forward) axes in the platform frame."""
        inward = 90.0 - self.build.vergence_deg
        yaw = math.radians(-inward if self.side == "left" else inward)
        tilt = math.radians(self.build.tilt_down_deg)
        forward = np.array([math.cos(tilt) * math.cos(yaw), math.cos(tilt) * math.sin(yaw), -math.sin(tilt)])
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        mount = np.column_stack([right, down, forward])
        return mount @ rot_x(self.perturbation.rot_x_deg) @ rot_y(self.perturbation.rot_y_deg)

    def pose_world(self, platform_pose: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
        """(position mm, rotation camera->world) for a platform pose (x mm, y mm, heading rad)."""
        x, y, heading = platform_pose
        rz = rot_z_rad(heading)
        position = rz @ self.position_platform_mm() + np.array([x, y, 0.0])
        return position, rz @ self.rotation_platform()

    # -- projection ---------------------------------------------------------
    def project(self, point_world_mm: np.ndarray, platform_pose: tuple[float, float, float],
                distorted: bool = True) -> tuple[float, float] | None:
        """Pixel coordinates of a world point, or None if it is behind the camera."""
        position, rotation = self.pose_world(platform_pose)
        cam = rotation.T @ (np.asarray(point_world_mm, dtype=float) - position)
        if cam[2] <= 1.0:
            return None
        xn, yn = cam[0] / cam[2], cam[1] / cam[2]
        r2 = xn * xn + yn * yn
        if self.k1 < 0 and r2 > 1.0 / (-3.0 * self.k1):
            return None  # beyond the radius where a barrel model folds back: not imaged
        if distorted:
            scale = 1.0 + self.k1 * r2
            xn, yn = xn * scale, yn * scale
        cx, cy = self.principal_point
        return cx + self.focal_px * xn, cy + self.focal_px * yn

    def in_image(self, uv: tuple[float, float] | None, margin: float = 0.0) -> TypeGuard[tuple[float, float]]:
        if uv is None:
            return False
        u, v = uv
        return -0.5 + margin <= u <= self.width - 0.5 - margin and -0.5 + margin <= v <= self.height - 0.5 - margin

    # -- rendering helpers -------------------------------------------------------
    def vertical_fov_deg(self) -> float:
        return math.degrees(2.0 * math.atan((self.height / 2.0) / self.focal_px))

    def distortion_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """For each output (distorted) pixel, where to sample PyBullet's undistorted render."""
        key = (self.width, self.height, self.focal_px, self.k1)
        if self._maps is None or self._maps_key != key:
            cx, cy = self.principal_point
            f = self.focal_px
            u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
            xd, yd = (u - cx) / f, (v - cy) / f
            xu, yu = xd.copy(), yd.copy()
            for _ in range(8):  # fixed point of x_u = x_d / (1 + k1 r_u^2)
                scale = 1.0 + self.k1 * (xu * xu + yu * yu)
                xu, yu = xd / scale, yd / scale
            # PyBullet's software renderer samples pixel corners with GL's upward y: its content sits
            # half a pixel right of and above the pinhole model, so sample half a pixel over.
            self._maps = ((cx + f * xu + 0.5).astype(np.float32), (cy + f * yu - 0.5).astype(np.float32))
            self._maps_key = key
        return self._maps

    def apply_lens(self, image: np.ndarray) -> np.ndarray:
        """The render as this camera images it: distortion and the renderer's half-pixel offset."""
        map_x, map_y = self.distortion_maps()
        return cv2.remap(image, map_x, map_y, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

"""Scenes and the robot's physical build: table pose, target position, robot start pose,
realism knobs, and the dimensions of the platform, arm and cameras.

A scene comes from a seed (``Scene.from_seed``) or a TOML file
(``Scene.from_file``); every key of the file is optional and an unknown key
is an error naming it. Units: millimetres and degrees in files, world frame
with x/y on the floor and z up.
"""

from __future__ import annotations

import math
import random
import tomllib
from dataclasses import asdict, dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any

from simrig import SimrigError


class SceneError(SimrigError, ValueError):
    """A scene file or value is invalid; the message names the key."""


@dataclass
class CameraBuild:
    """Both cameras, in the platform frame (x forward, y left, z up, mm / deg).

    Defaults are the paper's: 600 mm baseline, optical axes at 73.6 deg to the
    baseline (converging 1019 mm ahead), ~30 deg horizontal field of view, 256
    columns. The baseline sits 400 mm behind the arm's waist axis.
    """

    baseline_mm: float = 600.0
    vergence_deg: float = 73.6
    baseline_x_mm: float = -200.0
    height_mm: float = 950.0
    tilt_down_deg: float = 18.0
    hfov_deg: float = 30.0
    width: int = 256
    height: int = 240
    distortion_k1: float = -0.15  # radial, in normalised image coordinates
    # Sensor noise per pixel and channel: variance read_noise_var + shot_noise_gain * I (I the
    # pixel's grey level): read noise plus photon shot noise, a webcam's order of magnitude.
    read_noise_var: float = 2.25  # grey levels^2 (sigma 1.5 in the dark)
    shot_noise_gain: float = 0.03  # grey levels^2 per grey level (sigma 2.9 at 200)


@dataclass
class ArmBuild:
    """CRS Plus on the platform (paper Figure 1)."""

    waist_x_mm: float = 200.0
    shoulder_height_mm: float = 600.0  # above the floor
    upper_arm_mm: float = 254.0
    forearm_mm: float = 254.0
    wrist_to_tip_mm: float = 160.0
    finger_length_mm: float = 45.0


@dataclass
class PlatformBuild:
    length_mm: float = 760.0
    width_mm: float = 640.0
    height_mm: float = 300.0


@dataclass
class TableBuild:
    x_mm: float = 1700.0  # centre of the table top
    y_mm: float = 0.0
    yaw_deg: float = 0.0
    length_mm: float = 1000.0  # along its local y: the near edge's length
    depth_mm: float = 700.0  # along its local x, away from the robot when yaw=0
    height_mm: float = 620.0
    highlighted_edges: list[str] = field(default_factory=lambda: ["near", "far", "left", "right"])


@dataclass
class TargetBuild:
    x_mm: float = 1480.0
    y_mm: float = 0.0
    radius_mm: float = 20.0
    height_mm: float = 40.0
    mass_kg: float = 0.08


@dataclass
class RobotStart:
    x_mm: float = 0.0
    y_mm: float = 0.0
    heading_deg: float = 0.0


@dataclass
class Imaging:
    """The image conditions of a scene: its light and each camera's colour gains.

    ``Scene.from_seed`` draws them from the seed (its own random stream, so the layout a seed
    gives is unchanged); a scene file may set them. Used only where the matching realism knob
    is on (``lighting``, ``camera_gains``).
    """

    light_azimuth_deg: float = 35.0  # direction towards the light, about z from the world's x
    light_elevation_deg: float = 55.0  # above the floor
    light_intensity: float = 1.0  # scales the light's colour (diffuse and specular)
    light_warmth: float = 0.0  # colour temperature: +0.05 is 5 % more red and 5 % less blue
    ambient: float = 0.5  # the renderer's ambient, diffuse and specular coefficients
    diffuse: float = 0.45
    specular: float = 0.05
    # Per-camera gain of each channel, (R, G, B): the overall gain times the white balance.
    gains_left: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0])
    gains_right: list[float] = field(default_factory=lambda: [1.07, 0.97, 0.92])

    @classmethod
    def from_seed(cls, seed: int) -> Imaging:
        rng = random.Random(f"imaging-{seed}")
        imaging = cls(
            light_azimuth_deg=rng.uniform(0.0, 360.0),
            light_elevation_deg=rng.uniform(30.0, 80.0),
            light_intensity=rng.uniform(0.8, 1.15),
            light_warmth=rng.uniform(-0.06, 0.06),
            ambient=rng.uniform(0.4, 0.65),
            diffuse=rng.uniform(0.3, 0.55),
            specular=rng.uniform(0.02, 0.1),
        )

        def gains() -> list[float]:
            overall = rng.uniform(0.85, 1.15)
            return [overall * rng.uniform(0.9, 1.1), overall, overall * rng.uniform(0.9, 1.1)]

        imaging.gains_left, imaging.gains_right = gains(), gains()
        return imaging


@dataclass
class Realism:
    """Each realism knob; defaults on (but shadows: see docs/simrig.md, they cost ~30 % a frame)."""

    odometry_errors: bool = True  # UMBmark systematic errors
    lens_distortion: bool = True
    pixel_noise: bool = True  # sensor noise, cameras.read_noise_var + shot_noise_gain * I
    lighting: bool = True  # the scene's light (imaging.*); off: the renderer's default light
    shadows: bool = False
    camera_gains: bool = True  # imaging.gains_left / gains_right; off: both cameras alike
    distractors: bool = True  # cue-coloured objects on the table and in the room
    jpeg_quality: int = 80  # of the camera server's MJPEG stream (1..100)
    encoder_noise_deg: float = 0.02
    backlash_deg: float = 0.2
    # The platform (simrig.models.BaseParams, simrig.world.World._check_bumper).
    wheel_slip: bool = True
    wheel_slip_sigma: float = 0.001  # per motion and wheel: relative error of true vs counted travel
    acceleration_limits: bool = True
    accel_mm_s2: float = 500.0
    accel_deg_s2: float = 180.0
    stop_decel_mm_s2: float = 2000.0  # STOP and fault stops
    stop_decel_deg_s2: float = 720.0
    bumper_compliance: bool = True  # off: a rigid bumper whose switch trips at first contact
    bumper_travel_mm: float = 5.0  # compression at which the switch closes
    bumper_delay_ms: float = 20.0  # switch to fault stop (debounce, firmware poll)
    bumper_stroke_mm: float = 25.0  # full compression: the frame meets the obstacle

    def validate(self) -> None:
        checks = [
            ("realism.encoder_noise_deg", 0.0 <= self.encoder_noise_deg <= 5.0),
            ("realism.backlash_deg", 0.0 <= self.backlash_deg <= 10.0),
            ("realism.wheel_slip_sigma", 0.0 <= self.wheel_slip_sigma <= 0.05),
            ("realism.accel_mm_s2", 10.0 <= self.accel_mm_s2 <= 20000.0),
            ("realism.accel_deg_s2", 1.0 <= self.accel_deg_s2 <= 20000.0),
            ("realism.stop_decel_mm_s2", 10.0 <= self.stop_decel_mm_s2 <= 20000.0),
            ("realism.stop_decel_deg_s2", 1.0 <= self.stop_decel_deg_s2 <= 20000.0),
            ("realism.bumper_travel_mm", 0.0 <= self.bumper_travel_mm <= 50.0),
            ("realism.bumper_delay_ms", 0.0 <= self.bumper_delay_ms <= 1000.0),
            ("realism.bumper_stroke_mm", self.bumper_travel_mm <= self.bumper_stroke_mm <= 100.0),
        ]
        for key, ok in checks:
            if not ok:
                raise SceneError(f"scene value {key} out of range"
                                 + (" (at least bumper_travel_mm)" if key == "realism.bumper_stroke_mm" else ""))


@dataclass
class Scene:
    seed: int = 0
    table: TableBuild = field(default_factory=TableBuild)
    target: TargetBuild = field(default_factory=TargetBuild)
    robot: RobotStart = field(default_factory=RobotStart)
    cameras: CameraBuild = field(default_factory=CameraBuild)
    arm: ArmBuild = field(default_factory=ArmBuild)
    platform: PlatformBuild = field(default_factory=PlatformBuild)
    imaging: Imaging = field(default_factory=Imaging)
    realism: Realism = field(default_factory=Realism)

    @classmethod
    def from_seed(cls, seed: int) -> Scene:
        """A table 1.3-2.1 m ahead, turned up to +-20 deg, a target on its top, and the robot
        roughly facing the target (within +-8 deg) so both cameras see it.

        The arm reaches about 60-230 mm past a table edge. Two seeds in three
        put the target in that band behind the near edge; the others put it
        that close to a side edge but deep behind the near edge, so the robot
        must navigate round the table (paper Figure 10) to reach it.
        """
        rng = random.Random(seed)
        scene = cls(seed=seed)
        table = scene.table
        table.x_mm = rng.uniform(1300.0, 2100.0)
        table.y_mm = rng.uniform(-300.0, 300.0)
        table.yaw_deg = rng.uniform(-20.0, 20.0)
        # Target in the table's local frame: u across the depth (+ away from the near edge), v along it.
        if rng.random() < 2.0 / 3.0:
            u = -table.depth_mm / 2 + rng.uniform(70.0, 200.0)
            v = rng.uniform(-table.length_mm / 2 + 150.0, table.length_mm / 2 - 150.0)
        else:
            u = -table.depth_mm / 2 + rng.uniform(320.0, table.depth_mm - 80.0)
            v = rng.choice((-1.0, 1.0)) * (table.length_mm / 2 - rng.uniform(70.0, 200.0))
        yaw = math.radians(table.yaw_deg)
        scene.target.x_mm = table.x_mm + u * math.cos(yaw) - v * math.sin(yaw)
        scene.target.y_mm = table.y_mm + u * math.sin(yaw) + v * math.cos(yaw)
        bearing = math.degrees(math.atan2(scene.target.y_mm, scene.target.x_mm))
        scene.robot.heading_deg = bearing + rng.uniform(-8.0, 8.0)
        scene.imaging = Imaging.from_seed(seed)
        return scene

    @classmethod
    def from_file(cls, path: str | Path) -> Scene:
        try:
            data = tomllib.loads(Path(path).read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise SceneError(f"cannot read scene file {path}: {exc}") from exc
        seed = data.pop("seed", None)
        scene = cls.from_seed(int(seed)) if seed is not None else cls()
        _apply(scene, data, prefix="")
        scene.validate()
        return scene

    def validate(self) -> None:
        checks = [
            ("cameras.width", 16 <= self.cameras.width <= 2048),
            ("cameras.height", 16 <= self.cameras.height <= 2048),
            ("cameras.hfov_deg", 1.0 <= self.cameras.hfov_deg <= 120.0),
            ("table.height_mm", 200.0 <= self.table.height_mm <= 1200.0),
            ("target.radius_mm", 5.0 <= self.target.radius_mm <= 40.0),
            ("target.height_mm", 10.0 <= self.target.height_mm <= 300.0),
            ("cameras.read_noise_var", 0.0 <= self.cameras.read_noise_var <= 400.0),
            ("cameras.shot_noise_gain", 0.0 <= self.cameras.shot_noise_gain <= 10.0),
            ("realism.jpeg_quality", 1 <= self.realism.jpeg_quality <= 100),
            ("imaging.light_elevation_deg", 0.0 < self.imaging.light_elevation_deg <= 90.0),
            ("imaging.light_intensity", 0.0 <= self.imaging.light_intensity <= 3.0),
            ("imaging.light_warmth", -0.5 <= self.imaging.light_warmth <= 0.5),
            ("imaging.ambient", 0.0 <= self.imaging.ambient <= 1.0),
            ("imaging.diffuse", 0.0 <= self.imaging.diffuse <= 1.0),
            ("imaging.specular", 0.0 <= self.imaging.specular <= 1.0),
        ]
        for name in ("gains_left", "gains_right"):
            gains = getattr(self.imaging, name)
            checks.append((f"imaging.{name} (three numbers 0.2..5)", len(gains) == 3 and all(
                isinstance(g, (int, float)) and not isinstance(g, bool) and 0.2 <= g <= 5.0 for g in gains)))
        for key, ok in checks:
            if not ok:
                raise SceneError(f"scene value {key} out of range")
        self.realism.validate()
        for edge in self.table.highlighted_edges:
            if edge not in ("near", "far", "left", "right"):
                raise SceneError(f"table.highlighted_edges: unknown edge {edge!r} (near, far, left, right)")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _apply(obj: Any, data: dict[str, Any], prefix: str) -> None:
    known = {f.name: f for f in fields(obj)}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if key not in known:
            raise SceneError(f"unknown scene key {name!r} (known: {', '.join(sorted(known))})")
        current = getattr(obj, key)
        if is_dataclass(current):
            if not isinstance(value, dict):
                raise SceneError(f"scene key {name!r} must be a table")
            _apply(current, value, prefix=f"{name}.")
            continue
        expected = type(current)
        if expected is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, expected) or (expected is int and isinstance(value, bool)):
            raise SceneError(f"scene key {name!r} must be {expected.__name__}, got {type(value).__name__}")
        setattr(obj, key, value)


@dataclass
class CalibrationBoard:
    """A chessboard the arm can hold for a camera calibration (off unless ``Rig.hold_board``).

    The board is a white plate with black squares, fixed to the gripper link: its plane is
    perpendicular to the gripper's axis (the gripper frame's x, from the wrist-pitch axis
    towards the finger tips; y is the fingers' opening direction, z completes it, up when the
    gripper points forward level), raised above the palm so the arm does not hide it from
    cameras behind and above. The printed face (squares 1.5 mm proud of the plate) faces the
    gripper's -x side, i.e. the cameras when the gripper points away from them.

    ``columns`` x ``rows`` squares give ``(columns - 1) x (rows - 1)`` inner corners (one
    even and one odd count, so the pattern has no symmetry OpenCV could confuse). Corner
    ``k = row * (columns - 1) + col`` lies at ``center_mm + (face_x, (W/2 - col s), (H/2 - row s))``
    in the gripper frame, ``W, H`` the inner corners' span: col 0 at +y (the robot's left,
    the image's left seen from behind), row 0 at +z (the image's top).
    """

    columns: int = 7
    rows: int = 6
    square_mm: float = 30.0
    margin_mm: float = 20.0
    center_mm: tuple[float, float, float] = (150.0, 0.0, 140.0)  # plate centre, gripper frame
    plate_mm: float = 4.0  # plate thickness
    ink_mm: float = 2.0  # black squares' thickness (they stand out of the plate by ink - plate/2 + 0.5)

    @property
    def pattern_size(self) -> tuple[int, int]:
        """Inner corners (per row, rows): what ``cv2.findChessboardCorners`` is given."""
        return self.columns - 1, self.rows - 1

    @property
    def face_x_mm(self) -> float:
        """The printed face's x in the gripper frame (the squares' front)."""
        return self.center_mm[0] - self.plate_mm / 2 - (self.ink_mm - 0.5)

    def corners_gripper_mm(self) -> list[tuple[float, float, float]]:
        """The inner corners in the gripper frame, in the order documented above."""
        ncol, nrow = self.pattern_size
        s = self.square_mm
        half_w, half_h = (ncol - 1) * s / 2, (nrow - 1) * s / 2
        _, cy, cz = self.center_mm
        return [(self.face_x_mm, cy + half_w - c * s, cz + half_h - r * s) for r in range(nrow) for c in range(ncol)]

    def validate(self) -> None:
        if self.columns < 3 or self.rows < 3 or (self.columns - self.rows) % 2 == 0:
            raise SceneError("board: columns and rows must be >= 3, one odd and one even")
        if not (self.square_mm > 0 and self.margin_mm >= 0 and self.plate_mm > 0 and self.ink_mm > 0):
            raise SceneError("board: square_mm, plate_mm and ink_mm must be > 0, margin_mm >= 0")

"""The PyBullet world: floor, table with highlighted edges, target, the Labmate with the CRS
Plus arm and its two cameras, physics for the gripper and target, and rendering.

The device models (``simrig.models``) decide where the platform and joints are;
this world mirrors them kinematically every physics step, lets the gripper's
fingers close under force on the target (a real contact grasp), stops the platform on
its bumper and the arm on a collision (``simrig.collision``: the arm's links against the
table, the platform and each other, recorded in ``collisions``), captures both
cameras on their own clock and hands the images to the camera server. All
PyBullet calls happen on the world's own thread; other threads ask it for work
through ``call``.

The cameras' clock: a capture is due every ``1 / frame_rate_hz`` seconds of robot
time; it shows the world at its exposure time (the models are closed-form in
time, and the physics passes through every exposure time), so a frame taken
during a motion shows the motion. A capture whose scene did not change since
the last render reuses that render's pixels with fresh sensor noise; a changed
scene is rendered, at most ``max_render_fps`` renders per wall second, and an
unchanged one reused at most ``max_capture_fps`` times per wall second (the
renderer's CPU is the rig's bus bandwidth): a capture that finds no budget is
dropped and counted, as a real camera on a saturated bus drops frames. Each frame goes to the camera
server stamped with its exposure time (host monotonic) and may be delivered
``capture_delay_s`` of robot time later, or when its render finished if that is
later still.
"""

from __future__ import annotations

import logging
import math
import queue
import random
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pybullet as p

from simrig.camera_model import CameraModel
from simrig.clock import SimClock
from simrig.collision import Contact, Obstacle, Pose, Probe, travel_bound_mm
from simrig.models import ArmModel, BaseModel
from simrig.scene import CalibrationBoard, Scene

log = logging.getLogger(__name__)

PHYSICS_DT = 1.0 / 240.0
PHYSICS_RADIUS_M = 0.15  # contact dynamics run while a finger is this close to the target
MAX_PHYSICS_LAG_S = 0.5  # robot seconds the physics may lag before it holds the clock
PAD_LENGTH_MM = 20.0
# Wall seconds without a capture after which a physics that lags the clock is interrupted for
# one: the cameras never stall (a grabber's read timeout is 1 s), and the physics keeps most
# of the CPU it needs to catch up.
STARVED_CAPTURE_S = 0.4
ARM_JOINT_NAMES = ("waist", "shoulder", "elbow", "wrist_pitch", "wrist_roll")
EDGES = ("near", "far", "left", "right")

# Colours the vision cues rely on. With realism.distractors other objects share or neighbour
# them (DISTRACTORS): vision must tell the cues by shape as well as colour.
TARGET_RGBA = (0.90, 0.05, 0.05, 1.0)
MARKER_RGBA = (0.05, 0.85, 0.10, 1.0)
EDGE_RGBA = (1.00, 0.90, 0.05, 1.0)


@dataclass(frozen=True)
class Collision:
    """One collision the probe found: robot time, the arm link, what it hit (``table``,
    ``platform`` or an arm link's name), depth (mm) and the contact point (world mm);
    ``during`` says which motion brought it (``arm`` or ``platform``)."""

    time_s: float
    link: str
    other: str
    depth_mm: float
    point_mm: tuple[float, float, float]
    during: str

    def as_dict(self) -> dict[str, Any]:
        return {"time_s": self.time_s, "link": self.link, "other": self.other, "depth_mm": self.depth_mm,
                "point_mm": list(self.point_mm), "during": self.during}


@dataclass(frozen=True)
class Distractor:
    """An object whose colour lies near a cue's (ground truth for tests: ``World.distractors``)."""

    name: str
    looks_like: str  # the cue it could be taken for: target, gripper or edge
    centre_mm: tuple[float, float, float]  # world frame
    rgba: tuple[float, float, float, float]
    shape: str  # "cylinder" (size: radius, height) or "box" (size: x, y, z), mm
    size: tuple[float, ...]
    yaw_deg: float = 0.0
    collides: bool = True


# Cue-like colours: an orange cup (between the target's red and the band's yellow), a green
# book in a teal green just past the pads' hue (and far bigger), a yellow tape on the floor in the band's hue
# (a line running towards the robot, not across its view) and a crimson locker just
# below the target's hue (and far bigger). Placed from the scene's seed.
CUP_RGBA = (0.95, 0.42, 0.05, 1.0)
BOOK_RGBA = (0.06, 0.55, 0.42, 1.0)
TAPE_RGBA = (0.95, 0.82, 0.08, 1.0)
LOCKER_RGBA = (0.65, 0.05, 0.28, 1.0)  # crimson: hue ~168 of OpenCV's 180, just below the target's
DISTRACTOR_CLEARANCE_MM = 300.0  # from the target, in the table's plane: the arm's working band


@dataclass
class Publication:
    """What the world last handed to the cameras."""

    state_time: float = -math.inf  # robot time of the state the frame shows (its exposure)
    wall_time: float = -math.inf  # host monotonic time it may be delivered to a reader
    frames: int = 0
    sequences: dict[str, Any] | None = None  # what ``publish`` returned for each camera


@dataclass
class CaptureStats:
    """What the cameras' clock did: captures rendered, reused (unchanged scene) and dropped."""

    rendered: int = 0
    reused: int = 0
    dropped: int = 0
    render_cpu_s: float = 0.0  # thread CPU time spent rendering and reusing (both cameras)
    render_wall_s: float = 0.0  # wall time the same took (more than the CPU time on a loaded host)

    def as_dict(self) -> dict[str, float]:
        return {"rendered": self.rendered, "reused": self.reused, "dropped": self.dropped,
                "render_cpu_s": self.render_cpu_s, "render_wall_s": self.render_wall_s}


def _box(name: str, size: tuple[float, float, float], xyz: tuple[float, float, float], rgba: tuple) -> str:
    sx, sy, sz = size
    x, y, z = xyz
    return (
        f'<visual><origin xyz="{x} {y} {z}"/><geometry><box size="{sx} {sy} {sz}"/></geometry>'
        f'<material name="{name}"><color rgba="{" ".join(map(str, rgba))}"/></material></visual>'
    )


def _collision_box(size: tuple[float, float, float], xyz: tuple[float, float, float]) -> str:
    sx, sy, sz = size
    x, y, z = xyz
    return f'<collision><origin xyz="{x} {y} {z}"/><geometry><box size="{sx} {sy} {sz}"/></geometry></collision>'


def _inertial(mass: float = 0.5) -> str:
    return (f'<inertial><mass value="{mass}"/>'
            '<inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial>')


def board_visuals(board: CalibrationBoard) -> str:
    """A chessboard as visuals of the gripper link (metres): a white plate, black squares
    standing out of its -x face (see ``CalibrationBoard``)."""
    s = board.square_mm / 1000
    cx, cy, cz = (v / 1000 for v in board.center_mm)
    width, height = board.columns * s + 2 * board.margin_mm / 1000, board.rows * s + 2 * board.margin_mm / 1000
    plate, ink = board.plate_mm / 1000, board.ink_mm / 1000
    parts = [_box("board", (plate, width, height), (cx, cy, cz), (0.95, 0.95, 0.95, 1.0))]
    ink_x = board.face_x_mm / 1000 + ink / 2
    for r in range(board.rows):
        for c in range(board.columns):
            if (r + c) % 2 == 0:  # the top-left square is black, as OpenCV's printed patterns
                y = cy + (board.columns / 2 - 0.5 - c) * s
                z = cz + (board.rows / 2 - 0.5 - r) * s
                parts.append(_box("ink", (ink, s, s), (ink_x, y, z), (0.05, 0.05, 0.05, 1.0)))
    # One visual a line: PyBullet's URDF parser fails on very long lines.
    return "\n" + "\n".join(parts) + "\n"


def robot_urdf(scene: Scene, board: CalibrationBoard | None = None, collide_all: bool = False) -> str:
    """The platform, mast, cameras and arm as one URDF (metres); ``board`` held in the gripper.

    ``collide_all`` gives every link a collision shape matching its visual (the waist column,
    upper arm, forearm, wrist; the mast and camera bar on the platform) for the collision
    probe; the main world keeps collision shapes only where contact physics runs (platform,
    palm, fingers). The board is never a collision shape.
    """
    plat, arm, cams = scene.platform, scene.arm, scene.cameras
    L, W, H = plat.length_mm / 1000, plat.width_mm / 1000, plat.height_mm / 1000
    bx, hc, half_b = cams.baseline_x_mm / 1000, cams.height_mm / 1000, cams.baseline_mm / 2000
    wx, sh = arm.waist_x_mm / 1000, arm.shoulder_height_mm / 1000
    ua, fa = arm.upper_arm_mm / 1000, arm.forearm_mm / 1000
    finger = arm.finger_length_mm / 1000
    palm = arm.wrist_to_tip_mm / 1000 - finger
    pad = PAD_LENGTH_MM / 1000
    body = (0.25, 0.28, 0.35, 1.0)
    metal = (0.70, 0.70, 0.72, 1.0)
    white = (0.88, 0.88, 0.90, 1.0)
    dark = (0.20, 0.20, 0.22, 1.0)
    base_visuals = "".join([
        _box("body", (L, W, H), (0, 0, H / 2), body),
        _box("mast", (0.05, 0.05, hc - H), (bx - 0.08, 0, H + (hc - H) / 2), metal),
        _box("bar", (0.04, 2 * half_b + 0.12, 0.03), (bx - 0.08, 0, hc + 0.05), metal),
        _box("camL", (0.09, 0.06, 0.06), (bx - 0.07, half_b, hc), dark),
        _box("camR", (0.09, 0.06, 0.06), (bx - 0.07, -half_b, hc), dark),
    ])

    def link(name: str, visuals: str, collision: str = "", mass: float = 0.5) -> str:
        return f'<link name="{name}">{_inertial(mass)}{visuals}{collision}</link>'

    def joint(name: str, kind: str, parent: str, child: str, xyz: tuple, axis: tuple,
              limit: tuple = (-6.3, 6.3)) -> str:
        return (
            f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{xyz[0]} {xyz[1]} {xyz[2]}"/><axis xyz="{axis[0]} {axis[1]} {axis[2]}"/>'
            f'<limit lower="{limit[0]}" upper="{limit[1]}" effort="100" velocity="10"/></joint>'
        )

    finger_visual = lambda side: (  # noqa: E731 - two mirrored fingers
        _box("finger", (finger, 0.008, 0.025), (finger / 2, side * 0.004, 0), dark)
        # The pad is a little larger than the finger on every face, or the coplanar faces speckle.
        + _box("pad", (pad + 0.001, 0.009, 0.026), (finger - pad / 2 + 0.0005, side * 0.004, 0), MARKER_RGBA)
    )
    extra = (lambda size, xyz: _collision_box(size, xyz)) if collide_all else (lambda size, xyz: "")
    base_collision = _collision_box((L, W, H), (0, 0, H / 2))
    if collide_all:
        base_collision += (_collision_box((0.05, 0.05, hc - H), (bx - 0.08, 0, H + (hc - H) / 2))
                           + _collision_box((0.04, 2 * half_b + 0.12, 0.03), (bx - 0.08, 0, hc + 0.05))
                           + _collision_box((0.09, 0.06, 0.06), (bx - 0.07, half_b, hc))
                           + _collision_box((0.09, 0.06, 0.06), (bx - 0.07, -half_b, hc)))
    parts = [
        '<?xml version="1.0"?><robot name="novice">',
        link("platform", base_visuals, base_collision, 50.0),
        link("waist_link", _box("col", (0.10, 0.10, sh - H), (0, 0, (sh - H) / 2), metal),
             extra((0.10, 0.10, sh - H), (0, 0, (sh - H) / 2))),
        link("upper_arm", _box("ua", (ua, 0.06, 0.06), (ua / 2, 0, 0), white), extra((ua, 0.06, 0.06), (ua / 2, 0, 0))),
        link("forearm", _box("fa", (fa, 0.05, 0.05), (fa / 2, 0, 0), white), extra((fa, 0.05, 0.05), (fa / 2, 0, 0))),
        link("wrist", _box("wr", (0.04, 0.05, 0.05), (0.0, 0, 0), metal), extra((0.04, 0.05, 0.05), (0.0, 0, 0)),
             mass=0.2),
        link("gripper", _box("palm", (palm, 0.09, 0.03), (palm / 2, 0, 0), metal)
             + (board_visuals(board) if board is not None else ""),
             _collision_box((palm, 0.09, 0.03), (palm / 2, 0, 0)), mass=0.3),
        link("finger_left", finger_visual(1), _collision_box((finger, 0.008, 0.025), (finger / 2, 0.004, 0)), 0.05),
        link("finger_right", finger_visual(-1), _collision_box((finger, 0.008, 0.025), (finger / 2, -0.004, 0)), 0.05),
        joint("waist", "revolute", "platform", "waist_link", (wx, 0, H), (0, 0, 1)),
        joint("shoulder", "revolute", "waist_link", "upper_arm", (0, 0, sh - H), (0, -1, 0)),
        joint("elbow", "revolute", "upper_arm", "forearm", (ua, 0, 0), (0, -1, 0)),
        joint("wrist_pitch", "revolute", "forearm", "wrist", (fa, 0, 0), (0, -1, 0)),
        joint("wrist_roll", "revolute", "wrist", "gripper", (0, 0, 0), (1, 0, 0)),
        joint("finger_left_joint", "prismatic", "gripper", "finger_left", (palm, 0, 0), (0, 1, 0), (0.0, 0.04)),
        joint("finger_right_joint", "prismatic", "gripper", "finger_right", (palm, 0, 0), (0, -1, 0), (0.0, 0.04)),
        "</robot>",
    ]
    return "".join(parts)


class World:
    """Owns the PyBullet client and its thread."""

    def __init__(self, scene: Scene, clock: SimClock, arm: ArmModel, base: BaseModel, workdir: Path,
                 publish: Callable[..., Any] | None = None, max_render_fps: float = 10.0,
                 seed: int = 0, frame_rate_hz: float = 15.0, capture_delay_s: float = 0.04,
                 max_capture_fps: float = 15.0) -> None:
        for label, value in (("max_render_fps", max_render_fps), ("frame_rate_hz", frame_rate_hz),
                             ("max_capture_fps", max_capture_fps)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{label} must be > 0, got {value!r}")
        if not (math.isfinite(capture_delay_s) and 0 <= capture_delay_s <= 1.0):
            raise ValueError(f"capture_delay_s must be within 0..1 s, got {capture_delay_s!r}")
        self.scene = scene
        self.board: CalibrationBoard | None = None  # a chessboard held in the gripper (Rig.hold_board)
        self.clock = clock
        self.arm = arm
        self.base = base
        self.workdir = Path(workdir)
        self.publish = publish
        self.max_render_fps = max_render_fps
        self.max_capture_fps = max_capture_fps
        self.frame_rate_hz = frame_rate_hz
        self.capture_delay_s = capture_delay_s
        self.capture_stats = CaptureStats()
        self.cameras = {
            side: CameraModel(scene.cameras, side, distortion=scene.realism.lens_distortion)
            for side in ("left", "right")
        }
        self.publication = Publication()
        self._noise_rng = np.random.default_rng(seed)
        self._requests: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._client = p.connect(p.DIRECT)
        self._version = 0  # bumped by perturbations so the next loop re-renders
        self._last_signature: tuple | None = None
        self._last_render_wall = -math.inf
        self._last_capture_wall = time.monotonic()
        self._last_frame_wall = -math.inf  # the last capture handed to the cameras
        self._reuse_tokens = 1.0
        self._physics_time = clock.now()
        self._slot_origin = clock.now()  # robot time of capture slot 0
        self._next_slot = 1
        self._capture_signature: tuple | None = None  # the scene being captured (keys the render cache)
        self._render_cache: dict[str, tuple[tuple, Any]] = {}
        self._frame_wanted_at = -math.inf  # a capture at or after this robot time is never dropped
        self._physics_until = -math.inf
        self._bumper_checked = clock.now()
        self._bumper_fault_at: float | None = None  # robot time a closed bumper switch's fault stop is due
        self._arm_checked = clock.now()
        self._pub_lock = threading.Condition()
        self.collisions: list[Collision] = []  # every arm collision, oldest first (Rig.truth)
        self._collisions_lock = threading.Lock()
        self.check_cost = {"checks": 0, "poses": 0, "seconds": 0.0}  # world-thread CPU the arm checks took
        self._probe: Probe | None = None
        self._build()
        self.arm.collisions_checked_to = self._arm_checked

    # -- construction ---------------------------------------------------------
    def _build(self) -> None:
        c = self._client
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setTimeStep(PHYSICS_DT, physicsClientId=c)
        # The floor collides but is not drawn: the software renderer's cost grows with the
        # pixels each triangle covers, and a floor covering half of every image doubled it.
        plane_col = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c)
        self.floor = p.createMultiBody(0, plane_col, -1, physicsClientId=c)
        self._build_table()
        self._build_target()
        self._build_distractors()
        self._build_robot()

    def _table_frame(self) -> tuple[np.ndarray, float]:
        t = self.scene.table
        return np.array([t.x_mm, t.y_mm]) / 1000.0, math.radians(t.yaw_deg)

    def _build_table(self) -> None:
        c, t = self._client, self.scene.table
        centre, yaw = self._table_frame()
        depth, length, height = t.depth_mm / 1000, t.length_mm / 1000, t.height_mm / 1000
        half = [depth / 2, length / 2, height / 2]
        orn = p.getQuaternionFromEuler([0, 0, yaw])
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[0.55, 0.45, 0.36, 1], physicsClientId=c)
        self.table = p.createMultiBody(0, col, vis, [centre[0], centre[1], height / 2], orn, physicsClientId=c)
        p.changeDynamics(self.table, -1, lateralFriction=0.8, physicsClientId=c)
        band, proud = 0.025, 0.004
        self.edge_bodies = []
        for edge in t.highlighted_edges:
            local, size = self._edge_local(edge, depth, length, band, proud)
            world_xy = centre + _rot2(yaw) @ np.array(local[:2])
            evis = p.createVisualShape(p.GEOM_BOX, halfExtents=[s / 2 for s in size], rgbaColor=list(EDGE_RGBA),
                                       physicsClientId=c)
            self.edge_bodies.append(
                p.createMultiBody(0, -1, evis, [world_xy[0], world_xy[1], height - band / 2], orn,
                                  physicsClientId=c)
            )

    @staticmethod
    def _edge_local(edge: str, depth: float, length: float, band: float, proud: float) -> tuple[tuple, tuple]:
        """Centre (table frame) and size of an edge's highlight: a band on the edge's outer face,
        its top flush with the table top, seen by a robot outside the table. The near edge faces -x."""
        if edge == "near":
            return (-depth / 2 - proud / 2, 0.0, 0.0), (proud, length + 2 * proud, band)
        if edge == "far":
            return (depth / 2 + proud / 2, 0.0, 0.0), (proud, length + 2 * proud, band)
        if edge == "left":
            return (0.0, length / 2 + proud / 2, 0.0), (depth + 2 * proud, proud, band)
        return (0.0, -length / 2 - proud / 2, 0.0), (depth + 2 * proud, proud, band)

    def _build_target(self) -> None:
        c, tg = self._client, self.scene.target
        r, h = tg.radius_mm / 1000, tg.height_mm / 1000
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=r, height=h, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_CYLINDER, radius=r, length=h, rgbaColor=list(TARGET_RGBA), physicsClientId=c)
        z = self.scene.table.height_mm / 1000 + h / 2
        self.target = p.createMultiBody(tg.mass_kg, col, vis, [tg.x_mm / 1000, tg.y_mm / 1000, z], physicsClientId=c)
        p.changeDynamics(self.target, -1, lateralFriction=1.0, spinningFriction=0.01, rollingFriction=0.001,
                         physicsClientId=c)

    def _distractor_layout(self) -> list[Distractor]:
        """Where the scene's distractors stand: on the table, at least DISTRACTOR_CLEARANCE_MM
        from the target (out of the arm's working band and of the view between camera and
        target), and in the room: a tape on the floor in front of the table and a locker behind it."""
        t, tg = self.scene.table, self.scene.target
        rng = random.Random(f"distractors-{self.scene.seed}")
        centre, yaw = self._table_frame()
        rot = _rot2(yaw)
        target = np.array([tg.x_mm, tg.y_mm])
        top = t.height_mm

        def world(u: float, v: float) -> tuple[float, float]:
            x, y = centre * 1000 + rot @ np.array([u, v])
            return float(x), float(y)

        def table_spot(margin: float) -> tuple[float, float] | None:
            """A free spot on the table top (table frame u, v), away from the target."""
            for _ in range(60):
                u = rng.uniform(-t.depth_mm / 2 + margin, t.depth_mm / 2 - margin)
                v = rng.uniform(-t.length_mm / 2 + margin, t.length_mm / 2 - margin)
                spot = np.array(world(u, v))
                if np.linalg.norm(spot - target) >= DISTRACTOR_CLEARANCE_MM and all(
                        math.dist(spot, (d.centre_mm[0], d.centre_mm[1])) > 220.0 for d in layout):
                    return u, v
            return None

        layout: list[Distractor] = []
        spot = table_spot(80.0)
        if spot is not None:
            x, y = world(*spot)
            layout.append(Distractor("orange cup", "target", (x, y, top + 45.0), CUP_RGBA, "cylinder", (40.0, 90.0)))
        spot = table_spot(130.0)
        if spot is not None:
            x, y = world(*spot)
            book_yaw = t.yaw_deg + rng.uniform(-40.0, 40.0)
            layout.append(Distractor("green book", "gripper", (x, y, top + 17.5), BOOK_RGBA, "box",
                                     (220.0, 160.0, 35.0), book_yaw))
        # The tape runs towards the robot's start, beside the line to the table, on the floor.
        side = rng.choice((-1.0, 1.0))
        start = np.array([self.scene.robot.x_mm, self.scene.robot.y_mm])
        near_mid = np.array(world(-t.depth_mm / 2, 0.0))
        axis = (near_mid - start) / max(1.0, float(np.linalg.norm(near_mid - start)))
        normal = np.array([-axis[1], axis[0]])
        length = rng.uniform(500.0, 700.0)
        mid = near_mid - axis * (length / 2 + rng.uniform(50.0, 150.0)) + normal * side * rng.uniform(250.0, 400.0)
        tape_yaw = math.degrees(math.atan2(axis[1], axis[0])) + rng.uniform(-10.0, 10.0)
        layout.append(Distractor("yellow floor tape", "edge", (float(mid[0]), float(mid[1]), 1.0), TAPE_RGBA, "box",
                                 (length, 50.0, 2.0), tape_yaw, collides=False))
        # A red locker on the floor behind the table's far edge: off every path the platform
        # drives (docking at the near or a side edge), seen above the table top, and at least
        # 500 mm to the side of the target so it is not right behind the arm's working space.
        v_target = float((_rot2(-yaw) @ (target / 1000 - centre))[1] * 1000)
        while True:
            v = rng.uniform(-t.length_mm / 2 - 400.0, t.length_mm / 2 + 400.0)
            if abs(v - v_target) >= 500.0:
                break
        x, y = world(t.depth_mm / 2 + rng.uniform(450.0, 750.0), v)
        layout.append(Distractor("red locker", "target", (x, y, 500.0), LOCKER_RGBA, "box", (300.0, 300.0, 1000.0),
                                 t.yaw_deg + rng.uniform(-20.0, 20.0)))
        return layout

    def _build_distractors(self) -> None:
        """Static bodies for the distractors (realism.distractors); those on the table collide."""
        c = self._client
        self.distractors = self._distractor_layout() if self.scene.realism.distractors else []
        self.distractor_bodies = []
        for d in self.distractors:
            if d.shape == "cylinder":
                radius, height = d.size[0] / 1000, d.size[1] / 1000
                vis = p.createVisualShape(p.GEOM_CYLINDER, radius=radius, length=height, rgbaColor=list(d.rgba),
                                          physicsClientId=c)
                col = p.createCollisionShape(p.GEOM_CYLINDER, radius=radius, height=height,
                                             physicsClientId=c) if d.collides else -1
            else:
                half = [s / 2000 for s in d.size]
                vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=list(d.rgba), physicsClientId=c)
                col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c) if d.collides else -1
            orn = p.getQuaternionFromEuler([0, 0, math.radians(d.yaw_deg)])
            self.distractor_bodies.append(p.createMultiBody(0, col, vis, [v / 1000 for v in d.centre_mm], orn,
                                                            physicsClientId=c))

    def distractor_image_boxes(self, side: str) -> list[dict[str, Any]]:
        """Ground truth: each distractor's image bounding box (u0, v0, u1, v1) in one camera,
        from its corners' projections (None when no corner is in front of the camera). ``in_view``
        says the box meets the image; occlusion (by the table, the arm) is not considered."""
        cam = self.cameras[side]
        pose = self.base.true_pose()
        out = []
        for d in self.distractors:
            if d.shape == "cylinder":
                hx = hy = d.size[0]
                hz = d.size[1] / 2
            else:
                hx, hy, hz = d.size[0] / 2, d.size[1] / 2, d.size[2] / 2
            r = _rot2(math.radians(d.yaw_deg))
            uvs = []
            for sx in (-1, 1):
                for sy in (-1, 1):
                    for sz in (-1, 1):
                        xy = np.array(d.centre_mm[:2]) + r @ np.array([sx * hx, sy * hy])
                        uv = cam.project(np.array([xy[0], xy[1], d.centre_mm[2] + sz * hz]), pose)
                        if uv is not None:
                            uvs.append(uv)
            box = None
            if uvs:
                us, vs = [q[0] for q in uvs], [q[1] for q in uvs]
                box = (float(min(us)), float(min(vs)), float(max(us)), float(max(vs)))
            visible = bool(box is not None and box[2] >= 0 and box[0] <= cam.width - 1 and box[3] >= 0
                           and box[1] <= cam.height - 1)
            out.append({"name": d.name, "looks_like": d.looks_like, "box": box, "in_view": visible})
        return out

    def distractor_truth(self) -> list[dict[str, Any]]:
        """Each distractor: name, the cue it resembles, centre (mm) and image box per camera."""
        boxes = {side: self.distractor_image_boxes(side) for side in self.cameras}
        return [{"name": d.name, "looks_like": d.looks_like, "centre_mm": list(d.centre_mm),
                 "image": {side: {"box": None if boxes[side][k]["box"] is None else list(boxes[side][k]["box"]),
                                  "in_view": bool(boxes[side][k]["in_view"])} for side in boxes}}
                for k, d in enumerate(self.distractors)]

    def _build_robot(self) -> None:
        c = self._client
        # A new name per build: PyBullet caches files it has loaded by path.
        self._builds = getattr(self, "_builds", 0) + 1
        urdf = self.workdir / f"novice-robot-{self._builds}.urdf"
        urdf.write_text(robot_urdf(self.scene, getattr(self, "board", None)))
        pose = self.base.true_pose()
        self.robot = p.loadURDF(str(urdf), [pose[0] / 1000, pose[1] / 1000, 0],
                                p.getQuaternionFromEuler([0, 0, pose[2]]), useFixedBase=True, physicsClientId=c)
        names = {p.getJointInfo(self.robot, j, physicsClientId=c)[1].decode(): j
                 for j in range(p.getNumJoints(self.robot, physicsClientId=c))}
        self.arm_joints = [names[n] for n in ARM_JOINT_NAMES]
        self.finger_joints = [names["finger_left_joint"], names["finger_right_joint"]]
        for j in self.finger_joints:
            p.changeDynamics(self.robot, j, lateralFriction=1.5, physicsClientId=c)
        self._apply_kinematics(self.clock.now(), reset_fingers=True)
        probe_urdf = self.workdir / f"novice-probe-{self._builds}.urdf"
        probe_text = robot_urdf(self.scene, collide_all=True)  # the board is a visual: never an obstacle
        obstacles = [Obstacle(d.name, d.shape, d.size, d.centre_mm, d.yaw_deg) for d in self.distractors if d.collides]
        if self._probe is None:
            self._probe = Probe(self.scene, probe_urdf, probe_text, obstacles)
        else:
            self._probe.rebuild(self.scene, probe_urdf, probe_text, obstacles)

    # -- thread --------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="simrig-world", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
            self._thread = None
        self._drain_requests(RuntimeError("world closed"))
        self.arm.collisions_checked_to = None  # nothing checks any more: settling must not wait
        if self._probe is not None:
            self._probe.close()
            self._probe = None
        if self._client is not None:
            p.disconnect(physicsClientId=self._client)
            self._client = None

    def call(self, fn: Callable[[], Any], timeout: float = 10.0) -> Any:
        """Run ``fn`` on the world thread (PyBullet is not thread-safe) and return its result."""
        if self._thread is None or threading.current_thread() is self._thread:
            return fn()
        done = threading.Event()
        box: dict[str, Any] = {}
        self._requests.put((fn, done, box))
        if not done.wait(timeout):
            raise TimeoutError("the world thread did not answer")
        if "error" in box:
            raise box["error"]
        return box.get("result")

    def _drain_requests(self, error: Exception | None = None) -> None:
        while True:
            try:
                fn, done, box = self._requests.get_nowait()
            except queue.Empty:
                return
            if error is not None:
                box["error"] = error
            else:
                try:
                    box["result"] = fn()
                except Exception as exc:  # noqa: BLE001 - handed back to the caller
                    box["error"] = exc
            done.set()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._drain_requests()
                busy = self._advance()
                time.sleep(0.001 if busy else 0.002)
        except Exception:
            log.exception("world thread failed")
            raise

    # -- physics ---------------------------------------------------------------
    def _needs_physics(self) -> bool:
        """Contact dynamics matter only around the target: a free arm and platform are kinematic."""
        c = self._client
        lin, ang = p.getBaseVelocity(self.target, physicsClientId=c)
        if max(map(abs, lin)) > 1e-3 or max(map(abs, ang)) > 1e-2:
            return True
        target = np.array(p.getBasePositionAndOrientation(self.target, physicsClientId=c)[0])
        for j in self.finger_joints:
            finger = np.array(p.getLinkState(self.robot, j, physicsClientId=c)[4])
            if np.linalg.norm(finger - target) < PHYSICS_RADIUS_M:
                return True
        return False

    def _advance(self) -> bool:
        """Bring the world up to the sim clock; True while anything moves."""
        now = self.clock.now()
        moving = self.arm.moving() or ArmModel.gripper_time_to_settle(self.arm) > 0 or BaseModel.moving(self.base)
        self._check_bumper(now)
        self._check_arm(now)
        if self._needs_physics():
            self._physics_until = now + 0.5
        if now >= self._physics_until:
            slot = self._due_slot(now)
            if slot is not None:
                # Kinematic: the closed-form models put every part where it was at the exposure.
                self._physics_time = slot
                self._apply_kinematics(slot, teleport=True)
                self._capture(slot)
            self._physics_time = now
            self._apply_kinematics(now, teleport=True)
            return moving
        if now - self._physics_time > MAX_PHYSICS_LAG_S:
            # The host is too slow for the contact dynamics: robot time waits for them (never
            # a jump, which would tear a held target out of the fingers), so the robot runs
            # slower than the time scale for a while; the clock counts how much.
            self.clock.hold()
            now = self.clock.now()
        while self._physics_time + PHYSICS_DT <= now:
            self._physics_time += PHYSICS_DT
            self._apply_kinematics(self._physics_time)
            p.stepSimulation(physicsClientId=self._client)
            # Physics first: while it catches up with the clock a due capture waits, and is then
            # taken of (and stamped with) the state the physics has reached.
            # (The clock read afresh: the stepping itself takes time.) A physics that cannot catch
            # up still gets a capture at the end of a catch-up now and then: the cameras never stall.
            if self._physics_time + PHYSICS_DT > now and (
                    self.clock.now() - self._physics_time <= 4 * PHYSICS_DT
                    or time.monotonic() - self._last_frame_wall > STARVED_CAPTURE_S) \
                    and self._due_slot(self._physics_time) is not None:
                self._capture(self._physics_time)
        self.clock.release()
        return True

    def _apply_kinematics(self, t: float, reset_fingers: bool = False, teleport: bool = False) -> None:
        c = self._client
        x, y, heading = self.base.true_pose(at=t)
        p.resetBasePositionAndOrientation(self.robot, [x / 1000, y / 1000, 0],
                                          p.getQuaternionFromEuler([0, 0, heading]), physicsClientId=c)
        angles = self.arm.link_deg(at=t)
        velocities = self.arm.joint_velocity_deg_s(at=t)
        # Stiff motors track the model's trajectory, so the links carry real
        # velocities into the contact solver (a held target moves with them);
        # a large error (a perturbation, a rebuild) is closed by a reset.
        for j, angle, vel in zip(self.arm_joints, angles, velocities):
            target, speed = math.radians(angle), math.radians(vel)
            if teleport or abs(p.getJointState(self.robot, j, physicsClientId=c)[0] - target) > math.radians(1.0):
                p.resetJointState(self.robot, j, target, speed, physicsClientId=c)
            p.setJointMotorControl2(self.robot, j, p.POSITION_CONTROL, targetPosition=target, targetVelocity=speed,
                                    force=2000.0, positionGain=0.5, velocityGain=1.0, physicsClientId=c)
        half_width = self.arm.gripper_command_mm(at=t) / 2000.0
        for j in self.finger_joints:
            if reset_fingers or teleport:
                p.resetJointState(self.robot, j, half_width, physicsClientId=c)
            p.setJointMotorControl2(self.robot, j, p.POSITION_CONTROL, targetPosition=half_width, force=20.0,
                                    maxVelocity=0.08, physicsClientId=c)

    def _check_bumper(self, now: float) -> None:
        """The platform's bumpers (front and rear) against the static table.

        Contact begins when the footprint touches the table; pressing on compresses the
        bumper. At ``realism.bumper_travel_mm`` of compression its switch closes, and
        ``bumper_delay_ms`` later the firmware's fault stop (``bumper``) brakes the platform,
        so it stops a few mm past first contact. At ``bumper_stroke_mm`` the bumper is fully
        compressed and the frame meets the table: the body stops there (``BaseModel.block``)
        while the wheels slip on until the braking ends. A rigid bumper
        (``bumper_compliance = false``) trips and blocks at first contact.

        Checked on the models' own trajectory in 5 ms steps of robot time since the last
        check, so a slow loop cannot let the platform pass through; a platform in contact
        may still move away (its compression shrinking). A fault stop due after ``now`` is
        kept for the next check.
        """
        since, self._bumper_checked = self._bumper_checked, now
        due = self._bumper_fault_at
        if due is None and not BaseModel.moving(self.base) and self.base.motion_end_time() < since:
            return
        realism = self.scene.realism
        if realism.bumper_compliance:
            travel, stroke = realism.bumper_travel_mm, realism.bumper_stroke_mm
            delay = realism.bumper_delay_ms / 1000.0
        else:
            travel = stroke = delay = 0.0
        table = self._table_rect()
        steps = max(1, int(math.ceil((now - since) / 0.005)))
        t_prev, previous = since, _penetration(self._platform_rect(since), table)
        for k in range(1, steps + 1):
            t = since + (now - since) * k / steps
            depth = _penetration(self._platform_rect(t), table)
            pressing = depth > previous + 1e-6
            if pressing and due is None and "bumper" not in self.base.faults and depth >= travel:
                due = self._reached(t_prev, t, travel) + delay
                log.info("platform bumper switch closed against the table (%.1f mm compressed)", depth)
            if due is not None and due <= t:
                self.base.fault_stop("bumper", at=due)
                due = None
                depth = _penetration(self._platform_rect(t), table)  # the trajectory brakes from `due`
                pressing = depth > previous + 1e-6
            if pressing and depth >= stroke:
                self.base.block(at=self._reached(t_prev, t, stroke))
                log.info("platform bumper fully compressed: the frame is against the table")
                depth = _penetration(self._platform_rect(t), table)
            t_prev, previous = t, depth
        self._bumper_fault_at = due

    def _reached(self, t0: float, t1: float, level: float) -> float:
        """The first time in [t0, t1] the platform is ``level`` mm into the table (in contact
        for 0), by bisection on the trajectory; ``t1`` must be such a time."""
        table = self._table_rect()

        def reached(t: float) -> bool:
            depth = _penetration(self._platform_rect(t), table)
            return depth >= level and depth > 0.0

        if reached(t0):
            return t0
        for _ in range(24):
            mid = (t0 + t1) / 2
            t0, t1 = (t0, mid) if reached(mid) else (mid, t1)
        return t1

    def _arm_pose(self, t: float) -> Pose:
        return Pose(self.base.true_pose(at=t), tuple(self.arm.link_deg(at=t)), self.arm.gripper_command_mm(at=t))

    def _check_arm(self, now: float) -> None:
        """Arm collisions: the arm's links against the table, the platform and each other.

        Checked on the models' trajectories (simrig.collision) since the last check, while the
        arm or the platform moves. A contact made by the arm's motion stops the arm where it
        touched (``ArmModel.fault_stop``: the controller reports it); one made by the platform
        carrying a posed arm into something latches the arm's fault too (a real arm's drives
        trip on the overload) but does not stop the platform, whose controller knows nothing
        of the arm. Every collision is recorded (``collisions``).
        """
        since, self._arm_checked = self._arm_checked, now
        try:
            arm_moved = self.arm.moving() or self.arm.motion_end_time() > since
            base_moved = BaseModel.moving(self.base) or self.base.motion_end_time() > since
            if self._probe is None or not (arm_moved or base_moved):
                return
            a = self.scene.arm
            reach = a.upper_arm_mm + a.forearm_mm + a.wrist_to_tip_mm
            base_reach = math.hypot(self.scene.platform.length_mm / 2, self.scene.platform.width_mm / 2) + reach
            started = time.thread_time()  # CPU of this thread: load on the host does not inflate it
            poses = self._probe.checks
            hit = self._probe.first_contact(self._arm_pose, since, now,
                                            lambda x, y, with_base: travel_bound_mm(x, y, reach, base_reach, with_base))
            self.check_cost["checks"] += 1
            self.check_cost["poses"] += self._probe.checks - poses
            self.check_cost["seconds"] += time.thread_time() - started
            if hit is None:
                return
            t, contacts = hit
            during = "arm" if self.arm.motion_end_time() > t - 1e-9 else "platform"
            if during == "platform" and self.arm.fault is not None:
                return  # already latched: the platform pushing on is not a new stop
            self._record(t, contacts, during)
            self.arm.fault_stop("collision", at=t)
        finally:
            self.arm.collisions_checked_to = self._arm_checked

    def _record(self, t: float, contacts: list[Contact], during: str) -> None:
        with self._collisions_lock:
            for contact in contacts:
                log.info("arm collision at %.3f s: %s hit %s (%.1f mm) during %s motion", t, contact.link,
                         contact.other, contact.depth_mm, during)
                self.collisions.append(Collision(t, contact.link, contact.other, contact.depth_mm,
                                                 contact.point_mm, during))

    def collision_list(self) -> list[dict[str, Any]]:
        with self._collisions_lock:
            return [c.as_dict() for c in self.collisions]

    def clear_collisions(self) -> int:
        """Forget the recorded collisions (the arm's latched fault is the controller's business)."""
        with self._collisions_lock:
            count = len(self.collisions)
            self.collisions.clear()
            return count

    def _platform_rect(self, t: float) -> tuple:
        x, y, heading = self.base.true_pose(at=t)
        return (x, y), heading, self.scene.platform.length_mm / 2, self.scene.platform.width_mm / 2

    def _table_rect(self) -> tuple:
        t = self.scene.table
        return (t.x_mm, t.y_mm), math.radians(t.yaw_deg), t.depth_mm / 2, t.length_mm / 2

    # -- rendering ------------------------------------------------------------------
    def _signature(self) -> tuple:
        """What the cameras would show, rounded below a pixel's worth: unchanged means no new frame."""
        c = self._client
        pos, orn = p.getBasePositionAndOrientation(self.robot, physicsClientId=c)
        robot = tuple(round(v * 1e4) for v in pos) + tuple(round(v, 5) for v in orn)
        joints = tuple(round(p.getJointState(self.robot, j, physicsClientId=c)[0], 5)
                       for j in self.arm_joints + self.finger_joints)
        pos, orn = p.getBasePositionAndOrientation(self.target, physicsClientId=c)
        target = tuple(round(v * 1e4) for v in pos) + tuple(round(v, 4) for v in orn)
        return robot, joints, target, self._version

    def _due_slot(self, t: float) -> float | None:
        """The latest capture slot at or before robot time ``t`` not yet taken (None: none due).

        Slots passed over without a capture (the world loop was busy) are dropped.
        """
        period = 1.0 / self.frame_rate_hz
        latest = math.floor((t - self._slot_origin) / period + 1e-9)
        if latest < self._next_slot:
            return None
        missed = latest - self._next_slot
        if missed:
            self.capture_stats.dropped += missed
        self._next_slot = latest + 1
        return self._slot_origin + latest * period

    def _capture(self, exposure: float) -> None:
        """One capture of both cameras showing the world as it is now, exposed at robot time ``exposure``."""
        if self.publish is None:
            return
        now_wall = time.monotonic()
        forced = self._frame_wanted_at <= exposure and self.publication.state_time < self._frame_wanted_at
        signature = self._signature()
        reuse = signature == self._last_signature
        # Reuses draw on a bucket of max_capture_fps tokens a second (holding two), so a capture
        # the loop took a little late does not cost the next one on time its turn.
        self._reuse_tokens = min(2.0, self._reuse_tokens + (now_wall - self._last_capture_wall) * self.max_capture_fps)
        self._last_capture_wall = now_wall
        budget = (self._reuse_tokens >= 1.0 if reuse
                  else now_wall - self._last_render_wall >= 1.0 / self.max_render_fps)
        if not (budget or forced):
            self.capture_stats.dropped += 1
            return
        if reuse:
            self._reuse_tokens = max(0.0, self._reuse_tokens - 1.0)
        cpu, wall = time.thread_time(), time.monotonic()
        self._capture_signature = signature
        try:
            images = {side: self._render(side) for side in ("left", "right")}
        finally:
            self._capture_signature = None  # the cache serves captures only, never render()
        self.capture_stats.render_cpu_s += time.thread_time() - cpu
        self.capture_stats.render_wall_s += time.monotonic() - wall
        if reuse:
            self.capture_stats.reused += 1
        else:
            self.capture_stats.rendered += 1
            self._last_signature = signature
            self._last_render_wall = now_wall
        exposure_wall = self.clock.to_monotonic(exposure)
        # Delivered a capture delay after the exposure, or once rendered if the renderer was slower.
        deliver_wall = max(self.clock.to_monotonic(exposure + self.capture_delay_s), time.monotonic())
        sequences = {side: self.publish(side, image, exposure_time=exposure_wall, deliver_at=deliver_wall)
                     for side, image in images.items()}
        self._last_frame_wall = time.monotonic()
        with self._pub_lock:
            self.publication = Publication(exposure, deliver_wall, self.publication.frames + 1, sequences)
            self._pub_lock.notify_all()

    def _camera_image(self, side: str, *args: Any, **kwargs: Any) -> Any:
        """``p.getCameraImage``, but an unchanged scene seen the same way reuses the last render's pixels.

        Only the rendered pixels are reused: everything ``_render`` does to them afterwards
        (lens, sensor noise) is done afresh for every capture.
        """
        key = (self._capture_signature, args, tuple(sorted(kwargs.items())))
        cached = self._render_cache.get(side)
        if self._capture_signature is not None and cached is not None and cached[0] == key:
            return cached[1]
        result = p.getCameraImage(*args, **kwargs)
        self._render_cache[side] = (key, result)
        return result

    def _render(self, side: str) -> np.ndarray:
        cam = self.cameras[side]
        position, rotation = cam.pose_world(self.base.true_pose(at=self._physics_time))
        eye = position / 1000.0
        forward, down = rotation[:, 2], rotation[:, 1]
        view = p.computeViewMatrix(eye.tolist(), (eye + forward).tolist(), (-down).tolist(),
                                   physicsClientId=self._client)
        proj = p.computeProjectionMatrixFOV(cam.vertical_fov_deg(), cam.width / cam.height, 0.02, 30.0,
                                            physicsClientId=self._client)
        _, _, rgba, _, _ = self._camera_image(side, cam.width, cam.height, view, proj,
                                              renderer=p.ER_TINY_RENDERER, flags=p.ER_NO_SEGMENTATION_MASK,
                                              physicsClientId=self._client, **self._light())
        image = np.ascontiguousarray(np.reshape(rgba, (cam.height, cam.width, 4))[:, :, 2::-1])
        image = cam.apply_lens(image)
        if self.scene.realism.camera_gains:
            image = cv2.LUT(image, self._gain_lut(side))
        if self.scene.realism.pixel_noise:
            image = self._add_noise(image)
        return image

    def _light(self) -> dict[str, Any]:
        """getCameraImage's light arguments (ER_TINY_RENDERER honours all of them).

        lightDirection points from the scene towards the light; the colour scales the diffuse
        and specular terms, the ambient term is the surface colour times lightAmbientCoeff.
        The renderer's own defaults (ambient 0.6, diffuse 0.35, specular 0.05, a light above
        the camera) are what realism.lighting = false keeps: every scene lit alike.
        """
        realism, im = self.scene.realism, self.scene.imaging
        light: dict[str, Any] = {"shadow": 1 if realism.shadows else 0}
        if realism.lighting:
            az, el = math.radians(im.light_azimuth_deg), math.radians(im.light_elevation_deg)
            warmth = im.light_warmth
            light.update(
                lightDirection=[math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)],
                lightColor=[im.light_intensity * (1 + warmth), im.light_intensity, im.light_intensity * (1 - warmth)],
                lightDistance=5.0,  # shadows only: the shadow map's light position
                lightAmbientCoeff=im.ambient, lightDiffuseCoeff=im.diffuse, lightSpecularCoeff=im.specular)
        return light

    def _gain_lut(self, side: str) -> np.ndarray:
        """The camera's per-channel gains as a lookup table (BGR, like the image)."""
        cache = self.__dict__.setdefault("_gain_luts", {})
        gains = tuple(getattr(self.scene.imaging, f"gains_{side}"))
        if (side, gains) not in cache:
            levels = np.arange(256, dtype=np.float64)
            r, g, b = gains
            lut = np.stack([levels * b, levels * g, levels * r], axis=-1)
            cache[(side, gains)] = np.clip(np.rint(lut), 0, 255).astype(np.uint8).reshape(256, 1, 3)
        return cache[(side, gains)]

    def _add_noise(self, image: np.ndarray) -> np.ndarray:
        """Sensor noise of variance a + b * I per pixel and channel (read + shot noise), from a
        precomputed bank of standard normals at a random offset (cheap), scaled per grey level."""
        size = image.size
        bank: np.ndarray | None = getattr(self, "_noise_bank", None)
        if bank is None or bank.size < 2 * size:
            self._noise_bank = self._noise_rng.standard_normal(4 * size).astype(np.float32)
        cams = self.scene.cameras
        sigma = np.sqrt(cams.read_noise_var + cams.shot_noise_gain * np.arange(256, dtype=np.float32))
        if not sigma.any():
            return image
        start = int(self._noise_rng.integers(0, self._noise_bank.size - size))
        noise = self._noise_bank[start:start + size].reshape(image.shape) * sigma.astype(np.float32)[image]
        return np.clip(image + np.rint(noise), 0, 255).astype(np.uint8)

    def render(self, side: str) -> np.ndarray:
        """Render one camera now (for tests and tools; the loop publishes on its own)."""
        return self.call(lambda: self._render(side))

    def wait_published(self, state_time: float, timeout: float = 5.0) -> bool:
        """Block until a frame exposed at or after robot time ``state_time`` was published and
        is due for delivery to a reader."""
        deadline = time.monotonic() + timeout
        with self._pub_lock:
            while self.publication.state_time < state_time:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._pub_lock.wait(remaining)
            deliver = self.publication.wall_time
        time.sleep(max(0.0, min(deliver, deadline) - time.monotonic()))
        return True

    def wait_physics(self, state_time: float, timeout: float = 10.0) -> bool:
        """Block until the physics has reached robot time ``state_time`` (it may lag the clock)."""
        deadline = time.monotonic() + timeout
        while self._physics_time < state_time:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.002)
        return True

    @property
    def physics_time(self) -> float:
        return self._physics_time

    def request_frame(self, state_time: float) -> None:
        """Never drop the first capture exposed at or after robot time ``state_time`` (test harness:
        a change made by hand is shown at the next capture slot whatever the budgets say)."""
        self._frame_wanted_at = max(self._frame_wanted_at, state_time)

    def invalidate(self) -> None:
        """Something the signature cannot see changed (a camera was moved): render again."""
        self._version += 1

    # -- ground truth --------------------------------------------------------------
    def gripper_point_mm(self) -> np.ndarray:
        """The grasp point: midway between the two finger pads."""
        def compute() -> np.ndarray:
            pads = []
            for j in self.finger_joints:
                state = p.getLinkState(self.robot, j, computeForwardKinematics=True, physicsClientId=self._client)
                pos, orn = np.array(state[4]), state[5]
                rot = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
                finger = self.scene.arm.finger_length_mm / 1000
                pads.append(pos + rot @ np.array([finger - PAD_LENGTH_MM / 2000, 0, 0]))
            return (pads[0] + pads[1]) / 2 * 1000.0
        return self.call(compute)

    def target_state(self) -> dict[str, Any]:
        def compute() -> dict[str, Any]:
            c = self._client
            pos, orn = p.getBasePositionAndOrientation(self.target, physicsClientId=c)
            touching = [bool(p.getContactPoints(self.robot, self.target, linkIndexA=j, physicsClientId=c))
                        for j in self.finger_joints]
            on_table = bool(p.getContactPoints(self.table, self.target, physicsClientId=c))
            lift = pos[2] * 1000 - (self.scene.table.height_mm + self.scene.target.height_mm / 2)
            return {
                "position_mm": [v * 1000 for v in pos],
                "orientation_xyzw": list(orn),
                "touching_fingers": touching,
                "on_table": on_table,
                "lift_mm": lift,
                "held": all(touching) and not on_table,
                "held_and_lifted": all(touching) and not on_table and lift > 20.0,
            }
        return self.call(compute)

    def finger_opening_mm(self) -> float:
        return self.call(lambda: sum(p.getJointState(self.robot, j, physicsClientId=self._client)[0]
                                     for j in self.finger_joints) * 1000.0)

    def image_points(self) -> dict[str, dict[str, Any]]:
        """True image positions of the target centre and the grasp point in each camera."""
        pose = self.base.true_pose()
        target = np.array(self.target_state()["position_mm"])
        grip = self.gripper_point_mm()
        result = {}
        for side, cam in self.cameras.items():
            t_uv, g_uv = cam.project(target, pose), cam.project(grip, pose)
            result[side] = {
                "target": None if t_uv is None else list(t_uv),
                "target_visible": cam.in_image(t_uv),
                "gripper": None if g_uv is None else list(g_uv),
                "gripper_visible": cam.in_image(g_uv),
            }
        return result

    def edge_line(self, side: str, edge: str | None = None) -> dict[str, Any] | None:
        """True image of a highlighted edge (its top line): E_Y at the image's centre column and slope.

        ``edge`` defaults to the highlighted edge facing the robot.
        """
        cam = self.cameras[side]
        pose = self.base.true_pose()
        t = self.scene.table
        edge = edge or self.facing_edge()
        if edge not in t.highlighted_edges:
            return None
        centre, yaw = self._table_frame()
        depth, length = t.depth_mm / 1000, t.length_mm / 1000
        if edge in ("near", "far"):
            sx = -depth / 2 if edge == "near" else depth / 2
            local = [(sx, s, 0) for s in np.linspace(-length / 2, length / 2, 400)]
        else:
            sy = length / 2 if edge == "left" else -length / 2
            local = [(s, sy, 0) for s in np.linspace(-depth / 2, depth / 2, 400)]
        points = []
        for lx, ly, _ in local:
            wx, wy = centre + _rot2(yaw) @ np.array([lx, ly])
            uv = cam.project(np.array([wx * 1000, wy * 1000, t.height_mm]), pose)
            if cam.in_image(uv):
                points.append(uv)
        if len(points) < 2:
            return {"edge": edge, "visible": False}
        points.sort()
        us = np.array([q[0] for q in points])
        vs = np.array([q[1] for q in points])
        mx = cam.principal_point[0]
        result: dict[str, Any] = {"edge": edge, "visible": True,
                                  "slope": float(np.polyfit(us, vs, 1)[0]) if np.ptp(us) > 1 else None}
        if us[0] <= mx <= us[-1]:
            result["e_y"] = float(np.interp(mx, us, vs))
        else:
            result["e_y"] = None
        return result

    def facing_edge(self) -> str:
        """The highlighted edge whose midpoint is nearest to the platform."""
        x, y, _ = self.base.true_pose()
        centre, yaw = self._table_frame()
        t = self.scene.table
        mids = {"near": (-t.depth_mm / 2, 0.0), "far": (t.depth_mm / 2, 0.0),
                "left": (0.0, t.length_mm / 2), "right": (0.0, -t.length_mm / 2)}
        best, best_d = "near", math.inf
        for name in t.highlighted_edges:
            mid = centre * 1000 + _rot2(yaw) @ np.array(mids[name])
            d = math.hypot(mid[0] - x, mid[1] - y)
            if d < best_d:
                best, best_d = name, d
        return best

    def edge_distance_mm(self) -> float:
        """Gap between the platform's front and the table (ground truth for approaching)."""
        def compute() -> float:
            points = p.getClosestPoints(self.robot, self.table, 10.0, linkIndexA=-1, physicsClientId=self._client)
            return min(pt[8] for pt in points) * 1000.0 if points else math.inf
        return self.call(compute)

    # -- perturbations -------------------------------------------------------------
    def move_target(self, x_mm: float, y_mm: float) -> None:
        z = (self.scene.table.height_mm + self.scene.target.height_mm / 2) / 1000
        self.scene.target.x_mm, self.scene.target.y_mm = x_mm, y_mm
        self.call(lambda: p.resetBasePositionAndOrientation(self.target, [x_mm / 1000, y_mm / 1000, z], [0, 0, 0, 1],
                                                            physicsClientId=self._client))

    def carried(self) -> None:
        """The robot was carried elsewhere by hand (``BaseModel.teleport``): whatever its bumper
        was pressing on is gone, so a switch that had closed there latches no fault here, and
        the checks start afresh from the new place (the carry itself is no motion)."""
        def do() -> None:
            self._bumper_fault_at = None
            self._bumper_checked = self._arm_checked = self.clock.now()
            self.arm.collisions_checked_to = self._arm_checked
        self.call(do)

    def rebuild(self) -> None:
        """Rebuild every body from ``self.scene`` (after an arm-segment change or a scene reset)."""
        def do() -> None:
            self._build()
            self._version += 1
        self.call(do)


def _rot2(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def _penetration(a: tuple, b: tuple) -> float:
    """How far two oriented rectangles ((cx, cy), yaw, half_x, half_y) overlap (mm; 0 if apart):
    the smallest overlap of their projections on the four separating axes."""
    def corners(rect: tuple) -> np.ndarray:
        (cx, cy), yaw, hx, hy = rect
        return np.array([cx, cy]) + np.array([[hx, hy], [hx, -hy], [-hx, -hy], [-hx, hy]]) @ _rot2(yaw).T

    ca, cb = corners(a), corners(b)
    depth = math.inf
    for rect in (a, b):
        r = _rot2(rect[1])
        for axis in (r[:, 0], r[:, 1]):
            pa, pb = ca @ axis, cb @ axis
            overlap = min(pa.max(), pb.max()) - max(pa.min(), pb.min())
            if overlap <= 0:
                return 0.0
            depth = min(depth, overlap)
    return float(depth)

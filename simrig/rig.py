"""The whole emulated robot: models, world, serial emulators on PTYs, camera server, and the
rig's control surface (faults, perturbations, ground truth) for tests and benchmarks.

``Rig`` is used in-process by tests; ``novice-rig`` (``simrig.cli``) runs one as a
process and ``simrig.control`` serves its control surface over HTTP on loopback.
The daemon never uses any of this: it sees only serial ports and camera URLs.
"""

from __future__ import annotations

import logging
import math
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Self

from simrig import SimrigError
from simrig.camera_server import CameraServer
from simrig.clock import SimClock
from simrig.crsplus_emu import CrsPlusEmulator
from simrig.labmate_emu import LabmateEmulator
from simrig.models import ArmModel, ArmParams, BaseModel, BaseParams
from simrig.pty_link import PtyLink
from simrig.scene import CalibrationBoard, Scene, SceneError
from simrig.world import World

log = logging.getLogger(__name__)

DEVICES = ("labmate", "crsplus")
CAMERAS = ("left", "right")
ARM_SEGMENTS = ("upper_arm_mm", "forearm_mm", "wrist_to_tip_mm")


class RigError(SimrigError, ValueError):
    """A control request named something the rig does not have, or a value out of range."""


class FrameSyncedArm(ArmModel):
    """An arm whose motion counts as settled only once the cameras have shown it settled.

    Opt-in for unit tests only (``Rig(frame_sync=True)``): a real controller's prompt
    does not wait for any camera, and neither does the default rig's. Holding the
    prompt until a frame of the settled arm has been delivered hides exactly the
    late and queued frames the host must guard against.
    """

    world: World | None = None
    frame_latency_s: float = 0.05  # wall seconds for a published frame to reach a reader
    frame_wait_limit_s: float = 2.0  # never hold the prompt longer than this for a frame

    def time_to_settle(self) -> float:
        remaining = super().time_to_settle()
        if remaining > 0 or self.world is None:
            return remaining
        return _frame_wait(self.world, self.settle_time(), self.frame_latency_s, self.frame_wait_limit_s, self.clock)

    def gripper_time_to_settle(self) -> float:
        remaining = super().gripper_time_to_settle()
        if remaining > 0 or self.world is None:
            return remaining
        return _frame_wait(self.world, self.gripper_settle_time(), self.frame_latency_s, self.frame_wait_limit_s,
                           self.clock)


class FrameSyncedBase(BaseModel):
    """A platform that reports itself moving until the cameras have shown where it stopped
    (opt-in for unit tests only, as :class:`FrameSyncedArm`)."""

    world: World | None = None
    frame_latency_s: float = 0.05
    frame_wait_limit_s: float = 2.0

    def moving(self) -> bool:
        if super().moving():
            return True
        if self.world is None:
            return False
        end = self.motion_end_time()
        return _frame_wait(self.world, end, self.frame_latency_s, self.frame_wait_limit_s, self.clock) > 0


def _frame_wait(world: World, state_time: float, latency: float, limit: float, clock: SimClock) -> float:
    """Robot seconds still to wait for a frame showing ``state_time`` to be delivered (0: done)."""
    pub = world.publication
    now_wall = time.monotonic()
    if pub.state_time >= state_time:
        # wall_time is when the frame may be delivered; a reader has it ``latency`` later.
        waited = now_wall - pub.wall_time
        return 0.0 if waited >= latency else (latency - waited) * clock.time_scale
    world.request_frame(state_time)
    # A frame is overdue if the state it must show is older than the limit: give up, never hang.
    if (clock.now() - state_time) / clock.time_scale > limit:
        return 0.0
    return 0.005 * clock.time_scale


class Rig:
    """Everything the emulated robot consists of, started and stopped together.

    The cameras run on their own clock (``frame_rate_hz`` captures per robot second,
    each delivered ``capture_delay_s`` robot seconds after its exposure, through a
    ring of ``ring_buffers`` per stream; see ``simrig.world`` and
    ``simrig.camera_server``); the arm's prompt and the platform's status never wait
    for them unless ``frame_sync`` (unit tests only) asks for it.
    """

    def __init__(self, scene: Scene | None = None, time_scale: float = 1.0, workdir: str | Path | None = None,
                 seed: int | None = None, baud: int = 9600, max_render_fps: float = 10.0,
                 camera_port: int = 0, frame_sync: bool = False, frame_rate_hz: float = 15.0,
                 capture_delay_s: float = 0.04, max_capture_fps: float = 15.0, ring_buffers: int = 4) -> None:
        if scene is None:
            scene = Scene.from_seed(seed) if seed is not None else Scene()
        scene.validate()
        self.scene = scene
        self.seed = scene.seed if seed is None else seed
        self._own_workdir = workdir is None
        self.workdir = Path(tempfile.mkdtemp(prefix="simrig-")) if workdir is None else Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.clock = SimClock(time_scale)
        self._closed = False
        self._started: list[Any] = []
        self._camera_clock = {"frame_rate_hz": frame_rate_hz, "capture_delay_s": capture_delay_s,
                              "max_capture_fps": max_capture_fps}
        self._ring_buffers = ring_buffers
        try:
            self._build(baud, max_render_fps, camera_port, frame_sync)
        except BaseException:
            self.close()
            raise

    def _build(self, baud: int, max_render_fps: float, camera_port: int, frame_sync: bool) -> None:
        realism = self.scene.realism
        arm_params = ArmParams(encoder_noise_deg=realism.encoder_noise_deg, backlash_deg=realism.backlash_deg)
        base_params = BaseParams.from_realism(realism)
        start = self.scene.robot
        arm_cls, base_cls = (FrameSyncedArm, FrameSyncedBase) if frame_sync else (ArmModel, BaseModel)
        self.arm = arm_cls(self.clock, arm_params, seed=self.seed)
        self.base = base_cls(self.clock, base_params, (start.x_mm, start.y_mm, math.radians(start.heading_deg)),
                             seed=self.seed)
        self.links = {
            name: PtyLink(str(self.workdir / name), baud=baud, seed=self.seed * 7919 + index)
            for index, name in enumerate(DEVICES)
        }
        self._started.extend(self.links.values())
        self.cameras = CameraServer(CAMERAS, port=camera_port, clocked=True, ring_buffers=self._ring_buffers,
                                    jpeg_quality=self.scene.realism.jpeg_quality)
        self.cameras.start()
        self._started.append(self.cameras)
        self.world = World(self.scene, self.clock, self.arm, self.base, self.workdir,
                           publish=self.cameras.publish, max_render_fps=max_render_fps, seed=self.seed,
                           **self._camera_clock)
        self.world.start()
        self._started.append(self.world)
        if isinstance(self.arm, FrameSyncedArm):  # frame_sync
            self.arm.world = self.world
        if isinstance(self.base, FrameSyncedBase):
            self.base.world = self.world
        self.emulators: dict[str, LabmateEmulator | CrsPlusEmulator] = {
            "labmate": LabmateEmulator(self.links["labmate"], self.base, self.clock),
            "crsplus": CrsPlusEmulator(self.links["crsplus"], self.arm, self.clock),
        }
        for emulator in self.emulators.values():
            emulator.start()
            self._started.append(emulator)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for part in reversed(self._started):
            try:
                part.close()
            except Exception:
                log.exception("closing %r failed", part)
        self._started.clear()
        if self._own_workdir:
            shutil.rmtree(self.workdir, ignore_errors=True)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- what a host connects to --------------------------------------------------
    def info(self) -> dict[str, Any]:
        return {
            "labmate": self.links["labmate"].link_path,
            "crsplus": self.links["crsplus"].link_path,
            "cameras": {name: self.cameras.url(name) for name in CAMERAS},
            "time_scale": self.clock.time_scale,
            "seed": self.seed,
            "workdir": str(self.workdir),
        }

    # -- ground truth ------------------------------------------------------------------
    def truth(self) -> dict[str, Any]:
        x, y, heading = self.base.true_pose()
        ox, oy, oheading, _ = self.base.odometry()
        return {
            "time_s": self.clock.now(),
            # Wall seconds robot time stood still while the physics caught up (a slow host).
            "clock": {"holds": self.clock.holds, "held_wall_s": self.clock.held_wall_s},
            "platform": {
                "pose": {"x_mm": x, "y_mm": y, "heading_deg": math.degrees(heading)},
                "odometry": {"x_mm": ox, "y_mm": oy, "heading_deg": math.degrees(oheading)},
                "moving": BaseModel.moving(self.base),
                "faults": sorted(self.base.faults),
                "edge_gap_mm": self.world.edge_distance_mm(),
            },
            "arm": {
                "link_deg": self.arm.link_deg(),
                "commanded_deg": self.arm.commanded_deg(),
                "moving": self.arm.moving(),
                "gripper_command_mm": self.arm.gripper_command_mm(),
                "gripper_opening_mm": self.world.finger_opening_mm(),
                "grasp_point_mm": self.world.gripper_point_mm().tolist(),
                "fault": self.arm.fault,  # a latched collision stop, until the controller's CLEAR
            },
            # Every arm collision since the rig started (or ``clear_collisions``), oldest first.
            "collisions": self.world.collision_list(),
            "target": self.world.target_state(),
            "image": self.world.image_points(),
            "edges": {side: self.world.edge_line(side) for side in CAMERAS},
            "distractors": self.world.distractor_truth(),
            "cameras": {
                side: {"rot_x_deg": cam.perturbation.rot_x_deg, "rot_y_deg": cam.perturbation.rot_y_deg,
                       "hfov_deg": cam.hfov_deg, "moved_mm": list(cam.perturbation.moved_mm)}
                for side, cam in self.world.cameras.items()
            },
            "links": {name: vars(link.faults).copy() for name, link in self.links.items()},
            "capture": self.world.capture_stats.as_dict(),
        }

    # -- faults --------------------------------------------------------------------------
    def _link(self, device: str) -> PtyLink:
        if device not in self.links:
            raise RigError(f"unknown device {device!r} (labmate, crsplus)")
        return self.links[device]

    def set_line_faults(self, device: str, corrupt: float = 0.0, drop: float = 0.0, direction: str = "both",
                        burst: float = 0.0, burst_bytes: int = 6) -> None:
        try:
            self._link(device).set_faults(corrupt=corrupt, drop=drop, direction=direction, burst=burst,
                                          burst_bytes=burst_bytes)
        except ValueError as exc:
            raise RigError(str(exc)) from exc

    def unplug(self, device: str) -> None:
        self._link(device).unplug()

    def replug(self, device: str) -> None:
        self._link(device).replug()

    def _camera(self, camera: str) -> str:
        if camera not in CAMERAS:
            raise RigError(f"unknown camera {camera!r} (left, right)")
        return camera

    def freeze_camera(self, camera: str, mode: str | None = "stall") -> None:
        if mode not in (None, "stall", "stale"):
            raise RigError(f"freeze mode must be stall, stale or null, got {mode!r}")
        self.cameras.freeze(self._camera(camera), mode)

    def disconnect_camera(self, camera: str) -> None:
        self.cameras.disconnect(self._camera(camera))

    def reconnect_camera(self, camera: str) -> None:
        self.cameras.reconnect(self._camera(camera))

    # -- perturbations -------------------------------------------------------------------
    def rotate_camera(self, camera: str, axis: str, degrees: float) -> None:
        """Turn a camera on its mount about its own x (tilt) or y (pan) axis, cumulatively."""
        cam = self.world.cameras[self._camera(camera)]
        if axis not in ("x", "y") or not math.isfinite(degrees) or abs(degrees) > 45:
            raise RigError("axis must be x or y and degrees within +-45")
        if axis == "x":
            cam.perturbation.rot_x_deg += degrees
        else:
            cam.perturbation.rot_y_deg += degrees
        self.world.invalidate()
        self._show()

    def set_camera_fov(self, camera: str, hfov_deg: float | None) -> None:
        cam = self.world.cameras[self._camera(camera)]
        if hfov_deg is not None and not 5.0 <= hfov_deg <= 90.0:
            raise RigError("hfov_deg must be within 5..90 (or null for the original lens)")
        cam.perturbation.hfov_deg = hfov_deg
        self.world.invalidate()
        self._show()

    def move_camera(self, camera: str, x_mm: float = 0.0, y_mm: float = 0.0, z_mm: float = 0.0) -> None:
        """Move a camera on the platform (forward, left, up, in mm), cumulatively; it keeps its
        orientation. The rig's camera body is drawn where it was built (no camera sees it)."""
        cam = self.world.cameras[self._camera(camera)]
        moved = [a + b for a, b in zip(cam.perturbation.moved_mm, (x_mm, y_mm, z_mm))]
        if not all(math.isfinite(v) and abs(v) <= 200.0 for v in moved):
            raise RigError("a camera moves at most 200 mm along each axis of the platform")
        cam.perturbation.moved_mm = (moved[0], moved[1], moved[2])
        self.world.invalidate()
        self._show()

    def reset_cameras(self) -> None:
        for cam in self.world.cameras.values():
            cam.perturbation.rot_x_deg = cam.perturbation.rot_y_deg = 0.0
            cam.perturbation.hfov_deg = None
            cam.perturbation.moved_mm = (0.0, 0.0, 0.0)
        self.world.invalidate()
        self._show()

    def set_arm_segment(self, segment: str, mm: float) -> None:
        """Change a segment of the real arm (the controller's firmware keeps its nominal geometry)."""
        if segment not in ARM_SEGMENTS:
            raise RigError(f"unknown arm segment {segment!r} ({', '.join(ARM_SEGMENTS)})")
        if not 50.0 <= mm <= 500.0:
            raise RigError("segment length must be within 50..500 mm")
        setattr(self.scene.arm, segment, float(mm))
        self.world.rebuild()
        self._show()

    def hold_board(self, board: CalibrationBoard | None = None) -> None:
        """Fix a calibration chessboard to the gripper (``CalibrationBoard()`` if none is given),
        as a lab clamps one for a hand-eye calibration; ``drop_board`` takes it off again. It is a
        visual only: it adds nothing to the physics, and the target and fingers work as before."""
        board = board if board is not None else CalibrationBoard()
        try:
            board.validate()
        except SceneError as exc:
            raise RigError(str(exc)) from exc
        self.world.board = board
        self.world.rebuild()
        self._show()

    def drop_board(self) -> None:
        """Take the calibration board off the gripper (the default rig has none)."""
        if self.world.board is not None:
            self.world.board = None
            self.world.rebuild()
            self._show()

    def collisions(self) -> list[dict[str, Any]]:
        """Every arm collision recorded: robot time, link, what it hit, depth (cheaper than truth)."""
        return self.world.collision_list()

    def clear_collisions(self) -> int:
        """Forget the recorded collisions (not the arm's latched stop); returns how many there were."""
        return self.world.clear_collisions()

    def move_target(self, x_mm: float, y_mm: float) -> None:
        self.world.move_target(x_mm, y_mm)
        self._show()

    def move_robot(self, x_mm: float, y_mm: float, heading_deg: float) -> None:
        """Carry the robot somewhere else; its odometry does not notice."""
        self.base.teleport((x_mm, y_mm, math.radians(heading_deg)))
        self.world.carried()
        self._show()

    def _show(self, timeout_s: float = 5.0) -> None:
        """Return once the cameras have delivered a frame of the changed scene.

        The test harness, not the robot: a change made by hand (a target or the robot
        carried elsewhere, a camera knocked) has no completion a host could wait for,
        so the rig waits for the next capture after it (never dropped) to be delivered
        and written to every open stream.
        """
        now = self.clock.now()
        self.world.request_frame(now)
        if not self.world.wait_published(now, timeout=timeout_s):
            log.warning("no frame of the changed scene published within %.1f s", timeout_s)
            return
        # A host's look follows its own last motion, which came before this change: so the
        # frame of the changed scene must have reached every reader before this returns.
        for side, sequence in (self.world.publication.sequences or {}).items():
            if not self.cameras.wait_served(side, int(sequence), timeout=timeout_s):
                log.warning("camera %s: a stream did not take the changed scene within %.1f s", side, timeout_s)
        time.sleep(0.02)  # and the reader's decode

    def reset_scene(self, scene: Scene) -> None:
        """A new table, target and start pose (the robot is carried to the start pose)."""
        try:
            scene.validate()
        except SceneError as exc:
            raise RigError(str(exc)) from exc
        self.arm.halt()
        self.arm.clear_faults()  # the robot is carried away: whatever it touched is gone
        self.base.halt()
        self.base.clear_faults()
        self.scene = scene
        self.world.scene = scene
        for cam in self.world.cameras.values():
            cam.build = scene.cameras
        start = scene.robot
        self.base.teleport((start.x_mm, start.y_mm, math.radians(start.heading_deg)))
        self.world.carried()
        self.world.rebuild()
        self._show()

"""The robot as the learned controller sees it: the three devices, vision, and the few
facts an operator configures — joint bounds for reaching, the wrist rule, thresholds.
``ControllerConfig`` (with its ``NavigationConfig``) is the configuration file's
``[controller]`` section itself: each field is a key, declared with the ``drivers.spec``
toolkit (default, range, meaning, unit).

No geometry is given here. The wrist rule (keep the gripper pointing down) is a
statement about how RAPL-II joint angles compose — each joint is measured from the
previous link — not a length or a camera parameter; the networks drive only the
rotor, shoulder and elbow, as in the paper.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from drivers import ArmCollision, DeviceError, DriverTimeout, LimitViolation, registry
from drivers.interfaces import Arm, MobileBase, StereoPair
from drivers.sections import PHYSICAL
from drivers.spec import Bool, Pair, Problems, Vector, integer, join, key, num, number, section
from noviced.vision import StereoFeatures, Vision

log = logging.getLogger(__name__)
# The second wait of a look whose first grab timed out (wall seconds).
LATE_CAMERA_WAIT_S = 5.0
# Longest wait (wall seconds) for the platform to come to rest after a bumper stop.
SETTLE_WAIT_S = 5.0


@dataclass(frozen=True)
class NavigationConfig:
    """Going round the table (``[controller.navigation]``; ``noviced.master`` drives it): the
    distances are the operator's, no table geometry is estimated (paper Figure 10)."""

    backoff_mm: float = key(300.0, number(0.0, 2000.0, lo_open=True),
                            "back-off from the table before turning: room to turn in place", "mm")
    past_table_mm: float = key(1200.0, number(0.0, 5000.0, lo_open=True),
                               "along the near edge, past its corner with room to turn", "mm")
    forward_mm: float = key(900.0, number(0.0, 5000.0, lo_open=True),
                            "along the side edge before the first look at the table", "mm")
    search_step_mm: float = key(200.0, number(0.0, 2000.0, lo_open=True),
                                "further along the side edge between looks (halved on each overshoot)", "mm")
    search_legs: int = key(8, integer(1, 50), "looks along the side edge before giving up")
    accept_offset_px: float = key(40.0, number(0.0, 2048.0, lo_open=True),
                                  "stop along the side edge (or lining up) once the target is this close to the "
                                  "middle of the view", "px")
    corner_margin_px: float = key(40.0, number(0.0, 2048.0),
                                  "an edge band ending this far inside the image ends at a table corner (nearer the "
                                  "border, lens distortion bends a straight band's ends enough to split it)", "px")
    speed_mm_s: float = key(300.0, number(0.0, 1500.0, lo_open=True), "driving speed while navigating", "mm/s")
    creep_speed_mm_s: float = key(120.0, number(0.0, 1500.0, lo_open=True),
                                  "speed of the last creep up to the table, when no full approach step is allowed",
                                  "mm/s")
    creep_max_mm: float = key(200.0, number(0.0, 1000.0, lo_open=True), "longest creep up to the table", "mm")
    creep_margin_mm: float = key(30.0, number(0.0, 500.0, lo_open=True),
                                 "back-off once a creep (or a search or approach step) touches the table", "mm")
    bumper_backoff_mm: float = key(120.0, number(0.0, 1000.0, lo_open=True),
                                   "back-off after a bumper stop on the way round (a drive also side-steps this "
                                   "much away from the table), then the rest re-planned; a turn or a drive meeting "
                                   "the table again backs off or side-steps this much more each time", "mm")
    bumper_retries: int = key(3, integer(0, 20),
                              "bumper stops backed off from in one motion before the dock ends with the fault")


@dataclass(frozen=True)
class ControllerConfig:
    """What an operator sets (``[controller]``); the defaults suit the CRS Plus on the Labmate
    (and the rig). The arm's speed is ``devices.arm.speed_pct`` alone: the daemon sets it
    when the arm opens."""

    # The reaching network's output bounds: a posture is reachable iff every joint is inside.
    rotor_deg: tuple[float, float] = key((-25.0, 25.0), Pair(*PHYSICAL.bounds_deg[0]),
                                         "reaching bounds of the rotor (waist); inside the arm's joint limits", "deg")
    shoulder_deg: tuple[float, float] = key((20.0, 110.0), Pair(*PHYSICAL.bounds_deg[1]),
                                            "reaching bounds of the shoulder", "deg")
    elbow_deg: tuple[float, float] = key((-125.0, -5.0), Pair(*PHYSICAL.bounds_deg[2]),
                                         "reaching bounds of the elbow", "deg")
    # With the wrist roll fixed, the fingers' closing line turns with the rotor; 16 deg out, one
    # pad hides behind the other in the camera on that side, and the gripper went unseen after
    # 52 of the reaching bench's 168 reaches (every reach to its left, right and corner regions).
    roll_with_rotor: bool = key(True, Bool(),
                                "turn the wrist roll with the rotor, so the fingers close along the platform's "
                                "left-right axis at any rotor angle and both pads stay in both cameras' view "
                                "(false: the roll stays 0)")
    park_deg: tuple[float, ...] = key((0.0, 90.0, 0.0, 0.0, 0.0), Vector(5, "inside the arm's joint limits"),
                                      "all five joints while driving: out of both cameras' view", "deg")
    gripper_open_mm: float = key(75.0, number(*PHYSICAL.gripper_mm), "opening before a grasp", "mm")
    gripper_closed_mm: float = key(0.0, number(*PHYSICAL.gripper_mm),
                                   "commanded width to grasp; below gripper_open_mm", "mm")
    # Operations.
    approach_step_mm: float = key(60.0, number(1.0, 500.0), "one approaching step towards the table", "mm")
    approach_speed_mm_s: float = key(250.0, number(0.0, 1500.0, lo_open=True), "speed of approaching steps", "mm/s")
    center_threshold_px: float = key(6.0, number(0.5, 64.0), "target this close to the image middle is centred",
                                     "px")
    parallel_threshold: float = key(0.01, number(0.001, 0.5),
                                    "mean edge slope counted as square to the table (0.01 ~ 2 deg)", "rows/col")
    # Every reaching threshold is the error at the gripper: each image's pixels are sized by how
    # far apart the pads show (Skills.GripperScale), so one figure holds at any distance, lens
    # and camera placement. The pads' centroids lie the opening plus one pad's thickness apart.
    pad_spacing_beyond_opening_mm: float = key(8.0, number(0.0, 100.0),
                                               "the pads' centroids lie the commanded opening plus this apart (one "
                                               "pad's thickness)", "mm")
    # Figure 10's REACH_THRESHOLD: adjust only when the reaching error would endanger the grasp.
    # The fingers open 75 mm round a 40 mm target (+-17 mm); 8 mm keeps a margin.
    reach_threshold_mm: float = key(8.0, number(0.1, 100.0), "adjust when a reach's error at the gripper exceeds this",
                                    "mm")
    # Once adjusting, go to what vision can tell apart (G and T wander 0.2 mm between looks).
    adjust_threshold_mm: float = key(2.0, number(0.1, 100.0), "adjusting stops once the error at the gripper is "
                                     "under this", "mm")
    grasp_tolerance_mm: float = key(12.0, number(0.1, 100.0), "grasp anyway within this when adjusting stops short; "
                                    ">= reach_threshold_mm", "mm")
    reach_margin_deg: float = key(4.0, number(0.0, 30.0), "approach further while a reach is this close to a bound",
                                  "deg")
    max_adjust_steps: int = key(8, integer(0, 100), "adjusting steps per reach")
    max_reach_attempts: int = key(3, integer(1, 20), "reach-adjust-grasp attempts in one dock")
    # A reach's descent, and every adjusting correction, stops before the grasp point ends this
    # many pixels below the target's centre in both images (Skills.descent_fraction): the centre
    # is 20 mm above the table top and the fingertips 10 mm below the grasp point, so they touch
    # the top 10 mm (about 3.3 px at the docked distance) below the centre. 1.5 px leaves ~5 mm
    # (bench seed 107 ended a reach at 3.3 px and touched the table while adjusting).
    table_clearance_px: float = key(1.5, number(0.0, 50.0),
                                    "a reach's descent, or a downward adjusting correction, stops before the grasp "
                                    "point is this far below the target in both images (the fingertips reach 10 mm "
                                    "below it)", "px")
    probe_deg: float = key(1.5, number(0.0, 10.0, lo_open=True),
                           "joint motion of each probe when adjusting measures the local image Jacobian (after two "
                           "stalled corrections)", "deg")
    probe_max_step_deg: float = key(3.0, number(0.0, 20.0, lo_open=True),
                                    "largest joint change of a first step along the probed Jacobian (doubling "
                                    "after each step that helps, to 4 times this)", "deg")
    raise_deg: float = key(12.0, number(0.0, 45.0, lo_open=True),
                           "shoulder up and elbow down by this: the posture a reach arrives from (and the lift where "
                           "the forearm cannot turn up)", "deg")
    # The lift after a grasp: the forearm up by this about the elbow (Skills.raise_arm), down to
    # raise_deg where the arm's limits allow no more. (The raise_deg shoulder move lifted a held
    # target only 18 mm at seed 101's far reach, and lowered it past a vertical upper arm.)
    lift_deg: float = key(20.0, number(0.0, 60.0, lo_open=True),
                          "the lift after a grasp: the forearm up by this about the elbow", "deg")
    held_rise_px: float = key(5.0, number(0.0, 100.0, lo_open=True),
                              "a held target moves at least this much in both images when lifted (and not down by "
                              "more)", "px")
    # Adaptation (paper 7): an observation a network misses by more than this replaces the
    # stored samples within stale_radius (fraction of each input's span) around it.
    reaching_stale_deg: float = key(2.0, number(0.0, 90.0, lo_open=True),
                                    "a reach the reaching network misses by more than this makes its neighbours stale",
                                    "deg")
    approaching_stale: float = key(0.5, number(0.0, 1.0, lo_open=True),
                                   "the same for the approaching network's output (1 legal, 0 illegal)")
    stale_radius: float = key(0.12, number(0.0, 1.0),
                              "stale samples within this of the new one are replaced", "of input span")
    explore_samples: int = key(22, integer(1, 500), "postures of the mini sweep when the reaching map looks stale")
    explore_train_steps: int = key(300000, integer(0, 100_000_000),
                                   "presentations right after that sweep, before the next reach (Adam's: "
                                   "a tenth of the paper rule's cost each)")
    relearn_samples: int = key(63, integer(1, 500),
                               "when the sweep shows the whole map moved, re-learn it with this many samples")
    relearn_train_steps: int = key(600000, integer(0, 100_000_000), "presentations after a re-learn")
    view_change_fit_px: float = key(1.5, number(0.0, 50.0),
                                    "the mini sweep revisits stored postures; when the whole map moved and each "
                                    "camera's homography from the old sightings to the new fits 90 % of them this "
                                    "well, the rest of the set is carried over through it instead of re-swept "
                                    "(0: always re-sweep)", "px")
    # A target view this far (px, or 5 spreads) off the stereo relation of the robot's own
    # gripper sightings means a camera has moved: re-learn before believing "out of reach".
    stereo_residual_px: float = key(6.0, number(0.0, 100.0, lo_open=True),
                                    "a target view this far (or 5 spreads) off the stereo relation of the gripper's "
                                    "sightings means a camera moved: re-learn before believing out of reach", "px")
    # Training.
    training_backoff_mm: float = key(500.0, number(0.0, 5000.0, lo_open=True),
                                     "back from the table for a reaching sweep (lower postures would meet the table "
                                     "top)", "mm")
    adjust_perturbation_deg: float = key(4.0, number(0.0, 20.0, lo_open=True),
                                         "largest perturbation per joint when training adjusting, and the adjusting "
                                         "network's output range", "deg")
    turn_training_deg: tuple[float, float] = key((-12.0, 12.0), Pair(-20.0, 20.0),
                                                 "random turns of the turning procedure (inside the centering "
                                                 "network's +-20 deg output range)", "deg")
    navigation: NavigationConfig = section(NavigationConfig, "navigation round the table")

    def bounds(self) -> list[tuple[float, float]]:
        return [self.rotor_deg, self.shoulder_deg, self.elbow_deg]

    def validate(self, prefix: str, problems: Problems) -> None:
        """Checks across the section's own keys (each only when both parsed; the toolkit's
        hook): a closed gripper below the open one, the grasp tolerance not below the reach
        threshold. The checks against the devices are ``noviced.config``'s."""
        open_key, closed_key = join(prefix, "gripper_open_mm"), join(prefix, "gripper_closed_mm")
        if problems.usable(open_key, closed_key) and not self.gripper_closed_mm < self.gripper_open_mm:
            problems.add(closed_key, f"{num(self.gripper_closed_mm)} must be below {open_key} "
                                     f"({num(self.gripper_open_mm)})")
        tolerance_key, threshold_key = join(prefix, "grasp_tolerance_mm"), join(prefix, "reach_threshold_mm")
        if problems.usable(tolerance_key, threshold_key) and self.grasp_tolerance_mm < self.reach_threshold_mm:
            problems.add(tolerance_key, f"{num(self.grasp_tolerance_mm)} is below {threshold_key} "
                                        f"({num(self.reach_threshold_mm)})")


def bumped(exc: DeviceError) -> bool:
    """Whether a platform motion was ended by its bumper meeting something (the table)."""
    return "bumper" in exc.faults


def _acknowledging_bumper(base: MobileBase, attempts: int, what: str, send: Callable[[], None]) -> None:
    """``send()`` the rest of a motion away from what the bumper touched, its latched fault
    acknowledged first; again, up to ``attempts`` motions, while a bumper stop ends it."""
    for attempt in range(attempts):
        # Braking after a fault stop, the platform still moves towards what it met: a motion
        # the other way sent now brakes first and presses on (seed 8's turn-backs tripped
        # again at 12.8 mm of compression each). Let it come to rest first.
        settle_until = time.monotonic() + SETTLE_WAIT_S
        while base.status().moving and time.monotonic() < settle_until:
            time.sleep(0.01)
        base.clear_faults()
        try:
            send()
            return
        except DeviceError as exc:
            if not bumped(exc) or attempt == attempts - 1:
                raise
            log.warning("%s: %s; acknowledged, the rest sent again", what, exc)


def back_away(base: MobileBase, distance_mm: float, speed_mm_s: float | None = None, attempts: int = 3) -> None:
    """Back ``distance_mm`` straight away from what the bumper just touched, its latched fault
    acknowledged first.

    A bumper can trip again after the stop that ended the motion: the platform brakes on into
    the table after the fault, and the switch closes anew once the first fault is acknowledged,
    its fault stop latching a debounce later. The back-off is then refused (the platform has
    not moved) or ended a few millimetres out (``MOVE ended by fault: bumper``). Either is
    acknowledged and the rest of the back-off, measured from odometry, sent again,
    ``attempts`` motions in all; a bumper stop that persists raises, as any other fault does."""
    start = base.odometry()

    def send() -> None:
        now = base.odometry()
        backed = -((now.x_mm - start.x_mm) * math.cos(start.heading_rad)
                   + (now.y_mm - start.y_mm) * math.sin(start.heading_rad))
        if distance_mm - backed >= 1.0:
            base.move(-(distance_mm - backed), speed_mm_s=speed_mm_s)

    _acknowledging_bumper(base, attempts, f"backing off {distance_mm:.0f} mm", send)


def turn_back(base: MobileBase, turned_deg: float, release_deg: float = 5.0, attempts: int = 3) -> None:
    """Undo the last ``release_deg`` (at most ``turned_deg``) of a turn in place that the bumper
    ended: a corner of the platform swept into the table. Backing straight away does not
    always free such a corner (with the platform turned near parallel to the edge it slides
    along it, still pressing: seed 8's side-step turn, three back-offs each ended at once);
    turning back retraces the sweep. Retried as ``back_away`` is."""
    angle = -math.copysign(min(abs(turned_deg), release_deg), turned_deg)
    if abs(angle) < 0.2:
        return
    goal = base.odometry().heading_rad + math.radians(angle)

    def send() -> None:
        remaining = math.degrees(math.remainder(goal - base.odometry().heading_rad, math.tau))
        if abs(remaining) >= 0.2:
            base.turn(remaining)

    _acknowledging_bumper(base, attempts, f"turning back {angle:.1f} deg", send)


def collided(exc: DeviceError) -> bool:
    """Whether an arm motion was ended by a collision stop (``drivers.ArmCollision``); the arm
    then refuses motion until ``arm.clear_faults()``."""
    return isinstance(exc, ArmCollision)


def full_posture(joints3: Sequence[float], roll_with_rotor: bool = True) -> list[float]:
    """Rotor, shoulder, elbow -> all five RAPL-II joints: the gripper pointing straight down and,
    with ``roll_with_rotor``, rolled by the rotor's angle, which (the roll axis pointing down)
    turns the fingers back to close along the platform's left-right axis."""
    rotor, shoulder, elbow = (float(v) for v in joints3)
    return [rotor, shoulder, elbow, -90.0 - shoulder - elbow, rotor if roll_with_rotor else 0.0]


def rig_sections(devices: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """The three device sections (plain tables, as in ``[devices.*]``) that reach the devices
    where a rig's info line says they are: the ``labmate`` and ``crsplus`` ports, the
    ``cameras.left``/``right`` sources."""
    return {"base": {"interface": "labmate", "port": devices["labmate"]},
            "arm": {"interface": "crsplus", "port": devices["crsplus"]},
            "cameras": {"interface": "videocapture", "left": devices["cameras"]["left"],
                        "right": devices["cameras"]["right"]}}


@contextlib.contextmanager
def open_robot(devices: Mapping[str, Any], config: ControllerConfig | None = None,
               speed_pct: int | None = None) -> Iterator[Robot]:
    """The three devices opened through the backend registry as a Robot; closed again, in
    reverse order, however the block ends. ``devices`` is a rig's info line (``labmate``
    and ``crsplus`` ports, ``cameras.left``/``right`` sources) or, with a ``base``, ``arm``
    and ``cameras`` key, the three device sections themselves (tables as in ``[devices.*]``,
    or parsed sections: ``interface = "virtual"`` works too). With ``speed_pct`` the arm's
    speed is set to it once opened (otherwise it is left as the arm has it)."""
    sections = dict(devices) if "base" in devices else rig_sections(devices)
    with contextlib.ExitStack() as stack:
        base = stack.enter_context(registry.open_base(sections["base"]))
        arm = stack.enter_context(registry.open_arm(sections["arm"]))
        cameras = _closing(stack, registry.open_cameras(sections["cameras"]))
        if speed_pct is not None:
            arm.set_speed(speed_pct)
        yield Robot(base, arm, cameras, Vision(), config or ControllerConfig())


def _closing(stack: contextlib.ExitStack, device: StereoPair) -> StereoPair:
    stack.callback(device.close)
    return device


def _settled_since(device: object, now: float) -> float:
    settled = getattr(device, "settled_since", None)
    return float(settled()) if callable(settled) else now


@dataclass
class Robot:
    """Devices + vision, with the conveniences every operation needs."""

    base: MobileBase
    arm: Arm
    cameras: StereoPair
    vision: Vision
    config: ControllerConfig = field(default_factory=ControllerConfig)
    looks: int = 0
    _joints3: list[float] | None = None  # what this controller last commanded (saves a W0 round trip)

    def look(self) -> StereoFeatures:
        """Features from a stereo pair exposed after the last motion ended.

        Every decision and training sample comes from here: both frames were exposed
        (by their own timestamps) after the host received the completion of the arm's
        and the platform's last motions, so no frame taken before or during the motion
        a look follows is ever used; a queued or late frame is skipped, not used.
        """
        since = self.settled_since()
        try:
            pair = self.cameras.grab(after=since)
        except DriverTimeout as exc:
            # A camera late by more than the grab's timeout (a frame grabber's hiccup, or the
            # rig's renderer starved on a loaded host) is waited for once more before the
            # look fails: a late frame is no reason to abandon the task.
            log.warning("look: %s; waiting once more", exc)
            pair = self.cameras.grab(after=since, timeout=LATE_CAMERA_WAIT_S)
        self.looks += 1
        return self.vision.stereo(pair)

    def settled_since(self) -> float:
        """Host ``time.monotonic()`` at which the later of the arm's and the platform's last
        motions ended (now for a device whose driver cannot say)."""
        now = time.monotonic()
        return max(_settled_since(self.base, now), _settled_since(self.arm, now))

    def set_arm(self, joints3: Sequence[float]) -> None:
        self._joints3 = None
        self.arm.move_to(full_posture(joints3, self.config.roll_with_rotor))
        self._joints3 = [float(v) for v in joints3]

    def set_arm_until_contact(self, joints3: Sequence[float]) -> list[float] | None:
        """Move the arm; if a collision stop ends the motion (a finger on the table), acknowledge
        it and return the posture the arm stopped in (None: it arrived). Only the arm's own
        collision stop is handled here; any other device error propagates."""
        try:
            self.set_arm(joints3)
        except ArmCollision as exc:
            log.info("arm: collision stop on the way to %s: %s", [round(float(v), 1) for v in joints3], exc)
            self.arm.clear_faults()
            self._joints3 = None
            return self.arm_joints3()
        return None

    def arm_joints3(self) -> list[float]:
        if self._joints3 is None:
            self._joints3 = self.arm.commanded()[:3]
        return list(self._joints3)

    def park(self) -> None:
        self._joints3 = None
        self.arm.move_to(list(self.config.park_deg))

    def posture_allowed(self, joints3: Sequence[float]) -> bool:
        """Whether the whole posture (wrist included) is inside the arm's configured limits."""
        try:
            self.arm.limits.check(full_posture(joints3, self.config.roll_with_rotor))
        except LimitViolation:
            return False
        return True

    def within_bounds(self, joints3: Sequence[float]) -> bool:
        return all(lo <= value <= hi for value, (lo, hi) in zip(joints3, self.config.bounds()))

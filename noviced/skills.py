"""The robot's operations (paper section 4): approach, center, parallel, reach, adjust, grasp
and raise — each one call with a clear result — and the networks they consult.

Every observation an operation makes is also a sample of the mapping it used: with
``learn=True`` (online training, the default) reaching and adjusting attempts join the
reaching and adjusting sets and turns join the turning sets (Kuperstein-style
refinement, paper 5 and 7); the background trainer folds them in.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from noviced.nets import Network, may_approach, reachable
from noviced.robot import Robot
from noviced.training import gripper_vector, target_vector
from noviced.vision import StereoFeatures

log = logging.getLogger(__name__)

HEURISTIC = "heuristic"
NETWORK = "network"
# The measured Jacobian's trust radius grows to at most this many times probe_max_step_deg.
MAX_TRUST_STEPS = 4
# Of the raise move (``ControllerConfig.raise_deg``, about 50 mm at the gripper): how far a
# posture is lifted off the contact a collision stop ended it in.
CONTACT_LIFT_FRACTION = 0.3


@dataclass
class Result:
    """What an operation did: ``ok`` and a reason when not, plus its measurements."""

    operation: str
    ok: bool
    reason: str = ""
    data: dict[str, Any] = field(default_factory=dict)


def raised(joints: Sequence[float], lift_deg: float) -> list[float]:
    """A posture (rotor, shoulder, elbow) after the raise move by ``lift_deg``: the shoulder up
    and the elbow down by as much, so the forearm keeps its direction and the wrist rule keeps
    the gripper pointing down (the move that lifts a grasped target and that a reach arrives by)."""
    rotor, shoulder, elbow = joints
    return [rotor, shoulder + lift_deg, elbow - lift_deg]


def reaching_error(gripper: list[float], desired: list[float]) -> float:
    """Paper eq. (1) in each image, averaged over the two images (pixels)."""
    left = math.hypot(gripper[0] - desired[0], gripper[1] - desired[1])
    right = math.hypot(gripper[2] - desired[2], gripper[3] - desired[3])
    return (left + right) / 2.0


def reaching_error_mm(gripper: list[float], desired: list[float], px_per_mm: tuple[float, float]) -> float:
    """Paper eq. (1) as the distance it means at the gripper: each image's G-D distance over
    that image's pixels per millimetre at the gripper (``GripperScale``), averaged (mm)."""
    left = math.hypot(gripper[0] - desired[0], gripper[1] - desired[1]) / px_per_mm[0]
    right = math.hypot(gripper[2] - desired[2], gripper[3] - desired[3]) / px_per_mm[1]
    return (left + right) / 2.0


class GripperScale:
    """How many pixels a millimetre at the gripper is, in each image, from the gripper itself.

    The two pads' centroids lie the commanded opening plus one pad's thickness apart
    (``ControllerConfig.pad_spacing_beyond_opening_mm``); each sighting of both pads shows that
    distance in pixels at the gripper's own depth. No camera model is needed, and a changed
    lens or a moved camera is measured afresh at the next sighting. Seen obliquely, the
    opening looks shorter, so the scale errs small and an error in millimetres errs large: a
    threshold in millimetres is then met later, never early.
    """

    def __init__(self) -> None:
        self.px_per_mm: tuple[float, float] | None = None

    def update(self, features: StereoFeatures, spacing_mm: float | None) -> None:
        spans = (features.left.pad_span_px, features.right.pad_span_px)
        if spacing_mm is None or spacing_mm <= 0 or spans[0] is None or spans[1] is None:
            return
        self.px_per_mm = (spans[0] / spacing_mm, spans[1] / spacing_mm)


@dataclass
class Networks:
    """The controller's networks, by role."""

    approaching: Network
    centering: Network
    paralleling: Network
    reaching: Network
    adjusting: Network
    extra: dict[str, Network] = field(default_factory=dict)  # comparison variants (Gaussian outputs)

    def all(self) -> list[Network]:
        return [self.approaching, self.centering, self.paralleling, self.reaching, self.adjusting,
                *self.extra.values()]


class TargetDisparity:
    """How far apart the two images show the target, by its row: learned from every look
    that sees it in both, to tell where a camera that has lost it would see it.

    On the table the target's row tells its distance, and the toed-in cameras' disparity
    (left u minus right u) follows from the distance: on the rig about -160 px at 1.2 m
    from the table (row 30), -45 at row 90, near 0 where the optical axes cross, +40 at the
    docked distance (row 130). So a target one camera sees to one side can be on the other
    side of the stereo middle that centering aims for (seed 124: right image u = 167, right
    of its centre, left image u = 5; turning right lost it in both). No geometry is
    assumed: the relation is what the robot has seen.
    """

    def __init__(self, max_samples: int = 400, neighbours: int = 5, max_row_gap_px: float = 12.0) -> None:
        self._rows: list[float] = []
        self._disparities: list[float] = []
        self.max_samples, self.neighbours, self.max_row_gap_px = max_samples, neighbours, max_row_gap_px

    def __len__(self) -> int:
        return len(self._rows)

    def observe(self, features: StereoFeatures) -> None:
        left, right = features.left.target, features.right.target
        if left is None or right is None:
            return
        self._rows.append((left[1] + right[1]) / 2.0)
        self._disparities.append(left[0] - right[0])
        if len(self._rows) > self.max_samples:
            del self._rows[0], self._disparities[0]

    def at_row(self, row: float) -> float | None:
        """The median disparity of the sightings nearest in row, or None without enough of
        them within ``max_row_gap_px`` (no extrapolation)."""
        if not self._rows:
            return None
        rows = np.asarray(self._rows)
        gaps = np.abs(rows - row)
        nearest = np.argsort(gaps)[: self.neighbours]
        nearest = nearest[gaps[nearest] <= self.max_row_gap_px]
        if len(nearest) < min(3, self.neighbours):
            return None
        return float(np.median(np.asarray(self._disparities)[nearest]))


class Skills:
    """The operations, bound to one robot and its networks."""

    def __init__(self, robot: Robot, nets: Networks, learn: bool = True) -> None:
        self.robot = robot
        self.nets = nets
        self.learn = learn
        self.disparity = TargetDisparity()
        self.scale = GripperScale()

    # -- turning ---------------------------------------------------------------------
    def search_direction(self, features: StereoFeatures) -> bool | None:
        """For a target seen by one camera only: True to turn right (clockwise), False left,
        None if neither camera sees it.

        Where the other camera would see it is estimated from the disparity learned at its
        row (``TargetDisparity``), and the turn goes towards the side of the stereo middle
        that centering aims for. Without sightings at that row, towards the side of the
        image it is on (right in 172 of 173 sampled one-camera views, by bearing)."""
        left, right = features.left, features.right
        seen = left if left.target is not None else right
        if seen.target is None:
            return None
        disparity = self.disparity.at_row(seen.target[1])
        if disparity is None:
            return seen.target[0] > seen.centre_x
        if seen is left:
            u_left, u_right = seen.target[0], seen.target[0] - disparity
        else:
            u_left, u_right = seen.target[0] + disparity, seen.target[0]
        return (u_left - left.centre_x) + (u_right - right.centre_x) > 0

    def center(self, features: StereoFeatures | None = None, gain: float = 1.0) -> Result:
        """Rotate the platform so the target's horizontal positions move to the image centres
        (``gain`` < 1: that fraction of the network's rotation).

        The stereo middle is the aim (the two errors' mean to zero, as ``center_error``
        judges), and the network is given that mean in both inputs, as paralleling is given
        the mean slope: a rotation shifts the target by nearly the same in both images, so
        every training sample lies near the diagonal, while the errors themselves differ by
        the disparity, up to 160 px far from the table. Given (-105, +53) there (bench seed
        152), the network extrapolated a turn the wrong way, four times in a row."""
        features = features or self.robot.look()
        left, right = features.left.target, features.right.target
        if left is None or right is None:
            return Result("center", False, "target not seen in both images")
        errors = [left[0] - features.left.centre_x, right[0] - features.right.centre_x]
        mean = (errors[0] + errors[1]) / 2.0
        rotation = gain * float(self.nets.centering.predict([mean, mean])[0])
        self.robot.base.turn(rotation)
        after = self.robot.look()
        data = {"center_error_px": errors, "rotation_deg": rotation}
        if self.learn and after.left.target is not None and after.right.target is not None:
            change = [left[0] - after.left.target[0], right[0] - after.right.target[0]]
            self.learn_sample(self.nets.centering, change, [rotation])
            data["center_error_after_px"] = [after.left.target[0] - after.left.centre_x,
                                             after.right.target[0] - after.right.centre_x]
        return Result("center", True, data=data)

    def center_error(self, features: StereoFeatures) -> float | None:
        left, right = features.left.target, features.right.target
        if left is None or right is None:
            return None
        return abs((left[0] - features.left.centre_x) + (right[0] - features.right.centre_x)) / 2.0

    def parallel(self, features: StereoFeatures | None = None, max_turns: int = 3) -> Result:
        """Turn the platform square to the table edge (paper 4.3): minimise the sum of the
        two images' slope errors, the desired slopes being zero.

        Square to an edge, the two toed-in cameras see it with slopes of opposite sign, so
        each image's own slope is not zero there, only their sum; the network is therefore
        given the mean slope in both inputs (the slope change a rotation makes is nearly the
        same in both images, so this lies where its training samples do). Repeated, up to
        ``max_turns``, until the mean slope is under the configured threshold.
        """
        features = features or self.robot.look()
        rotations: list[float] = []
        slopes: list[float | None] = [features.left.edge_slope, features.right.edge_slope]
        if None in slopes:
            return Result("parallel", False, "table edge not seen in both images")
        for _ in range(max_turns):
            left, right = features.left.edge_slope, features.right.edge_slope
            if left is None or right is None:
                break
            error = (left + right) / 2.0
            if abs(error) <= self.robot.config.parallel_threshold:
                break
            rotation = float(self.nets.paralleling.predict([error, error])[0])
            self.robot.base.turn(rotation)
            rotations.append(rotation)
            after = self.robot.look()
            if self.learn and after.left.edge_slope is not None and after.right.edge_slope is not None:
                change = [left - after.left.edge_slope, right - after.right.edge_slope]
                self.learn_sample(self.nets.paralleling, change, [rotation])
            features = after
        return Result("parallel", True, data={"slopes": slopes, "rotation_deg": sum(rotations),
                                              "turns": len(rotations)})

    # -- approaching -----------------------------------------------------------------
    def may_approach(self, features: StereoFeatures) -> bool | None:
        e_left, e_right = features.left.edge_y, features.right.edge_y
        if e_left is None or e_right is None:
            return None
        return may_approach(self.nets.approaching, e_left, e_right)

    def approach(self, features: StereoFeatures | None = None) -> Result:
        """One fixed step forward, if the approaching network says it is safe."""
        features = features or self.robot.look()
        allowed = self.may_approach(features)
        if allowed is None:
            # No edge in view: the table is far, nothing to collide with yet.
            allowed = True
        if not allowed:
            return Result("approach", False, "too close to the table for another step")
        self.robot.base.move(self.robot.config.approach_step_mm, speed_mm_s=self.robot.config.approach_speed_mm_s)
        return Result("approach", True, data={"step_mm": self.robot.config.approach_step_mm})

    # -- the arm ------------------------------------------------------------------------
    def predict_reach(self, target: list[float]) -> tuple[list[float], bool]:
        """The reaching network's posture for a target, and whether it is reachable: every
        joint within the network's bounds (paper 4.4) and the wrist within the arm's limits."""
        joints = [float(v) for v in self.nets.reaching.predict(target)]
        return joints, reachable(joints, self.robot.config.bounds()) and self.robot.posture_allowed(joints)

    def reachable_with_margin(self, joints: list[float]) -> bool:
        """Inside the reaching bounds by the configured margin on every joint."""
        margin = self.robot.config.reach_margin_deg
        return all(lo + margin <= value <= hi - margin for value, (lo, hi) in zip(joints, self.robot.config.bounds()))

    def reach(self, features: StereoFeatures | None = None) -> Result:
        """Put the gripper where the reaching network says the target is (paper 4.4)."""
        features = features or self.robot.look()
        target = target_vector(features)
        if target is None:
            return Result("reach", False, "target not seen in both images")
        joints, ok = self.predict_reach(target)
        if not ok:
            return Result("reach", False, "target out of reach", {"joints_deg": joints, "target_px": target})
        self.robot.arm.open_gripper()
        # Arrive from above: first the posture raised (the same joint move that lifts a grasped
        # target), then down onto the target, so the open fingers never sweep into it sideways.
        above = raised(joints, self.robot.config.raise_deg)
        data: dict[str, Any] = {"target_px": target}
        stopped = None
        if self.robot.posture_allowed(above):
            stopped = self.robot.set_arm_until_contact(above)
            if stopped is None:
                joints, fraction = self._guarded_descent(above, joints, target)
                if fraction < 1.0:
                    data["descent_fraction"] = fraction
        if stopped is None:
            stopped = self.robot.set_arm_until_contact(joints)
        if stopped is not None:
            # The fingers met the table (or something on it) on the way down: the target's
            # base is there, so the grasp point belongs a little above. Lift clear of the
            # contact and go on from what the cameras see (the adjust corrects the rest).
            joints = self._clear_of_contact(stopped)
            self.robot.set_arm(joints)
            data["contact"] = True
        seen = self._observe_gripper(joints)
        data.update({"joints_deg": joints, "gripper_px": seen})
        if seen is None:
            return Result("reach", False, "gripper not seen after reaching", data)
        data["error_px"] = reaching_error(seen, target)
        data["error_mm"] = self.error_mm(seen, target)
        return Result("reach", True, data=data)

    def _guarded_descent(self, above: list[float], joints: list[float],
                         target: list[float]) -> tuple[list[float], float]:
        """The reach posture, or a higher one on the way down to it, such that the grasp point
        does not end below the target in the images (``descent_fraction``), and that fraction.

        Watched, not assumed: the gripper is looked at over the target (``above``) and half way
        down; the rest of the descent is extrapolated from that motion. A reaching map gone
        stale (a knocked camera) is caught too, since the gripper and the target are seen by
        the same cameras. Unseen at either look, the descent is made as planned.
        """
        high = self._observe_gripper(above)
        if high is None:
            return joints, 1.0
        middle = [a + 0.5 * (j - a) for a, j in zip(above, joints)]
        stopped = self.robot.set_arm_until_contact(middle)
        if stopped is not None:
            return self._clear_of_contact(stopped), 0.5
        half = self._observe_gripper(middle)
        if half is None:
            return joints, 1.0
        fraction = descent_fraction(high, half, target, self.robot.config.table_clearance_px)
        if fraction >= 1.0:
            return joints, 1.0
        log.info("reach: the descent would take the grasp point below the target; stopped at %.2f of it", fraction)
        return [a + fraction * (j - a) for a, j in zip(above, joints)], fraction

    def adjust(self, target: list[float], method: str = HEURISTIC, threshold_mm: float | None = None,
               max_steps: int | None = None, seen: list[float] | None = None,
               threshold_px: float | None = None) -> Result:
        """Correct the gripper towards ``target`` (both images) until the reaching error is
        under the threshold: the heuristic (paper eq. 8) or the adjusting network.

        The threshold is the error at the gripper, ``threshold_mm`` (default
        ``ControllerConfig.adjust_threshold_mm``), each image's pixels sized by the pads
        (``GripperScale``); ``threshold_px`` instead asks for the paper's own image error. With
        no opening commanded yet, the gripper is opened first (the pads' spacing is that opening).

        A correction that makes the error worse is undone (back to the best posture seen)
        and the next one is taken at half the gain: near the target the mapping's local
        errors can make the full step overshoot, and an adjusting loop must never walk
        the gripper away. When two corrections in a row have not helped, the method's
        map is wrong here; the loop then measures the local image Jacobian instead — one
        small probe motion per joint, watched by both cameras — and steps by least squares
        on it (updated by Broyden's rule after each step, probed afresh after a failure).
        The result's ``joints_deg`` is the posture the arm is left in.
        """
        if method not in (HEURISTIC, NETWORK):
            raise ValueError(f"adjusting method must be {HEURISTIC!r} or {NETWORK!r}, got {method!r}")
        cfg = self.robot.config
        limit_mm = cfg.adjust_threshold_mm if threshold_mm is None else threshold_mm
        steps = cfg.max_adjust_steps if max_steps is None else max_steps
        joints = self.robot.arm_joints3()
        if threshold_px is None and self.robot.arm.gripper_command_mm is None:
            # The pads lie the commanded opening apart, and none was commanded yet (a daemon
            # just started): open, as a reach does before it moves.
            self.robot.arm.open_gripper()
            seen = None
        # ``seen``: the gripper as last sighted in this very posture (a reach's), so no second
        # look of the unmoved arm is taken, whose fresh sensor noise would read as a change.
        if seen is None or (threshold_px is None and self.scale.px_per_mm is None):
            seen = self._observe_gripper(joints)
        else:
            seen = list(seen)
        if seen is None:
            return Result("adjust", False, "gripper not seen", {"errors_px": [], "steps": 0})
        if threshold_px is None and self.scale.px_per_mm is None:
            return Result("adjust", False, "one pad only in view: the error at the gripper is unknown",
                          {"errors_px": [], "steps": 0})

        def within(sighting: list[float]) -> bool:
            if threshold_px is not None:
                return reaching_error(sighting, target) <= threshold_px
            error = self.error_mm(sighting, target)
            return error is not None and error <= limit_mm

        errors = [reaching_error(seen, target)]
        errors_mm = [self.error_mm(seen, target)]
        best = (errors[-1], joints, seen)
        last = seen
        gain, stalls, probes, lost, contacts, limited = 1.0, 0, 0, 0, 0, 0
        # The measured Jacobian's trust radius: doubled after each step along it that helped
        # (a moved camera left the gripper 38 mm off, which 3 deg steps did not cover in the
        # steps there were), back to probe_max_step_deg when one did not.
        reach_deg = cfg.probe_max_step_deg
        jacobian: np.ndarray | None = None
        step = 0

        def outcome() -> dict[str, Any]:
            return {"errors_px": errors, "errors_mm": errors_mm, "steps": step, "joints_deg": best[1],
                    "best_error_px": best[0], "best_error_mm": self.error_mm(best[2], target), "probes": probes}

        def stop(reason: str, **extra: Any) -> Result:
            self._return_to(best, self.robot.arm_joints3())
            return Result("adjust", False, reason, {**outcome(), **extra})

        while not within(last) and step < steps:
            _error, joints, seen = best
            if jacobian is None and stalls >= 2 and probes < 2 * 3:
                jacobian = self._probe_jacobian(joints, seen)
                probes += 3
                if jacobian is None:
                    return stop("gripper lost while probing")
            step += 1
            if jacobian is not None:
                wanted = np.subtract(target, seen)
                solved = np.linalg.lstsq(jacobian, wanted, rcond=None)[0]
                # Shortened as a whole, not joint by joint: clipping each joint turns the step
                # (a camera moved 40 mm: the solved step reached forward, the clipped one went
                # down, and adjusting ended 38 mm from the target by rig truth).
                largest = float(np.max(np.abs(solved)))
                shorten = min(1.0, reach_deg / largest) if largest > 0 else 1.0
                increment = [float(v) * shorten for v in solved]
                scale = 1.0
            elif method == HEURISTIC:
                # Paper eq. 8, Θ_D = Θ_C + (Θ_C − Θ_G), assumes Θ_C is the network's posture for
                # the target (true on the first correction after a reach). The same reasoning
                # (the map's error is nearly constant nearby) from any posture: Θ_D = Θ_C +
                # (f(D) − f(C)), identical on that first step, still aimed at D on later ones.
                guess = [float(v) for v in self.nets.reaching.predict(seen)]
                aim = [float(v) for v in self.nets.reaching.predict(target)]
                increment, scale = [a - g for a, g in zip(aim, guess)], gain
            else:
                change = [d - s for d, s in zip(target, seen)]
                increment, scale = [float(d) for d in self.nets.adjusting.predict(seen + change)], gain
            proposed = [c + scale * float(d) for c, d in zip(joints, increment)]
            # A correction that leaves the arm's limits is shortened towards the current posture.
            for _ in range(3):
                if self.robot.posture_allowed(proposed):
                    break
                proposed = [(c + p) / 2.0 for c, p in zip(joints, proposed)]
            else:
                # Shortened three times and still outside: this method's step is wrong here;
                # a shorter or a measured one (the Jacobian's) may not be (bench seed 108's
                # adjusting ended on the first such step, 6.1 px from its target).
                limited += 1
                if limited > 2:
                    return stop("correction leaves the arm's joint limits", proposed_deg=proposed)
                stalls += 1
                gain /= 2.0
                jacobian = None
                continue
            # Every correction is watched half way, as a reach's descent is, and shortened
            # before the fingers would go below the target into the table top (bench seeds
            # 107, 115, 125: both fingers touched the table in the adjusting of otherwise good
            # grasps; at 107 a correction meant to lift the gripper 3 px went down).
            proposed, stopped = self._guarded_correction(joints, seen, proposed, target)
            if stopped is None:
                stopped = self.robot.set_arm_until_contact(proposed)
            if stopped is not None:
                # The correction drove a finger into the table: as bad as a worse error.
                # Back to the best posture (lifted clear first) and a shorter or measured step.
                self._back_from_contact(stopped, best[1])
                contacts += 1
                if contacts > 2:
                    return stop("corrections keep meeting the table")
                stalls += 1
                gain /= 2.0
                jacobian = None
                continue
            after = self._observe_gripper(proposed)
            if after is None:
                # Lost from view (a pad behind the target, or out of the image): as bad as a
                # worse error. Back to the best posture and a shorter or measured step.
                self.robot.set_arm(best[1])
                lost += 1
                if lost > 2:
                    return stop("gripper not seen")
                stalls += 1
                gain /= 2.0
                jacobian = None
                continue
            delta = np.subtract(proposed, joints)
            moved = np.subtract(after, seen)
            self._learn_adjustment(seen, after, delta, moved)
            errors.append(reaching_error(after, target))
            errors_mm.append(self.error_mm(after, target))
            last = after
            if jacobian is not None and float(delta @ delta) > 1e-9:
                jacobian = jacobian + np.outer(moved - jacobian @ delta, delta) / float(delta @ delta)
            if errors[-1] < best[0]:
                best = (errors[-1], proposed, after)
                stalls = 0
                if jacobian is not None:
                    reach_deg = min(2.0 * reach_deg, MAX_TRUST_STEPS * cfg.probe_max_step_deg)
            else:
                stalls += 1
                gain /= 2.0
                jacobian = None  # probe afresh from the best posture
                reach_deg = cfg.probe_max_step_deg
        self._return_to(best, self.robot.arm_joints3())
        data = outcome()
        if within(best[2]):
            return Result("adjust", True, data=data)
        at = data["best_error_mm"]
        return Result("adjust", False, f"error {best[0]:.1f} px" + ("" if at is None else f" ({at:.1f} mm)")
                      + f" after {step} corrections", data)

    def _guarded_correction(self, joints: list[float], seen: list[float], proposed: list[float],
                            target: list[float]) -> tuple[list[float], list[float] | None]:
        """A downward correction from ``joints`` (the gripper seen at ``seen``) to ``proposed``,
        made half way and looked at; the rest is extrapolated (``descent_fraction``) and the
        correction shortened where the grasp point would pass ``table_clearance_px`` below the
        target in both images. Returns the posture to finish at and, if the half-way move met
        something, the contact it stopped at (else None)."""
        middle = [j + 0.5 * (q - j) for j, q in zip(joints, proposed)]
        stopped = self.robot.set_arm_until_contact(middle)
        if stopped is not None:
            return proposed, stopped
        half = self._observe_gripper(middle)
        if half is None or not all(half[row] > seen[row] for row in (1, 3)):
            return proposed, None  # unseen, or not going down in both images: made whole
        fraction = descent_fraction(seen, half, target, self.robot.config.table_clearance_px)
        if fraction < 1.0:
            log.info("adjust: the correction would take the grasp point below the target; %.2f of it", fraction)
        return [j + fraction * (q - j) for j, q in zip(joints, proposed)], None

    def _probe_jacobian(self, joints: list[float], seen: list[float]) -> np.ndarray | None:
        """How the gripper's image position (4 values) moves per degree of each joint, by a
        small probe motion of each in turn from ``joints``; None if the gripper is lost."""
        size = self.robot.config.probe_deg
        columns = []
        for k in range(3):
            column = None
            for sign in (1.0, -1.0):  # the other way if this one leaves the limits or the view
                probe = list(joints)
                probe[k] += sign * size
                if not self.robot.posture_allowed(probe):
                    continue
                stopped = self.robot.set_arm_until_contact(probe)
                if stopped is not None:
                    # A probe that lowers the fingers met the table (a camera moved 40 mm, bench
                    # scene 10: the stop ended the dock as a device fault). Back where it began,
                    # lifted clear first, and probe this joint the other way.
                    self._back_from_contact(stopped, joints)
                    continue
                after = self._observe_gripper(probe)
                if after is None:
                    continue
                moved = np.subtract(after, seen)
                self._learn_adjustment(seen, after, np.subtract(probe, joints), moved)
                column = moved / (sign * size)
                break
            if column is None:
                self.robot.set_arm(joints)
                return None
            columns.append(column)
        self.robot.set_arm(joints)
        return np.stack(columns, axis=1)

    def _learn_adjustment(self, seen: list[float], after: list[float], delta: np.ndarray, moved: np.ndarray) -> None:
        """A motion and what the cameras saw it do: two adjusting samples (it is reversible)."""
        if not self.learn:
            return
        self.learn_sample(self.nets.adjusting, list(seen) + moved.tolist(), delta.tolist())
        self.learn_sample(self.nets.adjusting, list(after) + (-moved).tolist(), (-delta).tolist())

    def _clear_of_contact(self, stopped: list[float]) -> list[float]:
        """A posture lifted clear of where a collision stop left the arm (a part of the raise
        move, which keeps the gripper pointing down): about 15 mm up at the gripper."""
        return raised(stopped, CONTACT_LIFT_FRACTION * self.robot.config.raise_deg)

    def _back_from_contact(self, stopped: list[float], to: list[float]) -> None:
        """From where a collision stop left the arm: lifted clear first, then to ``to``."""
        self.robot.set_arm(self._clear_of_contact(stopped))
        self.robot.set_arm(to)

    def _return_to(self, best: tuple[float, list[float], list[float]], current: list[float]) -> None:
        if list(best[1]) != list(current):
            self.robot.set_arm(best[1])

    def grasp(self) -> Result:
        self.robot.arm.grip(self.robot.config.gripper_closed_mm)
        return Result("grasp", True)

    def raise_arm(self, before: StereoFeatures | None = None) -> Result:
        """Lift the gripper: the forearm turns up by ``lift_deg`` about the elbow, the upper arm
        stays (the wrist rule keeps the gripper pointing down). With ``before``, checks the
        target rose with it.

        The forearm, not the upper arm: at a grasp the forearm points forward and a little
        down (shoulder + elbow, its angle from the horizontal, between about -60 and +30 deg),
        so turning it up lifts the gripper nearly straight; the upper arm of a near grasp
        stands close to vertical (shoulder 70-90 deg), and turning it further moves the gripper
        back and, past the vertical, down (seed 143: a held target ended 9 mm below where it
        stood, and the images read it as dropped)."""
        rotor, shoulder, elbow = self.robot.arm_joints3()
        cfg = self.robot.config
        # Less where the wrist's limit stops the forearm turning up so far; the shoulder move
        # (the forearm keeping its direction) where it cannot turn up at all.
        candidates = [[rotor, shoulder, elbow + cfg.lift_deg * f] for f in (1.0, 0.75, 0.5)]
        candidates.append(raised([rotor, shoulder, elbow], cfg.raise_deg))
        lifted = next((c for c in candidates if self.robot.posture_allowed(c)), None)
        if lifted is None:
            return Result("raise", False, "no lift within the arm's joint limits",
                          {"joints_deg": [rotor, shoulder, elbow]})
        self.robot.set_arm(lifted)
        if before is None:
            return Result("raise", True)
        after = self.robot.look()
        was, now = target_vector(before), target_vector(after)
        if was is None:
            return Result("raise", True, data={"held": None})
        # Held: the target went with the gripper (or vanished behind the fingers with it) —
        # moved in both images, and not down. At a high shoulder the lift moves the gripper
        # mostly back towards the robot, so in the images the held target moves as much
        # sideways as up; left on the table it does not move at all.
        limit = self.robot.config.held_rise_px
        moved = min(math.hypot(now[0] - was[0], now[1] - was[1]),
                    math.hypot(now[2] - was[2], now[3] - was[3])) if now is not None else math.inf
        dropped = now is not None and max(now[1] - was[1], now[3] - was[3]) > limit
        rose = now is None or (moved > limit and not dropped)
        if not rose:
            return Result("raise", False, "the target stayed on the table: grasp missed",
                          {"target_before_px": was, "target_after_px": now})
        return Result("raise", True, data={"held": True, "target_before_px": was, "target_after_px": now})

    # -- learning ---------------------------------------------------------------------------
    def _observe_gripper(self, joints: list[float]) -> list[float] | None:
        """Look at the gripper; each sighting is a reaching sample of the posture it is in,
        and gives the pixels' size at the gripper (``GripperScale``)."""
        features = self.robot.look()
        self.scale.update(features, self.pad_spacing_mm())
        seen = gripper_vector(features)
        if seen is None:
            # What to go on when a reach ends unseen (an intermittent HIL failure left nothing else).
            log.warning("gripper not seen in posture %s: left %s, right %s", [round(v, 2) for v in joints],
                     features.left.absent.get("gripper", "seen"), features.right.absent.get("gripper", "seen"))
        if seen is not None and self.learn:
            self.learn_sample(self.nets.reaching, seen, joints, stale_error=self.robot.config.reaching_stale_deg)
        return seen

    def pad_spacing_mm(self) -> float | None:
        """How far apart the pads' centroids are: the opening last commanded plus a pad's thickness."""
        opening = self.robot.arm.gripper_command_mm
        return None if opening is None else opening + self.robot.config.pad_spacing_beyond_opening_mm

    def error_mm(self, seen: list[float], target: list[float]) -> float | None:
        """The reaching error at the gripper (mm), or None before both pads were ever seen."""
        if self.scale.px_per_mm is None:
            return None
        return reaching_error_mm(seen, target, self.scale.px_per_mm)

    def learn_sample(self, net: Network, x: list[float], y: list[float], stale_error: float | None = None) -> None:
        """Add an observed sample to a network's set, unless it lies outside what the net
        represents; with ``stale_error``, an observation the net misses by more than that
        replaces the stored samples around it (``Network.add``)."""
        try:
            net.add(x, y, source="online", stale_error=stale_error, stale_radius=self.robot.config.stale_radius)
        except ValueError as exc:  # outside the range the network represents: not a sample for it
            log.debug("%s: sample not kept: %s", net.name, exc)


def descent_fraction(high: list[float], half: list[float], target: list[float], clearance_px: float) -> float:
    """How much of a descent (0..1) keeps the grasp point from going lower in the images than
    the target's centre by more than ``clearance_px``: 1.0 when the whole descent does.

    ``high`` and ``half`` are the gripper's image positions (G_LX, G_LY, G_RX, G_RY) at the
    descent's start and half way; the whole descent is extrapolated linearly in each image
    (over a raise of ``ControllerConfig.raise_deg`` the image motion is close to straight).

    Why rows tell height here: the reach aims the grasp point at the target, so where it
    ends is near the target's depth, and there a grasp point lower in the image is lower in
    the world. The target stands on the table with its centre half its height above the top,
    so a grasp point more than that below T puts the fingers into the table top: the guard
    keeps it within ``clearance_px`` (set under the target's half height in pixels). A
    descent counts as too deep only if it ends past that line in both images (a point that
    only seems low in one image is more likely nearer the cameras than lower; it is left to
    the reaching error and adjusting to judge).
    """
    if clearance_px < 0 or not math.isfinite(clearance_px):
        raise ValueError(f"clearance_px must be a finite number >= 0, got {clearance_px!r}")
    fractions = []
    for row in (1, 3):
        start, rate = high[row], 2.0 * (half[row] - high[row])  # rows per whole descent (down is +)
        limit = target[row] + clearance_px
        if start + rate <= limit:
            return 1.0  # ends above the line in this image
        fractions.append((limit - start) / rate if rate > 0 else 0.0)
    # Past the line in both images: stop where the first of them is back on it.
    return float(min(1.0, max(0.0, max(fractions))))


def mean_error(results: list[Result]) -> float:
    values = [r.data["error_px"] for r in results if "error_px" in r.data]
    return float(np.mean(values)) if values else math.nan

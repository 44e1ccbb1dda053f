"""The data-collection procedures that teach each network by watching the robot's own
motions (paper section 5): reaching, adjusting, centering/paralleling, approaching; and, for
re-learning the reaching map, revisiting stored postures and fitting the change of the
cameras' view between the old sightings and the new (``ViewChange``).

No geometry is given: every sample pairs a motor command the procedure chose with
what the cameras saw before and after it. Each procedure takes the number of samples
wanted (so the paper's training-set sizes can be reproduced), reports progress
through an optional callback, and returns a summary with robot-visible costs
(motions made, images looked at).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from drivers import DeviceError
from drivers.interfaces import Odometry
from noviced import NovicedError
from noviced.nets import Network
from noviced.robot import Robot, back_away, bumped
from noviced.vision import StereoFeatures

log = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]  # (procedure, done, wanted)


class TrainingError(NovicedError):
    """A procedure could not collect what it was asked for; the message says why."""


@dataclass
class TrainingReport:
    procedure: str
    samples: int
    wanted: int
    motions: int = 0
    looks: int = 0
    rejected: dict[str, int] = field(default_factory=dict)  # motions made that gave no sample, by why
    skipped: dict[str, int] = field(default_factory=dict)  # candidates not moved to, by why
    # Approaching: how far ahead of the start, along the start heading, the closest legal
    # position was found (mm); where the other procedures can see the table edge well.
    closest_legal_mm: float | None = None
    # Samples the network, as it was, missed by more than the stale threshold (re-learning sweeps).
    contradicted: int = 0
    # Samples that replaced a stored one at all but the same image point (the set did not grow).
    superseded: int = 0

    def reject(self, why: str) -> None:
        self.rejected[why] = self.rejected.get(why, 0) + 1

    def skip(self, why: str) -> None:
        self.skipped[why] = self.skipped.get(why, 0) + 1


class VisibilityMemory:
    """Which sweep postures showed the gripper in both images, to predict a posture's before
    moving there. A posture is predicted unseen when

    * its ``neighbours`` nearest visited postures, all within ``radius`` (joints scaled to
      their bounds), showed the gripper in neither sweep look (something hides it there: the
      table top, one finger behind the other), or
    * once ``min_fit`` postures have shown it, a quadratic fit of the image points on the
      joints, made from those sightings alone, puts it less than ``margin_px`` inside either
      image, or, across the image, less than half the pads' span (their median in the
      sightings so far): a pad would then be cut by the border. In a blind sweep on the rig
      a fifth of the motions that saw no gripper had a pad cut by the border.

    Far from every visited posture the first rule predicts nothing, so unexplored parts of
    the ranges are still tried. Only this sweep's own looks count: after a camera is knocked
    the old ones would be wrong. No camera or arm geometry is assumed: the fit is a
    smoothness prior on the robot's own sightings."""

    def __init__(self, bounds: list[tuple[float, float]], neighbours: int = 3, radius: float = 0.4,
                 min_fit: int = 15, margin_px: float = 4.0) -> None:
        self.low = np.array([lo for lo, _ in bounds], dtype=float)
        self.span = np.array([hi - lo for lo, hi in bounds], dtype=float)
        self.neighbours, self.radius, self.min_fit, self.margin_px = neighbours, radius, min_fit, margin_px
        self.postures: list[np.ndarray] = []
        self.seen: list[bool] = []
        self.sightings: list[tuple[np.ndarray, list[float]]] = []
        self.spans: list[float] = []
        self.image_size: tuple[int, int] | None = None
        self._fit: np.ndarray | None = None

    def _scaled(self, joints: list[float]) -> np.ndarray:
        return (np.asarray(joints, dtype=float) - self.low) / self.span

    @staticmethod
    def _quadratic(x: np.ndarray) -> np.ndarray:
        r, s, e = x
        return np.array([1.0, r, s, e, r * r, s * s, e * e, r * s, r * e, s * e])

    def add(self, joints: list[float], gripper: list[float] | None, image_size: tuple[int, int],
            pad_spans_px: tuple[float | None, float | None] = (None, None)) -> None:
        """A visited posture and the gripper vector its look gave (None: not seen in both), with
        how far apart each image showed the pads (``ImageFeatures.pad_span_px``)."""
        x = self._scaled(joints)
        self.postures.append(x)
        self.seen.append(gripper is not None)
        self.image_size = image_size
        if gripper is not None:
            self.sightings.append((x, list(gripper)))
            self.spans.extend(span for span in pad_spans_px if span is not None)
            self._fit = None

    def predicted_unseen(self, joints: list[float]) -> bool:
        x = self._scaled(joints)
        if len(self.postures) >= self.neighbours:
            distance = np.linalg.norm(np.stack(self.postures) - x, axis=1)
            nearest = np.argsort(distance)[:self.neighbours]
            if distance[nearest].max() <= self.radius and not any(self.seen[k] for k in nearest):
                return True
        if len(self.sightings) < self.min_fit or self.image_size is None:
            return False
        if self._fit is None:
            design = np.stack([self._quadratic(v) for v, _ in self.sightings])
            self._fit = np.linalg.lstsq(design, np.array([g for _, g in self.sightings]), rcond=None)[0]
        u_l, v_l, u_r, v_r = self._quadratic(x) @ self._fit
        width, height = self.image_size
        margin = self.margin_px
        across = max(margin, 0.5 * float(np.median(self.spans))) if self.spans else margin
        return not all(across <= u <= width - 1 - across for u in (u_l, u_r)) or \
            not all(margin <= v <= height - 1 - margin for v in (v_l, v_r))


def _quiet(_: str, __: int, ___: int) -> None:
    pass


def halton(index: int, base: int) -> float:
    """The ``index``-th element (from 1) of the van der Corput sequence in ``base``."""
    result, fraction = 0.0, 1.0
    while index > 0:
        fraction /= base
        result += fraction * (index % base)
        index //= base
    return result


def _serpentine(points: list[tuple[float, float]], shoulder_range: tuple[float, float]) -> list[int]:
    """Indices of (shoulder, elbow) points in a visiting order that keeps consecutive moves short:
    bands of shoulder angle, the elbow up one band and down the next."""
    s_lo, s_hi = shoulder_range
    bands = max(1, int(round(math.sqrt(len(points) / 2))))
    band_of = lambda s: min(bands - 1, max(0, int((s - s_lo) / (s_hi - s_lo) * bands)))  # noqa: E731

    def order(k: int) -> tuple[int, float]:
        band = band_of(points[k][0])
        return band, points[k][1] if band % 2 == 0 else -points[k][1]
    return sorted(range(len(points)), key=order)


def sweep_postures(count: int, bounds: list[tuple[float, float]], rng: np.random.Generator,
                   start_index: int = 1) -> list[list[float]]:
    """Shoulder and elbow spread evenly over their whole ranges (a Halton sequence, so any
    prefix covers the ranges), visited in a serpentine order so consecutive moves are short;
    the rotor drawn at random between its extremes (paper 5.3.2)."""
    (r_lo, r_hi), (s_lo, s_hi), (e_lo, e_hi) = bounds
    points = [(s_lo + (s_hi - s_lo) * halton(i, 2), e_lo + (e_hi - e_lo) * halton(i, 3))
              for i in range(start_index, start_index + count)]
    return [[float(rng.uniform(r_lo, r_hi)), *points[k]] for k in _serpentine(points, (s_lo, s_hi))]


def spread_postures(postures: np.ndarray, count: int, bounds: list[tuple[float, float]]) -> list[int]:
    """Indices of ``count`` of ``postures`` (rows of rotor, shoulder, elbow) spread over them:
    each the farthest, joints scaled to their bounds, from those already picked (the first the
    nearest the middle of the bounds); in a short visiting order."""
    low = np.array([lo for lo, _ in bounds], dtype=float)
    span = np.array([hi - lo for lo, hi in bounds], dtype=float)
    scaled = (np.asarray(postures, dtype=float) - low) / span
    if len(scaled) == 0 or count <= 0:
        return []
    picked = [int(np.argmin(np.linalg.norm(scaled - 0.5, axis=1)))]
    distance = np.linalg.norm(scaled - scaled[picked[0]], axis=1)
    while len(picked) < min(count, len(scaled)):
        k = int(np.argmax(distance))
        picked.append(k)
        distance = np.minimum(distance, np.linalg.norm(scaled - scaled[k], axis=1))
    points = [(float(postures[k][1]), float(postures[k][2])) for k in picked]
    return [picked[k] for k in _serpentine(points, bounds[1])]


def gripper_vector(features: StereoFeatures) -> list[float] | None:
    """(G_LX, G_LY, G_RX, G_RY), or None unless the gripper is seen in both images."""
    left, right = features.left.gripper, features.right.gripper
    if left is None or right is None:
        return None
    return [left[0], left[1], right[0], right[1]]


def target_vector(features: StereoFeatures) -> list[float] | None:
    left, right = features.left.target, features.right.target
    if left is None or right is None:
        return None
    return [left[0], left[1], right[0], right[1]]


# A reaching sweep looks at up to this many candidate postures per motion it may make (the rest
# skipped without moving: outside the joint limits, or predicted unseen).
SKIPS_PER_MOTION = 4


def train_reaching(robot: Robot, reaching: Network, samples: int, rng: np.random.Generator,
                   progress: Progress = _quiet, max_attempts_factor: int = 6, source: str = "training",
                   stale_error_deg: float | None = None, predict_visibility: bool = True) -> TrainingReport:
    """Sweep the arm and keep each posture whose gripper both cameras see (paper 5.3.2).

    A candidate outside the arm's joint limits is skipped without moving, and so, with
    ``predict_visibility``, is one this sweep's own looks so far predict shows no gripper
    (:class:`VisibilityMemory`): in a blind sweep most motions saw no gripper in both images.
    The sweep gives up after ``max_attempts_factor`` motions per sample wanted: skipped
    candidates cost no motion, so they count only against a far larger cap on candidates
    (``SKIPS_PER_MOTION`` times that), which ends a sweep whose bounds the cameras barely see.
    With ``stale_error_deg`` (a sweep made to re-learn a changed mapping), each sample the
    network misses by more than that replaces the stored samples around it (``Network.add``).
    """
    report = TrainingReport("reaching", 0, samples)
    bounds = robot.config.bounds()
    memory = VisibilityMemory(bounds)
    offset = 1 + len(reaching.training_set)  # continue the sequence when topping up a set
    attempts = 0
    max_motions = samples * max_attempts_factor
    while report.samples < samples and report.motions < max_motions and attempts < max_motions * SKIPS_PER_MOTION:
        batch = sweep_postures(max(8, samples - report.samples), bounds, rng, start_index=offset + attempts)
        for joints in batch:
            if report.motions >= max_motions:
                break
            attempts += 1
            if not robot.posture_allowed(joints):
                report.skip("posture outside the arm's joint limits")
                continue
            if predict_visibility and memory.predicted_unseen(joints):
                report.skip("predicted unseen from this sweep's looks so far")
                continue
            seen = _sample_posture(robot, reaching, joints, report, source, stale_error_deg, memory)
            if seen is None:
                continue
            progress("reaching", report.samples, samples)
            if report.samples >= samples:
                break
    if report.samples < samples:
        raise TrainingError(f"reaching: only {report.samples} of {samples} postures showed the gripper in both "
                            f"images after {report.motions} motions to {attempts} candidates (motions without a "
                            f"sample: {report.rejected}; not tried: {report.skipped})")
    return report


def _sample_posture(robot: Robot, reaching: Network, joints: list[float], report: TrainingReport, source: str,
                    stale_error_deg: float | None, memory: VisibilityMemory | None = None) -> list[float] | None:
    """Move to ``joints``, look, and add the gripper's image point as a reaching sample; the
    gripper vector, or None (the motion gave no sample: the reason is in ``report``)."""
    came_from = robot.arm_joints3()
    stopped = robot.set_arm_until_contact(joints)
    report.motions += 1
    if stopped is not None:
        # A posture whose path meets the table, the platform or the arm itself (the bounds'
        # corners fold the fingers onto the platform): back out the way the arm came, which
        # was clear, and try the next posture.
        robot.set_arm(came_from)
        report.motions += 1
        report.reject("the arm's path met the table, the platform or the arm (collision stop)")
        return None
    features = robot.look()
    report.looks += 1
    seen = gripper_vector(features)
    if memory is not None:
        memory.add(joints, seen, (features.left.width, features.left.height),
                   (features.left.pad_span_px, features.right.pad_span_px))
    if seen is None:
        report.reject("gripper not seen in both images")
        return None
    joints = robot.arm_joints3()
    if stale_error_deg is not None and len(reaching.training_set) and reaching.miss(seen, joints) > stale_error_deg:
        report.contradicted += 1
    if reaching.add(seen, joints, source=source, stale_error=stale_error_deg,
                    stale_radius=robot.config.stale_radius) == "superseded":
        report.superseded += 1  # its image point all but repeats a stored one's, which it replaced
    report.samples += 1
    return seen


def inside_images(gripper: np.ndarray, last_pixel: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
    """Which gripper vectors (rows of G_LX, G_LY, G_RX, G_RY) lie at least ``margin_px`` inside
    both images, ``last_pixel`` being each image's (columns - 1, rows - 1) twice."""
    gripper = np.asarray(gripper, dtype=np.float64).reshape(-1, 4)
    return np.all((gripper >= margin_px) & (gripper <= np.asarray(last_pixel) - margin_px), axis=1)


def revisit_reaching(robot: Robot, reaching: Network, postures: list[list[float]], source: str = "explore",
                     stale_error_deg: float | None = None) -> tuple[TrainingReport, dict[int, list[float]]]:
    """Go back to postures the reaching set already holds and sample each again (a re-learning
    sweep: where the old samples' joints are seen now says how the view has changed). Returns
    the report and, by index into ``postures``, the gripper vector each showed; a posture that
    shows no gripper now is counted, not fatal."""
    report = TrainingReport("reaching", 0, len(postures))
    seen_at: dict[int, list[float]] = {}
    for k, joints in enumerate(postures):
        if not robot.posture_allowed(joints):
            report.skip("posture outside the arm's joint limits")
            continue
        seen = _sample_posture(robot, reaching, [float(v) for v in joints], report, source, stale_error_deg)
        if seen is not None:
            seen_at[k] = seen
    return report, seen_at


@dataclass(frozen=True)
class ViewChange:
    """How each camera's view of the arm has changed, from the same postures sighted before and
    after: one homography per image. A camera turned on its mount or a changed lens moves every
    image point by one (exactly, for a pinhole); a camera moved along its mount, or a longer arm
    part, does not: depth and posture enter, and the fit's residual shows it."""

    left: np.ndarray  # 3x3, old image point -> new, homogeneous pixels
    right: np.ndarray
    residual_px: float  # 90th percentile over the pairs kept of the larger of the two images' misfits
    pairs: int  # pairs the maps were fitted to
    left_out: int  # pairs that fitted far worse than the rest

    MIN_PAIRS = 10
    # A pair is left out when it misfits by more than this many times the median, and 1 px: a
    # sample a reach added at the table, the target beside the pads, shows them otherwise than
    # the same posture does in the clear. At most a fifth may go; more is no common change.
    OUTLIER_FACTOR = 4.0

    @classmethod
    def fit(cls, before: np.ndarray, after: np.ndarray) -> ViewChange | None:
        """From pairs of gripper vectors (G_LX, G_LY, G_RX, G_RY) at the same postures; None with
        fewer than ``MIN_PAIRS`` pairs, where no homography fits, or where more than a fifth
        of the pairs misfit far worse than the rest."""
        before, after = np.asarray(before, dtype=np.float64), np.asarray(after, dtype=np.float64)
        if len(before) < cls.MIN_PAIRS or before.shape != after.shape:
            return None
        keep = np.ones(len(before), dtype=bool)
        while True:  # the worst pair out, one at a time: a bad pair pulls the fit towards itself
            fitted = cls._fit_maps(before[keep], after[keep])
            if fitted is None:
                return None
            misfit = fitted[2]
            worst = int(np.argmax(misfit))
            if misfit[worst] <= max(1.0, cls.OUTLIER_FACTOR * float(np.median(misfit))):
                break
            if keep.sum() - 1 < max(cls.MIN_PAIRS, 0.8 * len(before)):
                return None
            keep[np.flatnonzero(keep)[worst]] = False
        left, right, misfit = fitted
        return cls(left, right, float(np.percentile(misfit, 90)), int(keep.sum()), int((~keep).sum()))

    @staticmethod
    def _fit_maps(before: np.ndarray, after: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Least-squares homographies for both images and each pair's larger misfit (RANSAC's
        4-point fits carried 0.3 px of noise 3 px out at the set's edges)."""
        maps, misfit = [], np.zeros((len(before), 2))
        for side, cols in enumerate((slice(0, 2), slice(2, 4))):
            homography, _ = cv2.findHomography(np.ascontiguousarray(before[:, cols]),
                                               np.ascontiguousarray(after[:, cols]), 0)
            if homography is None or not np.all(np.isfinite(homography)):
                return None
            maps.append(homography)
            misfit[:, side] = np.linalg.norm(_project(homography, before[:, cols]) - after[:, cols], axis=1)
        return maps[0], maps[1], misfit.max(axis=1)

    def apply(self, x: np.ndarray) -> np.ndarray:
        """Gripper vectors (n, 4) as the cameras would see them now."""
        x = np.asarray(x, dtype=np.float64).reshape(-1, 4)
        return np.hstack([_project(self.left, x[:, 0:2]), _project(self.right, x[:, 2:4])])


def _project(homography: np.ndarray, points: np.ndarray) -> np.ndarray:
    return cv2.perspectiveTransform(np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 1, 2),
                                    homography).reshape(-1, 2)


def train_adjusting(robot: Robot, adjusting: Network, perturbations: int, rng: np.random.Generator,
                    postures: np.ndarray, progress: Progress = _quiet) -> TrainingReport:
    """Perturb reaching postures at random and watch the gripper move; each perturbation
    gives two samples, since the mapping is reversible (paper 5.4.2)."""
    report = TrainingReport("adjusting", 0, 2 * perturbations)
    if len(postures) == 0:
        raise TrainingError("adjusting: no reaching postures to perturb (train reaching first)")
    limit = robot.config.adjust_perturbation_deg
    bounds = adjusting.output_bounds()
    tries = 0
    while report.samples < 2 * perturbations and tries < 4 * perturbations:
        tries += 1
        base_joints = [float(v) for v in postures[int(rng.integers(len(postures)))]]
        delta = [float(rng.uniform(-min(limit, hi), min(limit, hi))) for _, hi in bounds]
        moved = [j + d for j, d in zip(base_joints, delta)]
        if not (robot.within_bounds(moved) and robot.posture_allowed(moved)):
            report.skip("perturbation leaves the joint bounds")
            continue
        came_from = robot.arm_joints3()
        if robot.set_arm_until_contact(base_joints) is not None:
            robot.set_arm(came_from)  # back out the way it came
            report.motions += 2
            report.reject("the arm's path met the table, the platform or the arm (collision stop)")
            continue
        first = gripper_vector(robot.look())
        if robot.set_arm_until_contact(moved) is not None:
            robot.set_arm(base_joints)
            report.motions += 3
            report.looks += 1
            report.reject("the arm's path met the table, the platform or the arm (collision stop)")
            continue
        second = gripper_vector(robot.look())
        report.motions += 2
        report.looks += 2
        if first is None or second is None:
            report.reject("gripper not seen in both images")
            continue
        change = [b - a for a, b in zip(first, second)]
        adjusting.add(first + change, delta, source="training")
        adjusting.add(second + [-c for c in change], [-d for d in delta], source="training")
        report.samples += 2
        progress("adjusting", report.samples, 2 * perturbations)
    if report.samples < 2 * perturbations:
        raise TrainingError(f"adjusting: only {report.samples} samples after {tries} perturbations (motions without "
                            f"a sample: {report.rejected}; not tried: {report.skipped})")
    return report


def _centre_errors(features: StereoFeatures) -> tuple[float, float] | None:
    left, right = features.left.target, features.right.target
    if left is None or right is None:
        return None
    return left[0], right[0]


def _slopes(features: StereoFeatures) -> tuple[float, float] | None:
    left, right = features.left.edge_slope, features.right.edge_slope
    if left is None or right is None:
        return None
    return left, right


def train_turning(robot: Robot, centering: list[Network], paralleling: list[Network], rotations: int,
                  rng: np.random.Generator, progress: Progress = _quiet) -> TrainingReport:
    """Rotate the platform by known amounts and record how the target's horizontal
    positions and the edge's slopes change (paper 5.2). Each rotation gives a sample and
    its reverse; the platform ends where it started."""
    report = TrainingReport("turning", 0, 2 * rotations)
    lo, hi = robot.config.turn_training_deg
    robot.park()
    before = robot.look()
    report.looks += 1
    pairs = ((_centre_errors, centering), (_slopes, paralleling))
    for _ in range(rotations):
        angle = float(rng.uniform(lo, hi))
        if abs(angle) < 1.0:
            angle = math.copysign(1.0, angle or 1.0)
        # Out and back: two observed samples, and the platform ends where it started.
        for turn in (angle, -angle):
            robot.base.turn(turn)
            after = robot.look()
            report.motions += 1
            report.looks += 1
            for measure, nets in pairs:
                a, b = measure(before), measure(after)
                if a is None or b is None:
                    report.reject(f"{measure.__name__.strip('_')} not seen before and after")
                    continue
                for net in nets:
                    _add_if_in_range(net, [a[0] - b[0], a[1] - b[1]], [turn], report)
            report.samples += 1
            before = after
        progress("turning", report.samples, 2 * rotations)
    return report


def _add_if_in_range(net: Network, x: list[float], y: list[float], report: TrainingReport) -> None:
    try:
        net.add(x, y, source="training")
    except ValueError:
        report.reject(f"{net.name}: rotation outside its output range")


def find_closest_legal_position(robot: Robot, speed_mm_s: float = 120.0, margin_mm: float = 30.0,
                                max_travel_mm: float = 3000.0) -> None:
    """Drive slowly towards the table until the platform's bumper touches it (the move
    stops there), then back off a margin: the closest legal position, found by touch
    (the paper placed the robot there by hand)."""
    try:
        robot.base.move(max_travel_mm, speed_mm_s=speed_mm_s)
    except DeviceError as exc:
        if not bumped(exc):
            raise
        back_away(robot.base, margin_mm)
        return
    raise TrainingError(f"approaching: no table touched within {max_travel_mm:.0f} mm")


def train_approaching(robot: Robot, approaching: Network, rng: np.random.Generator, headings: int = 5,
                      samples_per_heading: int = 8, progress: Progress = _quiet) -> TrainingReport:
    """Label views of the table edge legal or illegal from odometry relative to the
    closest legal position (paper 5.1). At each of several headings the closest legal
    position is found by touch (``find_closest_legal_position``); the robot then backs
    away from it in uneven steps, recording the edge heights: a view is legal if one
    more approach step from there stays behind that position."""
    report = TrainingReport("approaching", 0, headings * samples_per_heading)
    robot.park()
    step = robot.config.approach_step_mm
    spread = 15.0
    start = robot.base.odometry()
    for h in range(headings):
        heading = -spread + 2 * spread * h / max(1, headings - 1) + float(rng.uniform(-2, 2))
        _go_to(robot, start, 0.0, heading)
        find_closest_legal_position(robot)
        home = robot.base.odometry()
        if h == headings // 2:
            report.closest_legal_mm = -_distance_behind(start, home)
        for k in range(samples_per_heading):
            behind = _distance_behind(home, robot.base.odometry())
            features = robot.look()
            report.looks += 1
            e_left, e_right = features.left.edge_y, features.right.edge_y
            if e_left is None or e_right is None:
                report.reject("edge not seen in both images")
            else:
                legal = behind >= step
                approaching.add([e_left, e_right], [1.0 if legal else 0.0], source="training")
                report.samples += 1
                progress("approaching", report.samples, report.wanted)
            # Dense near the table, where the decision is made; sparser farther away.
            back = (float(rng.uniform(0.3, 0.7)) * step if k < samples_per_heading // 2
                    else float(rng.uniform(0.6, 1.4)) * step)
            robot.base.move(-back)
            report.motions += 1
    _go_to(robot, start, 0.0, 0.0)
    return report


def _distance_behind(home: Odometry, odo: Odometry) -> float:
    """How far ``odo`` is behind the closest legal position, along its heading (mm)."""
    hx, hy = math.cos(home.heading_rad), math.sin(home.heading_rad)
    return -((odo.x_mm - home.x_mm) * hx + (odo.y_mm - home.y_mm) * hy)


def _go_to(robot: Robot, home: Odometry, along_mm: float, heading_deg: float) -> None:
    """Drive back to ``along_mm`` on the home line and face home's heading (odometry only)."""
    odo = robot.base.odometry()
    goal_x = home.x_mm + along_mm * math.cos(home.heading_rad)
    goal_y = home.y_mm + along_mm * math.sin(home.heading_rad)
    dx, dy = goal_x - odo.x_mm, goal_y - odo.y_mm
    distance = math.hypot(dx, dy)
    if distance > 2.0:
        bearing = math.atan2(dy, dx)
        # Drive backwards when the goal is behind: fewer turns, and the cameras keep facing the table.
        turn = _wrap(bearing - odo.heading_rad)
        if abs(turn) > math.pi / 2:
            turn = _wrap(turn + math.pi)
            distance = -distance
        robot.base.turn(math.degrees(turn))
        robot.base.move(distance)
        odo = robot.base.odometry()
    final = _wrap(home.heading_rad + math.radians(heading_deg) - odo.heading_rad)
    if abs(math.degrees(final)) > 0.2:
        robot.base.turn(math.degrees(final))


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi

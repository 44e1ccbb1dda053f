"""Non-learned alternatives to NOVICE's networks, kept as options for comparison (issue 3).

These are baselines only: nothing in the controller chooses them by itself, and they exist
so the learned mappings can be measured against what the paper calls the alternatives.

This module owns:

* ``LinearTurning`` — "linear interpolation of geometry measurements" for centering and
  paralleling (paper 5.2.2): from observed turns it fits the ratio of the change in center
  error (or slope error) to the platform rotation, assumes it linear and stable, and
  divides by it to choose rotations. ``linear_centering`` and ``linear_paralleling`` build
  one for each role.
* ``Calibration`` (``CameraCalibration``, ``ArmCalibration``) — a hand-measured calibration:
  both cameras' intrinsics, radial distortion and pose on the platform, and the arm's
  geometry; loaded from a plain dict or a TOML table with strict validation.
* ``CalibratedReacher`` — the traditional method (paper 5.3.1): inverse perspective
  (triangulate the target from its two image positions) and inverse kinematics (rotor,
  shoulder, elbow with the gripper pointing down).

The calibrated reacher is the only code in ``noviced`` that is given geometry; everything
else learns it. That is the point of the comparison: the calibration is exact only until a
camera is knocked or the arm changes, and then it has to be measured again offline.

Dropping a baseline into the controller
---------------------------------------
Both classes have the surface the operations use on a network: ``predict(x)`` in physical
units (one input vector -> array of outputs, or a batch), ``add(x, y, source=...)``, ``name``.
A ``LinearTurning`` can therefore stand in ``Networks.centering`` / ``.paralleling`` (and be
passed to ``training.train_turning`` beside or instead of the networks); a
``CalibratedReacher`` can stand in ``Networks.reaching`` (the adjusting heuristic, paper eq. 8,
then uses it as its inverse model too).

The background trainer: both also have what ``BackgroundTrainer`` reads (``name``, ``lock``,
``training_set``, ``train``, ``version``, ``error``). ``train`` does nothing and returns 0
steps — the linear fit is closed form and follows the training set by itself, and the
reacher does not learn — so registering them beside the networks costs nothing. Do not run
a trainer whose only members are baselines holding samples: it would find work to look at
and none to do, and loop without sleeping; ``trainer.unregister(name)`` keeps one out.

The store: baselines are not persisted. ``state()`` raises ``BaselineError``, so a
``Controller`` with a data directory refuses to save while one sits in its ``Networks``;
use them with ``Skills`` on a ``Networks`` of your own (the HIL test does), or swap one in
only around the comparison. A linear fit is rebuilt from a few turns in seconds, and a
calibration lives in its own TOML file.

Units: millimetres, degrees and pixels throughout; pixel coordinates follow OpenCV (the
centre of pixel (0, 0) is (0, 0), u to the right, v down), as in ``noviced.vision``.
"""

from __future__ import annotations

import logging
import math
import threading
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import MISSING, dataclass, fields
from pathlib import Path
from typing import Any, get_type_hints

import numpy as np

from noviced import NovicedError
from noviced.nets import DEFAULT_IMAGE_SIZE, JOINT_OUTPUTS, TrainingSet

log = logging.getLogger(__name__)

SUM = "sum"
BOTH = "both"
_MIN_SUM_FRACTION = 0.1  # "sum" needs the summed ratio to be at least this part of the larger image's


class BaselineError(NovicedError):
    """A baseline cannot do what was asked (not fitted, not storable); the message says why."""


class NotFitted(BaselineError):
    """A linear turning baseline has no usable ratio yet (no turns observed, or none that moved)."""


class CalibrationError(BaselineError, ValueError):
    """A calibration is malformed: an unknown or missing key, a wrong type, a value out of range.

    The message names the key, dotted from the top of the table (``left.focal_px``).
    """


# ---------------------------------------------------------------------------------------
# Linear interpolation of geometry measurements (paper 5.2.2)
# ---------------------------------------------------------------------------------------


class LinearTurning:
    """Rotation = measured error / fitted ratio, the ratio fitted from observed turns.

    Samples are what the turning operations and ``train_turning`` give a turning network:
    ``x`` = the observed change of the two measurements (left, right; before minus after,
    in pixels for centering or slope units for paralleling), ``y`` = [the rotation in
    degrees that caused it]. At ``predict`` the input is the current minus the desired
    value of each measurement, i.e. the change wanted, and the answer is the rotation
    expected to produce it.

    The fit is least squares through the origin of the error change against the rotation:
    with ``mode="sum"`` one ratio ``r = sum(s_i theta_i) / sum(theta_i^2)`` for the summed
    change ``s = dL + dR`` and ``rotation = (eL + eR) / r``; with ``mode="both"`` one ratio
    per image, ``r_L`` and ``r_R``, and the rotation that best explains both errors,
    ``(r_L eL + r_R eR) / (r_L^2 + r_R^2)``. The change is regressed on the rotation, not
    the other way round, because the rotation is the quantity the robot chose and the image
    measurement is the noisy one: regressing rotation on a noisy change would shrink the
    fitted rotations towards zero (regression dilution).

    Which mode: ``"both"`` survives the two images' changes having opposite signs, where
    their sum says nothing (``"sum"`` then refuses, see below). ``"sum"`` suits paralleling:
    square to an edge, converging cameras see equal and opposite slopes rather than the
    desired zero, and the sum cancels them, while ``"both"`` weighs them by two slightly
    different ratios and stops short (about a degree on the rig's camera model).

    No samples, only zero rotations, turns that changed nothing, or (``"sum"``) changes
    that cancel in their sum: ``predict`` raises ``NotFitted`` saying which (a rotation of
    zero would look like "already centred"). Samples are kept in a ``nets.TrainingSet``
    with the networks' own policy: a new turn supersedes a near-identical old one and
    displaces old ones near it, so the ratio follows a change in the cameras over the range
    the new turns cover (old samples beyond it stay until something lands near them).
    """

    def __init__(self, name: str, inputs: Sequence[str], input_span: float, *, mode: str = SUM,
                 max_samples: int = 200, supersede_radius: float = 0.01) -> None:
        if mode not in (SUM, BOTH):
            raise ValueError(f"{name}: mode must be {SUM!r} or {BOTH!r}, got {mode!r}")
        if len(inputs) != 2:
            raise ValueError(f"{name}: a turning baseline has two inputs (left, right), got {list(inputs)}")
        if not (math.isfinite(input_span) and input_span > 0):
            raise ValueError(f"{name}: input_span must be a positive number, got {input_span!r}")
        self.name = name
        self.inputs = [str(s) for s in inputs]
        self.outputs = ["rotation_deg"]
        self.mode = mode
        # The span only normalises distances for superseding and eviction, as a network's scaler does.
        self.training_set = TrainingSet(2, 1, max_samples, input_scale=[input_span, input_span],
                                        supersede_radius=supersede_radius)
        self.steps_trained = 0
        self._lock = threading.RLock()
        self._fit: tuple[int, tuple[float, ...] | None, str] = (-1, None, "")

    def __repr__(self) -> str:
        return f"LinearTurning({self.name!r}, mode={self.mode!r}, samples={len(self.training_set)})"

    @property
    def lock(self) -> threading.RLock:
        return self._lock

    @property
    def version(self) -> int:
        """The fit follows the set, so the set's version is the fit's."""
        return self.training_set.version

    # --- samples ---

    def add(self, x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray, source: str = "",
            stale_error: float | None = None, stale_radius: float = 0.0) -> str:
        """Store an observed turn; ValueError (as a network's ``add``) for a malformed sample.
        ``stale_error``/``stale_radius`` replace contradicted samples as ``Network.add`` does."""
        if stale_error is not None and len(self.training_set):
            try:
                miss = float(np.max(np.abs(self.predict(x) - np.asarray(y, dtype=np.float64).reshape(-1))))
            except NotFitted:
                miss = 0.0
            if miss > stale_error:
                self.training_set.discard_near(x, stale_radius)
        return self.training_set.add(x, y, source)

    # --- the fit ---

    def ratios(self) -> tuple[float, ...]:
        """The fitted ratio(s), input units per degree: ``(r,)`` for "sum", ``(r_L, r_R)`` for "both"."""
        version = self.training_set.version
        fit = self._fit
        if fit[0] != version:
            with self._lock:
                fit = self._fit
                if fit[0] != version:
                    fit = self._refit()
                    self._fit = fit
        if fit[1] is None:
            raise NotFitted(f"{self.name}: {fit[2]}")
        return fit[1]

    def _refit(self) -> tuple[int, tuple[float, ...] | None, str]:
        version, x, y = self.training_set.view()
        theta = y[:, 0]
        power = float(theta @ theta)
        if power <= 0.0:
            why = "no turns observed yet" if len(theta) == 0 else "only zero rotations observed"
            return version, None, why
        per_image = x.T @ theta / power  # least squares through the origin, one ratio per image
        r_l, r_r = float(per_image[0]), float(per_image[1])
        if not (math.isfinite(r_l) and math.isfinite(r_r)) or r_l == r_r == 0.0:
            return version, None, f"the observed turns changed the measurements by nothing (ratios {r_l}, {r_r})"
        if self.mode == BOTH:
            ratios: tuple[float, ...] = (r_l, r_r)
        else:
            # Dividing by a sum that nearly cancels would turn noise into huge rotations.
            if abs(r_l + r_r) < _MIN_SUM_FRACTION * max(abs(r_l), abs(r_r)):
                return version, None, (f"the two images' changes cancel in their sum (ratios {r_l:.4g}, {r_r:.4g} "
                                       f"per degree): use mode={BOTH!r}")
            ratios = (r_l + r_r,)
        log.debug("%s: %d turns, ratio(s) %s per degree", self.name, len(theta), ratios)
        return version, ratios, ""

    # --- using it ---

    def predict(self, x_physical: Sequence[float] | np.ndarray) -> np.ndarray:
        """Rotation (deg) for errors (left, right): shape (2,) -> (1,), or (m, 2) -> (m, 1)."""
        x = np.asarray(x_physical, dtype=np.float64)
        if x.shape[-1] != 2 or x.ndim not in (1, 2):
            raise ValueError(f"{self.name}: expected 2 inputs {self.inputs}, got shape {x.shape}")
        ratios = self.ratios()
        if self.mode == SUM:
            rotation = (x[..., 0] + x[..., 1]) / ratios[0]
        else:
            r_l, r_r = ratios
            rotation = (r_l * x[..., 0] + r_r * x[..., 1]) / (r_l * r_l + r_r * r_r)
        return np.asarray(rotation, dtype=np.float64)[..., np.newaxis]

    def error(self, x: np.ndarray | None = None, y: np.ndarray | None = None) -> float:
        """RMS rotation error (deg) over the own set (or given x, y); NaN if unfitted or empty."""
        if x is None or y is None:
            _, x, y = self.training_set.view()
        if len(x) == 0:
            return float("nan")
        try:
            diff = self.predict(np.asarray(x, dtype=np.float64)) - np.asarray(y, dtype=np.float64)
        except NotFitted:
            return float("nan")
        return float(np.sqrt(np.mean(diff * diff)))

    # --- what the trainer and the store call ---

    def train(self, n_steps: int, rng: np.random.Generator) -> int:  # the trainer's signature
        """Nothing to iterate: the fit is closed form and is redone when the set changes."""
        return 0

    def state(self) -> dict[str, Any]:
        raise BaselineError(f"{self.name}: baselines are not stored (keep them out of a Controller's store)")


def linear_centering(*, image_width: int = DEFAULT_IMAGE_SIZE[0], mode: str = SUM, max_samples: int = 200,
                     name: str = "centering_linear") -> LinearTurning:
    """The centering baseline: center errors (dT_LX, dT_RX, pixels) -> platform rotation (deg)."""
    return LinearTurning(name, ["dT_LX", "dT_RX"], float(image_width), mode=mode, max_samples=max_samples)


def linear_paralleling(*, slope_span: float = 2.0, mode: str = SUM, max_samples: int = 200,
                       name: str = "paralleling_linear") -> LinearTurning:
    """The paralleling baseline: slope errors (dS_L, dS_R, dv/du) -> platform rotation (deg)."""
    return LinearTurning(name, ["dS_L", "dS_R"], float(slope_span), mode=mode, max_samples=max_samples)


# ---------------------------------------------------------------------------------------
# The calibration
# ---------------------------------------------------------------------------------------


def _rot_z(deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class CameraCalibration:
    """One camera, as measured.

    Platform frame: origin on the floor under the platform's reference point, x forward,
    y left, z up (mm). Camera frame: x right, y down, z along the optical axis.

    * ``width``, ``height``: image size (pixels).
    * ``focal_px``: focal length in pixels (square pixels); ``cx``, ``cy``: principal point
      in OpenCV pixel coordinates (the centre of pixel (0, 0) is (0, 0)).
    * ``k1``: radial distortion in normalised coordinates, ``x_d = x_u (1 + k1 r_u^2)``
      (negative: barrel). Optional, 0 if unmeasured.
    * ``position_mm``: the optical centre in the platform frame.
    * ``yaw_deg``: heading of the optical axis from the platform's x axis, counter-clockwise
      seen from above (the left camera of a converging pair has a negative yaw).
      ``tilt_down_deg``: the optical axis's depression below the horizontal.
      ``roll_deg``: rotation about the optical axis from level (camera x horizontal),
      positive turning the camera's x axis towards its y axis; optional, 0 if level.
      The camera-to-platform rotation is ``M(yaw, tilt) @ Rz(roll)``, ``M``'s columns being
      the level camera's x, y, z: z = (cos t cos y, cos t sin y, -sin t), x = z cross up
      (normalised), y = z cross x.
    """

    width: int
    height: int
    focal_px: float
    cx: float
    cy: float
    position_mm: tuple[float, float, float]
    yaw_deg: float
    tilt_down_deg: float
    roll_deg: float = 0.0
    k1: float = 0.0

    def rotation(self) -> np.ndarray:
        """Camera -> platform rotation; columns are the camera's x, y, z in the platform frame."""
        yaw, tilt = math.radians(self.yaw_deg), math.radians(self.tilt_down_deg)
        forward = np.array([math.cos(tilt) * math.cos(yaw), math.cos(tilt) * math.sin(yaw), -math.sin(tilt)])
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        return np.column_stack([right, down, forward]) @ _rot_z(self.roll_deg)

    def undistort(self, u: float, v: float) -> tuple[float, float] | None:
        """Normalised undistorted coordinates of a pixel; None beyond where the lens model folds."""
        xd, yd = (u - self.cx) / self.focal_px, (v - self.cy) / self.focal_px
        rho_d = math.hypot(xd, yd)
        k1 = self.k1
        if rho_d == 0.0 or k1 == 0.0:
            return xd, yd
        # Solve rho_u (1 + k1 rho_u^2) = rho_d by Newton from rho_d; for a barrel lens the
        # model is only one-to-one up to rho_u^2 = 1 / (-3 k1), where it stops increasing.
        fold = math.inf if k1 > 0 else math.sqrt(1.0 / (-3.0 * k1))
        if k1 < 0 and rho_d >= fold * (1.0 + k1 * fold * fold):
            return None
        rho = rho_d
        for _ in range(50):
            g = rho * (1.0 + k1 * rho * rho) - rho_d
            slope = 1.0 + 3.0 * k1 * rho * rho
            if slope <= 0.0:
                return None
            step = g / slope
            rho = min(rho - step, fold)
            if abs(step) < 1e-14:
                break
        scale = rho / rho_d
        return xd * scale, yd * scale


@dataclass(frozen=True)
class ArmCalibration:
    """The arm on the platform, as measured (mm).

    * ``waist_x_mm``, ``waist_y_mm``: where the waist (rotor) axis meets the floor plane, in
      the platform frame (``waist_y_mm`` optional, 0 on the centre line).
    * ``shoulder_height_mm``: the shoulder axis above the floor; it lies on the waist axis.
    * ``upper_arm_mm``: shoulder to elbow axis; ``forearm_mm``: elbow to wrist-pitch axis.
    * ``grasp_from_wrist_mm``: wrist-pitch axis to the grasp point (midway between the finger
      pads) along the gripper.

    Joint convention (RAPL-II, as the rig and the drivers use it): rotor about the vertical,
    0 forward, counter-clockwise positive; shoulder elevation from the horizontal; elbow and
    wrist pitch relative to the previous link (elbow negative = elbow up).
    """

    waist_x_mm: float
    shoulder_height_mm: float
    upper_arm_mm: float
    forearm_mm: float
    grasp_from_wrist_mm: float
    waist_y_mm: float = 0.0


@dataclass(frozen=True)
class Calibration:
    """Both cameras and the arm: everything the calibrated reacher is given.

    As a TOML file (all lengths mm, angles degrees, image values pixels)::

        [left]
        width = 256
        height = 240
        focal_px = 477.7
        cx = 127.5
        cy = 119.5
        k1 = -0.15
        position_mm = [-200.0, 300.0, 950.0]
        yaw_deg = -16.4
        tilt_down_deg = 18.0

        [right]
        ...

        [arm]
        waist_x_mm = 200.0
        shoulder_height_mm = 600.0
        upper_arm_mm = 254.0
        forearm_mm = 254.0
        grasp_from_wrist_mm = 150.0
    """

    left: CameraCalibration
    right: CameraCalibration
    arm: ArmCalibration

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Calibration:
        """Build from a plain dict / TOML table; CalibrationError naming the key on any fault."""
        if not isinstance(data, Mapping):
            raise CalibrationError(f"a calibration must be a table, got {type(data).__name__}")
        _check_keys(data, {"left", "right", "arm"}, {"left", "right", "arm"}, prefix="")
        calibration = cls(left=_build(CameraCalibration, data["left"], "left."),
                          right=_build(CameraCalibration, data["right"], "right."),
                          arm=_build(ArmCalibration, data["arm"], "arm."))
        calibration.validate()
        return calibration

    @classmethod
    def from_file(cls, path: str | Path) -> Calibration:
        try:
            data = tomllib.loads(Path(path).read_text())
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise CalibrationError(f"cannot read calibration file {path}: {exc}") from exc
        return cls.from_dict(data)

    def to_dict(self) -> dict[str, Any]:
        """The plain-dict form ``from_dict`` reads (lists for vectors, as TOML writes them)."""
        out: dict[str, Any] = {}
        for part in ("left", "right", "arm"):
            obj = getattr(self, part)
            table: dict[str, Any] = {}
            for f in fields(obj):
                value = getattr(obj, f.name)
                table[f.name] = list(value) if isinstance(value, tuple) else value
            out[part] = table
        return out

    def camera(self, side: str) -> CameraCalibration:
        if side not in ("left", "right"):
            raise ValueError(f"camera side must be left or right, got {side!r}")
        return self.left if side == "left" else self.right

    def validate(self) -> None:
        """Values in range; raises CalibrationError naming the first key that is not."""
        for side in ("left", "right"):
            cam = self.camera(side)
            _require(cam.width >= 1, f"{side}.width", "must be >= 1")
            _require(cam.height >= 1, f"{side}.height", "must be >= 1")
            _require(cam.focal_px > 0, f"{side}.focal_px", "must be > 0")
            _require(-90.0 < cam.tilt_down_deg < 90.0, f"{side}.tilt_down_deg", "must be within -90..90 (exclusive)")
            for key in ("yaw_deg", "roll_deg"):
                _require(-180.0 <= getattr(cam, key) <= 180.0, f"{side}.{key}", "must be within -180..180")
            if cam.k1 < 0:
                # Past the fold radius the lens model is not one-to-one: the whole image must lie inside it.
                corner = math.hypot(max(cam.cx, cam.width - 1 - cam.cx), max(cam.cy, cam.height - 1 - cam.cy))
                fold = math.sqrt(1.0 / (-3.0 * cam.k1))
                _require(corner / cam.focal_px < fold * (1.0 + cam.k1 * fold * fold), f"{side}.k1",
                         "is so strongly negative that the lens model folds back inside the image")
        arm = self.arm
        for key in ("upper_arm_mm", "forearm_mm"):
            _require(getattr(arm, key) > 0, f"arm.{key}", "must be > 0")
        _require(arm.grasp_from_wrist_mm >= 0, "arm.grasp_from_wrist_mm", "must be >= 0")


def _require(ok: bool, key: str, what: str) -> None:
    if not ok:
        raise CalibrationError(f"calibration key {key!r} {what}")


def _check_keys(data: Mapping[str, Any], known: set[str], required: set[str], prefix: str) -> None:
    for key in data:
        if key not in known:
            raise CalibrationError(f"unknown calibration key {prefix + str(key)!r} (known: {', '.join(sorted(known))})")
    missing = sorted(required - set(data))
    if missing:
        raise CalibrationError(f"calibration key {prefix + missing[0]!r} is missing")


def _number(value: Any, key: str) -> float:
    # bool is an int in Python, and "true" for a length is a mistake, not 1 mm.
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CalibrationError(f"calibration key {key!r} must be a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise CalibrationError(f"calibration key {key!r} must be finite, got {value}")
    return value


def _build(cls: type, data: Any, prefix: str) -> Any:
    """One calibration part from its table, checking every key against the dataclass."""
    name = prefix.rstrip(".")
    if not isinstance(data, Mapping):
        raise CalibrationError(f"calibration key {name!r} must be a table, got {type(data).__name__}")
    hints = get_type_hints(cls)
    parts = {f.name: f for f in fields(cls)}
    required = {n for n, f in parts.items() if f.default is MISSING and f.default_factory is MISSING}
    _check_keys(data, set(parts), required, prefix)
    values: dict[str, Any] = {}
    for key, raw in data.items():
        full, kind = prefix + key, hints[key]
        if kind is int:
            if isinstance(raw, bool) or not isinstance(raw, int):
                raise CalibrationError(f"calibration key {full!r} must be an integer, got {type(raw).__name__}")
            values[key] = raw
        elif kind is float:
            values[key] = _number(raw, full)
        else:  # a 3-vector
            if not isinstance(raw, (list, tuple)) or len(raw) != 3:
                raise CalibrationError(f"calibration key {full!r} must be a list of 3 numbers, got {raw!r}")
            values[key] = tuple(_number(v, f"{full}[{i}]") for i, v in enumerate(raw))
    return cls(**values)


# ---------------------------------------------------------------------------------------
# The traditional reacher (paper 5.3.1)
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Triangulation:
    """Where the two cameras' rays through a target's image positions come closest."""

    point_mm: np.ndarray  # midpoint of the shortest segment between the rays, platform frame
    gap_mm: float  # that segment's length: how far the two measurements disagree
    ranges_mm: tuple[float, float]  # distance along each ray from its camera


class CalibratedReacher:
    """Inverse perspective + inverse kinematics from a ``Calibration``.

    ``predict([TLx, TLy, TRx, TRy])`` -> ``[rotor, shoulder, elbow]`` (deg), the posture that
    puts the grasp point on the triangulated target with the gripper pointing down (the wrist
    then follows ``robot.full_posture``'s rule, pitch = -90 - shoulder - elbow). The target's
    image positions are its centroids, which image its centre, so the grasp point is aimed at
    the triangulated point itself: the target's centre height, where the fingers close.

    What it cannot answer is NaN: a pixel outside the lens model, rays that do not meet in
    front of both cameras, or a point out of the arm's reach. The operations read a NaN
    joint as "not reachable" (``nets.reachable``), as they read a network's out-of-range
    prediction. It never learns: ``add`` keeps nothing.
    """

    def __init__(self, calibration: Calibration, name: str = "reaching_calibrated") -> None:
        calibration.validate()
        self.calibration = calibration
        self.name = name
        self.inputs = ["T_LX", "T_LY", "T_RX", "T_RY"]
        self.outputs = list(JOINT_OUTPUTS)
        # Empty forever: the background trainer skips a network with no samples.
        self.training_set = TrainingSet(4, 3, 1)
        self.version = 0
        self.steps_trained = 0
        self._lock = threading.RLock()
        self._rotations = {side: calibration.camera(side).rotation() for side in ("left", "right")}

    def __repr__(self) -> str:
        return f"CalibratedReacher({self.name!r})"

    @property
    def lock(self) -> threading.RLock:
        return self._lock

    # --- inverse perspective ---

    def ray(self, side: str, u: float, v: float) -> tuple[np.ndarray, np.ndarray] | None:
        """(origin, unit direction) in the platform frame of the ray a pixel sees, or None."""
        cam = self.calibration.camera(side)
        normalised = cam.undistort(u, v)
        if normalised is None:
            return None
        direction = self._rotations[side] @ np.array([normalised[0], normalised[1], 1.0])
        return np.asarray(cam.position_mm, dtype=np.float64), direction / np.linalg.norm(direction)

    def triangulate(self, image_points: Sequence[float]) -> Triangulation | None:
        """The target from (TLx, TLy, TRx, TRy): closest point of the two rays, or None."""
        left_u, left_v, right_u, right_v = (float(v) for v in image_points)
        left, right = self.ray("left", left_u, left_v), self.ray("right", right_u, right_v)
        if left is None or right is None:
            return None
        (c1, d1), (c2, d2) = left, right
        w = c1 - c2
        b, d, e = float(d1 @ d2), float(d1 @ w), float(d2 @ w)
        denom = 1.0 - b * b  # unit directions: a = c = 1
        if denom < 1e-12:
            return None  # parallel rays: no depth
        s = (b * e - d) / denom
        t = (e - b * d) / denom
        if s <= 0.0 or t <= 0.0:
            return None  # they meet behind a camera
        p1, p2 = c1 + s * d1, c2 + t * d2
        return Triangulation((p1 + p2) / 2.0, float(np.linalg.norm(p1 - p2)), (s, t))

    # --- inverse kinematics ---

    def posture(self, point_mm: Sequence[float] | np.ndarray) -> list[float] | None:
        """Rotor, shoulder, elbow (deg) putting the grasp point at a platform-frame point, gripper
        down, elbow up; None if out of reach."""
        arm = self.calibration.arm
        px, py, pz = (float(v) for v in point_mm)
        dx, dy = px - arm.waist_x_mm, py - arm.waist_y_mm
        rotor = math.degrees(math.atan2(dy, dx))
        r = math.hypot(dx, dy)
        # Gripper pointing down: the wrist-pitch axis is straight above the grasp point.
        dz = pz + arm.grasp_from_wrist_mm - arm.shoulder_height_mm
        a, b = arm.upper_arm_mm, arm.forearm_mm
        cos_e = (r * r + dz * dz - a * a - b * b) / (2.0 * a * b)
        if not -1.0 <= cos_e <= 1.0:
            return None
        elbow = -math.acos(cos_e)
        shoulder = math.atan2(dz, r) + math.atan2(b * math.sin(-elbow), a + b * math.cos(elbow))
        return [rotor, math.degrees(shoulder), math.degrees(elbow)]

    # --- the network interface ---

    def predict(self, x_physical: Sequence[float] | np.ndarray) -> np.ndarray:
        """Joints (deg) for target image positions: shape (4,) -> (3,), or (m, 4) -> (m, 3); NaN
        where there is no answer (see the class doc)."""
        x = np.asarray(x_physical, dtype=np.float64)
        if x.shape[-1] != 4 or x.ndim not in (1, 2):
            raise ValueError(f"{self.name}: expected 4 inputs {self.inputs}, got shape {x.shape}")
        rows = np.atleast_2d(x)
        out = np.full((len(rows), 3), np.nan)
        for i, row in enumerate(rows):
            if not np.all(np.isfinite(row)):
                continue
            found = self.triangulate(row)
            if found is None:
                log.debug("%s: no triangulation for %s", self.name, row.tolist())
                continue
            joints = self.posture(found.point_mm)
            if joints is None:
                log.debug("%s: %s mm is out of reach", self.name, np.round(found.point_mm, 1).tolist())
                continue
            out[i] = joints
        return out[0] if x.ndim == 1 else out

    def add(self, x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray, source: str = "",
            stale_error: float | None = None, stale_radius: float = 0.0) -> str:  # Network.add's
        """Keeps nothing: the calibrated method does not adapt (paper 5.3.1)."""
        return "ignored"

    def error(self, x: np.ndarray | None = None, y: np.ndarray | None = None) -> float:
        """RMS joint error (deg) over given samples (its own set is always empty: NaN)."""
        if x is None or y is None or len(x) == 0:
            return float("nan")
        diff = self.predict(np.asarray(x, dtype=np.float64)) - np.asarray(y, dtype=np.float64)
        return float(np.sqrt(np.nanmean(diff * diff))) if np.isfinite(diff).any() else float("nan")

    def train(self, n_steps: int, rng: np.random.Generator) -> int:  # the trainer's signature
        return 0

    def state(self) -> dict[str, Any]:
        raise BaselineError(f"{self.name}: baselines are not stored (keep them out of a Controller's store)")


# ---------------------------------------------------------------------------------------
# A calibration measured from images of a chessboard held by the arm (OpenCV)
# ---------------------------------------------------------------------------------------


def _rot_x(deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _elevate(deg: float) -> np.ndarray:
    """Rotation about -y: positive raises the x axis (the arm's pitch joints)."""
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def gripper_pose(joints_deg: Sequence[float], arm: ArmCalibration) -> tuple[np.ndarray, np.ndarray]:
    """Nominal forward kinematics of the gripper frame in the platform frame: (rotation, origin mm).

    The gripper frame's origin is on the wrist-pitch axis, x along the gripper towards the finger
    tips, y the fingers' opening direction (left when level and forward), z completing it. Joints
    (waist, shoulder, elbow, wrist pitch, wrist roll) in degrees, RAPL-II convention."""
    w, sh, el, pitch, roll = (float(v) for v in joints_deg[:5])
    turn = _rot_z(w)
    reach = (arm.upper_arm_mm * math.cos(math.radians(sh)) + arm.forearm_mm * math.cos(math.radians(sh + el)))
    rise = (arm.upper_arm_mm * math.sin(math.radians(sh)) + arm.forearm_mm * math.sin(math.radians(sh + el)))
    origin = np.array([arm.waist_x_mm, arm.waist_y_mm, arm.shoulder_height_mm]) + turn @ np.array([reach, 0.0, rise])
    return turn @ _elevate(sh + el + pitch) @ _rot_x(roll), origin


def find_board(image: np.ndarray, pattern_size: tuple[int, int]) -> np.ndarray | None:
    """Inner chessboard corners (N x 2, px, sub-pixel) or None; ordered row by row from the
    corner nearest the image's top-left (OpenCV may start at either end of the pattern)."""
    import cv2

    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    ok, corners = cv2.findChessboardCorners(gray, pattern_size,
                                            flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 40, 0.01)
    corners = cv2.cornerSubPix(gray, corners, (3, 3), (-1, -1), criteria).reshape(-1, 2)
    if corners[0].sum() > corners[-1].sum():
        corners = corners[::-1].copy()
    return corners.astype(np.float64)


def pose_angles(rotation: np.ndarray) -> tuple[float, float, float]:
    """(yaw, tilt down, roll) in degrees of a camera -> platform rotation (``CameraCalibration``'s
    convention: rotation = M(yaw, tilt) @ Rz(roll))."""
    forward = rotation[:, 2]
    yaw = math.degrees(math.atan2(forward[1], forward[0]))
    tilt = math.degrees(math.asin(max(-1.0, min(1.0, -float(forward[2])))))
    level_right = np.cross(forward, [0.0, 0.0, 1.0])
    level_right /= np.linalg.norm(level_right)
    level_down = np.cross(forward, level_right)
    right = rotation[:, 0]
    return yaw, tilt, math.degrees(math.atan2(float(right @ level_down), float(right @ level_right)))


@dataclass(frozen=True)
class BoardView:
    """One pose of the held board: the commanded joints and the corners found in each image
    (None where the board was not found)."""

    joints_deg: tuple[float, ...]
    left: np.ndarray | None
    right: np.ndarray | None

    def corners(self, side: str) -> np.ndarray | None:
        return self.left if side == "left" else self.right


def calibrate_from_board(views: Sequence[BoardView], corners_gripper_mm: Sequence[Sequence[float]],
                         pattern_size: tuple[int, int], image_size: tuple[int, int],
                         arm: ArmCalibration) -> tuple[Calibration, dict[str, Any]]:
    """A ``Calibration`` from images of a chessboard held at a known offset in the gripper.

    * intrinsics per camera: ``cv2.calibrateCamera`` over every view that camera found the
      board in (square pixels, one radial coefficient k1, no tangential terms: the model
      ``CameraCalibration`` holds);
    * each camera's pose on the platform: every corner of every view placed in the platform
      frame by the arm's nominal forward kinematics of the commanded joints (``gripper_pose``
      with ``arm``, the data-sheet geometry) and ``cv2.solvePnP`` over all of them at once,
      then focal length, principal point and pose refined together on that one non-planar
      target (``cv2.calibrateCamera`` with the planar intrinsics as the guess, k1 kept);
    * ``cv2.stereoCalibrate`` over the views both cameras found, as a check: its baseline and
      rotation against the two poses found through the arm.

    Returns the calibration and a report (views used, reprojection RMS in px, the stereo check).
    Raises BaselineError when a camera found the board in fewer than 4 views."""
    import cv2

    board = np.asarray(corners_gripper_mm, dtype=np.float64)
    if board.shape != (pattern_size[0] * pattern_size[1], 3):
        raise ValueError(f"corners_gripper_mm must be {pattern_size[0] * pattern_size[1]} x 3, got {board.shape}")
    # The board's own planar coordinates (it is perpendicular to the gripper's x axis).
    planar = np.column_stack([board[:, 1], board[:, 2], np.zeros(len(board))]).astype(np.float32)
    width, height = image_size
    flags = cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_ASPECT_RATIO
    report: dict[str, Any] = {"views": len(views)}
    cameras: dict[str, Any] = {}
    intrinsics: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for side in ("left", "right"):
        seen = [v for v in views if v.corners(side) is not None]
        if len(seen) < 4:
            raise BaselineError(f"{side} camera found the board in {len(seen)} views; at least 4 are needed")
        image_points = [c.astype(np.float32).reshape(-1, 1, 2) for v in seen if (c := v.corners(side)) is not None]
        guess = np.array([[1.0, 0.0, width / 2 - 0.5], [0.0, 1.0, height / 2 - 0.5], [0.0, 0.0, 1.0]])
        rms, matrix, dist, _, _ = cv2.calibrateCamera([planar] * len(seen), image_points, (width, height), guess,
                                                      None, flags=flags)
        # Every corner in the platform frame through the nominal arm, then one PnP for the camera's pose.
        world: list[np.ndarray] = []
        pixels: list[np.ndarray] = []
        for v in seen:
            if (corners := v.corners(side)) is None:  # (seen has them all)
                continue
            rotation, origin = gripper_pose(v.joints_deg, arm)
            world.append(board @ rotation.T + origin)
            pixels.append(corners)
        world_pts, pixel_pts = np.concatenate(world), np.concatenate(pixels)
        ok, rvec, tvec = cv2.solvePnP(world_pts, pixel_pts, matrix, dist, flags=cv2.SOLVEPNP_EPNP)
        if not ok:
            raise BaselineError(f"{side} camera: no pose fits the board's corners")
        rvec, tvec = cv2.solvePnPRefineLM(world_pts, pixel_pts, matrix, dist, rvec, tvec)
        # The arm ties all the views into one non-planar target of known geometry, which pins the
        # focal length and principal point far better than separate, nearly fronto-parallel boards:
        # refine intrinsics and pose together on it (calibrateCamera from the planar fit as a guess;
        # the lens's k1 stays the planar fit's, which the boards' straight rows of corners pin best).
        planar_matrix = matrix.copy()
        try:
            _, refined, refined_dist, rvecs, tvecs = cv2.calibrateCamera(
                [world_pts.astype(np.float32)], [pixel_pts.astype(np.float32).reshape(-1, 1, 2)], (width, height),
                matrix.copy(), dist.copy(), flags=flags | cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_K1)
            matrix, dist, rvec, tvec = refined, refined_dist, rvecs[0], tvecs[0]
        except cv2.error as exc:  # keep the planar intrinsics and the PnP pose
            log.warning("%s camera: joint refinement through the arm failed (%s)", side, exc)
        intrinsics[side] = (matrix, dist)
        projected, _ = cv2.projectPoints(world_pts, rvec, tvec, matrix, dist)
        pose_rms = float(np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - pixel_pts) ** 2, axis=1))))
        to_camera = cv2.Rodrigues(rvec)[0]
        rotation = to_camera.T  # camera -> platform
        position = -rotation @ tvec.reshape(3)
        yaw, tilt, roll = pose_angles(rotation)
        cameras[side] = {
            "width": int(width), "height": int(height),
            "focal_px": float((matrix[0, 0] + matrix[1, 1]) / 2), "cx": float(matrix[0, 2]), "cy": float(matrix[1, 2]),
            "k1": float(dist.reshape(-1)[0]), "position_mm": [float(v) for v in position],
            "yaw_deg": yaw, "tilt_down_deg": tilt, "roll_deg": roll,
        }
        report[side] = {"views_found": len(seen), "intrinsics_rms_px": float(rms), "pose_rms_px": pose_rms,
                        "planar_focal_px": float((planar_matrix[0, 0] + planar_matrix[1, 1]) / 2)}
    both = [v for v in views if v.left is not None and v.right is not None]
    if len(both) >= 3:
        (ml, dl), (mr, dr) = intrinsics["left"], intrinsics["right"]
        rms, *_, rot, trans, _, _ = cv2.stereoCalibrate(
            [planar] * len(both), [v.left.astype(np.float32).reshape(-1, 1, 2) for v in both if v.left is not None],
            [v.right.astype(np.float32).reshape(-1, 1, 2) for v in both if v.right is not None],
            ml, dl, mr, dr, (width, height), flags=cv2.CALIB_FIX_INTRINSIC)
        through_arm = np.linalg.norm(np.subtract(cameras["left"]["position_mm"], cameras["right"]["position_mm"]))
        report["stereo"] = {"views_both": len(both), "rms_px": float(rms), "baseline_mm": float(np.linalg.norm(trans)),
                            "baseline_through_arm_mm": float(through_arm),
                            "relative_rotation_deg": float(np.degrees(np.linalg.norm(cv2.Rodrigues(rot)[0])))}
    calibration = Calibration.from_dict({**cameras, "arm": {f.name: getattr(arm, f.name) for f in fields(arm)}})
    return calibration, report


__all__ = [
    "ArmCalibration",
    "BaselineError",
    "BoardView",
    "CalibratedReacher",
    "Calibration",
    "CalibrationError",
    "CameraCalibration",
    "LinearTurning",
    "NotFitted",
    "Triangulation",
    "calibrate_from_board",
    "find_board",
    "gripper_pose",
    "linear_centering",
    "linear_paralleling",
    "pose_angles",
]

"""Device physics the emulators drive: the CRS Plus arm's joints and the Labmate's wheels.

These models are the rig's ground truth for motion. They are evaluated lazily
from the sim clock (a motion is a closed-form trajectory, not a stepped
integration), so they are exact at any time scale and cheap to query from the
emulator, renderer and control threads alike. The PyBullet world mirrors them
for rendering and contact; it does not decide where a joint or wheel is.

Realism knobs, each on by default:
- arm: per-joint encoder noise and gear backlash (the link lags the motor by
  up to half the backlash, on the side of the last motion);
- platform: the UMBmark systematic errors of a real Labmate (Borenstein & Feng):
  effective wheelbase 337.2 mm against the nominal 340 mm the firmware uses,
  right/left wheel-diameter ratio 1.00121; a random slip of each wheel drawn per
  motion (seeded); trapezoidal acceleration ramps, STOP and fault stops braking
  at a hard stop deceleration. A platform speed change that alters the wheel
  speeds' ratio has no closed form and is integrated in 2 ms steps.
"""

from __future__ import annotations

import itertools
import math
import random
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field

from simrig.clock import SimClock
from simrig.scene import Realism

ARM_JOINTS = 5


@dataclass
class ArmParams:
    # Controller (firmware) limits, degrees; wider than any sane daemon configuration.
    limits_deg: tuple[tuple[float, float], ...] = (
        (-175.0, 175.0),
        (-90.0, 110.0),
        (-125.0, 125.0),
        (-110.0, 110.0),
        (-180.0, 180.0),
    )
    max_speed_deg_s: tuple[float, ...] = (90.0, 90.0, 90.0, 120.0, 180.0)  # at SPEED 100
    ready_deg: tuple[float, ...] = (0.0, 90.0, 0.0, 0.0, 0.0)
    encoder_noise_deg: float = 0.02
    backlash_deg: float = 0.2
    settle_s: float = 0.08
    gripper_max_mm: float = 75.0
    gripper_speed_mm_s: float = 100.0


class ArmModel:
    """Five joints moving on coordinated smooth-step trajectories, plus a gripper command.

    Angles in degrees, RAPL-II joint order (waist, shoulder, elbow, wrist pitch,
    wrist roll). ``motor_deg`` is what the encoders see; ``link_deg`` is the
    true link angle (motor minus backlash), which the world renders. ``fault_stop`` (a
    collision the world found) freezes the joints where they were at the contact time and
    latches ``fault`` until ``clear_faults``.
    """

    def __init__(self, clock: SimClock, params: ArmParams | None = None, seed: int = 0) -> None:
        self.clock = clock
        self.params = params or ArmParams()
        self._rng = random.Random(seed)
        self._lock = threading.RLock()
        start = list(self.params.ready_deg)
        self._start = start[:]
        self._target = start[:]
        self._commanded = start[:]
        self._t0 = clock.now()
        self._duration = 0.0
        self._direction = [1.0] * ARM_JOINTS
        self.speed_pct = 50
        self.homed = False
        self.limp = [False] * ARM_JOINTS
        self.last_error = 0
        self._grip_cmd_mm = self.params.gripper_max_mm
        self._grip_t0 = self._t0
        self._grip_from_mm = self.params.gripper_max_mm
        # Offsets added to the true link angles: an "arm change" perturbation hook.
        self.link_offset_deg = [0.0] * ARM_JOINTS
        # A latched fault that stopped the arm (``collision``), cleared by ``clear_faults``.
        self.fault: str | None = None
        # Robot time up to which a collision checker has looked at the trajectory; None when
        # nothing checks (no world). Settling waits for the checker to reach the motion's end.
        self.collisions_checked_to: float | None = None
        self.check_wait_limit_s = 2.0  # wall seconds: never hold settling longer for a late checker

    # -- motion ------------------------------------------------------------
    def _profile(self, t: float) -> float:
        if self._duration <= 0:
            return 1.0
        tau = min(1.0, max(0.0, (t - self._t0) / self._duration))
        return tau * tau * (3.0 - 2.0 * tau)

    def _motor_at(self, t: float) -> list[float]:
        s = self._profile(t)
        return [a + (b - a) * s for a, b in zip(self._start, self._target)]

    def move_to(self, target_deg: Sequence[float]) -> float:
        """Start a coordinated move; returns its duration in robot seconds."""
        with self._lock:
            now = self.clock.now()
            current = self._motor_at(now)
            target = [float(a) for a in target_deg]
            speed = self.speed_pct / 100.0
            # Smooth-step peaks at 1.5x the mean velocity; size the move so no
            # joint exceeds its maximum speed at this SPEED setting.
            duration = max(
                (abs(b - a) * 1.5 / (v * speed) for a, b, v in zip(current, target, self.params.max_speed_deg_s)),
                default=0.0,
            )
            for i, (a, b) in enumerate(zip(current, target)):
                if abs(b - a) > 1e-9:
                    self._direction[i] = 1.0 if b > a else -1.0
            self._start, self._target, self._commanded = current, target, target[:]
            self._t0, self._duration = now, duration
            return duration

    def halt(self) -> None:
        with self._lock:
            now = self.clock.now()
            current = self._motor_at(now)
            self._start, self._target = current, current[:]
            self._commanded = current[:]
            self._t0, self._duration = now, 0.0

    def fault_stop(self, fault: str, at: float | None = None) -> None:
        """Stop on a fault (a collision), every joint frozen where it was at robot time ``at``
        (now if None); the fault stays latched until ``clear_faults``."""
        with self._lock:
            now = self.clock.now()
            t = now if at is None else min(now, max(at, self._t0))
            current = self._motor_at(t)
            self._start, self._target, self._commanded = current, current[:], current[:]
            self._t0, self._duration = t, 0.0
            self.fault = fault

    def clear_faults(self) -> None:
        with self._lock:
            self.fault = None

    def motion_end_time(self) -> float:
        """Robot time the current (or last) joint motion ends (or ended)."""
        with self._lock:
            return self._t0 + self._duration

    def moving(self) -> bool:
        with self._lock:
            return self.clock.now() < self._t0 + self._duration

    def settled(self) -> bool:
        with self._lock:
            return self.clock.now() >= self._t0 + self._duration + self.params.settle_s and not self._check_pending()

    def _check_pending(self) -> bool:
        """True while a collision checker has not yet looked at the whole motion (a contact
        found late must still end the motion it happened in)."""
        checked = self.collisions_checked_to
        end = self._t0 + self._duration
        if checked is None or checked >= end:
            return False
        return (self.clock.now() - end) / self.clock.time_scale < self.check_wait_limit_s

    def settle_time(self) -> float:
        """Robot time at which the current (or last) motion has settled."""
        with self._lock:
            return self._t0 + self._duration + self.params.settle_s

    def time_to_settle(self) -> float:
        """Robot seconds until the joints have settled (0 if they have)."""
        with self._lock:
            remaining = max(0.0, self._t0 + self._duration + self.params.settle_s - self.clock.now())
            if remaining <= 0 and self._check_pending():
                return 0.002 * self.clock.time_scale
            return remaining

    def joint_velocity_deg_s(self, at: float | None = None) -> list[float]:
        with self._lock:
            now = self.clock.now() if at is None else at
            if self._duration <= 0 or not self._t0 <= now <= self._t0 + self._duration:
                return [0.0] * ARM_JOINTS
            tau = (now - self._t0) / self._duration
            ds = 6.0 * tau * (1.0 - tau) / self._duration
            return [(b - a) * ds for a, b in zip(self._start, self._target)]

    # -- readings ----------------------------------------------------------
    def commanded_deg(self) -> list[float]:
        with self._lock:
            return self._commanded[:]

    def motor_deg(self) -> list[float]:
        with self._lock:
            return self._motor_at(self.clock.now())

    def encoder_deg(self) -> list[float]:
        """What the controller's encoders report: motor angle plus noise."""
        noise = self.params.encoder_noise_deg
        with self._lock:
            return [m + self._rng.gauss(0.0, noise) if noise else m for m in self._motor_at(self.clock.now())]

    def link_deg(self, at: float | None = None) -> list[float]:
        """Ground truth: where the links really are (now, or at robot time ``at``)."""
        half = self.params.backlash_deg / 2.0
        with self._lock:
            motor = self._motor_at(self.clock.now() if at is None else at)
            return [m - d * half + o for m, d, o in zip(motor, self._direction, self.link_offset_deg)]

    # -- gripper -----------------------------------------------------------
    def grip(self, width_mm: float) -> None:
        with self._lock:
            self._grip_from_mm = self.gripper_command_mm()
            self._grip_cmd_mm = min(self.params.gripper_max_mm, max(0.0, float(width_mm)))
            self._grip_t0 = self.clock.now()

    def gripper_command_mm(self, at: float | None = None) -> float:
        """The commanded opening, ramped at the gripper's speed."""
        with self._lock:
            elapsed = max(0.0, (self.clock.now() if at is None else at) - self._grip_t0)
            span = self._grip_cmd_mm - self._grip_from_mm
            step = self.params.gripper_speed_mm_s * elapsed
            if abs(span) <= step:
                return self._grip_cmd_mm
            return self._grip_from_mm + math.copysign(step, span)

    def gripper_settle_time(self) -> float:
        """Robot time at which the gripper reaches its commanded opening and settles."""
        with self._lock:
            travel = abs(self._grip_cmd_mm - self._grip_from_mm) / self.params.gripper_speed_mm_s
            return self._grip_t0 + travel + self.params.settle_s

    def gripper_time_to_settle(self) -> float:
        with self._lock:
            remaining = abs(self._grip_cmd_mm - self.gripper_command_mm())
            return remaining / self.params.gripper_speed_mm_s + (self.params.settle_s if remaining else 0.0)


@dataclass
class BaseParams:
    nominal_wheelbase_mm: float = 340.0
    effective_wheelbase_mm: float = 337.2
    wheel_diameter_ratio: float = 1.00121  # right / left
    ticks_per_mm: float = 20.0  # as configured by the host (the firmware converts mm to ticks with it)
    true_ticks_per_mm: float = 20.0  # what the wheels really do per mm of travel
    max_linear_mm_s: float = 600.0
    max_angular_deg_s: float = 120.0
    battery_full_v: float = 25.2
    battery_drain_v_per_h: float = 0.4
    # Random wheel slip: per motion, each wheel's true travel is (1 + e) times what its encoder
    # counts, e ~ N(0, slip_sigma) clipped at 4 sigma (0: no slip).
    slip_sigma: float = 0.001
    # Ramps (math.inf: instant). Moves, turns and velocity changes use accel_*; STOP and fault
    # stops (bumper, watchdog) brake at stop_decel_*, as a real platform's e-stop does.
    accel_mm_s2: float = 500.0
    accel_deg_s2: float = 180.0
    stop_decel_mm_s2: float = 2000.0
    stop_decel_deg_s2: float = 720.0

    @classmethod
    def from_realism(cls, realism: Realism) -> BaseParams:
        """The platform as a scene's ``[realism]`` knobs build it."""
        params = cls()
        if not realism.odometry_errors:
            params.effective_wheelbase_mm = params.nominal_wheelbase_mm
            params.wheel_diameter_ratio = 1.0
        params.slip_sigma = realism.wheel_slip_sigma if realism.wheel_slip else 0.0
        if realism.acceleration_limits:
            params.accel_mm_s2, params.accel_deg_s2 = realism.accel_mm_s2, realism.accel_deg_s2
            params.stop_decel_mm_s2, params.stop_decel_deg_s2 = realism.stop_decel_mm_s2, realism.stop_decel_deg_s2
        else:
            params.accel_mm_s2 = params.accel_deg_s2 = math.inf
            params.stop_decel_mm_s2 = params.stop_decel_deg_s2 = math.inf
        return params


def _arc(pose: tuple[float, float, float], ds_left: float, ds_right: float,
         wheelbase: float) -> tuple[float, float, float]:
    x, y, th = pose
    ds = (ds_left + ds_right) / 2.0
    dth = (ds_right - ds_left) / wheelbase
    if abs(dth) < 1e-12:
        return x + ds * math.cos(th), y + ds * math.sin(th), th
    radius = ds / dth
    return (
        x + radius * (math.sin(th + dth) - math.sin(th)),
        y - radius * (math.cos(th + dth) - math.cos(th)),
        th + dth,
    )


# A channel's speed profile (linear mm/s or angular rad/s): pieces of (duration s, speed at
# the piece's start, acceleration), then the channel holds its end speed.
_Piece = tuple[float, float, float]
MIXED_STEP_S = 0.002  # integration step where the wheel speeds' ratio changes (no closed form)
HISTORY_S = 20.0  # robot seconds of past motion kept for true_pose(at=...)


def _ramp(u: float, target: float, rate: float) -> list[_Piece]:
    """From speed ``u`` to ``target`` at ``rate`` (an infinite rate jumps)."""
    if u == target or math.isinf(rate):
        return []
    return [(abs(target - u) / rate, u, math.copysign(rate, target - u))]


def _travel(u: float, distance: float, speed: float, accel: float) -> list[_Piece]:
    """Cover ``distance`` (signed) from speed ``u`` and end at rest: a trapezoidal (or
    triangular) profile cruising at ``speed``. Starting too fast to stop in time, it
    overshoots and comes back, as a position controller does."""
    if distance == 0:
        return _ramp(u, 0.0, accel)
    sign = 1.0 if distance > 0 else -1.0
    u, d = u * sign, abs(distance)
    pieces: list[_Piece] = []
    if math.isinf(accel):
        pieces.append((d / speed, speed, 0.0))
    else:
        if u < 0:  # moving the other way: brake first
            pieces.append((-u / accel, u, accel))
            d += u * u / (2 * accel)
            u = 0.0
        stopping = u * u / (2 * accel)
        if stopping > d:
            pieces.append((u / accel, u, -accel))
            pieces += _travel(0.0, d - stopping, speed, accel)
        elif u <= speed:
            peak = math.sqrt(accel * d + u * u / 2)
            if peak <= speed:
                pieces += [((peak - u) / accel, u, accel), (peak / accel, peak, -accel)]
            else:
                cruise = (d - (speed * speed - u * u) / (2 * accel) - speed * speed / (2 * accel)) / speed
                pieces += [((speed - u) / accel, u, accel), (cruise, speed, 0.0), (speed / accel, speed, -accel)]
        else:
            pieces += [((u - speed) / accel, u, -accel), ((d - stopping) / speed, speed, 0.0),
                       (speed / accel, speed, -accel)]
    return [(dur, v * sign, a * sign) for dur, v, a in pieces if dur > 0]


def _coordinated(v0: float, w0: float, v1: float, w1: float, accel: float,
                 angular: float) -> tuple[list[_Piece], list[_Piece]]:
    """Both channels from (v0, w0) to (v1, w1) in the same time, neither above its limit:
    from or to rest the wheel speeds keep their ratio, so the path is an exact arc."""
    dv, dw = v1 - v0, w1 - w0
    duration = max(abs(dv) / accel if dv else 0.0, abs(dw) / angular if dw else 0.0)
    if duration <= 0 or math.isnan(duration):
        return [], []
    v = [(duration, v0, dv / duration)] if dv else []
    w = [(duration, w0, dw / duration)] if dw else []
    return v, w


def _channel_at(pieces: list[_Piece], end: float, t: float) -> tuple[float, float]:
    start = 0.0
    for duration, speed, accel in pieces:
        if t < start + duration:
            return speed + accel * (t - start), accel
        start += duration
    return end, 0.0


@dataclass(frozen=True)
class _State:
    true_pose: tuple[float, float, float]
    odom_pose: tuple[float, float, float]
    ticks: tuple[float, float]  # left, right


@dataclass
class _Phase:
    """Constant wheel accelerations over ``duration`` (nominal wheel speeds, what the encoders see)."""

    t0: float  # relative to the segment's start
    duration: float
    left: float
    right: float
    accel_left: float
    accel_right: float
    start: _State | None = None
    mixed: bool = False  # the wheel speeds' ratio changes: integrated in MIXED_STEP_S steps
    grid: list[_State] = field(default_factory=list)

    def travel(self, dt: float) -> tuple[float, float]:
        return self.left * dt + 0.5 * self.accel_left * dt * dt, self.right * dt + 0.5 * self.accel_right * dt * dt

    def speeds(self, dt: float) -> tuple[float, float]:
        return self.left + self.accel_left * dt, self.right + self.accel_right * dt


class _Segment:
    """One commanded motion (or its stop) from ``t0``, evaluated in closed form."""

    def __init__(self, t0: float, start: _State, phases: list[_Phase], velocity_mode: bool,
                 slip: tuple[float, float], scale: tuple[float, float], true_b: float, odom_b: float,
                 tpm: float, blocked: bool = False) -> None:
        self.t0, self.velocity_mode, self.slip, self.blocked = t0, velocity_mode, slip, blocked
        self.scale, self.true_b, self.odom_b, self.tpm = scale, true_b, odom_b, tpm
        self.phases = phases
        state = start
        for phase in phases:
            phase.start = state
            ratio_change = phase.left * phase.accel_right - phase.right * phase.accel_left
            size = (abs(phase.left) + abs(phase.right) + 1.0) * (abs(phase.accel_left) + abs(phase.accel_right) + 1.0)
            phase.mixed = abs(ratio_change) > 1e-9 * size
            phase.grid = [state]
            if math.isfinite(phase.duration):
                state = self._in(phase, phase.duration)
        last = phases[-1]
        self.end = t0 + last.t0 if last.left == 0.0 and last.right == 0.0 else math.inf

    def _advance(self, state: _State, dl: float, dr: float) -> _State:
        sl, sr = self.scale
        return _State(_arc(state.true_pose, dl * sl, dr * sr, self.true_b),
                      _arc(state.odom_pose, dl, dr, self.odom_b),
                      (state.ticks[0] + dl * self.tpm, state.ticks[1] + dr * self.tpm))

    def _in(self, phase: _Phase, dt: float) -> _State:
        assert phase.start is not None
        if not phase.mixed:
            return self._advance(phase.start, *phase.travel(dt))
        k = int(dt / MIXED_STEP_S)
        while len(phase.grid) <= k:
            i = len(phase.grid)
            a, b = phase.travel((i - 1) * MIXED_STEP_S), phase.travel(i * MIXED_STEP_S)
            phase.grid.append(self._advance(phase.grid[-1], b[0] - a[0], b[1] - a[1]))
        a, b = phase.travel(k * MIXED_STEP_S), phase.travel(dt)
        return self._advance(phase.grid[k], b[0] - a[0], b[1] - a[1])

    def phase_at(self, t: float) -> tuple[int, float]:
        """The index of the phase under way at robot time ``t`` and the time into it."""
        rel = max(0.0, t - self.t0)
        for index, phase in enumerate(self.phases):
            if rel < phase.t0 + phase.duration:
                return index, rel - phase.t0
        raise AssertionError("the last phase is unbounded")

    def at(self, t: float) -> tuple[_State, tuple[float, float]]:
        """State and nominal (left, right) wheel speeds at robot time ``t``."""
        index, dt = self.phase_at(t)
        phase = self.phases[index]
        return self._in(phase, dt), phase.speeds(dt)

    def remaining(self, t: float) -> list[tuple[float, float, float, float, float]]:
        """The profile from ``t`` on, as phase tuples (duration, left, right, accel_left, accel_right)."""
        index, dt = self.phase_at(t)
        phase = self.phases[index]
        left, right = phase.speeds(dt)
        rest = [(phase.duration - dt, left, right, phase.accel_left, phase.accel_right)]
        rest += [(p.duration, p.left, p.right, p.accel_left, p.accel_right) for p in self.phases[index + 1:]]
        return rest


def _phases(v: list[_Piece], v_end: float, w: list[_Piece], w_end: float,
            half_b: float) -> list[tuple[float, float, float, float, float]]:
    """Merge the linear and angular channels into phases of constant wheel accelerations."""
    breaks = set()
    for pieces in (v, w):
        t = 0.0
        for duration, _, _ in pieces:
            t += duration
            breaks.add(t)
    times = [0.0] + sorted(b for b in breaks if b > 0)
    out = []
    for t_a, t_b in itertools.pairwise(times):
        lin, a_lin = _channel_at(v, v_end, t_a)
        ang, a_ang = _channel_at(w, w_end, t_a)
        out.append((t_b - t_a, lin - ang * half_b, lin + ang * half_b, a_lin - a_ang * half_b, a_lin + a_ang * half_b))
    out.append((math.inf, v_end - w_end * half_b, v_end + w_end * half_b, 0.0, 0.0))
    return out


class BaseModel:
    """A differential-drive platform: wheel speeds from the firmware's nominal geometry,
    true motion from the real (effective) geometry and the slipping wheels, odometry from
    the encoder ticks.

    Every command starts a segment: trapezoidal speed profiles (moves and turns by odometry)
    or ramps (velocity commands, stops) evaluated in closed form from the clock; past
    segments are kept for ``HISTORY_S``, so ``true_pose(at=t)`` is right for past times too.
    Poses are (x mm, y mm, heading rad), heading counter-clockwise from +x.
    """

    def __init__(self, clock: SimClock, params: BaseParams | None = None,
                 start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0), seed: int = 0) -> None:
        self.clock = clock
        self.params = params or BaseParams()
        self._lock = threading.RLock()
        self._rng = random.Random(f"labmate-slip-{seed}")
        self.faults: set[str] = set()
        self._t_start = clock.now()
        x, y, heading = start_pose  # (any sequence of three)
        start = _State((x, y, heading), (0.0, 0.0, 0.0), (0.0, 0.0))
        self._segments = [self._segment(clock.now(), start, [(math.inf, 0.0, 0.0, 0.0, 0.0)], False, (0.0, 0.0))]

    # -- geometry ------------------------------------------------------------
    def _true_scale(self, slip: tuple[float, float] = (0.0, 0.0)) -> tuple[float, float]:
        """True wheel travel per counted mm: the mean diameter is nominal, the ratio is UMBmark's E_d,
        times this motion's slip."""
        ed = self.params.wheel_diameter_ratio
        # A wrongly configured ticks/mm scales every true distance.
        k = self.params.ticks_per_mm / self.params.true_ticks_per_mm
        return k * 2.0 / (1.0 + ed) * (1.0 + slip[0]), k * 2.0 * ed / (1.0 + ed) * (1.0 + slip[1])

    def _segment(self, t0: float, start: _State, phases: list[tuple[float, float, float, float, float]],
                 velocity_mode: bool, slip: tuple[float, float], blocked: bool = False) -> _Segment:
        built, rel = [], 0.0
        for duration, left, right, accel_left, accel_right in phases:
            built.append(_Phase(rel, duration, left, right, accel_left, accel_right))
            rel += duration
        scale = (0.0, 0.0) if blocked else self._true_scale(slip)
        return _Segment(t0, start, built, velocity_mode, slip, scale, self.params.effective_wheelbase_mm,
                        self.params.nominal_wheelbase_mm, self.params.ticks_per_mm, blocked)

    def _draw_slip(self) -> tuple[float, float]:
        sigma = self.params.slip_sigma
        if sigma <= 0:
            return 0.0, 0.0
        clip = 4.0 * sigma
        left, right = (max(-clip, min(clip, self._rng.gauss(0.0, sigma))) for _ in range(2))
        return left, right

    # -- segments ------------------------------------------------------------
    def _at(self, t: float) -> _Segment:
        for segment in reversed(self._segments):
            if segment.t0 <= t:
                return segment
        return self._segments[0]

    def _push(self, segment: _Segment) -> _Segment:
        self._segments.append(segment)
        horizon = segment.t0 - HISTORY_S
        while len(self._segments) > 2 and self._segments[1].t0 < horizon:
            self._segments.pop(0)
        return segment

    def _speeds(self, t: float) -> tuple[float, float]:
        """Nominal (linear mm/s, angular rad/s) at ``t``, as the firmware's geometry sees them."""
        _, (left, right) = self._at(t).at(t)
        return (left + right) / 2.0, (right - left) / self.params.nominal_wheelbase_mm

    def _begin(self, v: list[_Piece], v_end: float, w: list[_Piece], w_end: float, velocity_mode: bool,
               at: float, slip: tuple[float, float] | None = None) -> _Segment:
        """A new segment from ``at`` (a new motion draws its slip; a stop keeps the motion's)."""
        current = self._at(at)
        state, _ = current.at(at)
        phases = _phases(v, v_end, w, w_end, self.params.nominal_wheelbase_mm / 2.0)
        keep = slip is None
        return self._push(self._segment(at, state, phases, velocity_mode, current.slip if slip is None else slip,
                                        blocked=current.blocked and keep))

    def _split(self, at: float, blocked: bool | None = None,
               true_pose: tuple[float, float, float] | None = None) -> None:
        """Continue the current profile from ``at`` with changed constants (geometry, block, pose)."""
        current = self._at(at)
        state, _ = current.at(at)
        if true_pose is not None:
            x, y, heading = true_pose
            state = _State((x, y, heading), state.odom_pose, state.ticks)
        self._push(self._segment(at, state, current.remaining(at), current.velocity_mode, current.slip,
                                 blocked=current.blocked if blocked is None else blocked))

    def _accel(self) -> tuple[float, float]:
        return self.params.accel_mm_s2, math.radians(self.params.accel_deg_s2)

    def _stop_decel(self) -> tuple[float, float]:
        return self.params.stop_decel_mm_s2, math.radians(self.params.stop_decel_deg_s2)

    # -- commands ------------------------------------------------------------
    def configure(self, ticks_per_mm: float, wheelbase_mm: float) -> None:
        """The host sets the firmware's geometry (odometry is computed with it from now on)."""
        if not (ticks_per_mm > 0 and wheelbase_mm > 0):
            raise ValueError("ticks_per_mm and wheelbase_mm must be positive")
        with self._lock:
            self.params.ticks_per_mm = float(ticks_per_mm)
            self.params.nominal_wheelbase_mm = float(wheelbase_mm)
            self._split(self.clock.now())

    def set_velocity(self, linear_mm_s: float, angular_rad_s: float) -> None:
        """Ramp to (and hold) these speeds, both channels arriving together."""
        with self._lock:
            now = self.clock.now()
            v0, w0 = self._speeds(now)
            v, w = _coordinated(v0, w0, float(linear_mm_s), float(angular_rad_s), *self._accel())
            self._begin(v, float(linear_mm_s), w, float(angular_rad_s), True, now, self._draw_slip())

    def move(self, distance_mm: float, speed_mm_s: float) -> float:
        """Drive straight by odometry; returns the robot seconds it will take (ramps included)."""
        with self._lock:
            now = self.clock.now()
            v0, w0 = self._speeds(now)
            accel, angular = self._accel()
            speed = abs(speed_mm_s)
            v = _travel(v0, distance_mm if speed > 0 else 0.0, speed, accel)
            segment = self._begin(v, 0.0, _ramp(w0, 0.0, angular), 0.0, False, now, self._draw_slip())
            return max(0.0, segment.end - now)

    def turn(self, angle_rad: float, rate_rad_s: float) -> float:
        """Turn in place by odometry; returns the robot seconds it will take (ramps included)."""
        with self._lock:
            now = self.clock.now()
            v0, w0 = self._speeds(now)
            accel, angular = self._accel()
            rate = abs(rate_rad_s)
            w = _travel(w0, angle_rad if rate > 0 else 0.0, rate, angular)
            segment = self._begin(_ramp(v0, 0.0, accel), 0.0, w, 0.0, False, now, self._draw_slip())
            return max(0.0, segment.end - now)

    def _brake(self, at: float) -> None:
        v0, w0 = self._speeds(at)
        v, w = _coordinated(v0, w0, 0.0, 0.0, *self._stop_decel())
        self._begin(v, 0.0, w, 0.0, False, at)

    def stop(self) -> None:
        """STOP: brake at the stop deceleration (a real platform cannot stop dead)."""
        with self._lock:
            self._brake(self.clock.now())

    def fault_stop(self, fault: str, at: float | None = None) -> None:
        """Stop on a fault, now or (for a collision found by a physics step) at robot time ``at``;
        the platform brakes from there at the stop deceleration."""
        with self._lock:
            self.faults.add(fault)
            now = self.clock.now()
            at = now if at is None else max(at, self._segments[-1].t0)
            self._brake(at)

    def block(self, at: float) -> None:
        """Something rigid stops the platform's body at robot time ``at`` (a fully compressed
        bumper against the table): the true pose stays there while the profile runs on, so the
        wheels slip and their encoders keep counting until the motion ends or is replaced."""
        with self._lock:
            at = max(at, self._segments[-1].t0)
            if not self._at(at).blocked:
                self._split(at, blocked=True)

    def halt(self) -> None:
        """Stop dead now (the rig carrying the robot off, not a firmware command)."""
        with self._lock:
            self._begin([], 0.0, [], 0.0, False, self.clock.now())

    def clear_faults(self) -> None:
        with self._lock:
            self.faults.clear()

    # -- readings ------------------------------------------------------------
    def moving(self) -> bool:
        with self._lock:
            now = self.clock.now()
            return now < self._at(now).end

    def in_velocity_mode(self) -> bool:
        with self._lock:
            now = self.clock.now()
            segment = self._at(now)
            return segment.velocity_mode and now < segment.end

    def motion_end_time(self) -> float:
        """Robot time the current motion ends (or ended); inf under a velocity command."""
        with self._lock:
            return self._segments[-1].end

    def time_to_complete(self) -> float:
        """Robot seconds until the current move/turn/stop ends (0 if idle, inf in velocity mode)."""
        with self._lock:
            return max(0.0, self._segments[-1].end - self.clock.now())

    def true_pose(self, at: float | None = None) -> tuple[float, float, float]:
        """Ground truth pose now, or at robot time ``at`` (past times within ``HISTORY_S``)."""
        with self._lock:
            t = self.clock.now() if at is None else at
            return self._at(t).at(t)[0].true_pose

    def odometry(self) -> tuple[float, float, float, float]:
        """(x mm, y mm, heading rad, robot time s) as the firmware computes it."""
        with self._lock:
            now = self.clock.now()
            x, y, th = self._at(now).at(now)[0].odom_pose
            return x, y, th, now

    def encoder_ticks(self) -> tuple[int, int]:
        with self._lock:
            now = self.clock.now()
            left, right = self._at(now).at(now)[0].ticks
            return int(round(left)), int(round(right))

    def true_velocity(self) -> tuple[float, float]:
        """(linear mm/s, angular rad/s) of the true motion now."""
        with self._lock:
            now = self.clock.now()
            segment = self._at(now)
            left, right = segment.at(now)[1]
            sl, sr = segment.scale
            left, right = left * sl, right * sr
            return (left + right) / 2.0, (right - left) / segment.true_b

    def battery_v(self) -> float:
        hours = (self.clock.now() - self._t_start) / 3600.0
        return max(0.0, self.params.battery_full_v - self.params.battery_drain_v_per_h * hours)

    def teleport(self, pose: tuple[float, float, float]) -> None:
        """Perturbation: move the robot in the world without its odometry noticing."""
        with self._lock:
            self._split(self.clock.now(), true_pose=pose)


__all__ = ["ARM_JOINTS", "ArmModel", "ArmParams", "BaseModel", "BaseParams"]

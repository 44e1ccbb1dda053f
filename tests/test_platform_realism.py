"""The platform's realism knobs act: random wheel slip per motion (seeded), acceleration and
braking ramps, and a bumper with switch travel, delay and a full stroke, the last through the
real Labmate driver against the emulator and the PyBullet world's bumper check."""

from __future__ import annotations

import math
import statistics
from pathlib import Path

import pytest

from drivers import DeviceError
from drivers.labmate import LabmateBase
from simrig.clock import SimClock
from simrig.labmate_emu import LabmateEmulator
from simrig.models import ArmModel, BaseModel, BaseParams, _arc
from simrig.pty_link import PtyLink
from simrig.scene import Realism, Scene, SceneError
from simrig.world import World


class ManualClock:
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t


def model(realism: Realism | None = None, seed: int = 0) -> tuple[ManualClock, BaseModel]:
    clock = ManualClock()
    return clock, BaseModel(clock, BaseParams.from_realism(realism or Realism()), seed=seed)  # type: ignore[arg-type]


def run(clock: ManualClock, duration: float) -> None:
    clock.t += duration + 0.01


def errors_after(seed: int, realism: Realism | None = None) -> tuple[float, float, float]:
    """Truth minus odometry after a 1 m move then a 90 deg turn: (along mm, across mm, heading rad)."""
    clock, base = model(realism, seed)
    run(clock, base.move(1000.0, 300.0))
    x, y, th = base.true_pose()
    ox, oy, oth, _ = base.odometry()
    assert (ox, oy, oth) == pytest.approx((1000.0, 0.0, 0.0), abs=1e-6)  # the encoders count the commanded travel
    after_move = (x - ox, y - oy, th - oth)
    run(clock, base.turn(math.pi / 2, math.radians(45.0)))
    turned = base.true_pose()[2] - th
    assert base.odometry()[2] == pytest.approx(math.pi / 2, abs=1e-9)
    return after_move[0], after_move[1], turned - math.pi / 2


# -- slip ----------------------------------------------------------------------------------


def test_slip_makes_odometry_and_truth_differ_and_follows_the_seed() -> None:
    no_slip = Realism(wheel_slip=False)
    systematic = errors_after(0, no_slip)
    assert errors_after(1, no_slip) == systematic  # without slip the error is the UMBmark model's alone
    samples = [errors_after(seed) for seed in range(40)]
    assert errors_after(7) == samples[7]  # same seed, same slip
    assert len({s for s in samples}) == 40  # each seed its own
    sigma = Realism().wheel_slip_sigma
    b = BaseParams().effective_wheelbase_mm
    # Per motion each wheel travels (1 + e) times what it counted, e ~ N(0, sigma): after 1 m
    # the along-track error has sigma 1000 sigma / sqrt 2 and the heading 1000 sigma sqrt 2 / b,
    # which bends the path by half of it over the metre; a 90 deg turn errs by (pi/2) sigma / sqrt 2.
    predicted = {
        "along": 1000.0 * sigma / math.sqrt(2),
        "across": 1000.0 * (1000.0 * sigma * math.sqrt(2) / b) / 2,
        "turn": math.pi / 2 * sigma / math.sqrt(2),
    }
    for index, name in enumerate(("along", "across", "turn")):
        values = [s[index] - systematic[index] for s in samples]
        spread = statistics.pstdev(values)
        assert 0.6 * predicted[name] < spread < 1.4 * predicted[name], (name, spread, predicted[name])
        assert abs(statistics.fmean(values)) < 0.5 * predicted[name]  # random, about the systematic error


def test_without_slip_the_true_motion_is_the_umbmark_arc() -> None:
    clock, base = model(Realism(wheel_slip=False))
    run(clock, base.move(500.0, 250.0))
    ed = BaseParams().wheel_diameter_ratio
    expected = _arc((0.0, 0.0, 0.0), 500.0 * 2 / (1 + ed), 500.0 * 2 * ed / (1 + ed),
                    BaseParams().effective_wheelbase_mm)
    assert base.true_pose() == pytest.approx(expected, abs=1e-9)


def test_slip_is_drawn_once_a_motion_and_kept_by_its_stop() -> None:
    clock, base = model(seed=3)
    base.set_velocity(200.0, 0.0)
    clock.t += 2.0
    slip = base._segments[-1].slip
    assert slip != (0.0, 0.0)
    base.stop()
    assert base._segments[-1].slip == slip  # the braking is the same motion's
    base.move(10.0, 100.0)
    assert base._segments[-1].slip != slip


# -- ramps -----------------------------------------------------------------------------------


def test_moves_ramp_up_and_down_and_their_durations_agree() -> None:
    realism = Realism(wheel_slip=False, odometry_errors=False)
    clock, base = model(realism)
    a, v = realism.accel_mm_s2, 300.0
    duration = base.move(1000.0, v)
    assert duration == pytest.approx(1000.0 / v + v / a)  # trapezoid: cruise plus one ramp's worth
    assert base.motion_end_time() == pytest.approx(duration) and base.time_to_complete() == pytest.approx(duration)
    clock.t = 0.1
    assert base.true_pose()[0] == pytest.approx(0.5 * a * 0.1**2)  # 2.5 mm, not v * 0.1 = 30 mm
    assert base.true_velocity()[0] == pytest.approx(a * 0.1)
    assert base.time_to_complete() == pytest.approx(duration - 0.1)
    clock.t = duration - 0.1
    assert base.true_pose()[0] == pytest.approx(1000.0 - 0.5 * a * 0.1**2)
    assert base.moving()
    clock.t = duration
    assert not base.moving() and base.true_pose()[0] == pytest.approx(1000.0)
    assert base.true_pose(at=0.1)[0] == pytest.approx(2.5)  # past times stay right
    # A short move never reaches its speed: a triangle.
    start = clock.t
    duration = base.move(60.0, 250.0)
    assert duration == pytest.approx(2 * math.sqrt(60.0 / a))
    clock.t = start + duration / 2
    assert base.true_velocity()[0] == pytest.approx(math.sqrt(a * 60.0)) and base.odometry()[0] == pytest.approx(1030.0)
    # Turns ramp at the angular limit.
    clock.t += duration
    start = clock.t
    alpha = math.radians(realism.accel_deg_s2)
    duration = base.turn(math.pi / 2, math.radians(45.0))
    assert duration == pytest.approx(math.pi / 2 / math.radians(45.0) + math.radians(45.0) / alpha)
    clock.t = start + 0.1
    assert base.true_velocity()[1] == pytest.approx(alpha * 0.1)


def test_velocity_commands_ramp_and_a_stop_brakes_at_the_stop_deceleration() -> None:
    realism = Realism(wheel_slip=False, odometry_errors=False)
    clock, base = model(realism)
    base.set_velocity(300.0, 0.0)
    assert base.moving() and base.in_velocity_mode() and base.time_to_complete() == math.inf
    clock.t = 0.1
    assert base.true_velocity()[0] == pytest.approx(realism.accel_mm_s2 * 0.1)
    assert base.true_pose()[0] == pytest.approx(0.5 * realism.accel_mm_s2 * 0.01)
    clock.t = 2.0
    assert base.true_velocity()[0] == pytest.approx(300.0)
    x = base.true_pose()[0]
    base.stop()
    braking = 300.0 / realism.stop_decel_mm_s2
    assert base.time_to_complete() == pytest.approx(braking) and base.moving() and not base.in_velocity_mode()
    clock.t += braking
    assert not base.moving()
    assert base.true_pose()[0] - x == pytest.approx(300.0**2 / (2 * realism.stop_decel_mm_s2))
    # From one velocity to another with a turn rate: no closed form, integrated in small steps.
    base.set_velocity(200.0, math.radians(20.0))
    clock.t += 3.0
    base.set_velocity(100.0, math.radians(-20.0))
    clock.t += 3.0
    v, w = base.true_velocity()
    assert (v, w) == pytest.approx((100.0, math.radians(-20.0)))
    odometry = base.odometry()
    assert base.true_pose() == pytest.approx(odometry[:3], abs=1e-3)  # no error source on: truth is odometry


def test_acceleration_limits_off_starts_and_stops_at_once() -> None:
    clock, base = model(Realism(wheel_slip=False, acceleration_limits=False))
    assert base.move(300.0, 300.0) == pytest.approx(1.0)
    clock.t = 0.1
    assert base.true_velocity()[0] == pytest.approx(300.0)
    base.stop()
    assert not base.moving()


# -- knobs -------------------------------------------------------------------------------------


def test_platform_knobs_are_validated_and_reach_the_model(tmp_path: Path) -> None:
    path = tmp_path / "scene.toml"
    path.write_text("[realism]\nwheel_slip_sigma = 0.004\naccel_mm_s2 = 800\nbumper_travel_mm = 3.0\n")
    scene = Scene.from_file(path)
    params = BaseParams.from_realism(scene.realism)
    assert params.slip_sigma == 0.004 and params.accel_mm_s2 == 800.0 and scene.realism.bumper_travel_mm == 3.0
    assert BaseParams.from_realism(Realism(wheel_slip=False)).slip_sigma == 0.0
    for text, key in (("wheel_slip_sigma = -0.1", "realism.wheel_slip_sigma"),
                      ("accel_mm_s2 = 0", "realism.accel_mm_s2"),
                      ("stop_decel_deg_s2 = 1e9", "realism.stop_decel_deg_s2"),
                      ("bumper_delay_ms = -1", "realism.bumper_delay_ms"),
                      ("bumper_stroke_mm = 2.0", "realism.bumper_stroke_mm"),
                      ("wheel_slip = 1", "realism.wheel_slip")):
        path.write_text(f"[realism]\n{text}\n")
        with pytest.raises(SceneError, match=key):
            Scene.from_file(path)


# -- the bumper ------------------------------------------------------------------------------------

START_X = 700.0
CONTACT_X = 970.0  # the platform's front (380 mm ahead of its centre) at the standard table's near edge, 1350 mm


class BumperRig:
    """The platform, the world's bumper check, the Labmate emulator and the real driver."""

    def __init__(self, directory: Path, realism: Realism, time_scale: float = 10.0) -> None:
        self.scene = Scene()
        self.scene.realism = realism
        self.clock = SimClock(time_scale)
        self.base = BaseModel(self.clock, BaseParams.from_realism(realism), start_pose=(START_X, 0.0, 0.0), seed=5)
        self.world = World(self.scene, self.clock, ArmModel(self.clock, seed=1), self.base, directory)
        self.link = PtyLink(str(directory / "labmate"), 9600, seed=5)
        self.emulator = LabmateEmulator(self.link, self.base, self.clock)
        self.driver: LabmateBase | None = None
        self.world.start()
        self.emulator.start()
        self.driver = LabmateBase.open(self.link.link_path)

    def close(self) -> None:
        if self.driver is not None:
            self.driver.close()
        self.emulator.close()
        self.link.close()
        self.world.close()


@pytest.fixture
def bumper_rig(tmp_path: Path, request: pytest.FixtureRequest):
    rig = BumperRig(tmp_path, request.param)
    yield rig
    rig.close()


def drive_into_the_table(rig: BumperRig, speed: float) -> DeviceError:
    assert rig.driver is not None
    with pytest.raises(DeviceError) as stopped:
        rig.driver.move(600.0, speed_mm_s=speed)  # would put the front 330 mm into the table
    return stopped.value


@pytest.mark.parametrize("bumper_rig", [Realism(wheel_slip=False)], indirect=True)
def test_bumper_switch_trips_after_its_travel_and_delay_then_the_platform_brakes(bumper_rig: BumperRig) -> None:
    r, speed = bumper_rig.scene.realism, 120.0  # the daemon's creeping speed
    error = drive_into_the_table(bumper_rig, speed)
    assert error.faults == ("bumper",) and "bumper" in error.text
    assert bumper_rig.driver is not None and bumper_rig.driver.status().faults == ("bumper",)
    x = bumper_rig.base.true_pose()[0]
    # Past first contact by the switch's travel, the delay's worth of travel, and the braking.
    overrun = r.bumper_travel_mm + speed * r.bumper_delay_ms / 1000 + speed**2 / (2 * r.stop_decel_mm_s2)
    assert x - CONTACT_X == pytest.approx(overrun, abs=0.5)  # 11 mm
    assert overrun < r.bumper_stroke_mm  # short of full compression: the body moved as the wheels did
    odometry = bumper_rig.driver.odometry()
    assert odometry.x_mm == pytest.approx(x - START_X, abs=0.5)
    # Pressing on with the switch still closed trips at once; backing away is allowed.
    bumper_rig.driver.clear_faults()
    with pytest.raises(DeviceError):
        bumper_rig.driver.move(50.0, speed_mm_s=120.0)
    assert bumper_rig.base.true_pose()[0] - x < 1.0
    bumper_rig.driver.clear_faults()
    bumper_rig.driver.move(-100.0, speed_mm_s=120.0)
    assert bumper_rig.driver.status().faults == ()


@pytest.mark.parametrize("bumper_rig", [Realism(wheel_slip=False)], indirect=True)
def test_a_fast_bump_compresses_the_bumper_fully_and_the_wheels_slip(bumper_rig: BumperRig) -> None:
    r, speed = bumper_rig.scene.realism, 300.0
    error = drive_into_the_table(bumper_rig, speed)
    assert error.faults == ("bumper",)
    x = bumper_rig.base.true_pose()[0]
    assert x - CONTACT_X == pytest.approx(r.bumper_stroke_mm, abs=0.5)  # the frame against the table
    # The wheels drove on (and slipped) until the braking ended: the encoders counted it.
    overrun = r.bumper_travel_mm + speed * r.bumper_delay_ms / 1000 + speed**2 / (2 * r.stop_decel_mm_s2)
    assert bumper_rig.driver is not None
    assert bumper_rig.driver.odometry().x_mm - (x - START_X) == pytest.approx(overrun - r.bumper_stroke_mm, abs=0.5)


@pytest.mark.parametrize("bumper_rig", [Realism(wheel_slip=False, bumper_compliance=False)], indirect=True)
def test_a_rigid_bumper_stops_the_body_at_first_contact(bumper_rig: BumperRig) -> None:
    error = drive_into_the_table(bumper_rig, 120.0)
    assert error.faults == ("bumper",)
    assert bumper_rig.base.true_pose()[0] == pytest.approx(CONTACT_X, abs=0.5)

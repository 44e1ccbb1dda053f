"""The rig's clock: robot time at the time scale, held while the physics catches up, and the
mapping between robot time and host time across holds (frame stamps depend on it)."""

from __future__ import annotations

import time

import pytest

from simrig.clock import SimClock


def test_robot_time_runs_at_the_time_scale_and_maps_to_host_time():
    clock = SimClock(10.0)
    start = time.monotonic()
    robot = clock.now()
    assert clock.from_monotonic(start) == pytest.approx(robot, abs=0.05)
    assert clock.to_monotonic(robot + 10.0) == pytest.approx(start + 1.0, abs=0.005)


def test_a_hold_stops_robot_time_and_stamps_map_across_it():
    clock = SimClock(100.0)
    before = clock.now()
    before_wall = clock.to_monotonic(before)
    clock.hold()
    held_at = clock.now()
    hold_wall = time.monotonic()
    time.sleep(0.05)
    assert clock.now() == held_at and clock.held
    assert clock.from_monotonic(time.monotonic()) == held_at
    clock.release()
    assert not clock.held and clock.holds == 1 and clock.held_wall_s >= 0.05
    time.sleep(0.01)
    after = clock.now()
    # Time went on from where it stood, not from where the wall clock says it would be.
    assert held_at < after < held_at + 100.0 * 0.03
    # Times before the hold map where they were; the held time maps to the end of the hold.
    assert clock.to_monotonic(before) == pytest.approx(before_wall, abs=1e-9)
    assert clock.to_monotonic(held_at) >= hold_wall + 0.05
    assert clock.from_monotonic(hold_wall + 0.02) == pytest.approx(held_at, abs=1e-9)
    assert clock.from_monotonic(clock.to_monotonic(after)) == pytest.approx(after, abs=1e-6)


def test_hold_and_release_are_idempotent_and_history_is_bounded():
    clock = SimClock(10.0)
    clock.release()  # not held: nothing happens
    clock.hold()
    clock.hold()
    clock.release()
    clock.release()
    assert clock.holds == 1
    for _ in range(10000):
        clock.hold()
        clock.release()
    assert clock.holds == 10001
    earlier = clock.now()
    assert clock.from_monotonic(clock.to_monotonic(earlier)) == pytest.approx(earlier, abs=1e-6)

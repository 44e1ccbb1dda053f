"""Reliability (issue 6) through the bench's own machinery (``bench.reliability``), on the
session's trained networks: a whole dock on noisy serial lines (1 %; the bench adds 0.1 % and
5 %) makes no wrong motion and
leaves the robot still; ``noviced`` killed with SIGKILL during training, a dock and saves
restarts on a store that loads cleanly, with every acknowledged sample kept and the robot
still; the daemon refuses junk commands; the parsers raise nothing but their own errors.
The long variants (50 kills, five docks per noise rate) run in ``make bench``."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest

import harness
from bench import reliability
from harness.daemon import process_alive

pytestmark = pytest.mark.hil


def test_a_dock_on_lines_with_1_percent_noise_makes_no_wrong_motion(trained_store):
    [row] = reliability.noise_jobs(trained_store.data_dir, (0.01,), 1, kinds=("independent",))
    assert row["injected"]["labmate"]["rx_corrupted"] + row["injected"]["crsplus"]["rx_corrupted"] > 0
    assert row["wrong_motions"] == 0, row
    assert row["still_after_job"], row
    assert row["completed"] or row["reason"], row  # it may fail, never silently
    assert row["platform_motions"]["done"] > 0 and row["arm_motions"]["done"] > 0, row
    assert row["retransmits"] > 0 and row["corruptions_detected"] > 0, row


def test_a_dock_past_the_benchs_wall_limit_is_ended_with_that_reason_and_nothing_moving(trained_store):
    """On a very noisy line a dock is slow, not stopped: the bench ends one that runs past its
    wall limit by holding and halting both devices, and says so."""
    [row] = reliability.noise_jobs(trained_store.data_dir, (0.0,), 1, wall_s=1.5, kinds=("independent",))
    assert row["wall_limited"] and row["reason"].startswith("wall limit (2 s)"), row
    assert not row["completed"] and row["wrong_motions"] == 0 and row["still_after_job"], row
    assert row["wall_s"] < 60, row


def test_wrong_motions_are_counted():
    asked = [("move", 100.0), ("turn", 5.0), ("move", -20.0)]
    assert reliability.wrong_motions(asked, [("move", 100.0), ("move", -20.0)], 0.11, repeat_ok=False) == 0
    assert reliability.wrong_motions(asked, [("move", 100.0), ("move", 100.0)], 0.11, repeat_ok=False) == 1
    assert reliability.wrong_motions(asked, [("move", 100.5)], 0.11, repeat_ok=False) == 1
    arm = [(0.0, 90.0, 0.0, 0.0, 0.0), (10.0, 80.0, 0.0, 0.0, 0.0)]
    assert reliability.wrong_motions(arm, [arm[0], arm[0], arm[1]], 0.006, repeat_ok=True) == 0
    assert reliability.wrong_motions(arm, [arm[1], arm[0]], 0.006, repeat_ok=True) == 1


def test_kill_9_during_training_a_dock_and_saves_loses_nothing_acknowledged(trained_store):
    rows = reliability.kill_cycles(trained_store.data_dir, 3)
    kills, final = rows[:-1], rows[-1]
    assert [r["action"] for r in kills] == list(reliability.ACTIONS) and final["action"] == "final start"
    for row in kills:
        assert "error" not in row, row
        assert row["problems"] == [], row
        assert row["samples_lost"] == 0, row
        assert row["still_at_ready"], row
        assert row["bad_commands"]["other"] == 0 and row["bad_commands"]["refused"] == row["bad_commands"]["tried"]
    assert final["still_at_ready"]


def test_parsers_refuse_random_input_with_their_own_errors():
    counts = reliability.bad_inputs(300, seed=1)
    assert set(counts) == {"Labmate frame decoder (random bytes)", "RAPL-II reply parsers (random text)",
                           "configuration loader (edited example)"}
    for name, row in counts.items():
        assert row["other"] == 0, (name, row)
        assert row["refused"] > 0, (name, row)


def test_noviced_sim_killed_with_sigkill_leaves_no_rig_pty_or_directory_behind(tmp_path):
    """Issue 15: as a user would, ``noviced --sim`` killed with SIGKILL. The rig it started
    notices its starter gone and ends, its PTYs and temporary directory removed with it."""
    daemon = harness.DaemonProcess(tmp_path, robot="killsim", args=("--sim", "--time-scale", "10"))
    try:
        daemon.wait_ready()
        rig = daemon.status()["rig"]
        workdir = Path(rig["workdir"])
        ptys = [workdir / name for name in ("labmate", "crsplus")]
        assert process_alive(rig["pid"]) and all(p.is_symlink() for p in ptys), (rig, list(workdir.iterdir()))
        assert (workdir / "noviced.toml").is_file()  # the configuration written for the rig lives there too
        daemon.kill()
        deadline = time.monotonic() + 20.0
        while process_alive(rig["pid"]) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not process_alive(rig["pid"]), f"the rig (pid {rig['pid']}) outlived its killed daemon"
        assert not workdir.exists(), sorted(workdir.iterdir())
    finally:
        daemon.close()
        if "rig" in locals() and process_alive(rig["pid"]):
            os.kill(rig["pid"], signal.SIGKILL)

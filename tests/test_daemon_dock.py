"""The whole dock job through the command client: ``novice dock`` as a subprocess against
``noviced --sim`` as a subprocess (the PyBullet rig as the daemon's child), on a copy of
the networks trained once per run (``trained_store`` in conftest.py), so nothing here
trains. Judged by the client's exit code, its outcome line, the job's final reply as a client with
Zenoh's default settings fetches it, and the rig's ground truth, read over the rig's HTTP
control interface whose address ``novice --json status`` reports.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

import harness
from noviced.robot import ControllerConfig, NavigationConfig

pytestmark = pytest.mark.hil

ROBOT = "docktest"
# A scene whose target is reachable from the near edge (no navigation round the table:
# tests/test_controller_hil.py NEAR_SIDE_SEEDS), to keep the dock short.
SEED = 3
TIME_SCALE = 10.0
DOCK_TIMEOUT_S = 240.0  # wall seconds; a near-side dock at 10x takes a small fraction of that
APPROACH_STEP_MM = ControllerConfig().approach_step_mm  # the daemon runs the defaults
CREEP_MARGIN_MM = NavigationConfig().creep_margin_mm  # the closest legal position's distance from the edge


class DaemonProcess(harness.DaemonProcess):
    """``noviced --sim --seed S --time-scale T --data-dir D``, robot ``docktest``."""

    def __init__(self, tmp: Path, data_dir: Path) -> None:
        super().__init__(tmp, robot=ROBOT, data_dir=data_dir, args=(
            "--sim", "--seed", str(SEED), "--time-scale", str(TIME_SCALE), "--data-dir", str(data_dir)))

    def log(self, tail: int = 4000) -> str:
        return self.log_text(tail)

    def status(self) -> dict[str, Any]:
        """``novice --json status``, as a user (or a script) asks."""
        done = self.novice("--json", "status")
        assert done.returncode == 0, (done.returncode, done.stdout, done.stderr)
        return json.loads(done.stdout)


def _truth(status: dict[str, Any]) -> dict[str, Any]:
    return harness.RigClient(status["rig"]["control"]).truth()


def _progress_line(line: str) -> tuple[int, str, bool]:
    """One dock operation as ``novice`` shows it: (step number, operation, ok)."""
    match = re.fullmatch(r"\s*(\d+) (\S+)\s+(ok|failed: .*)", line)
    assert match, f"not a dock progress line: {line!r}"
    return int(match[1]), match[2], match[3] == "ok"


def _job(status: dict[str, Any]) -> tuple[Any, Any]:
    job = status.get("job") or {}
    return job.get("name"), job.get("state")


@pytest.fixture
def daemon(trained_store, tmp_path: Path) -> Iterator[DaemonProcess]:
    data_dir = trained_store.copy_to(tmp_path / "data")
    d = DaemonProcess(tmp_path, data_dir)
    try:
        d.wait_ready(120)
        yield d
    finally:
        d.close()


DOCK_OUTCOME = re.compile(
    r"dock \(job (\d+)\) done: (.+); (\d+\.\d) s wall, (\d+\.\d\d) m driven, first reach (\d+\.\d) px, "
    r"(\d+) adjusting steps, (\d+) corrective rotations\n")


def test_novice_dock_grasps_the_target_and_a_second_dock_meanwhile_is_busy(daemon, default_zenoh):
    status = daemon.status()
    assert status["robot"] == ROBOT and status["estopped"] is False, status
    assert status["networks_loaded"] is True, "the daemon loads the copied store (same fingerprint): no training"
    before = _truth(status)
    assert not before["target"]["held_and_lifted"], before["target"]
    # Beside novice, a client written from the README with Zenoh's default settings.
    plain = default_zenoh.open(daemon.endpoint)
    records = default_zenoh.subscribe(plain, f"novice/{ROBOT}/job/**")

    # Without --json the client shows the job's progress (stderr) and ends with one line.
    dock = daemon.start_novice("dock")
    try:
        deadline = time.monotonic() + 30
        while _job(daemon.status()) != ("dock", "running"):
            assert dock.poll() is None, ("the dock ended before it was seen running", dock.communicate())
            assert time.monotonic() < deadline, daemon.status()
            time.sleep(0.2)
        # One job at a time: a second dock meanwhile is refused at once, with exit code 1.
        busy = daemon.novice("--json", "dock", timeout_s=30)
        [plain_busy] = default_zenoh.get(plain, f"novice/{ROBOT}/cmd/dock")
        out, err = dock.communicate(timeout=DOCK_TIMEOUT_S)
    finally:
        if dock.poll() is None:
            dock.kill()
            dock.communicate()
    assert busy.returncode == 1, (busy.returncode, busy.stdout, busy.stderr)
    refusal = json.loads(busy.stdout)
    assert refusal["ok"] is False and refusal["error"]["code"] == "busy", refusal
    assert "dock" in refusal["error"]["message"], refusal
    assert "novice: busy:" in busy.stderr and "`novice cancel` stops it" in busy.stderr, busy.stderr
    assert plain_busy["ok"] is False and plain_busy["error"]["code"] == "busy", plain_busy

    assert dock.returncode == 0, (dock.returncode, out, err, daemon.log())
    line = DOCK_OUTCOME.fullmatch(out)
    assert line, out
    # The default-settings client fetches the same job's final reply from its record.
    [fetched] = default_zenoh.get(plain, f"novice/{ROBOT}/job/{line[1]}")
    assert fetched["ok"] and fetched["job"]["name"] == "dock" and fetched["job"]["state"] == "done", fetched
    reply = fetched["job"]["outcome"]
    assert reply["ok"] is True and reply["docked"] is True and reply["navigated"] is False, \
        {k: v for k, v in reply.items() if k != "steps"}
    assert reply["reach_attempts"] >= 1 and reply["steps"], reply
    assert reply["driven_mm"] > 0 and reply["elapsed_s"] > 0, reply
    # The outcome line says what the reply says.
    assert line[2] == reply["reason"] and float(line[3]) == pytest.approx(reply["elapsed_s"], abs=0.06)
    assert float(line[4]) == pytest.approx(reply["driven_mm"] / 1000, abs=0.006)
    assert float(line[5]) == pytest.approx(reply["first_reach_error_px"], abs=0.06)
    assert (int(line[6]), int(line[7])) == (reply["adjust_steps"], reply["corrective_rotations"])
    # And it was published: the record's last change carries the same outcome.
    deadline = time.monotonic() + 5
    while not any(r["id"] == int(line[1]) and r["state"] == "done" for r in records):
        assert time.monotonic() < deadline, [r["state"] for r in records]
        time.sleep(0.05)
    assert [r for r in records if r["id"] == int(line[1])][-1]["outcome"] == reply
    # Streamed while the job ran: each operation as a progress reply, which the client shows
    # on stderr one line each ("  N operation  ok" / "failed: reason"), the same operations
    # with the same outcomes in the same order as the final reply's steps.
    assert "novice:" not in err, err
    shown = [_progress_line(text) for text in err.replace("\r", "\n").splitlines() if text.strip()]
    assert [number for number, _, _ in shown] == list(range(1, len(reply["steps"]) + 1)), err
    assert [(operation, ok) for _, operation, ok in shown] == [(step["operation"], step["ok"])
                                                             for step in reply["steps"]], err
    print(f"\ndock: {out.strip()}; final {reply['final_error_px']} px, {reply['reach_attempts']} reach attempts, "
          f"operations streamed: {' '.join(operation for _, operation, _ in shown)}")

    # The rig's ground truth: the target is in the gripper, lifted off the table.
    after = daemon.status()
    assert _job(after) == ("dock", "done"), after["job"]
    truth = _truth(after)
    assert truth["target"]["held_and_lifted"], truth["target"]

    assert daemon.stop() == 0, daemon.log()


def _reply(done: subprocess.CompletedProcess) -> dict[str, Any]:
    reply = json.loads(done.stdout)
    assert (done.returncode == 0) == bool(reply["ok"]), (done.returncode, reply)
    return reply


def test_the_single_operations_and_a_partial_training_through_the_client(daemon):
    """Figure 10 by hand: center, approach until the approaching network refuses, parallel,
    reach, adjust, each one verb; then only the adjusting network retrained."""
    start = _truth(daemon.status())["platform"]["pose"]
    centred = _reply(daemon.novice("--json", "center"))
    assert centred["ok"] and centred["operation"] == "center" and "rotation_deg" in centred, centred
    steps = 0
    for _ in range(20):
        approached = _reply(daemon.novice("--json", "approach", timeout_s=60))
        if not approached["ok"]:
            break
        steps += 1
    assert steps >= 1 and approached["error"]["code"] == "approach_failed", approached
    assert "too close" in approached["error"]["message"]
    moved = _truth(daemon.status())["platform"]["pose"]
    assert math.hypot(moved["x_mm"] - start["x_mm"], moved["y_mm"] - start["y_mm"]) > 0.8 * APPROACH_STEP_MM * steps
    squared = _reply(daemon.novice("--json", "parallel", "--max-turns", "2"))
    assert squared["ok"] and squared["turns"] <= 2, squared
    _reply(daemon.novice("--json", "center"))
    reached = _reply(daemon.novice("--json", "reach", timeout_s=60))
    if not reached["ok"]:
        # Near its decision boundary the approaching network can refuse one step early: a
        # CI run stopped 120 mm from the edge, where the target lies at the arm's full
        # extension and the reaching network rightly says out of reach. Figure 10 then does
        # not reach from there (the controller creeps up to the table first); by hand, one
        # more step. The refusal must be true: the edge was farther than a legal step.
        assert reached["error"] == {"code": "reach_failed", "message": "reach: target out of reach"}, reached
        gap = _truth(daemon.status())["platform"]["edge_gap_mm"]
        assert gap > CREEP_MARGIN_MM + APPROACH_STEP_MM, (gap, reached)
        assert _reply(daemon.novice("--json", "move", str(APPROACH_STEP_MM), timeout_s=60))["ok"]
        reached = _reply(daemon.novice("--json", "reach", timeout_s=60))
    assert reached["ok"] and reached["error_px"] < 15.0, reached
    adjusted = daemon.novice("--json", "adjust", "--threshold-mm", "6", timeout_s=120)  # about 3 px when docked
    result = _reply(adjusted)
    assert result["ok"] or result["error"]["code"] == "adjust_failed", result
    retrained = _reply(daemon.novice("--json", "train", "--networks", "adjusting", "--adjusting", "5",
                                     timeout_s=300))
    assert retrained["ok"] and retrained["networks"] == ["adjusting"], retrained
    assert [r["procedure"] for r in retrained["reports"]] == ["adjusting"], retrained["reports"]
    assert daemon.stop() == 0, daemon.log()

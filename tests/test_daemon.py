"""``noviced --sim`` end to end: the daemon as a subprocess with a test NOTIFY_SOCKET, the
PyBullet rig as its child, commands and state over Zenoh on loopback (issue 4's acceptance,
the part built so far). The rig's ground truth is read over its HTTP control interface,
whose address the daemon reports in ``status``.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from bench import device_loss
from harness import DaemonProcess, RigClient, free_port
from harness.daemon import auth_config, wait_for_device
from noviced.bus import Client

pytestmark = pytest.mark.hil

ROBOT = "daemontest"


_free_port = free_port


class Daemon(DaemonProcess):
    """``noviced --sim`` on seed 3 at 10x, robot ``daemontest``, plus ``extra_config``."""

    def __init__(self, tmp: Path, extra_config: str = "") -> None:
        super().__init__(tmp, robot=ROBOT, config_text="[sim]\ntime_scale = 10.0\nseed = 3\n" + extra_config)

    def connect(self) -> Client:
        return self.client()


@pytest.fixture
def daemon(tmp_path: Path) -> Iterator[Daemon]:
    d = Daemon(tmp_path)
    try:
        assert d.wait_for("READY=1", 90), (d.messages, d.proc.poll())
        yield d
    finally:
        d.close()


def test_ready_watchdog_status_and_state_topics(daemon):
    assert daemon.wait_for("WATCHDOG=1", 5)
    client = daemon.connect()
    status = client.call("status")
    assert status["ok"] and status["robot"] == ROBOT and status["estopped"] is False
    assert status["loop"]["iterations"] > 0
    # The start-up's objects are out of the collector's way (a full collection over them held
    # the interpreter lock 25-35 ms, and the e-stop waited); tens of thousands of them.
    assert status["gc"]["frozen_objects"] > 10000, status["gc"]
    seen: dict[str, int] = {}
    arms: list[dict[str, Any]] = []
    done = threading.Event()

    def count(topic: str, value: Any) -> None:
        seen[topic] = seen.get(topic, 0) + 1
        if topic == "state/arm":
            arms.append(value)
        if all(seen.get(f"state/{t}", 0) >= 2 for t in ("pose", "arm", "job", "health")):
            done.set()

    subscription = client.subscribe("state/*", count)
    try:
        assert done.wait(10), seen
        assert client.call("joints", {"deg": [5, 80, -70, -100, 0]}, timeout=30)["ok"]
        assert client.call("grip", {"mm": 40}, timeout=30)["ok"]
        arms.clear()
        deadline = time.monotonic() + 10
        while not (arms and arms[-1]["commanded_deg"] == [5, 80, -70, -100, 0]) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert arms and arms[-1]["commanded_deg"] == [5, 80, -70, -100, 0], arms[-1:]
        assert arms[-1]["gripper_command_mm"] == 40
    finally:
        subscription.close()


def _collect(client: Client, seconds: float) -> dict[str, list[Any]]:
    """Every state and camera sample for ``seconds``, by topic."""
    got: dict[str, list[Any]] = {}
    lock = threading.Lock()

    def keep(topic: str, value: Any) -> None:
        with lock:
            got.setdefault(topic, []).append(value)

    subscriptions = [client.subscribe("state/*", keep), client.subscribe("camera/*", keep)]
    try:
        time.sleep(seconds)
    finally:
        for subscription in subscriptions:
            subscription.close()
    with lock:
        return {topic: list(values) for topic, values in got.items()}


def test_state_topics_at_their_rates_vision_features_and_annotated_frames(daemon):
    import cv2
    import numpy as np

    client = daemon.connect()
    rates = client.call("config")["config"]["publish"]
    window = 6.0
    got = _collect(client, window)
    for topic in ("pose", "arm", "vision", "job", "health"):
        expected = rates[topic] * window
        count = len(got.get(f"state/{topic}", []))
        # Loose bounds: a shared machine delays samples, it does not invent them.
        assert 0.5 * expected <= count <= 1.5 * expected + 1, (topic, count, expected)
    for side in ("left", "right"):
        frames = got.get(f"camera/{side}", [])
        assert 0.5 * rates["camera"] * window <= len(frames) <= 1.5 * rates["camera"] * window + 1, len(frames)
        image = cv2.imdecode(np.frombuffer(frames[-1], np.uint8), cv2.IMREAD_COLOR)
        assert image is not None and image.shape == (240, 256, 3)
    vision = got["state/vision"][-1]
    assert set(vision) >= {"time", "skew_s", "left", "right"}
    for side in ("left", "right"):
        features = vision[side]
        assert set(features) >= {"gripper", "target", "edge_y", "edge_slope", "absent", "age_s", "centre_x"}
        assert features["age_s"] < 1.0
    # Seed 3 starts facing the table with the target in view of at least one camera.
    assert any(vision[side]["target"] is not None for side in ("left", "right")), vision
    health = got["state/health"][-1]
    assert health["phase"] == "ready" and {d["state"] for d in health["devices"].values()} == {"up"}


def test_state_arm_reports_the_encoders_after_a_move(daemon):
    client = daemon.connect()
    target = [10.0, 85.0, -60.0, -90.0, 0.0]
    assert client.call("joints", {"deg": target}, timeout=30)["ok"]
    deadline = time.monotonic() + 10
    arm: dict[str, Any] = {}
    while time.monotonic() < deadline:
        arm = _collect(client, 1.0).get("state/arm", [{}])[-1]
        actual = arm.get("actual_deg")
        if actual and arm["actual_age_s"] < 2.0 and all(abs(a - t) < 1.0 for a, t in zip(actual, target)):
            break
    assert arm.get("commanded_deg") == target
    assert arm.get("actual_deg") and all(abs(a - t) < 1.0 for a, t in zip(arm["actual_deg"], target)), arm


def test_single_operations_and_training_choices_are_checked_before_anything_moves(daemon):
    client = daemon.connect()
    client.call("status")
    before = daemon.truth()["platform"]["pose"]
    cases = [("approach", {}, "untrained"), ("center", {}, "untrained"), ("parallel", {}, "untrained"),
             ("reach", {}, "untrained"), ("adjust", {}, "untrained"), ("dock", {}, "untrained"),
             ("parallel", {"max_turns": 0}, "out_of_range"), ("adjust", {"method": "guess"}, "bad_args"),
             ("adjust", {"threshold_mm": -1}, "out_of_range"), ("reach", {"fast": True}, "bad_args"),
             ("train", {"networks": ["bogus"]}, "bad_args"), ("train", {"networks": "reaching"}, "bad_args"),
             ("train", {"networks": ["adjusting"]}, "bad_args"),  # nothing to perturb yet
             ("train", {"reaching": 3}, "out_of_range"), ("train", {"turning": 1.5}, "bad_args")]
    for verb, args, code in cases:
        reply = client.call(verb, args)
        assert reply["ok"] is False and reply["error"]["code"] == code, (verb, args, reply)
        assert reply["error"]["message"]
    after = daemon.truth()
    assert after["platform"]["pose"] == before and after["arm"]["moving"] is False


def test_a_lost_arm_degrades_the_daemon_until_it_returns(daemon):
    client = daemon.connect()
    client.call("status")
    daemon.rig().post("/fault/unplug", device="crsplus")
    down = wait_for_device(client, "arm", "down", 10)
    assert down["phase"] == "degraded" and down["devices"]["arm"]["error"]
    assert down["devices"]["base"]["state"] == "up"
    refused = client.call("joints", {"deg": [0, 90, 0, 0, 0]})
    assert refused["ok"] is False and refused["error"]["code"] == "device_down", refused
    assert "arm" in refused["error"]["message"]
    assert client.call("move", {"mm": 50})["error"]["code"] == "device_down"
    assert daemon.truth()["platform"]["moving"] is False
    daemon.rig().post("/fault/replug", device="crsplus")
    back = wait_for_device(client, "arm", "up", 40)
    assert back["phase"] == "ready"
    assert client.call("joints", {"deg": [5, 88, -5, 0, 0]}, timeout=30)["ok"]


def _job_in_background(client: Client, verb: str, args: dict[str, Any]) -> tuple[threading.Thread, dict]:
    outcome: dict[str, Any] = {}
    worker = threading.Thread(target=lambda: outcome.update(client.call(verb, args, timeout=60)))
    worker.start()
    return worker, outcome


def test_a_device_lost_in_the_middle_of_a_job_fails_it_holds_the_other_and_comes_back(daemon):
    client = daemon.connect()
    client.call("status")
    # The platform, unplugged while a move job drives it.
    worker, outcome = _job_in_background(client, "move", {"mm": -3000})
    time.sleep(0.5)
    daemon.rig().post("/fault/unplug", device="labmate")
    worker.join(60)
    assert outcome["ok"] is False and outcome["error"]["code"] == "device", outcome
    assert "labmate" in outcome["error"]["message"], outcome
    down = wait_for_device(client, "base", "down", 10)
    assert down["phase"] == "degraded" and "base" in down["held"], down
    assert daemon.truth()["arm"]["moving"] is False
    assert client.call("joints", {"deg": [5, 88, -5, 0, 0]})["error"]["code"] == "device_down"
    daemon.rig().post("/fault/replug", device="labmate")
    back = wait_for_device(client, "base", "up", 40)
    assert back["phase"] == "ready" and back["held"] is None, back
    assert client.call("move", {"mm": 20}, timeout=30)["ok"]
    # The arm, unplugged while a joints job swings it: the job fails, the platform is held.
    worker, outcome = _job_in_background(client, "joints", {"deg": [-170, 90, 0, 0, 0]})
    time.sleep(0.3)
    daemon.rig().post("/fault/unplug", device="crsplus")
    worker.join(60)
    assert outcome["ok"] is False and outcome["error"]["code"] == "device", outcome
    down = wait_for_device(client, "arm", "down", 10)
    assert "arm" in down["held"] and daemon.truth()["platform"]["moving"] is False
    daemon.rig().post("/fault/replug", device="crsplus")
    back = wait_for_device(client, "arm", "up", 40)
    assert back["phase"] == "ready" and back["held"] is None, back
    assert client.call("joints", {"deg": [5, 88, -5, 0, 0]}, timeout=30)["ok"]


def test_a_device_lost_during_a_job_that_leaves_it_alone_is_noticed_and_the_job_stops_short(tmp_path):
    """Issue 15: the arm unplugged while a move drives the platform (its line quiet: no encoder
    reads during a job), the platform unplugged while the arm swings, at time scale 1. The
    daemon notices while the job runs, stops it (``device_down``, naming the device) and holds
    motion; the device the job used stops well short of the job's goal. How soon is
    ``bench.device_loss``'s figure (over 10 trials each)."""
    daemon = device_loss.sim_daemon(tmp_path)
    try:
        daemon.wait_ready()
        for lost, line, verb, args in device_loss.CASES:
            row = device_loss.trial(daemon, lost, line, verb, args)
            print(f"\n{lost} lost during {verb}:", row)
            assert row["job_ok"] is False and row["code"] == "device_down", row
            assert f"({lost}: " in row["message"] and f"the {lost} being down" in row["held"], row
            if verb == "move":
                assert row["moved_before_mm"] > 50.0, row  # it was under way
                assert row["moved_before_mm"] + row["moved_after_mm"] < 0.5 * abs(args["mm"]), row
            else:
                assert row["swung_before_deg"] > 10.0, row
                assert row["swung_before_deg"] + row["swung_after_deg"] < 0.75 * abs(args["deg"][0]), row
    finally:
        daemon.close()


def test_a_stalled_or_missing_camera_is_reported_and_its_stale_frame_never_shown(daemon):
    client = daemon.connect()
    client.call("status")
    daemon.rig().post("/fault/camera/freeze", camera="left", mode="stall")
    down = wait_for_device(client, "cameras", "down", 15)
    assert "left" in down["devices"]["cameras"]["error"] and down["phase"] == "degraded"
    vision = _collect(client, 1.5).get("state/vision", [])
    assert vision and all("left" in v.get("error", "") for v in vision), vision[-1:]
    daemon.rig().post("/fault/camera/freeze", camera="left", mode=None)
    wait_for_device(client, "cameras", "up", 20)
    vision = _collect(client, 1.5)["state/vision"]
    assert "error" not in vision[-1] and vision[-1]["left"]["age_s"] < 1.0
    # A camera gone altogether (its stream refused): reported the same way, and back after.
    daemon.rig().post("/fault/camera/disconnect", camera="right")
    down = wait_for_device(client, "cameras", "down", 15)
    assert "right" in down["devices"]["cameras"]["error"], down["devices"]["cameras"]
    assert client.call("reach")["error"]["code"] == "device_down"  # no decision on what it cannot see
    daemon.rig().post("/fault/camera/reconnect", camera="right")
    wait_for_device(client, "cameras", "up", 30)


def test_absent_devices_are_awaited_with_backoff_and_sigterm_still_exits_0(tmp_path):
    port, nothing = _free_port(), _free_port()  # nothing listens on the cameras' port
    config = tmp_path / "noviced.toml"
    config.write_text(
        f'robot = "{ROBOT}"\ndata_dir = "{tmp_path / "data"}"\n'
        f'[devices.base]\nport = "{tmp_path / "no-labmate"}"\n[devices.arm]\nport = "{tmp_path / "no-crsplus"}"\n'
        f'[devices.cameras]\nleft = "http://127.0.0.1:{nothing}/left.mjpg"\n'
        f'right = "http://127.0.0.1:{nothing}/right.mjpg"\n'
        f'[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n')
    notify_path = tmp_path / "notify.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as notify:
        notify.bind(str(notify_path))
        notify.settimeout(0.5)
        proc = subprocess.Popen([sys.executable, "-m", "noviced.daemon", "--config", str(config)],
                                env=dict(os.environ, NOTIFY_SOCKET=str(notify_path)),
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        client = None
        try:
            messages: list[str] = []
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and not any("waiting for" in m for m in messages):
                try:
                    messages.append(notify.recv(4096).decode())
                except TimeoutError:
                    assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            waiting = next(m for m in messages if "waiting for" in m)
            assert "base" in waiting and "arm" in waiting and "cameras" in waiting, waiting
            client = Client(ROBOT, connect=f"tcp/127.0.0.1:{port}")
            status = client.call("status")
            assert status["phase"] == "starting" and status["devices"]["arm"]["state"] == "down"
            assert status["devices"]["arm"]["failures"] >= 1 and "no-crsplus" in status["devices"]["arm"]["error"]
            assert client.call("move", {"mm": 10})["error"]["code"] == "device_down"
            time.sleep(2.0)
            later = client.call("status")["devices"]["arm"]
            assert later["failures"] >= 2 and later["failures"] < 8, later  # backing off, not spinning
            assert not any("READY=1" in m for m in messages)
            client.close()
            client = None
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=10) == 0
        finally:
            if client is not None:
                client.close()
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            if proc.stderr is not None:
                proc.stderr.close()


def test_bad_commands_get_errors_and_move_nothing(daemon):
    client = daemon.connect()
    client.call("status")
    before = daemon.truth()["platform"]["pose"]
    cases = [("move", {"mm": "far"}, "bad_args"), ("move", {"mm": 1e9}, "out_of_range"),
             ("move", {"mm": 10, "speed": 3}, "bad_args"), ("turn", {}, "bad_args"),
             ("joints", {"deg": [0, 90]}, "bad_args"), ("joints", {"deg": [0, 200, 0, 0, 0]}, "out_of_range"),
             ("grip", {"mm": -5}, "out_of_range"), ("fly", {}, "unknown_verb")]
    for verb, args, code in cases:
        reply = client.call(verb, args)
        assert reply["ok"] is False and reply["error"]["code"] == code, (verb, args, reply)
    # Not JSON at all: the raw payload through the session.
    replies = list(client.session.get(f"novice/{ROBOT}/cmd/move", payload=b"{not json", timeout=5))
    assert len(replies) == 1 and replies[0].err is not None
    assert json.loads(replies[0].err.payload.to_bytes())["error"]["code"] == "bad_payload"
    after = daemon.truth()
    assert after["platform"]["pose"] == before and after["arm"]["moving"] is False


def test_move_then_e_stop_during_a_move_holds_until_reset(daemon):
    client = daemon.connect()
    client.call("status")
    reply = client.call("move", {"mm": 150}, timeout=30)
    assert reply["ok"] and abs(reply["odometry"]["x_mm"] - 150) < 5, reply
    moved = daemon.truth()["platform"]["pose"]
    assert moved["x_mm"] ** 2 + moved["y_mm"] ** 2 > 140 ** 2
    outcome: dict[str, Any] = {}
    mover = threading.Thread(target=lambda: outcome.update(client.call("move", {"mm": -4800}, timeout=60)))
    mover.start()
    time.sleep(1.0)  # backwards, away from the table: under way for ~24 s of robot time
    stopped = client.call("stop")
    mover.join(30)
    assert stopped["ok"] and stopped["estopped"]
    assert outcome.get("ok") is False and outcome["error"]["code"] == "estopped", outcome
    truth = daemon.truth()
    assert truth["platform"]["moving"] is False and truth["arm"]["moving"] is False
    assert client.call("move", {"mm": 10})["error"]["code"] == "estopped"
    assert client.call("reset")["ok"]
    assert client.call("move", {"mm": 10}, timeout=30)["ok"]


def test_training_that_cannot_collect_from_where_the_robot_stands_says_so_and_what_to_do(daemon):
    """Issue 13: `novice train` after docks failed with code `internal`. Facing away from the
    table, the approaching procedure drives its longest creep and touches nothing: the job
    ends `training_failed`, the message says why, and the client says what to do."""
    client = daemon.connect()
    client.call("status")
    assert client.call("turn", {"deg": 180}, timeout=60)["ok"]
    failed = client.call("train", {"networks": ["approaching"]}, timeout=300)
    assert failed["ok"] is False and failed["error"]["code"] == "training_failed", failed
    assert "no table touched" in failed["error"]["message"], failed
    assert client.call("status")["job"]["state"] == "failed"
    shown = daemon.novice("status")  # the daemon is still up and idle: a failed job, nothing latched
    assert shown.returncode == 0, shown.stderr
    words = daemon.novice("--json", "train", "--networks", "approaching", timeout_s=300)
    assert words.returncode != 0 and '"training_failed"' in words.stdout, (words.stdout, words.stderr)
    human = daemon.novice("train", "--networks", "approaching", timeout_s=300)
    assert human.returncode != 0 and "facing the table's near edge" in human.stdout + human.stderr, (
        human.stdout, human.stderr)


@pytest.mark.slow
def test_e_stop_during_training_ends_the_job_and_nothing_moves_after_it(daemon):
    """A job of many motions (training) must not carry on with its next motion after a stop:
    the devices hold every motion command until reset. (Approaching: platform moves, which a
    STOP ends without an error, so only the hold keeps the job from its next move.)"""
    client = daemon.connect()
    client.call("status")
    progress: list[dict[str, Any]] = []
    outcome: dict[str, Any] = {}
    trainer = threading.Thread(target=lambda: outcome.update(client.call(
        "train", {"networks": ["approaching"]}, timeout=300, on_progress=progress.append)))
    trainer.start()
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(progress) < 3:  # a few approach steps done
        time.sleep(0.05)
    assert len(progress) >= 3, (progress, outcome)
    assert client.call("stop")["ok"]
    stopped = daemon.truth()
    trainer.join(60)
    assert not trainer.is_alive() and outcome["error"]["code"] == "estopped", outcome
    time.sleep(1.0)  # robot time 10 s: any motion the job still sent would show
    after = daemon.truth()
    assert after["platform"]["moving"] is False and after["arm"]["moving"] is False
    travelled = math.dist((after["platform"]["pose"]["x_mm"], after["platform"]["pose"]["y_mm"]),
                          (stopped["platform"]["pose"]["x_mm"], stopped["platform"]["pose"]["y_mm"]))
    assert travelled < 30, (travelled, stopped["platform"], after["platform"])  # braking only, no new move
    assert after["arm"]["link_deg"] == pytest.approx(stopped["arm"]["link_deg"], abs=1.0)
    assert client.call("joints", {"deg": [5, 80, -70, -100, 0]})["error"]["code"] == "estopped"
    assert client.call("reset")["ok"]
    assert client.call("joints", {"deg": [5, 80, -70, -100, 0]}, timeout=60)["ok"]


def test_sigterm_exits_0_within_5_s_with_state_saved_and_the_rig_gone(daemon):
    client = daemon.connect()
    rig_pid = client.call("status")["rig"]["pid"]
    daemon.forget_client()
    started = time.monotonic()
    daemon.proc.send_signal(signal.SIGTERM)
    code = daemon.proc.wait(timeout=15)
    took = time.monotonic() - started
    assert code == 0, daemon.log_text()
    assert took < 5.0, took
    assert (daemon.data_dir / "manifest.json").is_file()
    with pytest.raises(ProcessLookupError):
        os.kill(rig_pid, 0)


def test_the_novice_client_commands_and_exit_codes(daemon):
    import io

    from noviced.client import main as novice

    where = ["--connect", f"tcp/127.0.0.1:{daemon.port}", "--robot", ROBOT]
    out, err = io.StringIO(), io.StringIO()
    assert novice(where + ["--json", "status"], out, err) == 0
    assert json.loads(out.getvalue())["robot"] == ROBOT
    out, err = io.StringIO(), io.StringIO()
    assert novice(where + ["move", "1e9"], out, err) == 1
    assert "out_of_range" in err.getvalue()
    assert novice(where + ["turn", "5"], io.StringIO(), io.StringIO()) == 0
    out = io.StringIO()
    assert novice(where + ["--json", "watch", "--seconds", "1.2"], out, io.StringIO()) == 0
    assert "state/pose" in out.getvalue()
    assert novice(where + ["joints", "1", "2"], io.StringIO(), io.StringIO()) == 2  # usage
    err = io.StringIO()
    assert novice(["--connect", f"tcp/127.0.0.1:{_free_port()}", "status"], io.StringIO(), err) == 3
    assert "novice:" in err.getvalue()


def test_with_authentication_an_observer_reads_but_cannot_command(tmp_path):
    from noviced.bus import BusUnavailable

    users = {"op": ("commander", "op-secret"), "viewer": ("observer", "viewer-secret")}
    d = Daemon(tmp_path, auth_config(tmp_path, users))
    clients: list[Client] = []
    try:
        assert d.wait_for("READY=1", 90), (d.messages, d.proc.poll())
        endpoint = f"tcp/127.0.0.1:{d.port}"
        with pytest.raises(BusUnavailable):
            Client(ROBOT, connect=endpoint).close()  # no credentials
        with pytest.raises(BusUnavailable):
            Client(ROBOT, connect=endpoint, user="op", password="wrong").close()
        operator = Client(ROBOT, connect=endpoint, user="op", password="op-secret")
        clients.append(operator)
        viewer = Client(ROBOT, connect=endpoint, user="viewer", password="viewer-secret")
        clients.append(viewer)
        status = viewer.call("status")
        assert status["ok"]
        rig = RigClient(status["rig"]["control"])  # the harness's own client has no credentials
        before = rig.truth()["platform"]["pose"]
        with pytest.raises(BusUnavailable):
            viewer.call("move", {"mm": 100}, timeout=3)
        with pytest.raises(BusUnavailable):
            viewer.call("stop", timeout=3)
        assert rig.truth()["platform"]["pose"] == before
        got = threading.Event()
        subscription = viewer.subscribe("state/pose", lambda topic, value: got.set())
        try:
            assert got.wait(10), "the observer reads state"
        finally:
            subscription.close()
        assert operator.call("move", {"mm": 100}, timeout=30)["ok"]
        assert rig.truth()["platform"]["pose"] != before
        # The job records are the observer's to read, as status is; cancel is not.
        [record] = [json.loads(r.ok.payload.to_bytes())
                    for r in viewer.session.get(f"novice/{ROBOT}/job/latest", timeout=5)]
        assert record["ok"] and record["job"]["name"] == "move" and record["job"]["state"] == "done", record
        with pytest.raises(BusUnavailable):
            viewer.call("cancel", timeout=3)
    finally:
        for client in clients:
            client.close()
        d.close()


def test_the_client_names_the_daemons_networks():
    from noviced import client, master

    assert client.NETWORKS == master.NETWORKS


def test_an_arm_collision_stop_is_reported_in_health_and_cleared_by_reset(daemon):
    client = daemon.connect()
    client.call("status")
    folded = [0.0, 20.0, -125.0, 15.0, 0.0]  # gripper tucked back onto the platform
    reply = client.call("joints", {"deg": folded}, timeout=60)
    # A latched fault, which `novice reset` clears (the client says so), not a lost device.
    assert reply["ok"] is False and reply["error"]["code"] == "fault", reply
    assert "COLLISION STOP" in reply["error"]["message"] and "until reset" in reply["error"]["message"], reply
    truth = daemon.truth()
    assert truth["arm"]["fault"] == "collision" and truth["collisions"], truth["collisions"]
    assert "platform" in {hit["other"] for hit in truth["collisions"]}, truth["collisions"]
    assert truth["arm"]["link_deg"][2] > folded[2] + 1.0  # stopped where it touched, short of the target

    def health() -> dict[str, Any]:
        return _collect(client, 1.5).get("state/health", [{}])[-1]

    seen = health()
    assert seen.get("arm") == {"faults": ["collision"]}, seen.get("arm")
    assert seen["devices"]["arm"]["state"] == "up"  # an error reply, not a lost device
    assert client.call("joints", {"deg": [0.0, 90.0, 0.0, 0.0, 0.0]}, timeout=30)["error"]["code"] == "fault"
    assert client.call("reset")["ok"]
    assert client.call("joints", {"deg": [0.0, 90.0, 0.0, 0.0, 0.0]}, timeout=60)["ok"]
    assert health().get("arm") == {"faults": []}
    assert daemon.truth()["arm"]["fault"] is None


def test_a_client_with_zenohs_default_settings_gets_the_outcome_of_every_command(daemon, default_zenoh):
    session = default_zenoh.open(f"tcp/127.0.0.1:{daemon.port}")
    records = default_zenoh.subscribe(session, f"novice/{ROBOT}/job/**")
    _replies = default_zenoh.get
    [status] = _replies(session, f"novice/{ROBOT}/cmd/status")
    assert status["ok"] and status["robot"] == ROBOT
    # A job answers at once with its record and where its outcome will be.
    [accepted] = _replies(session, f"novice/{ROBOT}/cmd/move", {"mm": 60})
    assert accepted["ok"] and accepted["job"]["name"] == "move", accepted
    assert accepted["job"]["state"] in ("queued", "running") and "progress" not in accepted
    job_id = accepted["job"]["id"]
    assert accepted["key"] == f"novice/{ROBOT}/job/{job_id}"
    deadline = time.monotonic() + 60
    while True:
        [fetched] = _replies(session, accepted["key"])
        assert fetched["ok"], fetched
        if fetched["job"]["state"] not in ("queued", "running", "stopping"):
            break
        assert time.monotonic() < deadline, fetched
        time.sleep(0.2)
    record = fetched["job"]
    assert record["state"] == "done" and record["args"] == {"mm": 60.0}, record
    outcome = record["outcome"]
    assert outcome["ok"] is True and abs(outcome["odometry"]["x_mm"] - 60) < 5, outcome
    [latest] = _replies(session, f"novice/{ROBOT}/job/latest")
    assert latest["job"]["id"] == job_id
    [missing] = _replies(session, f"novice/{ROBOT}/job/99999")
    assert missing["ok"] is False and missing["error"]["code"] == "not_found"
    # Every change of the record was published on its key, the outcome last.
    deadline = time.monotonic() + 5
    while not any(r["id"] == job_id and r["state"] == "done" for r in records) and time.monotonic() < deadline:
        time.sleep(0.05)
    states = [r["state"] for r in records if r["id"] == job_id]
    assert states[-1] == "done" and "running" in states, states
    assert [r for r in records if r["id"] == job_id][-1]["outcome"] == outcome
    # ?wait: one reply, the outcome itself, still with the default consolidation.
    [turned] = _replies(session, f"novice/{ROBOT}/cmd/turn?wait", {"deg": 5})
    assert turned["ok"] and "odometry" in turned and turned["job"]["state"] == "done", turned
    # A refusal is the one reply, and nothing is queued.
    [refused] = _replies(session, f"novice/{ROBOT}/cmd/move", {"mm": 1e9})
    assert refused == {"ok": False, "error": refused["error"]} and refused["error"]["code"] == "out_of_range"
    [again] = _replies(session, f"novice/{ROBOT}/job/latest")
    assert again["job"]["name"] == "turn"


def test_cancel_stops_the_running_job_and_its_states_show_in_status_and_state_job(daemon):
    client = daemon.connect()
    client.call("status")
    start = daemon.truth()["platform"]["pose"]
    jobs: list[dict[str, Any]] = []
    subscription = client.subscribe("state/job", lambda topic, value: jobs.append(value))
    outcome: dict[str, Any] = {}
    try:
        mover = threading.Thread(target=lambda: outcome.update(client.call("move", {"mm": -4800}, timeout=60)))
        mover.start()
        deadline = time.monotonic() + 20
        while client.call("status")["job"].get("state") != "running":
            assert time.monotonic() < deadline and mover.is_alive(), outcome
            time.sleep(0.1)
        time.sleep(1.0)  # backwards, away from the table: under way for ~24 s of robot time
        # The pose just before the cancel from GET /wire, which renders nothing: /truth renders
        # the image points after reading the pose, and on a loaded host that alone let the
        # platform run on for most of a metre before the cancel was even sent (CI: 1181 mm).
        wire = daemon.rig().get("/wire")
        assert wire["platform_moving"] is True
        at_cancel = wire["platform_pose"]
        sent = time.monotonic()
        cancelled = client.call("cancel")
        replied = time.monotonic()
        assert cancelled["ok"] and cancelled["job"]["state"] in ("stopping", "cancelled"), cancelled
        # The cancel stops the platform before it answers: the Labmate received a STOP between the
        # request and the reply (both clocks are this machine's CLOCK_MONOTONIC).
        stops = daemon.rig().get("/wire")["labmate"]["stop"]
        assert any(sent <= at <= replied for at in stops), (sent, replied, stops)
        mover.join(30)
        assert not mover.is_alive()
        assert outcome["ok"] is False and outcome["error"]["code"] == "cancelled", outcome
        truth = daemon.truth()
        assert truth["platform"]["moving"] is False
        pose = truth["platform"]["pose"]
        travelled = math.hypot(pose["x_mm"] - start["x_mm"], pose["y_mm"] - start["y_mm"])
        braking = math.hypot(pose["x_mm"] - at_cancel["x_mm"], pose["y_mm"] - at_cancel["y_mm"])
        # Stopped where it was cancelled (the cancel's round trip is ~1 s of robot time at 10x), well
        # short of the 4.8 m asked for, and it stays stopped: the job sends nothing after it.
        assert braking < 600 and 20 < travelled < 4000, (start, at_cancel, pose)
        time.sleep(0.5)
        assert daemon.truth()["platform"]["pose"] == pose
        after = client.call("status")
        assert after["job"]["state"] == "cancelled" and after["estopped"] is False and after["held"] is None, after
        assert [j["state"] for j in after["jobs"]][-1] == "cancelled"
        assert client.call("cancel")["error"]["code"] == "no_job"
        # No reset needed: a cancel is not an e-stop.
        assert client.call("move", {"mm": 30}, timeout=30)["ok"]
        time.sleep(1.0)  # state/job at 2 Hz
    finally:
        subscription.close()
    seen = [j.get("state") for j in jobs]
    assert "running" in seen and "cancelled" in seen, seen


def test_the_client_speaks_to_people(daemon):
    import io

    from noviced.client import main as novice

    where = ["--connect", f"tcp/127.0.0.1:{daemon.port}", "--robot", ROBOT]
    out = io.StringIO()
    assert novice(where + ["status"], out, io.StringIO()) == 0
    lines = out.getvalue().splitlines()
    assert lines[0] == f"noviced '{ROBOT}': ready", lines
    assert any(line.startswith("  devices:   base     up for ") for line in lines), lines
    assert any(line.startswith("             arm      up for ") for line in lines), lines
    assert any(line.startswith("  loop:      ") and " Hz, " in line for line in lines), lines
    out = io.StringIO()
    assert novice(where + ["turn", "5"], out, io.StringIO()) == 0
    assert re.fullmatch(r"turn \(job \d+\) done: odometry x -?\d+\.\d mm, y -?\d+\.\d mm, heading \d+\.\d\d deg\n",
                        out.getvalue()), out.getvalue()
    out, err = io.StringIO(), io.StringIO()
    assert novice(where + ["--json", "turn", "-5"], out, err) == 0
    reply = json.loads(out.getvalue())
    assert reply["ok"] and reply["job"]["state"] == "done" and "odometry" in reply
    out, err = io.StringIO(), io.StringIO()
    assert novice(where + ["cancel"], out, err) == 1
    assert err.getvalue().startswith("novice: no_job: "), err.getvalue()

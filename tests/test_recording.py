"""Recording a session to MCAP (``noviced.view``), judged by reading the files back with the
``mcap`` reader: a recorded dock holds every channel, the commands with their callers and
replies, log times that never go backwards and camera frames that decode; a daemon killed
with SIGKILL leaves a file read up to its last chunk; a full disk stops the recording with
a clear error in ``state/health`` while the dock goes on and grasps."""

from __future__ import annotations

import collections
import itertools
import json
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

import harness
from harness.daemon import NOVICE
from harness.rig import device_config
from noviced.view import channels as view_channels
from noviced.view import replay

pytestmark = pytest.mark.hil

SEED = 3  # a near-side scene (tests/test_daemon_dock.py)
TIME_SCALE = 10.0
DOCK_TIMEOUT_S = 240.0


def _recording_config(directory: Path, **keys: Any) -> str:
    lines = ["[record]", "enabled = true", f'directory = "{directory}"', 'name = "session"']
    lines += [f"{key} = {json.dumps(value)}" for key, value in keys.items()]
    return "\n".join(lines) + "\n"


def _sim_daemon(tmp: Path, data_dir: Path, config_text: str) -> harness.DaemonProcess:
    return harness.DaemonProcess(tmp, robot="rectest", data_dir=data_dir, config_text=config_text, args=(
        "--sim", "--seed", str(SEED), "--time-scale", str(TIME_SCALE)))


def _messages(path: Path, result: replay.ReadResult | None = None) -> list[replay.RecordedMessage]:
    return list(replay.read(path, result))


def _json(message: replay.RecordedMessage) -> Any:
    assert message.encoding == "json", message.topic
    return json.loads(message.data)


@pytest.fixture
def recorded_dock(trained_store, tmp_path: Path) -> Iterator[tuple[Path, dict[str, Any], dict[str, Any]]]:
    """A dock on the near-side scene, recorded: (recording, the dock's reply, health after)."""
    recordings = tmp_path / "recordings"
    daemon = _sim_daemon(tmp_path, trained_store.copy_to(tmp_path / "data"), _recording_config(recordings))
    try:
        daemon.wait_ready()
        done = daemon.novice("--json", "dock", timeout_s=DOCK_TIMEOUT_S)
        reply = json.loads(done.stdout)
        health = daemon.client().call("status")
        assert daemon.stop() == 0, daemon.log_text()
        yield recordings / "session.mcap", reply, health
    finally:
        daemon.close()


def test_a_recorded_dock_reads_back_whole_with_its_commands_ordered_times_and_frames_that_decode(recorded_dock):
    path, reply, _ = recorded_dock
    assert reply["ok"], reply
    result = replay.ReadResult()
    messages = _messages(path, result)
    # Closed by the daemon's shutdown: a complete file, summary and footer.
    assert result.complete and result.stopped is None, result
    by_topic = collections.defaultdict(list)
    for message in messages:
        by_topic[message.topic].append(message)

    # Every channel.
    expected = {"/state/pose", "/state/arm", "/state/vision", "/state/job", "/state/health", "/jobs", "/commands",
                "/tf", "/log", "/rig/truth"}
    for side in view_channels.SIDES:
        expected |= {view_channels.camera_topic(side), view_channels.annotations_topic(side)}
    assert expected <= set(by_topic), sorted(expected - set(by_topic))
    schemas = {topic: items[0].schema for topic, items in by_topic.items()}
    assert schemas["/camera/left"] == "foxglove.CompressedImage"
    assert schemas["/camera/left/annotations"] == "foxglove.ImageAnnotations"
    assert schemas["/tf"] == "foxglove.FrameTransforms" and schemas["/log"] == "foxglove.Log"

    # The command record: the dock with its payload, its caller and the same final reply.
    commands = [_json(m) for m in by_topic["/commands"]]
    docks = [c for c in commands if c["verb"] == "dock"]
    assert len(docks) == 1, [c["verb"] for c in commands]
    dock = docks[0]
    assert dock["args"] == {} and dock["caller"]["user"] and isinstance(dock["caller"]["pid"], int), dock
    assert dock["reply"]["ok"] and dock["reply"]["final_error_px"] == reply["final_error_px"], dock["reply"]
    assert dock["received"] <= dock["answered"]
    # The job's record went from queued to done in the recording too.
    states = [r["state"] for r in map(_json, by_topic["/jobs"]) if r["name"] == "dock"]
    assert states[0] in ("queued", "running") and states[-1] == "done", states

    # Log times never go backwards, over the whole file in file order.
    times = [m.log_time_ns for m in messages]
    assert all(b >= a for a, b in itertools.pairwise(times))
    assert times[-1] - times[0] > 1e9  # the dock took robot seconds, wall seconds at 10x

    # The frames decode, at the cameras' size; the platform moved by the recorded poses.
    frames = [cv2.imdecode(np.frombuffer(replay.image_data(m.data), np.uint8), cv2.IMREAD_COLOR)
              for m in by_topic["/camera/left"] + by_topic["/camera/right"]]
    assert frames and all(f is not None and f.shape[:2] == (240, 256) for f in frames)
    poses = [_json(m) for m in by_topic["/state/pose"] if "x_mm" in _json(m)]
    assert abs(poses[-1]["x_mm"] - poses[0]["x_mm"]) > 100.0, (poses[0], poses[-1])
    truths = [_json(m) for m in by_topic["/rig/truth"]]
    assert truths[-1]["target"]["held_and_lifted"], truths[-1]["target"]


def test_a_daemon_killed_while_recording_leaves_a_file_read_to_its_last_chunk(tmp_path: Path):
    from simrig.rig import Rig
    from simrig.scene import Scene

    recordings = tmp_path / "recordings"
    with Rig(Scene.from_seed(SEED), time_scale=TIME_SCALE) as rig:
        daemon = harness.DaemonProcess(tmp_path, robot="killtest", args=(), config_text=(
            device_config(rig.info()) + _recording_config(recordings, flush_s=0.2)))
        try:
            daemon.wait_ready()
            moved = daemon.novice("--json", "move", "150")
            assert json.loads(moved.stdout)["ok"], moved.stdout
            answered = time.time()
            time.sleep(1.5)  # several flushes after the move was answered
            daemon.kill()
        finally:
            daemon.close()
    result = replay.ReadResult()
    messages = _messages(recordings / "session.mcap", result)
    # No summary, no footer: the file ends inside its last chunk, and reading stops there.
    assert not result.complete and result.stopped, result
    commands = [_json(m) for m in messages if m.topic == "/commands"]
    assert [c["verb"] for c in commands if c["verb"] == "move"] == ["move"], commands
    assert commands[[c["verb"] for c in commands].index("move")]["reply"]["odometry"]["x_mm"] == pytest.approx(150.0)
    assert max(m.log_time_ns for m in messages) / 1e9 > answered


@pytest.fixture
def small_filesystem(tmp_path: Path) -> Iterator[Path]:
    """An 8 MiB tmpfs (root may mount one: CI runs as root)."""
    where = tmp_path / "small"
    where.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(where)], capture_output=True,
                             text=True, check=False)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.strip()}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


def _fill(directory: Path) -> int:
    """Write a file into ``directory`` until the filesystem is full, as another program
    filling the disk would; the bytes written."""
    written = 0
    with open(directory / "filler", "wb", buffering=0) as out:
        block = b"\0" * 65536
        try:
            while True:
                written += out.write(block)
        except OSError:
            pass
    return written


def test_a_full_disk_stops_the_recording_with_a_clear_error_and_the_dock_goes_on(trained_store, tmp_path: Path,
                                                                                 small_filesystem: Path):
    daemon = _sim_daemon(tmp_path, trained_store.copy_to(tmp_path / "data"), _recording_config(small_filesystem))
    try:
        daemon.wait_ready()
        assert daemon.status()["recording"]["recording"] is True
        docking = daemon.start_novice("--json", "dock")
        # Filled while the dock runs, once a flush has finished a chunk.
        deadline = time.monotonic() + 60
        while True:
            status = daemon.status()
            if (status["job"] or {}).get("state") == "running" and status["recording"]["flushes"]:
                break
            assert time.monotonic() < deadline and docking.poll() is None, (docking.poll(), status["recording"])
            time.sleep(0.05)
        filled = _fill(small_filesystem)
        out, _ = docking.communicate(timeout=DOCK_TIMEOUT_S)
        reply = json.loads(out)
        recording = daemon.status()["recording"]
        truth = daemon.truth()
        assert daemon.stop() == 0, daemon.log_text()
        log_text = daemon.log_text(50000)
    finally:
        daemon.close()
    assert filled > 0
    # The dock went on and grasped; the recording stopped, saying why.
    assert reply["ok"] and truth["target"]["held_and_lifted"], (reply, truth["target"])
    assert recording["recording"] is False and "the disk is full" in recording["error"], recording
    assert recording["error"] in log_text and "recording stopped (the robot goes on)" in log_text
    # What was written before the disk filled still reads, up to its last complete chunk.
    messages = _messages(small_filesystem / "session.mcap")
    assert {"/state/pose", "/commands"} <= {m.topic for m in messages}


def test_a_replayed_recording_shows_novice_watch_the_recorded_states_in_order(tmp_path: Path):
    from simrig.rig import Rig
    from simrig.scene import Scene

    recordings = tmp_path / "recordings"
    with Rig(Scene.from_seed(SEED), time_scale=TIME_SCALE) as rig:
        daemon = harness.DaemonProcess(tmp_path, robot="replayed", args=(), config_text=(
            device_config(rig.info()) + _recording_config(recordings)))
        try:
            daemon.wait_ready()
            for mm in ("200", "-150", "120"):
                assert json.loads(daemon.novice("--json", "move", mm).stdout)["ok"]
            time.sleep(1.0)
            assert daemon.stop() == 0, daemon.log_text()
        finally:
            daemon.close()
    path = recordings / "session.mcap"
    assert replay.robot_of(path) == "replayed"
    recorded = [_json(m) for m in _messages(path) if m.topic == "/state/pose"]
    assert len(recorded) > 20

    # Replayed on a router of its own at the recorded pace, watched as a daemon would be.
    endpoint = f"tcp/127.0.0.1:{harness.free_port()}"
    replaying = subprocess.Popen([*NOVICE, "--connect", endpoint, "--json", "replay", str(path)],
                                 stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(1.0)  # its router up
        watched = subprocess.run([*NOVICE, "--connect", endpoint, "--robot", "replayed", "--json",
                                  "watch", "--seconds", "3"], capture_output=True, text=True, timeout=30,
                                 stdin=subprocess.DEVNULL, check=False)
        out, err = replaying.communicate(timeout=120)
    finally:
        if replaying.poll() is None:
            replaying.kill()
            replaying.communicate()
    assert replaying.returncode == 0, err
    assert json.loads(out)["published"]["state"] >= len(recorded), out
    assert watched.returncode == 0, watched.stderr
    seen = [line["state/pose"] for line in map(json.loads, watched.stdout.splitlines()) if "state/pose" in line]
    assert len(seen) >= 3, watched.stdout[:500]
    # Every pose the watcher saw is one the daemon published, in the recorded order.
    where = [recorded.index(pose) for pose in seen]
    assert where == sorted(where) and len(set(where)) > 1, where


def test_novice_record_records_the_bus_of_a_daemon_that_records_nothing_itself(tmp_path: Path):
    from simrig.rig import Rig
    from simrig.scene import Scene

    path = tmp_path / "from-the-bus.mcap"
    with Rig(Scene.from_seed(SEED), time_scale=TIME_SCALE) as rig:
        daemon = harness.DaemonProcess(tmp_path, robot="watched", args=(), config_text=device_config(rig.info()))
        try:
            daemon.wait_ready()
            assert daemon.client().call("status")["recording"] is None  # not configured
            recording = daemon.start_novice("record", str(path), "--seconds", "4")
            time.sleep(1.0)
            assert json.loads(daemon.novice("--json", "move", "200").stdout)["ok"]
            _, err = recording.communicate(timeout=60)
            assert recording.returncode == 0, err
            assert daemon.stop() == 0, daemon.log_text()
        finally:
            daemon.close()
    result = replay.ReadResult()
    topics = collections.Counter(m.topic for m in replay.read(path, result))
    assert result.complete, result
    assert replay.robot_of(path) == "watched"
    assert {"/state/pose", "/state/health", "/camera/left", "/camera/left/annotations", "/tf", "/jobs"} <= set(topics)
    poses = [json.loads(m.data) for m in replay.read(path) if m.topic == "/state/pose"]
    assert max(p["x_mm"] for p in poses) - min(p["x_mm"] for p in poses) == pytest.approx(200.0, abs=1.0)

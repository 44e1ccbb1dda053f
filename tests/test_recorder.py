"""The MCAP recorder on its own (``noviced.view.recorder``), fed through the bus-tap entry
of ``ViewChannels``: rotation by size and by age keeps every message (a boundary message
may be in two files, never in none), each closed file is a complete MCAP, the disk budget
deletes the oldest files but never the one being written, a file name is never reused, and
a directory that cannot be made is a clear error."""

from __future__ import annotations

import json
import secrets
import time
from pathlib import Path

import pytest

from noviced.bus.server import Publication
from noviced.view import ViewError, replay
from noviced.view.channels import ViewChannels
from noviced.view.recorder import Recorder


def _publish(channels: ViewChannels, numbers: range, pad: int = 4000, pause_s: float = 0.0) -> None:
    for n in numbers:
        obj = {"n": n, "pad": secrets.token_hex(pad // 2)}  # incompressible: the files' sizes are the data's
        channels.publication(Publication("state/pose", json.dumps(obj).encode(), "application/json", obj))
        if pause_s:
            time.sleep(pause_s)


def _sequence(path: Path) -> tuple[list[int], replay.ReadResult]:
    result = replay.ReadResult()
    numbers = [json.loads(m.data)["n"] for m in replay.read(path, result) if m.topic == "/state/pose"]
    return numbers, result


def _wait(condition, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline
        time.sleep(0.02)


def test_rotation_by_size_keeps_every_message_in_complete_files(tmp_path: Path):
    channels = ViewChannels()
    recorder = Recorder(channels, tmp_path, name="s", max_file_bytes=60_000, flush_s=0.05, chunk_bytes=16_000)
    recorder.start()
    try:
        for start in range(0, 300, 20):
            _publish(channels, range(start, start + 20))
            # Let the recorder's thread see the size between bursts (it looks every 0.1 s).
            time.sleep(0.15)
    finally:
        recorder.close()
    files = sorted(tmp_path.glob("*.mcap"))
    assert len(files) >= 3 and recorder.files == [tmp_path / "s.mcap", *(tmp_path / f"s.{i}.mcap"
                                                                          for i in range(1, len(files)))]
    seen: set[int] = set()
    for path in recorder.files:
        numbers, result = _sequence(path)
        assert result.complete, (path, result)
        assert numbers == sorted(numbers), path
        seen |= set(numbers)
    assert seen == set(range(300))


def test_rotation_by_age_and_a_name_never_reused(tmp_path: Path):
    (tmp_path / "s.mcap").write_bytes(b"someone else's file")
    channels = ViewChannels()
    recorder = Recorder(channels, tmp_path, name="s", max_file_age_s=0.3, flush_s=0.05)
    recorder.start()
    try:
        _publish(channels, range(40), pad=10, pause_s=0.03)
        _wait(lambda: len(recorder.files) >= 3)
    finally:
        recorder.close()
    assert (tmp_path / "s.mcap").read_bytes() == b"someone else's file"
    assert recorder.files[0] == tmp_path / "s.1.mcap"
    numbers = [n for path in recorder.files for n in _sequence(path)[0]]
    assert set(numbers) == set(range(40))


def test_the_budget_deletes_the_oldest_files_never_the_current_one(tmp_path: Path):
    old = tmp_path / "older-session.mcap"
    old.write_bytes(b"\0" * 50_000)
    channels = ViewChannels()
    recorder = Recorder(channels, tmp_path, name="s", max_file_bytes=40_000, budget_bytes=100_000, flush_s=0.05,
                        chunk_bytes=10_000)
    recorder.start()
    try:
        for start in range(0, 180, 15):
            _publish(channels, range(start, start + 15))
            time.sleep(0.15)
        status = recorder.status()
    finally:
        recorder.close()
    assert old in recorder.deleted and not old.exists()
    assert status["deleted_for_budget"] == len(recorder.deleted) >= 2, status
    assert recorder.files[-1].exists() and recorder.files[-1] not in recorder.deleted
    left = list(tmp_path.glob("*.mcap"))
    # The budget holds after each rotation, give or take the file being written.
    assert sum(p.stat().st_size for p in left) <= 100_000 + 60_000, [(p.name, p.stat().st_size) for p in left]


def test_a_directory_that_cannot_be_made_is_a_clear_error(tmp_path: Path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    recorder = Recorder(ViewChannels(), blocker / "recordings")
    with pytest.raises(ViewError, match="recording directory .*recordings"):
        recorder.start()
    assert not recorder.recording and recorder.status()["recording"] is False


def test_the_shipped_foxglove_layout_names_only_topics_the_daemon_has(tmp_path: Path):
    from noviced import config as configuration

    layout = json.loads((Path(__file__).parent.parent / "docs" / "foxglove-layout.json").read_text())
    named: set[str] = set()
    for panel in layout["configById"].values():
        image = panel.get("imageMode", {})
        named |= {image["imageTopic"], *image.get("annotations", {})} if image else set()
        named |= set(panel.get("topics", {}))
        if "topicPath" in panel:
            named.add(panel["topicPath"])
        named |= {path["value"].split(".")[0] for path in panel.get("paths", [])}
    state_topics = {f"/state/{name}" for name in configuration.default().publish.__dataclass_fields__
                    if not name.startswith("camera")}
    assert named and named <= set(ViewChannels().topics()) | state_topics, named - set(ViewChannels().topics())
    # Each panel the layout places is configured, and each configured panel placed.
    placed: set[str] = set()

    def walk(node):
        if isinstance(node, str):
            placed.add(node)
        else:
            walk(node["first"])
            walk(node["second"])
    walk(layout["layout"])
    assert placed == set(layout["configById"])

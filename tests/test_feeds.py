"""The daemon's vision feed (``noviced.feeds``) on scripted cameras and a recording bus: what
it publishes when a camera stalls while a pair's features are being computed."""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

from drivers import DriverTimeout
from drivers.interfaces import Frame, StereoFrame, StereoPair
from noviced.feeds import VisionFeed
from noviced.vision import StereoFeatures, Vision


class ScriptedCameras(StereoPair):
    """A fresh pair on every grab; ``stalled`` makes every pair handed out so far stale."""

    def __init__(self) -> None:
        self.stalled = False
        self.grabs = 0

    def grab(self, after: float | None = None, timeout: float = 2.0) -> StereoFrame:
        if self.stalled:
            raise DriverTimeout("scripted camera 'left': no fresh frame (link stalled)")
        self.grabs += 1
        image = np.zeros((240, 256, 3), np.uint8)
        return StereoFrame(Frame(image, 1.0, self.grabs), Frame(image, 1.0, self.grabs))

    def check_current(self, pair: StereoFrame) -> None:
        if self.stalled:
            raise DriverTimeout("scripted camera 'left': frame no longer current (link stalled)")

    def close(self) -> None:
        pass


class StallDuringVision(Vision):
    """The left camera stalls (and is reported down) while the features are computed."""

    def __init__(self, cameras: ScriptedCameras) -> None:
        super().__init__()
        self.cameras = cameras

    def stereo(self, pair: StereoFrame) -> StereoFeatures:
        self.cameras.stalled = True
        return super().stereo(pair)


class RecordingBus:
    def __init__(self, guard: threading.Lock) -> None:
        self.guard = guard
        self.published: list[tuple[str, Any, bool]] = []  # topic, value, guard held
        self.got_vision = threading.Event()

    def publish_json(self, key_suffix: str, obj: Any) -> None:
        self.published.append((key_suffix, obj, self.guard.locked()))
        if key_suffix == "state/vision":
            self.got_vision.set()

    def publish_bytes(self, key_suffix: str, data: bytes, encoding: str = "application/octet-stream") -> None:
        self.published.append((key_suffix, data, self.guard.locked()))


def test_a_pair_whose_camera_stalls_during_vision_is_published_as_an_error_not_as_features():
    cameras = ScriptedCameras()
    guard = threading.Lock()
    bus = RecordingBus(guard)
    feed = VisionFeed(cameras, bus, vision_hz=5.0, camera_hz=5.0, vision=StallDuringVision(cameras), guard=guard)
    feed.start()
    try:
        assert bus.got_vision.wait(5.0)
    finally:
        feed.close()
    assert cameras.grabs >= 1
    vision = [value for topic, value, _ in bus.published if topic == "state/vision"]
    assert vision and all("left" in v.get("error", "") and "left" not in v for v in vision), vision
    # Neither the features nor the annotated frames of the stale pair went out.
    assert not [topic for topic, _, _ in bus.published if topic.startswith("camera/")]
    assert "error" in feed.latest


def test_the_feed_publishes_under_the_guard_the_supervisor_reports_the_cameras_down_under():
    cameras = ScriptedCameras()
    guard = threading.Lock()
    bus = RecordingBus(guard)
    feed = VisionFeed(cameras, bus, vision_hz=5.0, camera_hz=5.0, guard=guard)
    feed.start()
    try:
        assert bus.got_vision.wait(5.0)
    finally:
        feed.close()
    topics = {topic for topic, _, _ in bus.published}
    assert {"state/vision", "camera/left", "camera/right"} <= topics, topics
    vision = next(value for topic, value, _ in bus.published if topic == "state/vision")
    assert "error" not in vision and vision["left"]["sequence"] >= 1
    assert all(held for _topic, _value, held in bus.published)

"""What the daemon shows of its cameras: ``state/vision`` (each camera's features: gripper G,
target T, edge row E_Y and slope S, why a feature is absent, the frames' age and skew) and
annotated JPEG frames on ``camera/left`` and ``camera/right``, each at its configured rate.
They are computed on a thread of their own from the newest stereo pair, so vision never
costs the control loop a deadline; a camera that stops delivering fresh frames is reported
(the grabber hands out no frame older than its freshness limit) rather than shown stale.
The pair is checked again just before its features and frames are published, under the
same lock under which the device supervisor reports the cameras down (``guard``): vision
takes a while, and a frame grabbed just before its camera stalled must not be shown once
the stall has been reported.
These feeds show any recent frame (``age_s`` counts from its exposure); they decide nothing:
decisions and training samples take their frames through ``Robot.look``, which waits for
frames exposed after the last motion ended.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from typing import Any

import cv2

from drivers import DriverError
from drivers.interfaces import StereoFrame, StereoPair
from noviced.bus import Bus, BusClosed
from noviced.vision import ImageFeatures, StereoFeatures, Vision

log = logging.getLogger(__name__)

SIDES = ("left", "right")


def features_dict(features: ImageFeatures) -> dict[str, Any]:
    """One camera's features as JSON-ready values (tuples become lists, absent ones None)."""
    out = dataclasses.asdict(features)
    out["centre_x"] = features.centre_x
    return out


class VisionFeed:
    """Publishes ``state/vision`` at ``vision_hz`` and ``camera/{left,right}`` at ``camera_hz``
    (0: no frames) from ``cameras`` on its own thread. ``guard`` is held while a pair is
    checked for the last time and published; whoever reports the cameras down holds it
    too (``noviced.devices.Devices.camera_report_lock``)."""

    def __init__(self, cameras: StereoPair, bus: Bus, vision_hz: float, camera_hz: float,
                 jpeg_quality: int = 70, vision: Vision | None = None,
                 guard: threading.Lock | None = None) -> None:
        self.cameras = cameras
        self.guard = guard if guard is not None else threading.Lock()
        self.bus = bus
        self.vision = vision or Vision()
        self.intervals = {"vision": 1.0 / vision_hz, "camera": 1.0 / camera_hz if camera_hz > 0 else None}
        self.jpeg_quality = int(jpeg_quality)
        self.latest: dict[str, Any] = {}
        self.published = {"vision": 0, "camera": 0}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="noviced-vision", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)

    def _run(self) -> None:
        period = min(i for i in self.intervals.values() if i is not None)
        due = {name: time.monotonic() for name, interval in self.intervals.items() if interval is not None}
        while not self._stop.is_set():
            now = time.monotonic()
            wanted = [name for name, at in due.items() if now >= at]
            if wanted:
                for name in wanted:
                    interval = self.intervals[name]
                    assert interval is not None
                    due[name] = max(due[name] + interval, now - interval)
                try:
                    self._publish(wanted)
                except BusClosed:
                    return
                except Exception as exc:  # noqa: BLE001 - the feed must outlive one bad frame
                    log.warning("vision feed: %s", exc)
            self._stop.wait(max(0.0, min(due.values()) - time.monotonic()) if due else period)

    def _publish(self, wanted: list[str]) -> None:
        try:
            pair = self.cameras.grab(timeout=0.5)
        except DriverError as exc:
            self._publish_error(wanted, exc)
            return
        features = self.vision.stereo(pair)
        jpegs = {side: self.jpeg(pair, features, side) for side in SIDES} if "camera" in wanted else {}
        with self.guard:
            try:
                # Vision and encoding took a while: a camera may have stalled since the grab.
                self.cameras.check_current(pair)
            except DriverError as exc:
                self._publish_error(wanted, exc)
                return
            self.latest = self.state(pair, features)
            if "vision" in wanted:
                self.bus.publish_json("state/vision", self.latest)
                self.published["vision"] += 1
            if jpegs:
                for side in SIDES:
                    self.bus.publish_bytes(f"camera/{side}", jpegs[side], "image/jpeg")
                self.published["camera"] += 1

    def _publish_error(self, wanted: list[str], exc: DriverError) -> None:
        self.latest = {"time": time.time(), "error": str(exc)}
        if "vision" in wanted:
            self.bus.publish_json("state/vision", self.latest)
            self.published["vision"] += 1

    def state(self, pair: StereoFrame, features: StereoFeatures) -> dict[str, Any]:
        now = time.monotonic()
        return {"time": time.time(), "skew_s": pair.skew_s,
                **{side: {**features_dict(getattr(features, side)),
                          "age_s": now - getattr(pair, side).capture_time,
                          "sequence": getattr(pair, side).sequence} for side in SIDES}}

    def jpeg(self, pair: StereoFrame, features: StereoFeatures, side: str) -> bytes:
        image = self.vision.annotate(getattr(pair, side).image, getattr(features, side))
        ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise RuntimeError(f"JPEG encoding of the {side} frame failed")
        return encoded.tobytes()

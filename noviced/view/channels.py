"""The Foxglove channels of one daemon, fed from the bus's taps.

Every publication and command the bus reports becomes a message on a channel of one
``foxglove.Context``; whatever sinks that context has (the MCAP recorder, the live server)
get it. Topics:

- ``/state/<topic>``: each ``state/*`` publication as it went out (JSON);
- ``/jobs``: each job record as it changed (JSON);
- ``/camera/left``, ``/camera/right``: the published JPEG frames (``foxglove.CompressedImage``);
- ``/camera/<side>/annotations``: G (magenta cross), T (cyan circle) and the edge line (blue)
  from ``state/vision``, in image pixels (``foxglove.ImageAnnotations``);
- ``/tf``: the platform in the odometry frame (``odom`` to ``base_link``) from ``state/pose``
  and the arm's links from ``state/arm`` (``foxglove.FrameTransforms``), drawn with the
  display geometry of ``view.arm_mount_mm`` and ``view.arm_links_mm``, which nothing else
  uses: the controller has no kinematic model;
- ``/commands``: each command with its payload, caller and final reply (JSON);
- ``/log``: the daemon's log records (``foxglove.Log``);
- ``/rig/truth``: the emulated rig's ground truth, only when the daemon runs on the rig.

Log times are the daemon's wall clock in nanoseconds, taken when the tap sees the message,
under one lock with the log call itself: a recording's messages are in the order of their
log times, which never go backwards (a clock step back is held at the last time).
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Mapping, Sequence
from typing import Any

import foxglove
from foxglove.channels import CompressedImageChannel, FrameTransformsChannel, ImageAnnotationsChannel, LogChannel
from foxglove.messages import (
    CircleAnnotation,
    Color,
    CompressedImage,
    FrameTransform,
    FrameTransforms,
    ImageAnnotations,
    Log,
    LogLevel,
    Point2,
    PointsAnnotation,
    PointsAnnotationType,
    Quaternion,
    Timestamp,
    Vector3,
)

from noviced.bus.server import CommandRecord, Publication

log = logging.getLogger(__name__)

SIDES = ("left", "right")
STATE_PREFIX = "state/"
JOB_PREFIX = "job/"
COMMANDS_TOPIC = "/commands"
JOBS_TOPIC = "/jobs"
TF_TOPIC = "/tf"
LOG_TOPIC = "/log"
TRUTH_TOPIC = "/rig/truth"
ODOM_FRAME, BASE_FRAME = "odom", "base_link"
ARM_FRAMES = ("arm_waist", "arm_upper", "arm_forearm", "arm_hand")

_MAGENTA = Color(r=1.0, g=0.0, b=1.0, a=1.0)
_CYAN = Color(r=0.0, g=1.0, b=1.0, a=1.0)
_BLUE = Color(r=0.0, g=0.25, b=1.0, a=1.0)
_LOG_LEVELS = ((logging.ERROR, LogLevel.Error), (logging.WARNING, LogLevel.Warning), (logging.INFO, LogLevel.Info))


def camera_topic(side: str) -> str:
    return f"/camera/{side}"


def annotations_topic(side: str) -> str:
    return f"/camera/{side}/annotations"


def _stamp(ns: int) -> Timestamp:
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _about_z(rad: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(rad / 2.0), w=math.cos(rad / 2.0))


def _about_y(rad: float) -> Quaternion:
    return Quaternion(x=0.0, y=math.sin(rad / 2.0), z=0.0, w=math.cos(rad / 2.0))


def _metres(x_mm: float, y_mm: float = 0.0, z_mm: float = 0.0) -> Vector3:
    return Vector3(x=x_mm / 1000.0, y=y_mm / 1000.0, z=z_mm / 1000.0)


def arm_transforms(joints_deg: Sequence[float], mount_mm: Sequence[float], links_mm: Sequence[float],
                   stamp: Timestamp) -> list[FrameTransform]:
    """The arm's links as frames: the waist turns about the platform's z at the mount; the
    upper arm, forearm and hand each pitch about their y, x along the link (the CRS angles:
    shoulder from the horizontal, elbow and wrist pitch relative to the link before)."""
    waist, shoulder, elbow, pitch = (math.radians(float(v)) for v in joints_deg[:4])
    upper_mm, forearm_mm, hand_mm = (float(v) for v in links_mm)
    parents = (BASE_FRAME, *ARM_FRAMES[:-1])
    offsets = (_metres(*mount_mm), _metres(0.0), _metres(upper_mm), _metres(forearm_mm))
    # A positive rotation about y tilts x down; the CRS angles raise it.
    rotations = (_about_z(waist), _about_y(-shoulder), _about_y(-elbow), _about_y(-pitch))
    frames = [FrameTransform(timestamp=stamp, parent_frame_id=parent, child_frame_id=child, translation=offset,
                             rotation=rotation)
              for parent, child, offset, rotation in zip(parents, ARM_FRAMES, offsets, rotations)]
    frames.append(FrameTransform(timestamp=stamp, parent_frame_id=ARM_FRAMES[-1], child_frame_id="gripper",
                                 translation=_metres(hand_mm), rotation=Quaternion(w=1.0)))
    return frames


def image_annotations(features: Mapping[str, Any], stamp: Timestamp) -> ImageAnnotations:
    """One camera's G, T and edge line (``state/vision``'s entry for that side) as annotations
    in the image's pixels (OpenCV convention, as the features are)."""
    circles, points = [], []
    target = features.get("target")
    if target is not None:
        circles.append(CircleAnnotation(timestamp=stamp, position=Point2(x=target[0], y=target[1]), diameter=10.0,
                                        thickness=1.5, outline_color=_CYAN))
    gripper = features.get("gripper")
    if gripper is not None:
        u, v = gripper
        for du, dv in ((5.0, 0.0), (0.0, 5.0)):
            points.append(PointsAnnotation(timestamp=stamp, type=PointsAnnotationType.LineList,
                                           points=[Point2(x=u - du, y=v - dv), Point2(x=u + du, y=v + dv)],
                                           outline_color=_MAGENTA, thickness=1.5))
    edge_y, slope, width = features.get("edge_y"), features.get("edge_slope"), features.get("width")
    if edge_y is not None and width:
        mx = (float(width) - 1.0) / 2.0
        s = float(slope) if slope is not None else 0.0
        points.append(PointsAnnotation(timestamp=stamp, type=PointsAnnotationType.LineStrip,
                                       points=[Point2(x=0.0, y=edge_y - s * mx),
                                               Point2(x=float(width) - 1.0, y=edge_y + s * (float(width) - 1.0 - mx))],
                                       outline_color=_BLUE, thickness=1.5))
    return ImageAnnotations(circles=circles, points=points)


class ViewChannels:
    """The channels of one daemon on a context of their own (``context``, for sinks to attach
    to). ``publication`` and ``command`` are the bus taps; ``truth`` takes the rig's truth;
    ``log_handler`` is a ``logging.Handler`` feeding ``/log``. Thread-safe: the taps run on
    the publishers' threads."""

    def __init__(self, arm_mount_mm: Sequence[float] = (200.0, 0.0, 300.0),
                 arm_links_mm: Sequence[float] = (254.0, 254.0, 160.0), *, truth: bool = False) -> None:
        self.context = foxglove.Context()
        self.arm_mount_mm = tuple(float(v) for v in arm_mount_mm)
        self.arm_links_mm = tuple(float(v) for v in arm_links_mm)
        self._lock = threading.RLock()  # the channels, and each log call with its time
        self._last_ns = 0
        self._json: dict[str, foxglove.Channel] = {}
        ctx = self.context
        self._images = {side: CompressedImageChannel(camera_topic(side), context=ctx) for side in SIDES}
        self._annotations = {side: ImageAnnotationsChannel(annotations_topic(side), context=ctx) for side in SIDES}
        self._tf = FrameTransformsChannel(TF_TOPIC, context=ctx)
        self._log = LogChannel(LOG_TOPIC, context=ctx)
        for topic in (COMMANDS_TOPIC, JOBS_TOPIC, *((TRUTH_TOPIC,) if truth else ())):
            self._json_channel(topic)
        self.log_handler = _LogHandler(self)

    # -- the taps -------------------------------------------------------------------------
    def publication(self, pub: Publication) -> None:
        with self._lock:
            self._publication(pub, self._now())

    def _publication(self, pub: Publication, now: int) -> None:
        suffix = pub.suffix
        if suffix.startswith("camera/") and suffix[len("camera/"):] in SIDES:
            side = suffix[len("camera/"):]
            self._images[side].log(CompressedImage(timestamp=_stamp(now), frame_id=f"camera_{side}", data=pub.payload,
                                                   format="jpeg"), log_time=now)
        elif suffix.startswith(STATE_PREFIX):
            topic = "/" + suffix
            self._json_channel(topic).log(pub.payload, log_time=now)
            if isinstance(pub.obj, Mapping):
                self._derived(suffix[len(STATE_PREFIX):], pub.obj, now)
        elif suffix.startswith(JOB_PREFIX):
            self._json_channel(JOBS_TOPIC).log(pub.payload, log_time=now)

    def command(self, record: CommandRecord) -> None:
        try:
            args: Any = json.loads(record.payload) if record.payload.strip() else {}
        except (UnicodeDecodeError, ValueError, RecursionError):
            args = None  # kept as text below: the record shows what arrived
        entry = {"verb": record.verb, "args": args, "payload": record.payload.decode("utf-8", "replace")[:4096],
                 "caller": dict(record.caller), "reply": dict(record.reply), "received": record.received,
                 "answered": record.answered}
        data = json.dumps(entry, default=str).encode()
        with self._lock:
            self._json_channel(COMMANDS_TOPIC).log(data, log_time=self._now())

    def truth(self, truth: Mapping[str, Any]) -> None:
        data = json.dumps(truth, default=_plain).encode()
        with self._lock:
            self._json_channel(TRUTH_TOPIC).log(data, log_time=self._now())

    def log_record(self, record: logging.LogRecord, message: str) -> None:
        level = next((lv for threshold, lv in _LOG_LEVELS if record.levelno >= threshold), LogLevel.Debug)
        with self._lock:
            now = self._now()
            self._log.log(Log(timestamp=_stamp(now), level=level, message=message, name=record.name,
                              file=record.pathname, line=record.lineno), log_time=now)

    def topics(self) -> list[str]:
        """Every topic this context has a channel for."""
        with self._lock:
            json_topics = list(self._json)
        return sorted({*json_topics, *(camera_topic(s) for s in SIDES), *(annotations_topic(s) for s in SIDES),
                       TF_TOPIC, LOG_TOPIC})

    # -- internals ------------------------------------------------------------------------
    def _now(self) -> int:
        """The log time for the next message (under the lock): now, or just after the last."""
        self._last_ns = max(time.time_ns(), self._last_ns + 1)
        return self._last_ns

    def _derived(self, topic: str, state: Mapping[str, Any], now: int) -> None:
        stamp = _stamp(now)
        if topic == "vision":
            for side in SIDES:
                features = state.get(side)
                if isinstance(features, Mapping):
                    self._annotations[side].log(image_annotations(features, stamp), log_time=now)
        elif topic == "pose" and state.get("x_mm") is not None:
            base = FrameTransform(timestamp=stamp, parent_frame_id=ODOM_FRAME, child_frame_id=BASE_FRAME,
                                  translation=_metres(state["x_mm"], state["y_mm"]),
                                  rotation=_about_z(math.radians(state["heading_deg"])))
            self._tf.log(FrameTransforms(transforms=[base]), log_time=now)
        elif topic == "arm":
            joints = state.get("actual_deg") or state.get("commanded_deg")
            if joints is not None and len(joints) >= 4:
                frames = arm_transforms(joints, self.arm_mount_mm, self.arm_links_mm, stamp)
                self._tf.log(FrameTransforms(transforms=frames), log_time=now)

    def _json_channel(self, topic: str) -> foxglove.Channel:
        with self._lock:
            channel = self._json.get(topic)
            if channel is None:
                channel = foxglove.Channel(topic, message_encoding="json", context=self.context)
                self._json[topic] = channel
            return channel


def _plain(value: Any) -> Any:
    """numpy scalars (the rig's truth carries some) as Python numbers."""
    item = getattr(value, "item", None)
    return item() if callable(item) else str(value)


class _LogHandler(logging.Handler):
    """The daemon's log records on ``/log`` (INFO and above unless its level is set lower).
    Records the view's own modules log are left out: a failing sink must not feed itself."""

    def __init__(self, channels: ViewChannels) -> None:
        super().__init__(logging.INFO)
        self._channels = channels
        self._inside = threading.local()

    def emit(self, record: logging.LogRecord) -> None:
        if record.name.startswith("noviced.view") or getattr(self._inside, "active", False):
            return
        self._inside.active = True
        try:
            self._channels.log_record(record, record.getMessage())
        except Exception:  # noqa: BLE001 - logging must never raise into the caller
            self.handleError(record)
        finally:
            self._inside.active = False

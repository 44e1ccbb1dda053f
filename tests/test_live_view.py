"""The live view, judged by a WebSocket client written against the published Foxglove
WebSocket protocol (``foxglove.websocket.v1``: JSON ops ``serverInfo``, ``advertise``,
``advertiseServices``, ``subscribe``; binary Message Data 0x01, Service Call Request 0x02,
Service Call Response 0x03; JSON ``serviceCallFailure``), not against the server's code:
``noviced --sim`` with ``live.enabled`` and authentication on advertises its channels, sends
a camera frame with its annotations and the transforms, stops the platform (by rig truth)
on a commander's ``stop``, and refuses an observer's."""

from __future__ import annotations

import json
import math
import struct
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from websockets.sync.client import ClientConnection, connect

import harness
from harness import RigClient
from harness.daemon import auth_config
from noviced.bus import Client
from noviced.view import replay

pytestmark = pytest.mark.hil

ROBOT = "livetest"
USERS = {"op": ("commander", "op-secret"), "viewer": ("observer", "viewer-secret")}
WAIT_S = 30.0


class FoxgloveClient:
    """The client side of the protocol, as a viewer implements it."""

    def __init__(self, url: str) -> None:
        # The published spec's subprotocol, and the name the foxglove SDK's server (0.30)
        # accepts for the same protocol; the Foxglove app offers both.
        self.ws: ClientConnection = connect(url, subprotocols=["foxglove.websocket.v1", "foxglove.sdk.v1"],
                                            open_timeout=10, max_size=None)
        self.server_info: dict[str, Any] = {}
        self.channels: dict[str, dict[str, Any]] = {}  # by topic
        self.services: dict[str, dict[str, Any]] = {}  # by name
        self.data: dict[int, list[bytes]] = {}  # payloads by subscription id
        self.responses: dict[int, bytes] = {}  # by call id
        self.failures: dict[int, str] = {}  # by call id

    def close(self) -> None:
        self.ws.close()

    def pump(self, until: Any, timeout_s: float = WAIT_S) -> None:
        deadline = time.monotonic() + timeout_s
        while not until():
            left = deadline - time.monotonic()
            assert left > 0, (sorted(self.channels), sorted(self.services), {k: len(v) for k, v in self.data.items()})
            try:
                message = self.ws.recv(timeout=left)
            except TimeoutError:
                continue
            if isinstance(message, str):
                self._text(json.loads(message))
            else:
                self._binary(message)

    def _text(self, message: dict[str, Any]) -> None:
        op = message["op"]
        if op == "serverInfo":
            self.server_info = message
        elif op == "advertise":
            self.channels.update({c["topic"]: c for c in message["channels"]})
        elif op == "advertiseServices":
            self.services.update({s["name"]: s for s in message["services"]})
        elif op == "serviceCallFailure":
            self.failures[message["callId"]] = message["message"]

    def _binary(self, message: bytes) -> None:
        opcode = message[0]
        if opcode == 0x01:
            subscription, _receive_ns = struct.unpack_from("<IQ", message, 1)
            self.data.setdefault(subscription, []).append(message[13:])
        elif opcode == 0x03:
            _service, call, length = struct.unpack_from("<III", message, 1)
            self.responses[call] = message[13 + length:]

    def subscribe(self, topics: dict[int, str]) -> None:
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": sid, "channelId": self.channels[topic]["id"]} for sid, topic in topics.items()]}))

    def call(self, service: str, call_id: int, request: dict[str, Any]) -> None:
        encoding = b"json"
        self.ws.send(struct.pack("<BIII", 0x02, self.services[service]["id"], call_id, len(encoding)) + encoding
                     + json.dumps(request).encode())

    def answer(self, call_id: int) -> tuple[dict[str, Any] | None, str | None]:
        self.pump(lambda: call_id in self.responses or call_id in self.failures)
        response = self.responses.get(call_id)
        return (json.loads(response) if response is not None else None), self.failures.get(call_id)


@pytest.fixture
def live_daemon(tmp_path: Path) -> Iterator[tuple[harness.DaemonProcess, Client, Client]]:
    extra = "[live]\nenabled = true\nport = 0\n" + auth_config(tmp_path, USERS)
    daemon = harness.DaemonProcess(tmp_path, robot=ROBOT, config_text=extra, args=("--sim", "--time-scale", "2"))
    clients: list[Client] = []
    try:
        daemon.wait_ready()
        for name in USERS:
            clients.append(Client(ROBOT, connect=daemon.endpoint, user=name, password=USERS[name][1]))
        yield daemon, clients[0], clients[1]
    finally:
        for client in clients:
            client.close()
        daemon.close()


def test_the_live_view_shows_the_robot_and_its_services_obey_the_roles(live_daemon):
    daemon, operator, _viewer = live_daemon
    status = operator.call("status")
    assert status["live"]["serving"], status["live"]
    rig = RigClient(status["rig"]["control"])
    viewer = FoxgloveClient(status["live"]["url"])
    try:
        expected = {"/camera/left", "/camera/right", "/camera/left/annotations", "/camera/right/annotations", "/tf",
                    "/state/pose", "/state/arm", "/state/vision", "/state/job", "/state/health", "/log"}
        viewer.pump(lambda: expected <= set(viewer.channels) and {"stop", "reset", "dock", "status"}
                    <= set(viewer.services))
        assert "services" in viewer.server_info["capabilities"], viewer.server_info
        assert viewer.channels["/camera/left"]["schemaName"] == "foxglove.CompressedImage"
        assert viewer.channels["/camera/left/annotations"]["schemaName"] == "foxglove.ImageAnnotations"
        assert viewer.channels["/tf"]["schemaName"] == "foxglove.FrameTransforms"

        # A camera frame, its annotations and the transforms arrive.
        viewer.subscribe({1: "/camera/left", 2: "/camera/left/annotations", 3: "/tf", 4: "/state/job"})
        viewer.pump(lambda: all(viewer.data.get(sid) for sid in (1, 2, 3, 4)))
        frame = cv2.imdecode(np.frombuffer(replay.image_data(viewer.data[1][0]), np.uint8), cv2.IMREAD_COLOR)
        assert frame is not None and frame.shape[:2] == (240, 256)
        # The parked arm's gripper is out of view; the target is in it: a circle (field 1).
        viewer.pump(lambda: any(number == 1 for payload in viewer.data[2]
                                for number, _ in replay.protobuf_fields(payload)))
        def child_frames() -> set[str]:
            return {child.decode() for payload in viewer.data[3] for _, transform in replay.protobuf_fields(payload)
                    for number, child in replay.protobuf_fields(transform) if number == 3}
        viewer.pump(lambda: {"base_link", "arm_upper", "gripper"} <= child_frames())
        assert json.loads(viewer.data[4][-1])["estopped"] is False

        # An observer's stop is refused, and nothing changes. (Backwards, away from the table:
        # 2 m at 200 mm/s is 5 s of wall time at time scale 2.)
        start = rig.truth()["platform"]["pose"]
        moving = operator.call("move", {"mm": -2000}, wait=False)
        assert moving["ok"], moving
        viewer.call("stop", 11, {"user": "viewer", "password": USERS["viewer"][1]})
        response, failure = viewer.answer(11)
        assert response is None and failure and "refused" in failure, (response, failure)
        time.sleep(0.3)
        assert rig.truth()["platform"]["moving"], "the observer's stop stopped the platform"
        # A call with no credentials is refused too (authentication is on).
        viewer.call("status", 12, {})
        assert viewer.answer(12)[1] and "refused" in viewer.answer(12)[1]

        # The commander's stop stops it, by rig truth, short of the 2 m it was sent.
        viewer.call("stop", 13, {"user": "op", "password": USERS["op"][1]})
        response, failure = viewer.answer(13)
        assert failure is None and response is not None and response["ok"], (response, failure)
        deadline = time.monotonic() + 5
        while rig.truth()["platform"]["moving"]:
            assert time.monotonic() < deadline, "still moving after stop"
            time.sleep(0.05)
        end = rig.truth()["platform"]["pose"]
        assert 0.0 < math.hypot(end["x_mm"] - start["x_mm"], end["y_mm"] - start["y_mm"]) < 1800.0, (start, end)
        assert operator.call("status")["estopped"] is True
        viewer.call("reset", 14, {"user": "op", "password": USERS["op"][1]})
        assert viewer.answer(14)[0]["ok"]
        assert operator.call("status")["estopped"] is False
    finally:
        viewer.close()
    assert daemon.stop() == 0, daemon.log_text()

"""The rig's control interface over HTTP/JSON on 127.0.0.1, and a small client for it.

Tests and benchmarks in another process use it to read ground truth and to
inject faults and perturbations; the daemon never does. Every endpoint is
listed in docs/simrig.md, but for ``GET /wire``: when (``time.monotonic()``,
comparable with a benchmark's own) the emulators received the recent Labmate
STOP frames and CRS Plus halts, and whether the platform and the arm move now;
cheap to poll, unlike ``/truth``. Requests are JSON objects; replies are
``{"ok": true, "result": ...}`` or ``{"ok": false, "error": "..."}`` with a 4xx
status naming what was wrong.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from simrig.models import BaseModel
from simrig.rig import Rig, RigError
from simrig.scene import CalibrationBoard, Scene, SceneError

log = logging.getLogger(__name__)


def _routes(rig: Rig) -> dict[str, Callable[..., Any]]:
    def scene(seed: int | None = None) -> dict[str, Any]:
        new = Scene.from_seed(int(seed)) if seed is not None else Scene()
        rig.reset_scene(new)
        return new.to_dict()

    def wire() -> dict[str, Any]:
        # Cheap enough to poll (no rendering, unlike /truth): when the emulators received
        # the recent stop commands, whether the devices are moving right now, and where the
        # platform truly is (a pose read just before a command, to judge what follows it).
        x, y, heading = rig.base.true_pose()
        return {"now_s": time.monotonic(), "clock": "CLOCK_MONOTONIC",
                "labmate": rig.emulators["labmate"].wire_receipts(),
                "crsplus": rig.emulators["crsplus"].wire_receipts(),
                "platform_moving": BaseModel.moving(rig.base), "arm_moving": rig.arm.moving(),
                "platform_pose": {"x_mm": x, "y_mm": y, "heading_deg": math.degrees(heading)}}

    def hold_board(columns: int = 7, rows: int = 6, square_mm: float = 30.0) -> dict[str, Any]:
        board = CalibrationBoard(columns=int(columns), rows=int(rows), square_mm=float(square_mm))
        rig.hold_board(board)
        return {"pattern_size": list(board.pattern_size), "corners_gripper_mm": board.corners_gripper_mm()}

    return {
        "GET /info": rig.info,
        "GET /truth": rig.truth,
        "GET /scene": lambda: rig.scene.to_dict(),
        "GET /wire": wire,
        "POST /scene": scene,
        "POST /fault/line": rig.set_line_faults,
        "POST /fault/unplug": rig.unplug,
        "POST /fault/replug": rig.replug,
        "POST /fault/camera/freeze": rig.freeze_camera,
        "POST /fault/camera/disconnect": rig.disconnect_camera,
        "POST /fault/camera/reconnect": rig.reconnect_camera,
        "POST /perturb/camera/rotate": rig.rotate_camera,
        "POST /perturb/camera/fov": rig.set_camera_fov,
        "POST /perturb/camera/move": rig.move_camera,
        "POST /perturb/camera/reset": rig.reset_cameras,
        "POST /perturb/arm-segment": rig.set_arm_segment,
        "POST /perturb/target": rig.move_target,
        "POST /perturb/robot": rig.move_robot,
        "POST /board/hold": hold_board,
        "POST /board/drop": rig.drop_board,
        "GET /collisions": rig.collisions,
        "POST /collisions/clear": rig.clear_collisions,
    }


class ControlServer:
    """Serves one rig's control surface on 127.0.0.1."""

    def __init__(self, rig: Rig, port: int = 0) -> None:
        self.rig = rig
        routes = _routes(rig)

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, fmt: str, *args: Any) -> None:
                log.debug("control: " + fmt, *args)

            def _reply(self, status: int, body: dict[str, Any]) -> None:
                data = json.dumps(body, default=float).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def _handle(self, method: str) -> None:
                route = routes.get(f"{method} {self.path.split('?')[0]}")
                if route is None:
                    self._reply(404, {"ok": False, "error": f"no endpoint {method} {self.path}"})
                    return
                try:
                    length = int(self.headers.get("Content-Length") or 0)
                    raw = self.rfile.read(length) if length else b""
                    args = json.loads(raw) if raw.strip() else {}
                    if not isinstance(args, dict):
                        raise ValueError("the request body must be a JSON object")  # noqa: TRY004 - handled below: a 400 reply
                except (ValueError, UnicodeDecodeError) as exc:
                    self._reply(400, {"ok": False, "error": f"bad request body: {exc}"})
                    return
                try:
                    result = route(**args)
                except TypeError as exc:
                    self._reply(400, {"ok": False, "error": f"bad arguments: {exc}"})
                except (RigError, SceneError, ValueError) as exc:
                    self._reply(400, {"ok": False, "error": str(exc)})
                except Exception as exc:  # reported to the caller, logged here
                    log.exception("control request %s failed", self.path)
                    self._reply(500, {"ok": False, "error": f"{type(exc).__name__}: {exc}"})
                else:
                    self._reply(200, {"ok": True, "result": result})

            def do_GET(self) -> None:  # http.server's naming
                self._handle("GET")

            def do_POST(self) -> None:
                self._handle("POST")

        self._server = ThreadingHTTPServer(("127.0.0.1", port), Handler)
        self._server.daemon_threads = True
        self._thread = threading.Thread(target=self._server.serve_forever, name="simrig-control", daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self._server.server_address[1]}"

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(timeout=5)


class ControlClient:
    """Talks to a ControlServer (e.g. one started by ``novice-rig``)."""

    def __init__(self, url: str, timeout: float = 10.0) -> None:
        self.url = url.rstrip("/")
        self.timeout = timeout

    def request(self, method: str, path: str, **args: Any) -> Any:
        data = json.dumps(args).encode() if method == "POST" else None
        req = urllib.request.Request(f"{self.url}{path}", data=data, method=method,
                                     headers={"Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as resp:
                body = json.loads(resp.read())
        except urllib.error.HTTPError as exc:
            body = json.loads(exc.read() or b"{}")
            raise RigError(body.get("error", str(exc))) from None
        return body["result"]

    def truth(self) -> dict[str, Any]:
        return self.request("GET", "/truth")

    def post(self, path: str, **args: Any) -> Any:
        return self.request("POST", path, **args)

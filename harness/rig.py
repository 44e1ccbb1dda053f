"""The rig as a child process (``novice-rig``, which prints its devices as one JSON line) and
its control interface read over plain HTTP (so nothing here imports simrig or PyBullet)."""

from __future__ import annotations

import json
import logging
import os
import select
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Mapping
from typing import Any, Self

from harness.errors import HarnessError

log = logging.getLogger(__name__)


class RigProcess:
    """``novice-rig ARGS`` as a child process in its own session, stopped with SIGTERM.

    The rig's standard input is a pipe only this process writes (``--until-stdin-closes``):
    when this process dies, however it dies, the pipe closes and the rig stops, PTYs and
    temporary directory removed.

    ``info`` is the rig's JSON line: the PTY paths of the Labmate and the CRS Plus, the
    cameras' stream URLs, the control interface's URL and the rig's pid."""

    def __init__(self, args: list[str], start_timeout_s: float = 60.0) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "simrig.cli", "--until-stdin-closes", *args],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                     start_new_session=True)
        self.info = self._read_info(start_timeout_s)

    def _read_info(self, timeout_s: float) -> dict[str, Any]:
        assert self.proc.stdout is not None
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            ready, _, _ = select.select([self.proc.stdout], [], [], 0.5)
            if ready:
                line = self.proc.stdout.readline()
                if not line:
                    break
                if line.startswith("{"):
                    info: dict[str, Any] = json.loads(line)
                    return info
            elif self.proc.poll() is not None:
                break
        self.close()
        raise HarnessError("novice-rig did not start (see its messages above)")

    def client(self) -> RigClient:
        return RigClient(self.info["control"])

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        for pipe in (self.proc.stdin, self.proc.stdout):
            if pipe is not None:
                pipe.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def device_config(info: Mapping[str, Any]) -> str:
    """The ``[devices.*]`` tables (TOML) that reach a running rig's devices (its info line)."""
    from harness.toml import to_toml
    from noviced.robot import rig_sections

    return to_toml({"devices": rig_sections(info)})


class RigClient:
    """The rig's HTTP control interface: its ground truth (``truth()``), the scene, and the
    perturbations it offers (``post``). The controller never sees it; tests, benchmarks and
    the demo judge by it."""

    def __init__(self, url: str, timeout_s: float = 10.0) -> None:
        self.url = url.rstrip("/")
        self.timeout_s = timeout_s

    def get(self, path: str) -> Any:
        return self._request(urllib.request.Request(f"{self.url}{path}"))

    def post(self, path: str, **args: Any) -> Any:
        return self._request(urllib.request.Request(f"{self.url}{path}", data=json.dumps(args).encode(),
                                                    method="POST", headers={"Content-Type": "application/json"}))

    def _request(self, request: urllib.request.Request) -> Any:
        """The ``result`` of a reply ``{"ok": true, "result": ...}``; :class:`HarnessError`
        with the rig's reason for anything else (``{"ok": false, "error": ...}``, 4xx/5xx)."""
        try:
            with urllib.request.urlopen(request, timeout=self.timeout_s) as reply:
                body = json.loads(reply.read())
        except urllib.error.HTTPError as exc:
            body = json.loads(exc.read() or b"{}")
        if body.get("ok") is not True:
            raise HarnessError(f"rig {request.get_method()} {request.full_url}: {body.get('error', body)}")
        return body["result"]

    def truth(self) -> dict[str, Any]:
        truth: dict[str, Any] = self.get("/truth")
        return truth

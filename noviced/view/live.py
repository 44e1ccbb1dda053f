"""The live view: the daemon's Foxglove channels served over the Foxglove WebSocket protocol
(the foxglove SDK's server), with the command table's verbs as Foxglove services.

A service call goes to the daemon the way any client's command does: over Zenoh, through
the daemon's own endpoint, as a command with its arguments. So it gets the same validation,
the same job runner, the same command record, and, with ``auth.enabled``, the same
authentication and roles: the request names ``user`` and ``password`` beside the verb's
arguments, the router checks them, and an observer's call to anything but ``status`` is
refused by Zenoh's access control exactly as on the bus. A job verb (``dock``) is answered at
once with its job record; its progress is on ``/jobs``. A failed command is a service call
failure whose message is the error's code and text.

The WebSocket protocol itself has no authentication: whoever reaches the port sees the
channels. So the server binds loopback unless ``live.host`` says otherwise, and a
non-loopback host is refused while ``auth.enabled`` is on and logged as a warning when off.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Sequence
from typing import Any

import foxglove
from foxglove.websocket import Capability, Service, ServiceRequest, ServiceSchema, WebSocketServer

from noviced.bus import BusError, BusUnavailable, Client
from noviced.view import ViewError
from noviced.view.channels import ViewChannels

log = logging.getLogger(__name__)

CALL_TIMEOUT_S = 30.0  # an inline verb answers at once, a job verb with its record
_CREDENTIALS = ("user", "password")


class LiveServer:
    """Serves ``channels`` on ``host:port`` (``port`` 0: any free one; ``port`` says which
    after ``start()``) with ``verbs`` as services that reach robot ``robot`` at ``endpoint``."""

    def __init__(self, channels: ViewChannels, *, robot: str, endpoint: str, verbs: Sequence[str],
                 host: str = "127.0.0.1", port: int = 8765, auth: bool = False, name: str = "noviced") -> None:
        self.channels = channels
        self.robot = robot
        self.endpoint = endpoint
        self.verbs = tuple(verbs)
        self.host = host
        self.port = port
        self.auth = auth
        self.name = name
        self._server: WebSocketServer | None = None
        self._clients: dict[tuple[str | None, str | None], Client] = {}
        self._lock = threading.Lock()
        self.calls = 0
        self.refused = 0

    def start(self) -> None:
        services = [Service(name=verb, schema=ServiceSchema(name=f"novice.{verb}"), handler=self._handler(verb))
                    for verb in self.verbs]
        try:
            self._server = foxglove.start_server(
                name=self.name, host=self.host, port=self.port, capabilities=[Capability.Services],
                supported_encodings=["json"], services=services, context=self.channels.context)
        except Exception as exc:
            raise ViewError(f"live view on {self.host}:{self.port}: {exc}") from exc
        self.port = self._server.port
        log.info("live view (Foxglove WebSocket) on ws://%s:%d, %d services", self.host, self.port, len(services))

    def close(self) -> None:
        if self._server is not None:
            self._server.stop()
            self._server = None
        with self._lock:
            clients, self._clients = list(self._clients.values()), {}
        for client in clients:
            client.close()

    def status(self) -> dict[str, Any]:
        return {"serving": self._server is not None, "url": f"ws://{self.host}:{self.port}", "calls": self.calls,
                "refused": self.refused}

    # -- services -------------------------------------------------------------------------
    def _handler(self, verb: str) -> Any:
        def handle(request: ServiceRequest) -> bytes:
            return self._call(verb, request)
        return handle

    def _call(self, verb: str, request: ServiceRequest) -> bytes:
        self.calls += 1
        try:
            args = json.loads(request.payload) if request.payload.strip() else {}
        except (UnicodeDecodeError, ValueError, RecursionError) as exc:
            raise ValueError(f"bad_payload: the request is not JSON: {exc}") from None
        if not isinstance(args, dict):
            raise TypeError(f"bad_payload: the request must be a JSON object, got {type(args).__name__}")
        user, password = (args.pop(key, None) for key in _CREDENTIALS)
        if self.auth and (not isinstance(user, str) or not isinstance(password, str)):
            self.refused += 1
            raise PermissionError("refused: this daemon authenticates (auth.enabled): give \"user\" and "
                                  "\"password\" in the request")
        try:
            client = self._client(user if self.auth else None, password if self.auth else None)
            reply = client.call(verb, args, timeout=CALL_TIMEOUT_S, wait=False,
                                caller={"via": "foxglove", "foxglove_client": request.client_id})
        except BusUnavailable as exc:
            self.refused += 1
            # Zenoh says the same for a refused user, a refused verb and a daemon that is gone.
            raise PermissionError(f"refused: {verb} was not answered for this user ({exc})") from None
        except BusError as exc:
            raise RuntimeError(f"{verb}: {exc}") from None
        if not reply.get("ok"):
            error = reply.get("error") or {}
            raise RuntimeError(f"{error.get('code', 'unknown')}: {error.get('message', '')}")
        return json.dumps(reply).encode()

    def _client(self, user: str | None, password: str | None) -> Client:
        """One Zenoh client session per user, kept: the router authenticates it once."""
        key = (user, password)
        with self._lock:
            client = self._clients.get(key)
        if client is not None:
            return client
        client = Client(self.robot, connect=self.endpoint, user=user, password=password)
        with self._lock:
            kept = self._clients.setdefault(key, client)
        if kept is not client:
            client.close()
        return kept

"""The client's side of the bus, what ``novice`` uses: ``Client`` (a client-mode session on
explicit endpoints, commands with their progress and final reply, the liveliness check) and
``Subscription`` (state streams through a ring channel drained by a thread of its own)."""

from __future__ import annotations

import getpass
import json
import logging
import os
import socket
import threading
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Self

import zenoh

from noviced.bus.session import (
    _CHUNK,
    DEFAULT_ENDPOINT,
    DEFAULT_ROBOT,
    JSON,
    BusAuth,
    BusClosed,
    BusConfigError,
    BusError,
    BusProtocolError,
    BusTimeout,
    BusTls,
    BusUnavailable,
    CommandError,
    _check_suffix,
    _dumps,
    _open,
    key_prefix,
    zenoh_config,
)

log = logging.getLogger(__name__)


class Subscription:
    """One subscription of a :class:`Client`: a ring channel of ``capacity`` samples (a slow
    callback loses the oldest, never blocks zenoh) drained by a thread of its own."""

    def __init__(
        self, client: Client, topic: str, callback: Callable[[str, Any], None], capacity: int,
        every_robot: bool = False,
    ) -> None:
        self.topic = topic
        self._client = client
        self._callback = callback
        prefix = "novice/*" if every_robot else client.prefix
        self._strip = len("novice/") if every_robot else len(client.prefix) + 1
        self._subscriber = client.session.declare_subscriber(
            f"{prefix}/{topic}", zenoh.handlers.RingChannel(capacity))
        # recv() on the handler, not the subscriber: undeclare() needs the subscriber while
        # recv() blocks ("Already borrowed" otherwise), and it ends that recv() with an error.
        self._receiver = self._subscriber.handler
        self._close_lock = threading.Lock()
        self._closed = False
        self._thread = threading.Thread(target=self._drain, name=f"bus-sub-{topic}")
        self._thread.start()

    def _drain(self) -> None:
        while True:
            try:
                sample = self._receiver.recv()
            except zenoh.ZError:
                return  # channel closed: undeclared, or the session closed
            try:
                topic = str(sample.key_expr)[self._strip:]
                raw = sample.payload.to_bytes()
                if str(sample.encoding).startswith(JSON):
                    value: Any = json.loads(raw)
                else:
                    value = raw
            except (ValueError, RecursionError) as exc:  # RecursionError: nested too deeply
                log.warning("dropped a sample on %s: %s", sample.key_expr, exc)
                continue
            try:
                self._callback(topic, value)
            except Exception:
                log.exception("subscription callback for %s raised", topic)

    def close(self) -> None:
        """Undeclare and wait for the draining thread. Idempotent; not from the callback."""
        if threading.current_thread() is self._thread:
            raise BusError("Subscription.close() called from its own callback")
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._subscriber.undeclare()
            except zenoh.ZError:
                pass  # the session already closed, which also ended the channel
        self._thread.join()
        self._client._forget(self)


class Client:
    """What ``novice`` uses: a client-mode session on explicit endpoints (no discovery).

    Opening fails at once with :class:`BusUnavailable` when nothing listens there — and, as
    zenoh reports it the same way, when the credentials are wrong or missing.
    """

    def __init__(
        self,
        robot: str = DEFAULT_ROBOT,
        *,
        connect: str | Sequence[str] = DEFAULT_ENDPOINT,
        user: str | None = None,
        password: str | None = None,
        tls_root_ca: str | None = None,
        allow_plain_remote: bool = False,
    ) -> None:
        self.robot = robot
        self.prefix = key_prefix(robot)
        auth = BusAuth(user=user, password=password) if user is not None else None
        if user is None and password is not None:
            raise BusConfigError("a password needs a user")
        config = zenoh_config("client", (), connect, auth, robot=robot,
                              tls=BusTls(root_ca=tls_root_ca) if tls_root_ca else None,
                              allow_plain_remote=allow_plain_remote)
        what = f"client, connect={connect}" + (f", user {user!r}" if user else "")
        try:
            self.session = _open(config, what)
        except BusUnavailable as exc:
            hint = " (or the credentials were refused)" if user else ""
            raise BusUnavailable(f"{exc}{hint}") from exc.__cause__
        self._lock = threading.Lock()
        self._subscriptions: list[Subscription] = []
        self._closed = False
        # Who calls, attached to every command for the daemon's command record (a claim: the
        # router authenticated the session's user, if auth is on, not this attachment).
        self._caller = {"user": user if user is not None else _login_name(), "host": socket.gethostname(),
                        "pid": os.getpid()}

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def call(
        self,
        verb: str,
        args: Mapping[str, Any] | None = None,
        timeout: float = 10.0,
        on_progress: Callable[[dict], None] | None = None,
        *,
        check: bool = False,
        raw: bytes | None = None,
        wait: bool = True,
        caller: Mapping[str, Any] | None = None,
        robot: str | None = None,
    ) -> dict:
        """Run a command and return its final reply (``{"ok": true, ...}`` or the error dict).

        ``timeout`` bounds the whole call, progress included: give long jobs a long one.
        ``on_progress`` gets each progress reply on this thread, in order. ``check=True``
        raises the daemon's error as :class:`CommandError` instead of returning it.
        ``raw``: send these bytes as the payload instead of ``args`` (tools probing the
        daemon with malformed commands). ``wait=False``: a job is answered at once with its
        record (``{"job": ..., "key": "novice/<robot>/job/<id>"}``), not its outcome.
        ``caller``: more about who calls, added to the attachment the command record keeps.
        ``robot``: another robot's daemon on the same network than this client's.
        Raises :class:`BusUnavailable` when no daemon answers (not running, or this user may
        not use the verb), :class:`BusTimeout`, :class:`BusProtocolError`.
        """
        if self._closed:
            raise BusClosed("client is closed")
        if not isinstance(verb, str) or not _CHUNK.fullmatch(verb):
            raise BusConfigError(f"verb {verb!r}: use letters, digits, '_', '.', '-'")
        key = f"{self.prefix if robot is None else key_prefix(robot)}/cmd/{verb}"
        payload = _dumps(dict(args or {})) if raw is None else bytes(raw)
        final: dict | None = None
        finals = progress = 0
        # Wait for a job's outcome, with its progress on the way; consolidation NONE, as a
        # query asking for progress must: the default keeps one reply per key (measured).
        attachment = _dumps({**self._caller, **(caller or {})})
        replies = self.session.get(
            zenoh.Selector(key, "wait;progress" if wait else ""), payload=payload, encoding=JSON, timeout=timeout,
            consolidation=zenoh.ConsolidationMode.NONE, attachment=attachment)
        for reply in replies:
            message = self._decode(reply, key, timeout, progress)
            if message.get("progress") is True:
                progress += 1
                if on_progress is not None and final is None:
                    on_progress(message)
            else:
                finals += 1
                final = message
        if final is None:
            if progress:
                raise BusProtocolError(
                    f"{key}: {progress} progress replies but no final one (daemon gone?)")
            raise BusUnavailable(
                f"no daemon answered {key} (not running, or not allowed for this user)")
        if finals > 1:
            log.warning("%s: %d final replies (two daemons for robot %r?); kept the last",
                        key, finals, self.robot)
        if check and not final.get("ok"):
            error = final.get("error") or {}
            raise CommandError(str(error.get("code", "unknown")), str(error.get("message", "")))
        return final

    @staticmethod
    def _decode(reply: zenoh.Reply, key: str, timeout: float, progress: int) -> dict:
        sample, error = reply.ok, reply.err
        payload = sample.payload if sample is not None else error.payload if error is not None else None
        raw = payload.to_bytes() if payload is not None else b""
        try:
            message = json.loads(raw)
        except (UnicodeDecodeError, ValueError, RecursionError):
            message = None
        if isinstance(message, dict) and isinstance(message.get("ok"), bool):
            return message
        if sample is None and raw == b"Timeout":
            # zenoh's own error reply when the query's timeout expires (zenoh/string).
            raise BusTimeout(f"{key}: no final reply within {timeout:g} s "
                             f"({progress} progress replies)")
        text = raw[:200].decode(errors="replace")
        if sample is None:
            raise BusError(f"{key}: zenoh error reply: {text}")
        raise BusProtocolError(f"{key}: reply outside the command envelope: {text!r}")

    def subscribe(
        self, topic: str, callback: Callable[[str, Any], None], *, capacity: int = 16, every_robot: bool = False
    ) -> Subscription:
        """Call ``callback(topic, value)`` for samples on ``novice/<robot>/<topic>``.

        ``topic`` may hold wildcards (``state/*``); the callback gets the concrete suffix and
        the decoded JSON (or bytes for other encodings), on the subscription's own thread.
        ``every_robot``: every robot's ``topic`` on the network (``novice/*/<topic>``); the
        callback's topic then starts with the robot's name (``r07/state/pose``).
        """
        _check_suffix(topic, wildcards=True)
        if capacity < 1:
            raise BusConfigError(f"subscription capacity {capacity}: must be at least 1")
        with self._lock:
            if self._closed:
                raise BusClosed("client is closed")
            subscription = Subscription(self, topic, callback, capacity, every_robot)
            self._subscriptions.append(subscription)
        return subscription

    def _forget(self, subscription: Subscription) -> None:
        with self._lock:
            if subscription in self._subscriptions:
                self._subscriptions.remove(subscription)

    def alive(self, timeout: float = 1.0) -> bool:
        """Whether the daemon's liveliness token ``novice/<robot>/alive`` is present."""
        if self._closed:
            raise BusClosed("client is closed")
        replies = self.session.liveliness().get(f"{self.prefix}/alive", timeout=timeout)
        return any(reply.ok is not None for reply in replies)

    def robots(self, timeout: float = 1.0) -> list[str]:
        """The robots whose daemons are alive on this network (their liveliness tokens
        ``novice/<robot>/alive``, through every router meshed with this client's), sorted."""
        if self._closed:
            raise BusClosed("client is closed")
        names = set()
        for reply in self.session.liveliness().get("novice/*/alive", timeout=timeout):
            if reply.ok is not None:
                parts = str(reply.ok.key_expr).split("/")
                if len(parts) == 3 and parts[0] == "novice" and parts[2] == "alive":
                    names.add(parts[1])
        return sorted(names)

    def close(self) -> None:
        """Close every subscription, then the session. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            subscriptions = list(self._subscriptions)
        for subscription in subscriptions:
            subscription.close()
        self.session.close()


def _login_name() -> str:
    try:
        return getpass.getuser()
    except (KeyError, OSError):  # no name for this uid (a container's dynamic user)
        return str(os.getuid())

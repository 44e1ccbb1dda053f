"""The daemon's Zenoh layer: session configuration, the state/camera publishers, the command
queryable with its reply envelope, the liveliness token, and the client side that ``novice``
uses. It owns nothing about the robot: verbs, their arguments and their results belong to the
daemon; this module only moves JSON between them and the wire.

Key layout (DESIGN.md): ``novice/<robot>/state/<topic>``, ``novice/<robot>/camera/<side>``,
``novice/<robot>/cmd/<verb>`` and the liveliness token ``novice/<robot>/alive``.

Command protocol. A client queries ``novice/<robot>/cmd/<verb>`` with a JSON object as the
payload (an empty payload means ``{}``). Every reply is JSON, encoding ``application/json``:

- progress, zero or more, sent with ``Query.reply``: ``{"ok": true, "progress": true, ...}``;
- then exactly one final reply: ``{"ok": true, ...}`` (``Query.reply``) or
  ``{"ok": false, "error": {"code": ..., "message": ...}}`` (``Query.reply_err``, so that
  generic Zenoh tools show it as an error too).

Progress replies are sent only to a query that asks for them with the selector parameter
``progress`` (``cmd/train?wait;progress``), and such a query must use
``ConsolidationMode.NONE``: zenoh's default consolidation keeps one reply per key, and every
reply of a command is on the command's key. A query without ``progress`` gets exactly one
reply, the final one, so a client with zenoh's default settings (``session.get`` with no
consolidation argument, ``z_get``) always gets the outcome. The client tells progress from
final by the ``"progress": true`` field; the final reply is the last one. ``ok``, ``progress``
and ``error`` are therefore reserved keys in handler results. The other selector parameter a
handler sees is ``wait`` (``Replies.wait``: the daemon's jobs answer at once with the job's id
unless the query asks to wait for the outcome); any other parameter is ignored: arguments
travel only in the payload.

Records (:meth:`Bus.serve_records`): ``novice/<robot>/<kind>/<id>`` answers a plain get with
one reply, the record as JSON (the daemon's jobs, ``job/<id>`` and ``job/latest``), or the
error ``not_found``.
Error codes produced here: ``bad_payload`` (not JSON, or not a JSON object), ``unknown_verb``
(no handler, or a wildcard query), ``internal`` (the handler raised something other than
:class:`CommandError`; logged with its traceback), ``overloaded`` (too many worker-thread
commands at once), ``shutting_down`` (a worker command arriving during close()); a handler
raising ``CommandError(code, message)`` sends that code.

One queryable on ``novice/<robot>/cmd/*`` dispatches every verb. Measured on zenoh 1.10:
overlapping queryables of one session (``cmd/status`` and ``cmd/*``) *both* receive a query for
``cmd/status``, even with the default ``BEST_MATCHING`` target, so a separate catch-all for
unknown verbs would also answer known ones.

Threads. zenoh-python runs each entity's Python callback on one Python thread of its own
(named ``Thread-N (pyo3-closure)``, started at declaration, ended by undeclare or session
close). All inline handlers therefore run one at a time on the command queryable's thread: a
slow inline handler delays every other command, ``stop`` included. Long commands must be
served with ``worker=True``: each call then runs on its own thread (``bus-cmd-<verb>``) and the
dispatcher is free at once. ``Bus.close()`` waits for the commands in flight, inline or on
workers (bounded by its grace period), before it closes the session. Zenoh's own runtime
threads are native (Rust) threads, invisible to :mod:`threading`, and belong to a
process-wide runtime that outlives sessions.

Access control (zenoh 1.10, checked against its config schema): ``transport/auth/usrpwd``
authenticates a connecting session against a ``user:password`` dictionary file; the
``access_control`` block then matches *subjects* — by ``usernames``, ``cert_common_names``
(TLS/QUIC), ``interfaces``, ``link_protocols`` or ``zids`` — to allow/deny rules on message
kinds and key expressions. A role is a subject listing its users, so roles per user are
expressible. The rules are enforced by the router the clients connect to: in router mode
that is the daemon's own session (its local entities are not filtered); when the daemon
connects to an external ``zenohd``, put :func:`access_control_rules` in that router's config.
A denied query never reaches the queryable, so the client sees no reply at all — the same as
"no daemon". A wrong password, an unknown user or missing credentials make ``zenoh.open``
fail at once with "Unable to connect" (zenoh does not say why).
"""

from __future__ import annotations

import json
import logging
import os
import re
import stat
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Self

import zenoh

from noviced import NovicedError

log = logging.getLogger(__name__)

DEFAULT_ROBOT = "novice"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
JSON = "application/json"
MODES = ("router", "peer", "client")
ROLES = ("commander", "observer")

# Every ACL message kind zenoh 1.10 knows (AclMessage); the commander role gets them all.
_ALL_MESSAGES = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
]
# One key chunk, no wildcard or selector characters: robot names and verbs.
_CHUNK = re.compile(r"[A-Za-z0-9_.\-]+")
_RESERVED = ("ok", "progress", "error")

Handler = Callable[[dict, "Replies"], "Mapping[str, Any] | None"]
Lookup = Callable[[str], "Mapping[str, Any] | None"]


class BusError(NovicedError):
    """Root of the errors of the Zenoh layer."""


class BusConfigError(BusError, ValueError):
    """A configuration, endpoint, key, robot name or verb that cannot be used."""


class BusClosed(BusError):
    """The bus or client was used after close()."""


class BusUnavailable(BusError):
    """No session could be opened, or no daemon answered (not running, or access denied)."""


class BusTimeout(BusError):
    """A command got no final reply within its timeout."""


class BusProtocolError(BusError):
    """A reply that is not in the command envelope, or a stream with no final reply."""


class PayloadError(BusError, ValueError):
    """A value that cannot be sent as JSON (NaN, non-string keys, arbitrary objects)."""


class CommandError(BusError):
    """Raised by a command handler to fail with a code; on the client, by ``call(check=True)``."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


@dataclass(frozen=True)
class BusAuth:
    """Credentials and roles.

    ``user``/``password``: this session's own credentials, sent when it connects (a client, or
    a daemon connecting to a ``zenohd`` that checks passwords). ``dictionary_file``: the
    accepting side's list of ``user:password`` lines (plain text: keep it mode 0600); a
    connecting session not in it is refused. ``commanders``/``observers``: usernames per role;
    when either is given, access control is enabled with default deny (an authenticated user
    in neither list can do nothing); with neither, every authenticated user is a commander.
    """

    user: str | None = None
    password: str | None = None
    dictionary_file: str | os.PathLike[str] | None = None
    commanders: tuple[str, ...] = ()
    observers: tuple[str, ...] = ()
    observer_verbs: tuple[str, ...] = ("status",)  # the read-only verbs an observer may query


def key_prefix(robot: str) -> str:
    """``novice/<robot>``, after checking that the robot name is one plain key chunk."""
    if not isinstance(robot, str) or not _CHUNK.fullmatch(robot):
        raise BusConfigError(f"robot name {robot!r}: use letters, digits, '_', '.', '-'")
    return f"novice/{robot}"


def access_control_rules(
    robot: str, commanders: Iterable[str], observers: Iterable[str],
    observer_verbs: Iterable[str] = ("status",), records: Iterable[str] = ("job",),
) -> dict[str, Any]:
    """The ``access_control`` block for the two roles, as zenoh 1.10's config expects it.

    commander: every message kind, both directions, on ``novice/<robot>/**``.
    observer: may subscribe to ``state/**``, ``camera/**`` and the ``records`` (``job/**``)
    and receive their samples, see and watch the ``alive`` token, query the read-only
    ``observer_verbs`` (``cmd/status``: it lets ``novice status`` work for an observer) and
    the records. Nothing else: no put (state cannot be spoofed), no other verb, no queryable
    (commands cannot be impersonated). Flows are explicit because a rule allowing ``put`` on
    ingress would let an observer publish state.
    """
    prefix = key_prefix(robot)
    commanders, observers = list(commanders), list(observers)
    both = sorted(set(commanders) & set(observers))
    if both:
        raise BusConfigError(f"users in both roles: {both}")
    kept = [f"{prefix}/{kind}/**" for kind in records]
    streams = [f"{prefix}/state/**", f"{prefix}/camera/**", *kept]
    alive = [f"{prefix}/alive"]
    status = [f"{prefix}/cmd/{verb}" for verb in observer_verbs] + kept
    rules: list[dict[str, Any]] = [
        {"id": "commander-all", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": list(_ALL_MESSAGES), "key_exprs": [f"{prefix}/**"]},
        # What an observer sends to the router ...
        {"id": "observer-subscribe", "permission": "allow", "flows": ["ingress"],
         "messages": ["declare_subscriber"], "key_exprs": streams},
        {"id": "observer-watch-alive", "permission": "allow", "flows": ["ingress"],
         "messages": ["liveliness_query", "declare_liveliness_subscriber"], "key_exprs": alive},
        {"id": "observer-query-status", "permission": "allow", "flows": ["ingress"],
         "messages": ["query"], "key_exprs": status},
        # ... and what the router may send to it.
        {"id": "observer-receive", "permission": "allow", "flows": ["egress"],
         "messages": ["put", "delete"], "key_exprs": streams},
        {"id": "observer-receive-alive", "permission": "allow", "flows": ["egress"],
         "messages": ["liveliness_token"], "key_exprs": alive},
        {"id": "observer-receive-status", "permission": "allow", "flows": ["egress"],
         "messages": ["reply"], "key_exprs": status},
    ]
    subjects, policies = [], []
    # zenoh rejects an empty usernames list, so a role without users is left out.
    if commanders:
        subjects.append({"id": "commander", "usernames": commanders})
        policies.append({"id": "commander", "rules": ["commander-all"], "subjects": ["commander"]})
    if observers:
        subjects.append({"id": "observer", "usernames": observers})
        policies.append({
            "id": "observer",
            "rules": [r["id"] for r in rules if r["id"].startswith("observer-")],
            "subjects": ["observer"],
        })
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def _insert(config: zenoh.Config, key: str, value: Any) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        raise BusConfigError(f"zenoh config {key}: {exc}") from exc


def _endpoints(name: str, endpoints: str | Sequence[str]) -> list[str]:
    if isinstance(endpoints, str):
        endpoints = [endpoints]
    out = []
    for endpoint in endpoints:
        if not isinstance(endpoint, str) or "/" not in endpoint:
            raise BusConfigError(f"{name} endpoint {endpoint!r}: expected e.g. {DEFAULT_ENDPOINT}")
        host = endpoint.split("/", 1)[1].rsplit(":", 1)[0].strip("[]")
        if host not in ("127.0.0.1", "::1", "localhost"):
            # Legitimate for a multi-machine set-up (configuration only), but worth a line.
            log.warning("%s endpoint %s is not on loopback", name, endpoint)
        out.append(endpoint)
    return out


def zenoh_config(
    mode: str,
    listen: str | Sequence[str] = (),
    connect: str | Sequence[str] = (),
    auth: BusAuth | None = None,
    *,
    robot: str = DEFAULT_ROBOT,
) -> zenoh.Config:
    """A zenoh 1.x config with explicit endpoints and no discovery beyond them.

    Multicast scouting is off (DESIGN.md); gossip stays on for routers and peers but
    single-hop and with autoconnect off for every kind, so what it learns never opens a
    connection to an endpoint not configured here. Timestamping keeps zenoh's defaults
    (routers stamp, others do not): nothing here needs ordering across sources. ``robot``
    names the key space the access control rules cover.
    """
    if mode not in MODES:
        raise BusConfigError(f"mode {mode!r}: expected one of {MODES}")
    listen, connect = _endpoints("listen", listen), _endpoints("connect", connect)
    if mode == "client" and not connect:
        raise BusConfigError("a client needs at least one connect endpoint")
    if mode == "client" and listen:
        raise BusConfigError("a client does not listen; give connect endpoints only")
    config = zenoh.Config()
    _insert(config, "mode", mode)
    # Always set, even empty: zenoh's router default would listen on every interface.
    _insert(config, "listen/endpoints", listen)
    _insert(config, "connect/endpoints", connect)
    _insert(config, "scouting/multicast/enabled", False)
    _insert(config, "scouting/gossip/multihop", False)
    _insert(config, "scouting/gossip/autoconnect", {"router": [], "peer": []})
    if mode == "router":
        # A router's open otherwise sits out the scouting delay (500 ms, measured) waiting
        # for discoveries that cannot come with multicast off.
        _insert(config, "scouting/delay", 0)
    if auth is not None:
        _apply_auth(config, mode, auth, robot)
    return config


def _apply_auth(config: zenoh.Config, mode: str, auth: BusAuth, robot: str) -> None:
    if (auth.user is None) != (auth.password is None):
        raise BusConfigError("auth: give both user and password, or neither")
    if auth.user is not None:
        _insert(config, "transport/auth/usrpwd/user", auth.user)
        _insert(config, "transport/auth/usrpwd/password", auth.password)
    roles = bool(auth.commanders or auth.observers)
    if auth.dictionary_file is None:
        if roles:
            raise BusConfigError("auth: roles need a dictionary_file (usernames come from it)")
        return
    if mode == "client":
        raise BusConfigError("auth: a client cannot check passwords; the router it joins does")
    path = os.fspath(auth.dictionary_file)
    try:
        info = os.stat(path)
    except OSError as exc:
        raise BusConfigError(f"auth dictionary_file {path}: {exc.strerror}") from exc
    if info.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        log.warning("auth dictionary_file %s is readable by others: chmod 600 it", path)
    _insert(config, "transport/auth/usrpwd/dictionary_file", path)
    if roles:
        _insert(config, "access_control",
                access_control_rules(robot, auth.commanders, auth.observers, auth.observer_verbs))


def _open(config: zenoh.Config, what: str) -> zenoh.Session:
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise BusUnavailable(f"cannot open the zenoh session ({what}): {exc}") from exc


def _dumps(obj: Any) -> bytes:
    try:
        # allow_nan=False: NaN is not JSON and breaks non-Python clients; say so at the sender.
        return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
    except (TypeError, ValueError) as exc:
        raise PayloadError(f"not JSON-serializable: {exc}") from exc


def _error(code: str, message: str) -> dict[str, Any]:
    return {"ok": False, "error": {"code": code, "message": message}}


def _check_suffix(suffix: str, wildcards: bool) -> None:
    if not isinstance(suffix, str) or not suffix:
        raise BusConfigError(f"key suffix {suffix!r}: expected e.g. 'state/pose'")
    if not wildcards and ("*" in suffix or "$" in suffix):
        raise BusConfigError(f"key suffix {suffix!r}: no wildcards when publishing")
    try:
        zenoh.KeyExpr(suffix)
    except zenoh.ZError as exc:
        raise BusConfigError(f"key suffix {suffix!r}: {exc}") from exc


class Replies:
    """The reply channel of one command, given to its handler as ``reply``.

    ``reply(dict)`` sends a progress reply, if the query asked for progress (the selector
    parameter ``progress``), else drops it: a query that did not ask gets only the final
    reply. ``wait``: whether the query asked to wait for a job's outcome (parameter ``wait``).
    """

    def __init__(self, send: Callable[[dict], None], *, progress: bool, wait: bool) -> None:
        self._send = send
        self.progress = progress
        self.wait = wait

    def __call__(self, message: dict) -> None:
        if not isinstance(message, Mapping):
            raise PayloadError(f"progress must be a dict, got {type(message).__name__}")
        if self.progress:
            self._send(message)
        else:
            _dumps(message)  # a handler's bad progress fails the same, asked for or not


@dataclass(frozen=True)
class _Verb:
    handler: Handler
    worker: bool
    any_payload: bool = False


class Bus:
    """The daemon's side: publishers, the command queryable and the liveliness token.

    Opens its session at construction (router mode listening on tcp/127.0.0.1:7447 by
    default; ``mode="client"`` or ``"peer"`` with ``connect`` joins an existing ``zenohd``),
    declares ``novice/<robot>/cmd/*`` and the ``novice/<robot>/alive`` token at once. Verbs not
    yet served are answered ``unknown_verb``, so serve them right after construction.
    """

    def __init__(
        self,
        robot: str = DEFAULT_ROBOT,
        *,
        mode: str = "router",
        listen: str | Sequence[str] | None = None,
        connect: str | Sequence[str] = (),
        auth: BusAuth | None = None,
        max_workers: int = 8,
        close_grace: float = 5.0,
    ) -> None:
        self.robot = robot
        self.prefix = key_prefix(robot)
        if listen is None:
            listen = [DEFAULT_ENDPOINT] if mode == "router" else []
        config = zenoh_config(mode, listen, connect, auth, robot=robot)
        self._max_workers = max_workers
        self._close_grace = close_grace
        self._lock = threading.Lock()  # verbs, workers, running count, closed flag
        self._idle = threading.Condition(self._lock)  # signalled when a command finishes
        self._running = 0  # commands in flight, inline and on workers
        self._pub_lock = threading.Lock()  # publishers: a put must not race their undeclare
        self._verbs: dict[str, _Verb] = {}
        self._records: dict[str, zenoh.Queryable] = {}
        self._workers: set[threading.Thread] = set()
        self._publishers: dict[tuple[str, str], zenoh.Publisher] = {}
        self._closed = False
        self._local = threading.local()  # marks threads running a handler
        self._session = _open(config, f"{mode}, listen={list(listen)}, connect={list(connect)}")
        try:
            self._cmd_prefix = f"{self.prefix}/cmd/"
            self._queryable = self._session.declare_queryable(
                f"{self.prefix}/cmd/*", self._on_query)
            self._token = self._session.liveliness().declare_token(f"{self.prefix}/alive")
        except BaseException:
            self._session.close()
            raise
        log.info("bus open: %s mode, robot %r, listen %s, connect %s",
                 mode, robot, list(listen), list(connect))

    @property
    def session(self) -> zenoh.Session:
        """The underlying session, for diagnostics and benchmarks. Entities declared on it
        are the caller's to undeclare; close() only closes the session."""
        return self._session

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # --- publishing -------------------------------------------------------------------------

    def publish_json(self, key_suffix: str, obj: Any, *, declared: bool = True) -> None:
        """Publish ``obj`` as JSON on ``novice/<robot>/<key_suffix>`` (e.g. ``state/pose``).

        ``declared=False``: a one-off put with no publisher kept, for keys that change
        (``job/<id>``), so the publishers do not grow without bound."""
        if declared:
            self._put(key_suffix, _dumps(obj), JSON)
            return
        _check_suffix(key_suffix, wildcards=False)
        payload = _dumps(obj)
        with self._pub_lock:
            if self._closed:
                raise BusClosed("bus is closed")
            self._session.put(f"{self.prefix}/{key_suffix}", payload, encoding=zenoh.Encoding(JSON))

    def publish_bytes(
        self, key_suffix: str, data: bytes, encoding: str = "application/octet-stream"
    ) -> None:
        """Publish raw bytes (e.g. ``camera/left`` with ``encoding="image/jpeg"``)."""
        self._put(key_suffix, bytes(data), encoding)

    def _put(self, suffix: str, payload: bytes, encoding: str) -> None:
        with self._pub_lock:
            if self._closed:
                raise BusClosed("bus is closed")
            publisher = self._publishers.get((suffix, encoding))
            if publisher is None:
                _check_suffix(suffix, wildcards=False)
                # Default congestion control for publishers is DROP: a stalled subscriber
                # costs samples, never the control loop's time.
                publisher = self._session.declare_publisher(
                    f"{self.prefix}/{suffix}", encoding=zenoh.Encoding(encoding))
                self._publishers[(suffix, encoding)] = publisher
            publisher.put(payload)

    # --- commands ---------------------------------------------------------------------------

    def serve(self, verb: str, handler: Handler, *, worker: bool = False, any_payload: bool = False) -> None:
        """Answer ``novice/<robot>/cmd/<verb>`` with ``handler(args, reply) -> dict | None``.

        ``reply(dict)`` sends a progress reply; the returned dict is the final reply (None
        means ``{}``). ``worker=False`` runs the handler on the command dispatcher's thread
        (keep it short: it holds up every other command); ``worker=True`` gives each call its
        own thread, for jobs that take seconds or more. ``any_payload=True``: a payload that
        is not a JSON object is logged and the handler runs with no arguments (the e-stop:
        a garbled stop must still stop).
        """
        if not isinstance(verb, str) or not _CHUNK.fullmatch(verb):
            raise BusConfigError(f"verb {verb!r}: use letters, digits, '_', '.', '-'")
        with self._lock:
            if self._closed:
                raise BusClosed("bus is closed")
            if verb in self._verbs:
                raise BusConfigError(f"verb {verb!r} is already served")
            self._verbs[verb] = _Verb(handler, worker, any_payload)

    def serve_records(self, kind: str, lookup: Lookup) -> None:
        """Answer a get on ``novice/<robot>/<kind>/<id>`` with one reply, ``{"ok": true,
        <kind>: lookup(id)}``, or the error ``not_found`` when ``lookup`` returns None.
        ``lookup`` runs on zenoh's callback thread: it must be quick and never block."""
        if not isinstance(kind, str) or not _CHUNK.fullmatch(kind) or kind == "cmd":
            raise BusConfigError(f"record kind {kind!r}: one plain key chunk, not 'cmd'")
        prefix = f"{self.prefix}/{kind}/"

        def answer(query: zenoh.Query) -> None:
            try:
                key = str(query.key_expr)
                name = key[len(prefix):] if key.startswith(prefix) else ""
                if not _CHUNK.fullmatch(name):
                    self._send(query, _error("not_found", f"{key}: query one concrete {kind}"))
                    return
                record = lookup(name)
                if record is None:
                    self._send(query, _error("not_found", f"no {kind} {name!r}"))
                else:
                    self._send(query, {"ok": True, kind: dict(record)})
            except Exception:
                log.exception("record query failed for %s", query.key_expr)
            finally:
                query.drop()

        with self._lock:
            if self._closed:
                raise BusClosed("bus is closed")
            if kind in self._records:
                raise BusConfigError(f"records {kind!r} are already served")
            self._records[kind] = self._session.declare_queryable(f"{prefix}*", answer)

    def _on_query(self, query: zenoh.Query) -> None:
        # Runs on zenoh-python's callback thread: never raise out of it, always finish the
        # query (drop) unless a worker thread took it over.
        handed_over = False
        try:
            key = str(query.key_expr)
            verb = key[len(self._cmd_prefix):] if key.startswith(self._cmd_prefix) else ""
            if not _CHUNK.fullmatch(verb):
                # A wildcard query (cmd/*, cmd/**) names no verb; reply_err needs no key.
                self._send(query, _error("unknown_verb", f"{key}: query one concrete verb"))
                return
            with self._lock:
                entry = self._verbs.get(verb)
            if entry is None:
                self._send(query, _error("unknown_verb", f"unknown verb {verb!r}"))
                return
            args = self._parse_args(query)
            if isinstance(args, str) and entry.any_payload:
                log.warning("cmd/%s: %s; acted on with no arguments", verb, args)
                args = {}
            if isinstance(args, str):
                self._send(query, _error("bad_payload", args))
                return
            with self._lock:
                # Counted here, under the lock that close() takes to set _closed, so close()
                # either refuses a command or waits for it; never neither.
                if self._closed:
                    refusal = _error("shutting_down", "the daemon is closing its bus")
                elif entry.worker and len(self._workers) >= self._max_workers:
                    refusal = _error("overloaded", f"{self._max_workers} commands already running")
                else:
                    refusal = None
                    self._running += 1
                    if entry.worker:
                        thread = threading.Thread(
                            target=self._run_worker, args=(query, verb, entry.handler, args),
                            name=f"bus-cmd-{verb}")
                        self._workers.add(thread)
                        thread.start()
                        handed_over = True
            if refusal is not None:
                self._send(query, refusal)
            elif not entry.worker:
                try:
                    self._run(query, verb, entry.handler, args)
                finally:
                    self._finished()
        except Exception:
            log.exception("command dispatch failed for %s", query.key_expr)
        finally:
            if not handed_over:
                query.drop()

    @staticmethod
    def _parse_args(query: zenoh.Query) -> dict | str:
        """The arguments, or the text of a bad_payload error."""
        payload = query.payload
        raw = payload.to_bytes() if payload is not None else b""
        if not raw.strip():
            return {}
        try:
            args = json.loads(raw)
        except (UnicodeDecodeError, ValueError) as exc:
            return f"payload is not JSON: {exc}"
        except RecursionError:
            # json.loads raises this, not a ValueError, on deep nesting ("[" * 100000); left
            # to the dispatcher's catch-all, the query went unanswered ("no daemon answered").
            return "payload is not JSON this daemon reads: nested too deeply"
        if not isinstance(args, dict):
            return f"arguments must be a JSON object, got {type(args).__name__}"
        return args

    def _run_worker(self, query: zenoh.Query, verb: str, handler: Handler, args: dict) -> None:
        try:
            self._run(query, verb, handler, args)
        finally:
            query.drop()
            with self._lock:
                self._workers.discard(threading.current_thread())
            self._finished()

    def _finished(self) -> None:
        with self._idle:
            self._running -= 1
            self._idle.notify_all()

    def _run(self, query: zenoh.Query, verb: str, handler: Handler, args: dict) -> None:
        finished = threading.Event()

        def send(progress: dict) -> None:
            if finished.is_set():
                raise BusError(f"{verb}: reply() after the command finished")
            self._send(query, {**progress, "ok": True, "progress": True}, strict=True)

        parameters = query.parameters
        reply = Replies(send, progress="progress" in parameters, wait="wait" in parameters)
        self._local.in_handler = True
        try:
            result = handler(args, reply)
            if result is None:
                result = {}
            if not isinstance(result, Mapping):
                raise PayloadError(f"handler returned {type(result).__name__}, not a dict")
            final = {k: v for k, v in result.items() if k not in _RESERVED}
            final["ok"] = True
            _dumps(final)  # fail here, as internal, rather than in _send
        except CommandError as exc:
            log.info("command %s failed: %s", verb, exc)
            final = _error(exc.code, exc.message)
        except Exception as exc:
            log.exception("command %s raised", verb)
            final = _error("internal", f"{type(exc).__name__}: {exc}")
        finally:
            self._local.in_handler = False
            finished.set()
        self._send(query, final)

    def _send(self, query: zenoh.Query, message: dict, strict: bool = False) -> None:
        payload = _dumps(message)
        try:
            if message.get("ok"):
                query.reply(query.key_expr, payload, encoding=JSON)
            else:
                query.reply_err(payload, encoding=JSON)
        except zenoh.ZError as exc:
            # The session closed under a late worker, or the querier is gone.
            if strict:
                raise BusError(f"reply failed: {exc}") from exc
            log.warning("reply to %s failed: %s", query.key_expr, exc)

    # --- lifecycle --------------------------------------------------------------------------

    def close(self) -> None:
        """Refuse new commands (``shutting_down``), wait for those in flight, inline or on
        workers (close_grace seconds at most), undeclare the queryable, token and publishers,
        close the session. Idempotent. Not from a handler: it would wait for itself.

        A handler still running gets BusClosed from publish_* and its replies go nowhere.
        """
        if getattr(self._local, "in_handler", False):
            raise BusError("Bus.close() called from a command handler")
        with self._pub_lock, self._lock:
            if self._closed:
                return
            self._closed = True
        deadline = time.monotonic() + self._close_grace
        with self._idle:
            # Before the undeclare: zenoh-python's undeclare does not wait for a callback
            # in progress (measured), and the session must outlive the replies.
            if not self._idle.wait_for(lambda: self._running == 0, self._close_grace):
                log.warning("%d command(s) still running %g s into close: %s", self._running,
                            self._close_grace, sorted(t.name for t in self._workers))
            workers = list(self._workers)
        self._queryable.undeclare()
        for queryable in self._records.values():
            queryable.undeclare()
        self._records.clear()
        for thread in workers:
            # Each has finished its command; this only lets its last lines run.
            thread.join(max(0.05, deadline - time.monotonic()))
        self._token.undeclare()
        for publisher in self._publishers.values():
            publisher.undeclare()
        self._publishers.clear()
        self._session.close()
        log.info("bus closed (robot %r)", self.robot)


class Subscription:
    """One subscription of a :class:`Client`: a ring channel of ``capacity`` samples (a slow
    callback loses the oldest, never blocks zenoh) drained by a thread of its own."""

    def __init__(
        self, client: Client, topic: str, callback: Callable[[str, Any], None], capacity: int
    ) -> None:
        self.topic = topic
        self._client = client
        self._callback = callback
        self._strip = len(client.prefix) + 1
        self._subscriber = client.session.declare_subscriber(
            f"{client.prefix}/{topic}", zenoh.handlers.RingChannel(capacity))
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
    ) -> None:
        self.robot = robot
        self.prefix = key_prefix(robot)
        auth = BusAuth(user=user, password=password) if user is not None else None
        if user is None and password is not None:
            raise BusConfigError("a password needs a user")
        config = zenoh_config("client", (), connect, auth, robot=robot)
        what = f"client, connect={connect}" + (f", user {user!r}" if user else "")
        try:
            self.session = _open(config, what)
        except BusUnavailable as exc:
            hint = " (or the credentials were refused)" if user else ""
            raise BusUnavailable(f"{exc}{hint}") from exc.__cause__
        self._lock = threading.Lock()
        self._subscriptions: list[Subscription] = []
        self._closed = False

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
    ) -> dict:
        """Run a command and return its final reply (``{"ok": true, ...}`` or the error dict).

        ``timeout`` bounds the whole call, progress included: give long jobs a long one.
        ``on_progress`` gets each progress reply on this thread, in order. ``check=True``
        raises the daemon's error as :class:`CommandError` instead of returning it.
        ``raw``: send these bytes as the payload instead of ``args`` (tools probing the
        daemon with malformed commands).
        Raises :class:`BusUnavailable` when no daemon answers (not running, or this user may
        not use the verb), :class:`BusTimeout`, :class:`BusProtocolError`.
        """
        if self._closed:
            raise BusClosed("client is closed")
        if not isinstance(verb, str) or not _CHUNK.fullmatch(verb):
            raise BusConfigError(f"verb {verb!r}: use letters, digits, '_', '.', '-'")
        key = f"{self.prefix}/cmd/{verb}"
        payload = _dumps(dict(args or {})) if raw is None else bytes(raw)
        final: dict | None = None
        finals = progress = 0
        # Wait for a job's outcome, with its progress on the way; consolidation NONE, as a
        # query asking for progress must: the default keeps one reply per key (measured).
        replies = self.session.get(
            zenoh.Selector(key, "wait;progress"), payload=payload, encoding=JSON, timeout=timeout,
            consolidation=zenoh.ConsolidationMode.NONE)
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
        self, topic: str, callback: Callable[[str, Any], None], *, capacity: int = 16
    ) -> Subscription:
        """Call ``callback(topic, value)`` for samples on ``novice/<robot>/<topic>``.

        ``topic`` may hold wildcards (``state/*``); the callback gets the concrete suffix and
        the decoded JSON (or bytes for other encodings), on the subscription's own thread.
        """
        _check_suffix(topic, wildcards=True)
        if capacity < 1:
            raise BusConfigError(f"subscription capacity {capacity}: must be at least 1")
        with self._lock:
            if self._closed:
                raise BusClosed("client is closed")
            subscription = Subscription(self, topic, callback, capacity)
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

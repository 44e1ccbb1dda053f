"""The daemon's side of the bus: ``Bus`` (publishers, the command queryable with its reply
envelope, its inline thread and worker threads, job records, the liveliness token, and the
taps through which the recorder and the live view see every publication and every command)
and ``Replies``, the reply channel a command handler gets.

zenoh-python runs a queryable's callback on one Python thread of its own, one query after
the other. So the command queryable's callback only parses, refuses what is malformed, and
hands the command on: to a worker thread (jobs) or to the one inline thread (short commands,
in order). A verb's argument check runs there too, so malformed arguments cost no thread. An
*urgent* verb (the e-stop) has a queryable, and so a thread, of its own, and runs there as its
query arrives: no handler, and no backlog of other queries (a client flooding the bus with
junk), stands before it; a wildcard query (``cmd/*``) that reaches it too is left to the
catch-all before any lock is taken."""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Self

import zenoh

from noviced.bus.session import (
    _CHUNK,
    _RESERVED,
    DEFAULT_ENDPOINT,
    DEFAULT_ROBOT,
    JSON,
    BusAuth,
    BusClosed,
    BusConfigError,
    BusError,
    BusTls,
    CommandError,
    PayloadError,
    _check_suffix,
    _dumps,
    _error,
    _open,
    key_prefix,
    zenoh_config,
)

log = logging.getLogger(__name__)

# How long close() waits with no query being dispatched before it undeclares the queryable.
_CLOSE_QUIET_S = 0.2

Handler = Callable[[dict, "Replies"], "Mapping[str, Any] | None"]
Check = Callable[[dict], dict]  # the arguments checked (defaults filled in), or CommandError
Lookup = Callable[[str], "Mapping[str, Any] | None"]


@dataclass(frozen=True)
class Publication:
    """One publication as a tap sees it: the key below ``novice/<robot>/``, the payload as
    sent, its encoding, and for JSON the object it was encoded from (None otherwise)."""

    suffix: str
    payload: bytes
    encoding: str
    obj: Any = None


@dataclass(frozen=True)
class CommandRecord:
    """One command as a tap sees it once answered: the verb, the payload as received, the
    caller as the query's attachment states it (``novice`` attaches its user and process;
    Zenoh authenticates the session at the router, not each query), the final reply, and
    the wall times it arrived and was answered."""

    verb: str
    payload: bytes
    caller: Mapping[str, Any]
    reply: Mapping[str, Any]
    received: float
    answered: float


PublicationTap = Callable[[Publication], None]
CommandTap = Callable[[CommandRecord], None]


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
    urgent: bool = False
    check: Check | None = None


_INLINE_DONE = None  # the inline thread's last item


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
        max_inline_queued: int = 64,
        close_grace: float = 5.0,
        tls: BusTls | None = None,
        allow_plain_remote: bool = False,
    ) -> None:
        self.robot = robot
        self.prefix = key_prefix(robot)
        if listen is None:
            listen = [DEFAULT_ENDPOINT] if mode == "router" else []
        config = zenoh_config(mode, listen, connect, auth, robot=robot, tls=tls, allow_plain_remote=allow_plain_remote)
        self._max_workers = max_workers
        self._max_inline_queued = max_inline_queued
        self._close_grace = close_grace
        self._lock = threading.Lock()  # verbs, workers, running count, closed flag
        self._idle = threading.Condition(self._lock)  # signalled when a command finishes
        self._running = 0  # commands in flight, inline and on workers
        self._dispatching = 0  # zenoh callbacks in _on_query right now
        self._dispatched_at = time.monotonic()  # when the last of them returned
        self._pub_lock = threading.Lock()  # publishers: a put must not race their undeclare
        self._verbs: dict[str, _Verb] = {}
        self._records: dict[str, zenoh.Queryable] = {}
        self._urgent: dict[str, zenoh.Queryable] = {}  # the urgent verbs' own queryables
        self._workers: set[threading.Thread] = set()
        self._inline: queue.SimpleQueue[tuple[zenoh.Query, str, Handler, dict, float] | None] = queue.SimpleQueue()
        self._inline_queued = 0  # commands handed to the inline thread and not finished
        self._inline_thread = threading.Thread(target=self._run_inline, name="bus-inline", daemon=True)
        self._publishers: dict[tuple[str, str], zenoh.Publisher] = {}
        self._closed = False
        self._local = threading.local()  # marks threads running a handler
        self._publication_taps: tuple[PublicationTap, ...] = ()  # replaced whole: read without a lock
        self._command_taps: tuple[CommandTap, ...] = ()
        self._session = _open(config, f"{mode}, listen={list(listen)}, connect={list(connect)}")
        self._inline_thread.start()
        try:
            self._cmd_prefix = f"{self.prefix}/cmd/"
            self._queryable = self._session.declare_queryable(
                f"{self.prefix}/cmd/*", self._on_query)
            self._token = self._session.liveliness().declare_token(f"{self.prefix}/alive")
        except BaseException:
            self._inline.put(_INLINE_DONE)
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
        payload = _dumps(obj)
        if declared:
            self._put(key_suffix, payload, JSON)
        else:
            _check_suffix(key_suffix, wildcards=False)
            with self._pub_lock:
                if self._closed:
                    raise BusClosed("bus is closed")
                self._session.put(f"{self.prefix}/{key_suffix}", payload, encoding=zenoh.Encoding(JSON))
        self._tap_publication(Publication(key_suffix, payload, JSON, obj))

    def publish_bytes(
        self, key_suffix: str, data: bytes, encoding: str = "application/octet-stream"
    ) -> None:
        """Publish raw bytes (e.g. ``camera/left`` with ``encoding="image/jpeg"``)."""
        payload = bytes(data)
        self._put(key_suffix, payload, encoding)
        self._tap_publication(Publication(key_suffix, payload, encoding))

    # --- taps -------------------------------------------------------------------------------

    def add_publication_tap(self, tap: PublicationTap) -> None:
        """Call ``tap`` with every publication, on the publishing thread, after it went out.
        Keep it quick; an exception in it is logged and never reaches the publisher."""
        with self._lock:
            self._publication_taps = (*self._publication_taps, tap)

    def add_command_tap(self, tap: CommandTap) -> None:
        """Call ``tap`` with every command once its final reply went out (refusals included),
        on the thread that answered it. Keep it quick; an exception in it is logged."""
        with self._lock:
            self._command_taps = (*self._command_taps, tap)

    def remove_taps(self, *taps: PublicationTap | CommandTap) -> None:
        with self._lock:
            self._publication_taps = tuple(t for t in self._publication_taps if t not in taps)
            self._command_taps = tuple(t for t in self._command_taps if t not in taps)

    def _tap_publication(self, publication: Publication) -> None:
        for tap in self._publication_taps:
            try:
                tap(publication)
            except Exception:
                log.exception("publication tap %r failed on %s", tap, publication.suffix)

    def _tap_command(self, query: zenoh.Query, verb: str, reply: Mapping[str, Any], received: float) -> None:
        taps = self._command_taps
        if not taps:
            return
        payload = query.payload.to_bytes() if query.payload is not None else b""
        record = CommandRecord(verb, payload, _caller(query), reply, received, time.time())
        for tap in taps:
            try:
                tap(record)
            except Exception:
                log.exception("command tap %r failed on %s", tap, verb)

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

    def serve(self, verb: str, handler: Handler, *, worker: bool = False, urgent: bool = False,
              any_payload: bool = False, check: Check | None = None) -> None:
        """Answer ``novice/<robot>/cmd/<verb>`` with ``handler(args, reply) -> dict | None``.

        ``reply(dict)`` sends a progress reply; the returned dict is the final reply (None
        means ``{}``). By default the handler runs on the bus's one inline thread, in the
        order the commands came (keep it short: it holds up the other inline commands; past
        ``max_inline_queued`` waiting, a command is refused ``overloaded``). ``worker=True``
        gives each call its own thread, for jobs that take seconds or more. ``urgent=True``
        gives the verb a queryable of its own and runs the handler on its thread as the
        query arrives, ahead of every other command, queued or not (the e-stop: it must be
        quick, and never wait for a lock another handler holds).
        ``any_payload=True``: a payload that is not a JSON object is logged and the handler
        runs with no arguments (the e-stop: a garbled stop must still stop).
        ``check(args)``: the arguments as the handler gets them, or a ``CommandError``; run
        on the queryable's thread as the query arrives, before a thread or a queue place is
        given (keep it quick and free of locks and I/O).
        """
        if not isinstance(verb, str) or not _CHUNK.fullmatch(verb):
            raise BusConfigError(f"verb {verb!r}: use letters, digits, '_', '.', '-'")
        if urgent and worker:
            raise BusConfigError(f"verb {verb!r}: an urgent verb runs on its own queryable's thread, not on a worker")
        with self._lock:
            if self._closed:
                raise BusClosed("bus is closed")
            if verb in self._verbs:
                raise BusConfigError(f"verb {verb!r} is already served")
            if urgent:
                # Its query reaches the catch-all too, which leaves it to this one.
                key = f"{self._cmd_prefix}{verb}"
                self._urgent[verb] = self._session.declare_queryable(key, lambda query: self._on_urgent(query, key))
            self._verbs[verb] = _Verb(handler, worker, any_payload, urgent, check)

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

    def _on_urgent(self, query: zenoh.Query, key: str) -> None:
        # A wildcard query (cmd/*) reaches this queryable as well as the catch-all, which
        # answers it; dropped here before any lock, so a flood of them cannot queue up or
        # contend ahead of an e-stop.
        if str(query.key_expr) != key:
            query.drop()
            return
        self._on_query(query, urgent=True)

    def _on_query(self, query: zenoh.Query, urgent: bool = False) -> None:
        # Runs on zenoh-python's callback thread (the catch-all's, or an urgent verb's own):
        # never raise out of it, always finish the query (drop) unless a thread took it over.
        handed_over = False
        received = time.time()
        with self._idle:
            self._dispatching += 1
        try:
            key = str(query.key_expr)
            verb = key[len(self._cmd_prefix):] if key.startswith(self._cmd_prefix) else ""
            if not _CHUNK.fullmatch(verb):
                # A wildcard query (cmd/*, cmd/**) names no verb; reply_err needs no key.
                self._answer(query, verb, _error("unknown_verb", f"{key}: query one concrete verb"), received)
                return
            with self._lock:
                entry = self._verbs.get(verb)
            if (entry is not None and entry.urgent) != urgent:
                return  # the other queryable answers it
            if entry is None:
                self._answer(query, verb, _error("unknown_verb", f"unknown verb {verb!r}"), received)
                return
            args = self._parse_args(query)
            if isinstance(args, str) and entry.any_payload:
                log.warning("cmd/%s: %s; acted on with no arguments", verb, args)
                args = {}
            if isinstance(args, str):
                self._answer(query, verb, _error("bad_payload", args), received)
                return
            if entry.check is not None:
                try:
                    args = entry.check(args)
                except CommandError as exc:
                    self._answer(query, verb, _error(exc.code, exc.message), received)
                    return
                except Exception as exc:
                    log.exception("argument check of %s raised", verb)
                    self._answer(query, verb, _error("internal", f"{type(exc).__name__}: {exc}"), received)
                    return
            with self._lock:
                # Counted here, under the lock that close() takes to set _closed, so close()
                # either refuses a command or waits for it; never neither.
                if self._closed:
                    refusal = _error("shutting_down", "the daemon is closing its bus")
                elif entry.worker and len(self._workers) >= self._max_workers:
                    refusal = _error("overloaded", f"{self._max_workers} commands already running")
                elif not (entry.worker or entry.urgent) and self._inline_queued >= self._max_inline_queued:
                    refusal = _error("overloaded", f"{self._max_inline_queued} short commands already waiting")
                else:
                    refusal = None
                    self._running += 1
                    if entry.worker:
                        thread = threading.Thread(
                            target=self._run_worker, args=(query, verb, entry.handler, args, received),
                            name=f"bus-cmd-{verb}")
                        self._workers.add(thread)
                        thread.start()
                        handed_over = True
                    elif not entry.urgent:
                        self._inline_queued += 1
                        self._inline.put((query, verb, entry.handler, args, received))
                        handed_over = True
            if refusal is not None:
                self._answer(query, verb, refusal, received)
            elif entry.urgent:
                try:
                    self._run(query, verb, entry.handler, args, received)
                finally:
                    self._finished()
        except Exception:
            log.exception("command dispatch failed for %s", query.key_expr)
        finally:
            if not handed_over:
                query.drop()
            with self._idle:
                self._dispatching -= 1
                self._dispatched_at = time.monotonic()
                self._idle.notify_all()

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

    def _run_inline(self) -> None:
        while (item := self._inline.get()) is not _INLINE_DONE:
            query, verb, handler, args, received = item
            try:
                self._run(query, verb, handler, args, received)
            except Exception:
                log.exception("inline command %s failed", verb)
            finally:
                query.drop()
                with self._lock:
                    self._inline_queued -= 1
                self._finished()

    def _run_worker(self, query: zenoh.Query, verb: str, handler: Handler, args: dict, received: float) -> None:
        try:
            self._run(query, verb, handler, args, received)
        finally:
            query.drop()
            with self._lock:
                self._workers.discard(threading.current_thread())
            self._finished()

    def _finished(self) -> None:
        with self._idle:
            self._running -= 1
            self._idle.notify_all()

    def _run(self, query: zenoh.Query, verb: str, handler: Handler, args: dict, received: float) -> None:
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
        self._answer(query, verb, final, received)

    def _answer(self, query: zenoh.Query, verb: str, message: dict, received: float) -> None:
        """A command's final reply, then the command taps."""
        self._send(query, message)
        self._tap_command(query, verb, message, received)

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
            # Queries that waited on a link behind an inline command reach _on_query only once
            # it returns, and are refused there; undeclared before, they would get no answer
            # at all (1 in 5 on the close test). Close once dispatch has been quiet a moment.
            while time.monotonic() < deadline:
                quiet_s = time.monotonic() - self._dispatched_at
                if self._dispatching == 0 and quiet_s >= _CLOSE_QUIET_S:
                    break
                self._idle.wait(max(0.01, _CLOSE_QUIET_S - quiet_s))
            workers = list(self._workers)
        self._queryable.undeclare()
        for queryable in self._urgent.values():
            queryable.undeclare()
        self._urgent.clear()
        self._inline.put(_INLINE_DONE)
        self._inline_thread.join(max(0.05, deadline - time.monotonic()))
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


def _caller(query: zenoh.Query) -> dict[str, Any]:
    """Who the query says sent it: its attachment, a JSON object (``novice`` attaches
    ``user``, ``host`` and ``pid``); ``{}`` without one, ``{"attachment": "unreadable"}``
    for one that is not such an object."""
    attachment = query.attachment
    if attachment is None:
        return {}
    try:
        caller = json.loads(attachment.to_bytes())
    except (UnicodeDecodeError, ValueError, RecursionError):
        return {"attachment": "unreadable"}
    return caller if isinstance(caller, dict) else {"attachment": "unreadable"}

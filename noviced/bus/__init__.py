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
close), one query after the other. The command queryable's callback therefore only parses
and hands each command on: inline handlers run one at a time on the bus's inline thread
(``bus-inline``), so a slow one delays the other inline commands but not the dispatch; long
commands are served with ``worker=True``, each call on its own thread (``bus-cmd-<verb>``);
and an ``urgent`` verb (``stop``) has a queryable, so a callback thread, of its own, where it
runs as its query arrives, behind neither a handler nor a backlog of other queries.
``Bus.close()`` waits for the commands in flight, inline or on workers (bounded by its grace
period), before it closes the session. Zenoh's own runtime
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

from noviced.bus.client import Client, Subscription
from noviced.bus.server import Bus, Handler, Lookup, Replies
from noviced.bus.session import (
    DEFAULT_ENDPOINT,
    DEFAULT_ROBOT,
    JSON,
    MODES,
    ROLES,
    BusAuth,
    BusClosed,
    BusConfigError,
    BusError,
    BusProtocolError,
    BusTimeout,
    BusTls,
    BusUnavailable,
    CommandError,
    PayloadError,
    access_control_rules,
    key_prefix,
    zenoh_config,
)

__all__ = [
    "DEFAULT_ENDPOINT",
    "DEFAULT_ROBOT",
    "JSON",
    "MODES",
    "ROLES",
    "Bus",
    "BusAuth",
    "BusClosed",
    "BusConfigError",
    "BusError",
    "BusProtocolError",
    "BusTimeout",
    "BusTls",
    "BusUnavailable",
    "Client",
    "CommandError",
    "Handler",
    "Lookup",
    "PayloadError",
    "Replies",
    "Subscription",
    "access_control_rules",
    "key_prefix",
    "zenoh_config",
]


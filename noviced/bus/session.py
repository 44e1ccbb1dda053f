"""The Zenoh session side of the bus: the key layout, the configuration every session is
opened with (explicit endpoints, no multicast scouting), user/password authentication and
the access-control rules of the two roles, the JSON payload rules, and the errors of the
bus (``BusError`` and its subclasses)."""

from __future__ import annotations

import ipaddress
import json
import logging
import os
import re
import stat
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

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
class BusTls:
    """TLS for ``tls/HOST:PORT`` endpoints (PEM files): ``certificate`` and ``private_key`` are
    what a listening session shows; ``root_ca`` is the authority a connecting session checks
    the router's certificate against (its name must match the endpoint's host)."""

    certificate: str | None = None
    private_key: str | None = None
    root_ca: str | None = None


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
    commanders, observers = list(commanders), list(observers)
    both = sorted(set(commanders) & set(observers))
    if both:
        raise BusConfigError(f"users in both roles: {both}")
    rules = _role_rules(key_prefix(robot), "", observer_verbs, records)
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


def _role_rules(prefix: str, tag: str, observer_verbs: Iterable[str], records: Iterable[str]) -> list[dict[str, Any]]:
    """The two roles' rules on the key space ``prefix`` (``novice/<robot>``, or ``novice/*``
    for every robot), their ids starting with ``tag``."""
    kept = [f"{prefix}/{kind}/**" for kind in records]
    streams = [f"{prefix}/state/**", f"{prefix}/camera/**", *kept]
    alive = [f"{prefix}/alive"]
    status = [f"{prefix}/cmd/{verb}" for verb in observer_verbs] + kept
    return [
        {"id": f"{tag}commander-all", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": list(_ALL_MESSAGES), "key_exprs": [f"{prefix}/**"]},
        # What an observer sends to the router ...
        {"id": f"{tag}observer-subscribe", "permission": "allow", "flows": ["ingress"],
         "messages": ["declare_subscriber"], "key_exprs": streams},
        {"id": f"{tag}observer-watch-alive", "permission": "allow", "flows": ["ingress"],
         "messages": ["liveliness_query", "declare_liveliness_subscriber"], "key_exprs": alive},
        {"id": f"{tag}observer-query-status", "permission": "allow", "flows": ["ingress"],
         "messages": ["query"], "key_exprs": status},
        # ... and what the router may send to it.
        {"id": f"{tag}observer-receive", "permission": "allow", "flows": ["egress"],
         "messages": ["put", "delete"], "key_exprs": streams},
        {"id": f"{tag}observer-receive-alive", "permission": "allow", "flows": ["egress"],
         "messages": ["liveliness_token"], "key_exprs": alive},
        {"id": f"{tag}observer-receive-status", "permission": "allow", "flows": ["egress"],
         "messages": ["reply"], "key_exprs": status},
    ]


def fleet_access_control(grants: Mapping[str, Mapping[str, str]], observer_verbs: Iterable[str] = ("status",),
                         records: Iterable[str] = ("job",)) -> dict[str, Any]:
    """The ``access_control`` block of a router that serves several robots (``novice-router
    --access``): ``grants`` gives each user a role per robot, ``"*"`` standing for every robot
    (``{"alice": {"one": "commander", "*": "observer"}}``: alice commands robot one and observes
    the others). Allows add up, so the stronger role wins where two apply; a robot a user has
    no role for is closed to them, beyond seeing that it is alive (``novice fleet``)."""
    observer_verbs, records = tuple(observer_verbs), tuple(records)
    rules: dict[str, dict[str, Any]] = {}
    subjects, policies = [], []
    listing: dict[str, Any] = {
        "id": "fleet-list", "permission": "allow", "flows": ["ingress", "egress"],
        "messages": ["liveliness_query", "declare_liveliness_subscriber", "liveliness_token"],
        "key_exprs": ["novice/*/alive"]}
    rules["fleet-list"] = listing
    for user, roles in sorted(grants.items()):
        ids = ["fleet-list"]
        for robot, role in sorted(roles.items()):
            if role not in ROLES:
                raise BusConfigError(f"access: {user}'s role for {robot!r} is {role!r}, not one of {ROLES}")
            prefix, tag = ("novice/*", "any-") if robot == "*" else (key_prefix(robot), f"{robot}-")
            for rule in _role_rules(prefix, tag, observer_verbs, records):
                rules.setdefault(rule["id"], rule)
                if rule["id"].startswith(f"{tag}{role}-"):
                    ids.append(rule["id"])
        subjects.append({"id": f"user-{user}", "usernames": [user]})
        policies.append({"id": f"user-{user}", "rules": ids, "subjects": [f"user-{user}"]})
    return {"enabled": True, "default_permission": "deny", "rules": list(rules.values()),
            "subjects": subjects, "policies": policies}


def _insert(config: zenoh.Config, key: str, value: Any) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        raise BusConfigError(f"zenoh config {key}: {exc}") from exc


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address, or a name) is this machine's loopback: ``localhost``, or an
    address in 127.0.0.0/8 or ::1. Any other name may resolve anywhere."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _endpoints(name: str, endpoints: str | Sequence[str], allow_plain_remote: bool = False) -> list[str]:
    if isinstance(endpoints, str):
        endpoints = [endpoints]
    out = []
    for endpoint in endpoints:
        if not isinstance(endpoint, str) or "/" not in endpoint:
            raise BusConfigError(f"{name} endpoint {endpoint!r}: expected e.g. {DEFAULT_ENDPOINT}")
        proto, _, rest = endpoint.partition("/")
        host = rest.rsplit(":", 1)[0].strip("[]")
        if not is_loopback(host):
            if proto != "tls" and not allow_plain_remote:
                raise BusConfigError(
                    f"{name} endpoint {endpoint} is not on loopback and not TLS: commands and state would cross "
                    "the network unencrypted. Use tls/HOST:PORT with certificates, or allow plain remote "
                    "endpoints explicitly (zenoh.allow_plain_remote, --allow-plain-remote)")
            # Legitimate for a multi-machine set-up (configuration only), but worth a line.
            log.warning("%s endpoint %s is not on loopback%s", name, endpoint,
                        "" if proto == "tls" else ": UNENCRYPTED, anyone on the network path can read and forge "
                                                  "commands")
        out.append(endpoint)
    return out


def _apply_tls(config: zenoh.Config, tls: BusTls, listen: Sequence[str], connect: Sequence[str]) -> None:
    if any(e.startswith("tls/") for e in listen) and not (tls.certificate and tls.private_key):
        raise BusConfigError("a tls/ listen endpoint needs a certificate and its private key")
    for key, value in (("root_ca_certificate", tls.root_ca), ("listen_certificate", tls.certificate),
                       ("listen_private_key", tls.private_key)):
        if value:
            if not os.path.isfile(value):
                raise BusConfigError(f"TLS {key.replace('_', ' ')}: {value} is not a file")
            _insert(config, f"transport/link/tls/{key}", str(value))


def zenoh_config(
    mode: str,
    listen: str | Sequence[str] = (),
    connect: str | Sequence[str] = (),
    auth: BusAuth | None = None,
    *,
    robot: str = DEFAULT_ROBOT,
    tls: BusTls | None = None,
    allow_plain_remote: bool = False,
) -> zenoh.Config:
    """A zenoh 1.x config with explicit endpoints and no discovery beyond them.

    Multicast scouting is off (DESIGN.md); gossip stays on for routers and peers but
    single-hop and with autoconnect off for every kind, so what it learns never opens a
    connection to an endpoint not configured here. Timestamping keeps zenoh's defaults
    (routers stamp, others do not): nothing here needs ordering across sources. ``robot``
    names the key space the access control rules cover. An endpoint off loopback must be
    ``tls/`` (with ``tls``) unless ``allow_plain_remote``; then it is logged as unencrypted.
    """
    if mode not in MODES:
        raise BusConfigError(f"mode {mode!r}: expected one of {MODES}")
    listen = _endpoints("listen", listen, allow_plain_remote)
    connect = _endpoints("connect", connect, allow_plain_remote)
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
    if tls is not None:
        _apply_tls(config, tls, listen, connect)
    elif any(e.startswith("tls/") for e in listen):
        raise BusConfigError("a tls/ listen endpoint needs a certificate and its private key")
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

"""Bad input (issue 6), where the other suites leave off: property-based and fuzz tests of the
Zenoh command payloads and the daemon's argument checks, and of limits refused before the
wire when a *network* predicts the motion.

The serial decoders, the RAPL-II reply parser, the config loader and the stored files have
their fuzz tests already (``test_labmate_codec``, ``test_crsplus_rapl``, ``test_config``,
``test_store``), and the drivers' own refusals before the wire are shown against the rig
(``test_labmate_hil``, ``test_crsplus_hil``); none of that is repeated here.

What is here, all without a rig:

- The real daemon (``noviced.daemon.Daemon``: its bus, its verbs, its job wrapper) on a
  loopback endpoint with multicast scouting off, its devices replaced by recording fakes built
  on the drivers' abstract interfaces (``drivers.interfaces``), so the public methods' limit
  checks run as in the real drivers and "the wire" is the private backend hooks they call.
  Payloads — arbitrary bytes, JSON that is not an object, nested past the parser's depth,
  NaN/Infinity text, huge numbers — and fuzzed argument objects for every verb go through a
  raw Zenoh query. Properties: exactly one reply, in the error envelope with a code and a
  message naming the key (or saying the payload is not a JSON object); a refused command
  moves nothing; an accepted one moves exactly what was asked; ``status`` answers after.
  The client side too: a reply or a state sample nested past the parser's depth is a
  ``BusError`` or a dropped sample, never an escaping ``RecursionError``.
- The command table's argument validation (``noviced.commands.check_args``, ``refuse_unknown``) called directly.
- The operations (``noviced.skills``) with networks that predict anything at all: a reach the
  network puts outside the configured joint bounds is refused with no arm command; adjusting
  never sends a posture outside the arm's limits; a turn a network predicts beyond the
  configured platform limits is refused before the wire.

Every property runs a fixed, derandomized set of examples (``derandomize=True``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import socket
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from test_bus import raw_replies

from drivers import LimitViolation
from drivers.interfaces import Arm, ArmStatus, BaseStatus, LinkStats, MobileBase, Odometry
from noviced import commands
from noviced import config as configuration
from noviced.bus import BusProtocolError, BusUnavailable, Client, CommandError
from noviced.daemon import Daemon
from noviced.master import NETWORKS
from noviced.robot import ControllerConfig, Robot
from noviced.skills import HEURISTIC, NETWORK, Networks, Skills
from noviced.vision import ImageFeatures, StereoFeatures

ROBOT = "fuzzbot"
WIDTH, HEIGHT = 256, 240


def fuzz(max_examples: int) -> settings:
    """Deterministic settings for every property here: the same examples on every run."""
    return settings(max_examples=max_examples, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def narrow_config() -> configuration.Config:
    """The default configuration with limits narrower than the drivers' own defaults, so a
    refusal shows the *configured* limit was applied, not a driver constant."""
    cfg = configuration.default()
    base = dataclasses.replace(cfg.devices.base, max_move_mm=1500.0, max_turn_deg=45.0)
    joints = dataclasses.replace(cfg.devices.arm.joint_limits_deg, waist=(-90.0, 90.0), shoulder=(-20.0, 100.0))
    arm = dataclasses.replace(cfg.devices.arm, joint_limits_deg=joints)
    return dataclasses.replace(cfg, robot=ROBOT, devices=dataclasses.replace(cfg.devices, base=base, arm=arm))


CFG = narrow_config()
MAX_MOVE = CFG.devices.base.max_move_mm
MAX_TURN = CFG.devices.base.max_turn_deg
GRIP = CFG.devices.arm.gripper_mm
JOINT_BOUNDS = CFG.devices.arm.joint_limits_deg.bounds()


# -- recording fakes on the drivers' interfaces ------------------------------------------------
class RecordingBase(MobileBase):
    """A platform whose backend records every motion instead of framing it: ``wire`` is what
    a real driver would have sent. The limit checks are MobileBase's own (the real driver's)."""

    def __init__(self, limits: Any) -> None:
        super().__init__(limits)
        self.wire: list[tuple[Any, ...]] = []
        self.stops = 0

    def _move(self, distance_mm: float, speed_mm_s: float | None, wait: bool) -> None:
        self.wire.append(("move", distance_mm, speed_mm_s))

    def _turn(self, angle_deg: float, speed_deg_s: float | None, wait: bool) -> None:
        self.wire.append(("turn", angle_deg, speed_deg_s))

    def _set_velocity(self, linear_mm_s: float, angular_deg_s: float) -> None:
        self.wire.append(("velocity", linear_mm_s, angular_deg_s))

    def _stop(self) -> None:
        self.stops += 1

    def _read_odometry(self) -> Odometry:
        return Odometry(0.0, 0.0, 0.0, 0.0)

    def _read_status(self) -> BaseStatus:
        return BaseStatus(moving=False, faults=(), battery_v=24.0)

    def _clear_faults(self) -> None:
        pass

    def link_stats(self) -> LinkStats:
        return LinkStats()

    def close(self) -> None:
        pass


class RecordingArm(Arm):
    """An arm whose backend records every motion; the limit checks are Arm's own."""

    def __init__(self, limits: Any, posture: Sequence[float] = (0.0, 60.0, -60.0, -90.0, 0.0)) -> None:
        super().__init__(limits)
        self.posture = [float(v) for v in posture]
        self.wire: list[tuple[Any, ...]] = []
        self.halts = 0

    def _move_absolute(self, joints_deg: list[float]) -> None:
        self.wire.append(("move_to", list(joints_deg)))
        self.posture = list(joints_deg)

    def _move_incremental(self, deltas_deg: list[float]) -> None:
        self.wire.append(("move_by", list(deltas_deg)))
        self.posture = [p + d for p, d in zip(self.posture, deltas_deg)]

    def _move_joint(self, joint: int, delta_deg: float) -> None:
        self.wire.append(("joint", joint, delta_deg))
        self.posture[joint - 1] += delta_deg

    def _grip(self, width_mm: float) -> None:
        self.wire.append(("grip", width_mm))

    def _set_speed(self, percent: int) -> None:
        self.wire.append(("speed", percent))

    def _read_commanded(self) -> list[float]:
        return list(self.posture)

    def _read_actual(self) -> list[float]:
        return list(self.posture)

    def _open(self) -> None:
        self.wire.append(("open",))

    def _close(self) -> None:
        self.wire.append(("close",))

    def _ready(self) -> None:
        self.wire.append(("ready",))

    def _halt(self) -> None:
        self.halts += 1

    def _read_status(self) -> ArmStatus:
        return ArmStatus(last_error=0, speed_pct=100, homed=True, done=(True,) * 5, limp=(False,) * 5)

    def _clear_faults(self) -> None:
        pass

    def link_stats(self) -> LinkStats:
        return LinkStats()

    def close(self) -> None:
        pass


class FakeCameras:
    """Cameras that are up; what they "see" comes from the Vision fake."""

    def grab(self, after: float | None = None, timeout: float = 2.0) -> None:
        return None

    def stats(self) -> dict[str, Any]:
        return {"left": {"link": "up"}, "right": {"link": "up"}}

    def close(self) -> None:
        pass


def image(gripper: tuple[float, float] | None, target: tuple[float, float] | None,
          slope: float | None = None) -> ImageFeatures:
    return ImageFeatures(gripper=gripper, target=target, edge_y=None if slope is None else 150.0,
                         edge_slope=slope, width=WIDTH, height=HEIGHT)


class SeenVision:
    """Vision that reports a fixed target (and edge slope), and the gripper where a linear
    camera model puts the arm's current posture — or nowhere, with ``gripper=False``."""

    def __init__(self, arm: RecordingArm, target: Sequence[float] = (128.0, 150.0, 120.0, 150.0),
                 slope: float | None = None, gripper: bool = True) -> None:
        self.arm, self.target, self.slope, self.gripper = arm, list(target), slope, gripper

    def stereo(self, _pair: Any) -> StereoFeatures:
        t = self.target
        g: list[float] | None = None
        if self.gripper:
            rotor, shoulder, elbow = self.arm.posture[:3]
            g = [128.0 - 3.0 * rotor, 100.0 + 1.2 * shoulder + 0.8 * elbow,
                 128.0 - 3.0 * rotor + 8.0, 100.0 + 1.2 * shoulder + 0.8 * elbow]
        return StereoFeatures(
            left=image(None if g is None else (g[0], g[1]), (t[0], t[1]), self.slope),
            right=image(None if g is None else (g[2], g[3]), (t[2], t[3]), self.slope),
            capture_time=0.0)


class PredictingNet:
    """A network that predicts whatever it is told, in turn (a badly trained or extrapolating
    net); it keeps no samples."""

    def __init__(self, outputs: Sequence[Sequence[float]], name: str = "fixed") -> None:
        self.outputs = [list(o) for o in outputs]
        self.calls = 0
        self.name = name
        self.training_set: list[Any] = []

    def predict(self, _x: Sequence[float]) -> np.ndarray:
        out = self.outputs[self.calls % len(self.outputs)]
        self.calls += 1
        return np.asarray(out, dtype=np.float64)

    def add(self, *_args: Any, **_kwargs: Any) -> None:
        raise ValueError("this fake keeps no samples")


def networks(**roles: PredictingNet) -> Networks:
    idle = PredictingNet([[0.0, 0.0, 0.0]])
    return Networks(**{role: roles.get(role, idle) for role in NETWORKS})


def robot_with(base: RecordingBase, arm: RecordingArm, vision: SeenVision,
               config: ControllerConfig | None = None) -> Robot:
    cameras: Any = FakeCameras()
    return Robot(base, arm, cameras, vision, config or CFG.controller)  # type: ignore[arg-type]


def base_limits(cfg: configuration.Config = CFG) -> Any:
    return cfg.devices.base.limits()


def arm_limits(cfg: configuration.Config = CFG) -> Any:
    return cfg.devices.arm.limits()


# -- the daemon on loopback, its devices faked ------------------------------------------------
class FakeController:
    """Stands in for the learned controller: records what the daemon asks of it."""

    def __init__(self, skills: Skills | None = None) -> None:
        self.calls: list[str] = []
        self.skills = skills
        self.nets = networks()
        self.failure: Exception | None = None  # what train_all raises, if anything

    def train_all(self, plan: Any, progress: Callable[..., None], networks: Sequence[str]) -> list[Any]:
        self.calls.append("train_all")
        if self.failure is not None:
            raise self.failure
        return []

    def load(self, adopt: bool = True) -> bool:
        self.calls.append("load")
        return False

    def save(self) -> None:
        self.calls.append("save")

    def close(self) -> None:
        pass


@dataclasses.dataclass
class Offline:
    """A Daemon serving on loopback, its devices recording fakes, and a client session."""

    daemon: Daemon
    base: RecordingBase
    arm: RecordingArm
    controller: FakeController
    client: Client

    def ask(self, verb: str, payload: bytes) -> list[dict[str, Any]]:
        """Every reply to one query with exactly this payload, decoded (no client-side JSON
        encoding in the way: NaN and Infinity reach the daemon as text)."""
        return raw_replies(self.client, verb, payload, timeout=5.0)

    def final(self, verb: str, payload: bytes) -> dict[str, Any]:
        """The one final reply; it must be in the command envelope."""
        replies = [r for r in self.ask(verb, payload) if r.get("progress") is not True]
        assert len(replies) == 1, (verb, payload[:80], replies)
        (reply,) = replies
        assert isinstance(reply.get("ok"), bool), reply
        if not reply["ok"]:
            assert reply["zenoh_error"] is True
            error = reply["error"]
            assert isinstance(error.get("code"), str) and error["code"], reply
            assert isinstance(error.get("message"), str) and error["message"], reply
        return reply

    def status_answers(self) -> None:
        reply = self.final("status", b"")
        assert reply["ok"] is True and reply["robot"] == ROBOT, reply

    def moved(self) -> list[tuple[Any, ...]]:
        return self.base.wire + self.arm.wire + [(call,) for call in self.controller.calls if call != "save"]

    def forget(self) -> None:
        """Between examples: not e-stopped (by the daemon's own reset, which also releases
        whatever the stop latched), networks not loaded, nothing recorded."""
        if self.daemon.estopped:
            assert self.final("reset", b"")["ok"] is True
        self.daemon.loaded = False
        self.base.wire.clear()
        self.arm.wire.clear()
        self.controller.calls.clear()


def _free_endpoint() -> str:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


@contextmanager
def offline_daemon(skills: Callable[[RecordingBase, RecordingArm], Skills] | None = None) -> Iterator[Offline]:
    """The real Daemon (bus, verbs, job wrapper, argument checks) with its devices replaced by
    recording fakes carrying the configured limits, as if ``start()`` had opened them."""
    daemon = None
    for attempt in range(3):
        endpoint = _free_endpoint()
        cfg = dataclasses.replace(CFG, zenoh=dataclasses.replace(CFG.zenoh, listen=(endpoint,)))
        try:
            daemon = Daemon(cfg)
            break
        except BusUnavailable:  # the port was taken in between: another one
            if attempt == 2:
                raise
    assert daemon is not None
    base, arm = RecordingBase(base_limits()), RecordingArm(arm_limits())
    controller = FakeController(skills(base, arm) if skills else None)
    devices: Any = daemon.devices
    devices.base, devices.arm, devices.cameras = base, arm, FakeCameras()
    for state in daemon.devices.states.values():
        state.went_up()
    daemon.controller = controller  # type: ignore[assignment]
    daemon.phase = "ready"
    try:
        client = Client(ROBOT, connect=endpoint)
    except BaseException:
        daemon.shutdown()
        raise
    try:
        yield Offline(daemon, base, arm, controller, client)
    finally:
        client.close()
        daemon.shutdown()


# -- what each verb accepts (an independent statement of the documented contract) --------------
QUICK_NO_ARGS = ("status", "config", "reset", "save")
JOB_NO_ARGS = ("load", "dock", "approach", "center", "reach")
VERBS = (*QUICK_NO_ARGS, "stop", *JOB_NO_ARGS, "move", "turn", "joints", "grip", "parallel", "adjust", "train")
KNOWN: dict[str, set[str]] = {
    **{verb: set() for verb in (*QUICK_NO_ARGS, *JOB_NO_ARGS)},
    "move": {"mm"}, "turn": {"deg"}, "joints": {"deg"}, "grip": {"mm"}, "parallel": {"max_turns"},
    "adjust": {"method", "threshold_mm", "max_steps"}, "train": {"networks", "reaching", "adjusting", "turning"},
}
# What a valid command answers with the fakes: the network operations need trained networks.
ACCEPTED = {verb: "untrained" for verb in ("dock", "approach", "center", "reach", "parallel", "adjust")}


def _finite_number(value: Any) -> bool:
    return (isinstance(value, (int, float)) and not isinstance(value, bool)
            and math.isfinite(float(value)))


def _number_ok(value: Any, lo: float, hi: float) -> bool:
    return _finite_number(value) and lo <= value <= hi


def _integer_ok(value: Any, lo: int, hi: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and lo <= value <= hi


def problems(verb: str, args: dict[str, Any]) -> set[str]:
    """Names of what is wrong with ``args`` for ``verb`` (empty: valid). An error reply must
    mention at least one of them."""
    if verb == "stop":
        return set()  # the e-stop takes no arguments and ignores any: it must never be refused
    wrong = set(args) - KNOWN[verb]
    if verb in ("move", "turn", "grip"):
        key = "deg" if verb == "turn" else "mm"
        lo, hi = {"move": (-MAX_MOVE, MAX_MOVE), "turn": (-MAX_TURN, MAX_TURN), "grip": GRIP}[verb]
        if not _number_ok(args.get(key), lo, hi):
            wrong.add(key)
    elif verb == "joints":
        deg = args.get("deg")
        if not (isinstance(deg, list) and len(deg) == 5 and all(_finite_number(v) for v in deg)):
            wrong.add("deg")
        elif not all(lo <= v <= hi for v, (lo, hi) in zip(deg, JOINT_BOUNDS)):
            wrong.add("joint")  # the driver's refusal names the joint: "joint 2 (shoulder) ..."
    elif verb == "parallel":
        if not _integer_ok(args.get("max_turns", 3), 1, 10):
            wrong.add("max_turns")
    elif verb == "adjust":
        if args.get("method", HEURISTIC) not in (HEURISTIC, NETWORK):
            wrong.add("method")
        if "threshold_mm" in args and not _number_ok(args["threshold_mm"], 0.1, 100.0):
            wrong.add("threshold_mm")
        if not _integer_ok(args.get("max_steps", 12), 1, 50):
            wrong.add("max_steps")
    elif verb == "train":
        names = args.get("networks", list(NETWORKS))
        if not (isinstance(names, list) and names and all(isinstance(n, str) for n in names)):
            wrong.add("networks")
        elif set(names) - set(NETWORKS):
            wrong |= set(names) - set(NETWORKS)  # "unknown network(s) bogus"
        elif "adjusting" in names and "reaching" not in names:
            wrong.add("adjusting")  # nothing to perturb: the fake controller's reaching set is empty
        for key, lo, hi, default in (("reaching", 8, 500, 63), ("adjusting", 5, 200, 20), ("turning", 4, 60, 12)):
            if not _integer_ok(args.get(key, default), lo, hi):
                wrong.add(key)
    return wrong


# -- strategies ------------------------------------------------------------------------------
# Integers beyond float range have a test of their own below.
BIG = 10**300
SCALARS = st.one_of(
    st.none(), st.booleans(), st.integers(-BIG, BIG), st.integers(-1000, 1000),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=10),
    st.sampled_from(["1", "nan", "Infinity", "0x10", "1e999", "", "heuristic", *NETWORKS]))
JUNK = st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=6)
                    | st.dictionaries(st.text(max_size=6), inner, max_size=4), max_leaves=12)
JUNK_KEYS = st.one_of(st.text(max_size=8), st.sampled_from(["speed", "MM", "ok", "error", "progress", "", " mm"]))


def around(lo: float, hi: float, lookalikes: bool = True) -> st.SearchStrategy[Any]:
    """Numbers inside, at and just beyond [lo, hi], and (``lookalikes``) what looks like a
    number but is not one (a bool is an int to Python): where a limit check goes wrong."""
    span = max(1.0, hi - lo)
    numbers = st.one_of(
        st.floats(lo - span, hi + span, allow_nan=False),
        st.integers(math.floor(lo - span), math.ceil(hi + span)),
        st.sampled_from([lo, hi, math.nextafter(lo, -math.inf), math.nextafter(hi, math.inf), -0.0]))
    if not lookalikes:
        return numbers
    return numbers | st.sampled_from([True, False, None, f"{(lo + hi) / 2}", [lo], math.nan, math.inf, -math.inf])


def _in(lo: float, hi: float) -> st.SearchStrategy[Any]:
    return st.one_of(st.floats(lo, hi), st.integers(math.ceil(lo), math.floor(hi)))


def _joints(each: Callable[[float, float], st.SearchStrategy[Any]]) -> st.SearchStrategy[list[Any]]:
    return st.tuples(*(each(lo, hi) for lo, hi in JOINT_BOUNDS)).map(list)


# Per verb and key: values the contract accepts, and values at or beyond its edges.
VALID: dict[str, st.SearchStrategy[Any]] = {
    "move.mm": _in(-MAX_MOVE, MAX_MOVE), "turn.deg": _in(-MAX_TURN, MAX_TURN), "grip.mm": _in(*GRIP),
    "joints.deg": _joints(st.floats), "parallel.max_turns": st.integers(1, 10),
    "adjust.threshold_mm": _in(0.1, 100.0), "adjust.max_steps": st.integers(1, 50),
    "adjust.method": st.sampled_from([HEURISTIC, NETWORK]),
    "train.networks": st.lists(st.sampled_from(NETWORKS), min_size=1, max_size=5),
    "train.reaching": st.integers(8, 500), "train.adjusting": st.integers(5, 200), "train.turning": st.integers(4, 60),
}
NEAR: dict[str, st.SearchStrategy[Any]] = {
    "move.mm": around(-MAX_MOVE, MAX_MOVE), "turn.deg": around(-MAX_TURN, MAX_TURN), "grip.mm": around(*GRIP),
    "joints.deg": st.one_of(
        _joints(around),
        # one joint just past its bound, the others fine
        st.tuples(_joints(st.floats), st.integers(0, 4), st.booleans()).map(
            lambda c: [math.nextafter(JOINT_BOUNDS[i][c[2]], math.inf if c[2] else -math.inf) if i == c[1] else v
                       for i, v in enumerate(c[0])]),
        st.lists(around(-180.0, 180.0), max_size=7)),
    "parallel.max_turns": around(1, 10), "adjust.threshold_mm": around(0.1, 100.0), "adjust.max_steps": around(1, 50),
    "adjust.method": st.sampled_from(["guess", "", "HEURISTIC", "network "]),
    "train.networks": st.lists(st.sampled_from([*NETWORKS, "bogus", ""]), max_size=6),
    "train.reaching": around(8, 500), "train.adjusting": around(5, 200), "train.turning": around(4, 60),
}


@st.composite
def verb_and_args(draw: st.DrawFn) -> tuple[str, dict[str, Any]]:
    """A verb and an argument object: each of its own keys missing, valid, at or past the
    edge of its range, or junk; sometimes unknown keys beside them."""
    verb = draw(st.sampled_from(VERBS))
    args: dict[str, Any] = {}
    for key in sorted(KNOWN.get(verb, set())):
        kind = draw(st.sampled_from(["absent", "valid", "valid", "valid", "near", "near", "junk"]))
        if kind != "absent":
            name = f"{verb}.{key}"
            args[key] = draw({"valid": VALID[name], "near": NEAR[name], "junk": JUNK}[kind])
    if draw(st.integers(0, 9)) < 2:
        args.update(draw(st.dictionaries(JUNK_KEYS, JUNK, min_size=1, max_size=3)))
    return verb, args


def nested(depth: int, opening: bytes, closing: bytes, inner: bytes = b"") -> bytes:
    return opening * depth + inner + closing * depth


# Nesting depths: those every parser here reads, and those none does. In between, where
# json.loads gives up depends on the recursion limit and the calling thread's stack (pytest
# and hypothesis both raise the limit, up to 3000), so the test's own decoding would not
# predict the daemon's; either way the reply is in the envelope (bad_payload when too deep).
DEPTHS = st.one_of(st.integers(1, 500), st.integers(5000, 60000))
# Payload bytes that are not a JSON object, or barely are.
PAYLOADS = st.one_of(
    st.binary(max_size=300),
    st.text(max_size=60).map(str.encode),
    JUNK.filter(lambda v: not isinstance(v, dict)).map(lambda v: json.dumps(v).encode()),
    st.sampled_from([b"NaN", b"-Infinity", b"1e999", b"null", b"true", b'"{}"', b"[{}]", b"{", b"}",
                     b"{}{}", b'{"mm": 1}x', b"{'mm': 1}", b'{"mm": 1,}', b"\xef\xbb\xbf[]", b"\x00{}",
                     "[]".encode("utf-16"), b"{\"mm\": NaN", b"\x80"]),
    st.integers(1, 9000).map(lambda n: b"1" * n),  # past 4300 digits Python refuses the int
    DEPTHS.map(lambda n: nested(n, b"[", b"]")),
    st.integers(1, 60000).map(lambda n: b"[" * n),  # never closed: not JSON at any depth
    DEPTHS.map(lambda n: nested(n, b'{"a":', b"}", b"1")),
    DEPTHS.map(lambda n: b'{"mm":' + nested(n, b"[", b"]") + b"}"),
)


def _decodes_to_object(raw: bytes) -> dict[str, Any] | None:
    """What the payload means by the protocol: the argument object, or None (bad_payload)."""
    if not raw.strip():
        return {}
    try:
        value = json.loads(raw)
    except (ValueError, RecursionError):
        return None
    return value if isinstance(value, dict) else None


def check_reply(offline: Offline, verb: str, args: dict[str, Any], reply: dict[str, Any]) -> None:
    """The contract for one decoded argument object: refused, naming what is wrong and moving
    nothing; or accepted, moving exactly what was asked."""
    wrong = problems(verb, args)
    moved = offline.moved()
    event(f"{verb}: " + ("accepted" if not wrong else f"refused {reply.get('error', {}).get('code')}"))
    if wrong:
        assert reply["ok"] is False, (verb, args, reply)
        code, message = reply["error"]["code"], reply["error"]["message"]
        assert code in ("bad_args", "out_of_range"), (verb, args, reply)
        assert any(name in message for name in wrong), (verb, args, wrong, message)
        assert moved == [], (verb, args, moved)
        return
    expected = ACCEPTED.get(verb, "ok")
    if expected == "ok":
        assert reply["ok"] is True, (verb, args, reply)
    else:
        assert reply["ok"] is False and reply["error"]["code"] == expected, (verb, args, reply)
    if verb in ("move", "turn"):
        key = "mm" if verb == "move" else "deg"
        assert offline.base.wire == [(verb, float(args[key]), None)], offline.base.wire
    elif verb == "joints":
        assert offline.arm.wire == [("move_to", [float(v) for v in args["deg"]])], offline.arm.wire
    elif verb == "grip":
        assert offline.arm.wire == [("grip", float(args["mm"]))], offline.arm.wire
    elif verb in ("train", "load"):
        assert moved == [("train_all" if verb == "train" else "load",)], moved
    else:
        assert moved == [], (verb, args, moved)
    if verb == "stop":
        assert offline.daemon.estopped and reply["estopped"] is True


# -- Zenoh command payloads --------------------------------------------------------------------
def test_arbitrary_payload_bytes_get_one_envelope_reply_and_the_daemon_keeps_answering() -> None:
    with offline_daemon() as offline:

        @fuzz(400)
        @given(verb=st.sampled_from(VERBS), raw=PAYLOADS)
        def payload(verb: str, raw: bytes) -> None:
            offline.forget()
            reply = offline.final(verb, raw)
            args = _decodes_to_object(raw)
            if args is None and verb == "stop":
                event("not a JSON object: stop")  # an e-stop acts on any payload at all
                assert reply["ok"] is True and reply["estopped"] is True and offline.daemon.estopped, reply
                assert offline.moved() == []
            elif args is None:
                event("not a JSON object")
                assert reply["ok"] is False and reply["error"]["code"] == "bad_payload", (raw[:80], reply)
                assert "JSON" in reply["error"]["message"], reply
                assert offline.moved() == []
            else:
                check_reply(offline, verb, args, reply)
            offline.forget()
            offline.status_answers()

        payload()


def test_a_payload_nested_past_the_parsers_depth_is_a_bad_payload_not_silence() -> None:
    # Found by the fuzz test above: json.loads raises RecursionError (not a ValueError) on
    # deep nesting; the dispatcher caught it, logged it and dropped the query unanswered, so
    # the client said "no daemon answered". noviced.bus now answers bad_payload.
    with offline_daemon() as offline:
        for raw in (nested(100_000, b"[", b"]"), b'{"mm":' + b"[" * 50_000, nested(5000, b'{"a":', b"}", b"1")):
            for verb in ("move", "status"):
                reply = offline.final(verb, raw)
                assert reply["error"]["code"] == "bad_payload" and "payload" in reply["error"]["message"], reply
            assert offline.final("stop", raw)["estopped"] is True  # a garbled e-stop still stops
        assert offline.moved() == []
        offline.status_answers()


def test_a_client_survives_a_reply_or_a_sample_nested_past_the_parsers_depth() -> None:
    # The same RecursionError on the client side of noviced.bus: it escaped Client.call as
    # a non-BusError, and it ended a subscription's draining thread (no more samples, ever).
    deep = nested(100_000, b"[", b"]")
    with offline_daemon() as offline:
        bus = offline.daemon.bus

        def answer_deep(query: zenoh.Query) -> None:
            query.reply(query.key_expr, deep, encoding="application/json")
            query.drop()

        # Another robot's key space on the daemon's session: nothing else answers there.
        queryable = bus.session.declare_queryable("novice/deep/cmd/status", answer_deep)
        try:
            with Client("deep", connect=offline.daemon.cfg.zenoh.listen[0]) as deep_client:
                with pytest.raises(BusProtocolError, match="outside the command envelope"):
                    deep_client.call("status", timeout=5.0)
        finally:
            queryable.undeclare()
        got: list[Any] = []
        subscription = offline.client.subscribe("state/*", lambda topic, value: got.append((topic, value)))
        try:
            time.sleep(0.2)  # the subscription reaches the router
            bus.publish_bytes("state/pose", deep, encoding="application/json")
            bus.publish_json("state/pose", {"x_mm": 1.0})
            deadline = time.monotonic() + 3.0
            while not got and time.monotonic() < deadline:
                time.sleep(0.02)
            assert got == [("state/pose", {"x_mm": 1.0})]  # the deep one dropped, the next one delivered
        finally:
            subscription.close()


@pytest.mark.slow
def test_fuzzed_arguments_of_every_verb_are_refused_naming_the_key_or_do_exactly_what_was_asked() -> None:
    with offline_daemon() as offline:

        @fuzz(1500)
        @given(case=verb_and_args())
        def arguments(case: tuple[str, dict[str, Any]]) -> None:
            verb, args = case
            offline.forget()
            raw = json.dumps(args, allow_nan=True).encode()  # NaN / Infinity as JSON5-style text
            check_reply(offline, verb, json.loads(raw), offline.final(verb, raw))
            offline.forget()
            offline.status_answers()

        arguments()


@pytest.mark.parametrize(("verb", "args"), [
    ("move", {"mm": 10**400}), ("turn", {"deg": -(10**400)}), ("grip", {"mm": 10**309}),
    ("joints", {"deg": [0, 90, 0, 0, 10**400]}), ("adjust", {"threshold_mm": 10**400}),
])
def test_an_integer_beyond_float_range_is_refused_as_a_bad_argument(verb: str, args: dict[str, Any]) -> None:
    with offline_daemon() as offline:
        reply = offline.final(verb, json.dumps(args).encode())
        assert offline.moved() == []
        assert reply["error"]["code"] in ("bad_args", "out_of_range"), reply
        key = next(iter(args))
        assert key in reply["error"]["message"], reply


def test_a_job_that_raises_something_unexpected_is_not_left_running() -> None:
    with offline_daemon() as offline:
        offline.controller.failure = RuntimeError("the trainer broke")
        reply = offline.final("train", b"{}")
        assert reply["error"]["code"] == "internal" and "the trainer broke" in reply["error"]["message"]
        job = offline.final("status", b"")["job"]
        assert job["name"] == "train" and job["state"] != "running", job


# -- the daemon's validators, called directly ----------------------------------------------------
@fuzz(1500)
@given(key=st.sampled_from(["mm", "deg", "threshold_px"]), value=st.one_of(JUNK, around(-10, 10)),
       bounds=st.tuples(st.floats(-1e6, 1e6), st.floats(0, 1e6)), present=st.booleans())
def test_number_returns_an_in_range_float_or_raises_command_error_naming_the_key(
        key: str, value: Any, bounds: tuple[float, float], present: bool) -> None:
    lo, hi = bounds[0], bounds[0] + bounds[1]
    args = {key: value} if present else {}
    try:
        got = commands.check_args("verb", [commands.Arg(key, "number", "", required=True, bounds=(lo, hi))],
                                  args)[key]
    except CommandError as exc:
        assert exc.code in ("bad_args", "out_of_range") and key in exc.message
        assert not (present and _number_ok(value, lo, hi))
        assert exc.code == ("out_of_range" if present and _finite_number(value) else "bad_args")
    else:
        assert present and _number_ok(value, lo, hi) and isinstance(got, float) and lo <= got <= hi


@fuzz(1500)
@given(key=st.sampled_from(["max_turns", "reaching", "max_steps"]), value=st.one_of(JUNK, around(-5, 60)),
       lo=st.integers(-10, 10), width=st.integers(0, 50), present=st.booleans())
def test_integer_returns_an_in_range_int_or_raises_command_error_naming_the_key(
        key: str, value: Any, lo: int, width: int, present: bool) -> None:
    hi, default = lo + width, lo
    args = {key: value} if present else {}
    try:
        got = commands.check_args("verb", [commands.Arg(key, "integer", "", bounds=(lo, hi), default=default)],
                                  args)[key]
    except CommandError as exc:
        assert exc.code in ("bad_args", "out_of_range") and key in exc.message
        assert present and not _integer_ok(value, lo, hi)
    else:
        assert type(got) is int and lo <= got <= hi and got == (value if present else default)


@fuzz(800)
@given(args=st.dictionaries(JUNK_KEYS, JUNK, max_size=5), allowed=st.sets(JUNK_KEYS, max_size=4))
def test_no_args_refuses_exactly_the_unknown_keys_and_names_them(args: dict[str, Any], allowed: set[str]) -> None:
    unknown = set(args) - allowed
    try:
        commands.refuse_unknown("verb", args, allowed)
    except CommandError as exc:
        assert unknown and exc.code == "bad_args"
        assert all(name in exc.message for name in unknown), (unknown, exc.message)
    else:
        assert not unknown


@fuzz(800)
@given(args=st.dictionaries(JUNK_KEYS, JUNK, max_size=5), allowed=st.sets(JUNK_KEYS, max_size=4))
def test_check_args_refuses_unknown_keys_before_it_judges_values(args: dict[str, Any], allowed: set[str]) -> None:
    unknown = set(args) - allowed
    try:
        commands.check_args("verb", [commands.Arg(name, "number", "") for name in sorted(allowed)], args)
    except CommandError as exc:
        assert exc.code in ("bad_args", "out_of_range")
        if unknown:  # refused for the unknown keys first, naming every one of them
            assert exc.code == "bad_args" and "unknown argument" in exc.message
            assert all(name in exc.message for name in unknown), (unknown, exc.message)
        else:  # the known keys' junk values, never as unknown
            assert "unknown argument" not in exc.message
    else:
        assert not unknown


# -- limits before the wire when a network predicts the motion -------------------------------------
REACH_BOUNDS = CFG.controller.bounds()
WILD = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-400.0, 400.0))
JOINTS3 = st.one_of(
    st.tuples(*(around(lo, hi, lookalikes=False) for lo, hi in REACH_BOUNDS)).map(list),
    st.tuples(*(st.floats(lo, hi) for lo, hi in REACH_BOUNDS)).map(list),
    st.tuples(WILD, WILD, WILD).map(list))


@fuzz(400)
@given(prediction=JOINTS3)
def test_a_reach_the_network_puts_outside_the_joint_bounds_is_refused_with_no_arm_command(
        prediction: list[float]) -> None:
    base, arm = RecordingBase(base_limits()), RecordingArm(arm_limits())
    robot = robot_with(base, arm, SeenVision(arm, gripper=False))
    skills = Skills(robot, networks(reaching=PredictingNet([prediction])), learn=False)
    result = skills.reach()
    inside = all(math.isfinite(v) and lo <= v <= hi for v, (lo, hi) in zip(prediction, REACH_BOUNDS))
    if not (inside and robot.posture_allowed(prediction)):
        assert result.ok is False and result.reason == "target out of reach", result
        assert arm.wire == [] and base.wire == []
        return
    # In bounds: the arm goes there (from above when that is allowed too), and only there.
    assert arm.wire[0] == ("open",) and arm.wire[-1][0] == "move_to", arm.wire
    assert [list(map(float, prediction))] == [w[1][:3] for w in arm.wire[-1:]]
    for entry in arm.wire[1:]:
        arm.limits.check(entry[1])
    assert result.reason == "gripper not seen after reaching"


STEP = st.one_of(st.floats(-8.0, 8.0), st.floats(-8.0, 8.0), WILD)  # mostly plausible corrections


@fuzz(300)
@given(method=st.sampled_from([HEURISTIC, NETWORK]),
       outputs=st.lists(st.tuples(STEP, STEP, STEP), min_size=1, max_size=8),
       start=st.tuples(*(st.floats(lo + 5, hi - 5) for lo, hi in REACH_BOUNDS)), max_steps=st.integers(1, 6))
def test_adjusting_never_sends_a_posture_outside_the_arm_limits_whatever_the_networks_predict(
        method: str, outputs: list[tuple[float, float, float]], start: tuple[float, float, float],
        max_steps: int) -> None:
    base, arm = RecordingBase(base_limits()), RecordingArm(arm_limits())
    robot = robot_with(base, arm, SeenVision(arm))
    if not robot.posture_allowed(start):
        start = (start[0], 60.0, -60.0)
    robot.set_arm(start)
    arm.wire.clear()
    nets = networks(reaching=PredictingNet(outputs), adjusting=PredictingNet(outputs))
    skills = Skills(robot, nets, learn=False)
    result = skills.adjust([150.0, 150.0, 158.0, 150.0], method=method, threshold_px=0.5, max_steps=max_steps)
    assert result.operation == "adjust"  # a Result, never a LimitViolation out of the loop
    for entry in arm.wire:
        assert entry[0] == "move_to", arm.wire
        arm.limits.check(entry[1])  # every posture sent was inside the configured limits
    assert base.wire == []


ROTATIONS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), around(-MAX_TURN, MAX_TURN, lookalikes=False))


@fuzz(300)
@given(rotation=ROTATIONS, operation=st.sampled_from(["center", "parallel"]))
def test_a_turn_a_network_predicts_beyond_the_configured_platform_limit_is_refused_before_the_wire(
        rotation: float, operation: str) -> None:
    base, arm = RecordingBase(base_limits()), RecordingArm(arm_limits())
    robot = robot_with(base, arm, SeenVision(arm, target=(100.0, 150.0, 110.0, 150.0), slope=0.2, gripper=False))
    net = PredictingNet([[rotation]])
    skills = Skills(robot, networks(centering=net, paralleling=net), learn=False)
    run = skills.center if operation == "center" else lambda: skills.parallel(max_turns=1)
    if math.isfinite(rotation) and abs(rotation) <= MAX_TURN:
        assert run().ok
        assert base.wire == [("turn", rotation, None)]
    else:
        with pytest.raises(LimitViolation, match="turn angle"):
            run()
        assert base.wire == []
    assert arm.wire == []


def test_reach_over_the_bus_with_an_out_of_bounds_prediction_fails_and_moves_nothing() -> None:
    def skills(base: RecordingBase, arm: RecordingArm) -> Skills:
        robot = robot_with(base, arm, SeenVision(arm, gripper=False))
        return Skills(robot, networks(reaching=PredictingNet([[0.0, 150.0, -60.0]])), learn=False)

    with offline_daemon(skills) as offline:
        offline.daemon.loaded = True
        reply = offline.final("reach", b"{}")
        assert reply["error"] == {"code": "reach_failed", "message": "reach: target out of reach"}, reply
        assert offline.moved() == []
        offline.status_answers()

"""CrsPlusArm: the NOVICE driver for a CRS Plus arm controller speaking RAPL-II over a serial line.

This module owns the transactions on the wire (``docs/protocols/crsplus.md``):
echo-paced typing (one character, wait for its echo; a wrong or missing echo
kills the line with Ctrl-U and the whole line is retyped; the CR goes out only
when every echo matched), framing of replies up to the ``>>`` prompt, and
recovery when a line's outcome is ambiguous (the CR or its echo lost or
damaged): reads and settings are idempotent and simply repeated, motions are
settled by reading the commanded position back (W0) and comparing it with the
position before and after, so a motion is never executed twice. Damaged
replies are used field by field: an angle is trusted with its PULSES field
or when it equals the value the driver expects, a fixed-width STATUS/SPEED
field when it is expected or read twice. Relative moves are sent so that
0.01-degree rounding does not accumulate. ``halt()`` works from another
thread during a move by writing Ctrl-C directly. A collision stop (``025``) raises
``drivers.ArmCollision``; the controller then refuses motion until ``clear_faults()``
(``CLEAR``). Serial errors close the port
and raise Disconnected; the next call reopens the same URL once and redoes
the connect handshake.
"""

from __future__ import annotations

import collections
import enum
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TypeVar

import serial

from drivers import ArmCollision, DeviceError, Disconnected, DriverError, DriverTimeout, LimitViolation, ProtocolError
from drivers.crsplus import rapl
from drivers.interfaces import Arm, ArmStatus, JointLimits, LinkStats, _check_held
from drivers.line_quality import Attempts, SuccessRate, attempts_for

log = logging.getLogger(__name__)

T = TypeVar("T")

_POLL_S = 0.005  # port read granularity: a read returns as soon as a byte is there
_QUIET_S = 0.02  # silence after a ^U answer that says the controller has nothing more to say
# A lost echo is waited for this many times the slowest of the recent echoes (its 98th
# percentile over the last _ECHO_SAMPLES), but no less than _ECHO_WAIT_MIN_S and no longer than
# the configured echo_timeout_s: a clean line seldom waits at all, and on a noisy one, where
# every tenth echo never comes, the configured 80 ms per lost echo was a third of the time.
# An echo that comes later than the wait only costs a retyping (the resync reads it).
_ECHO_WAIT_FACTOR = 3.0
_ECHO_WAIT_MIN_S = 0.015
_ECHO_SAMPLES = 200
_HALT_REPEAT_S = 0.1  # Ctrl-C is re-sent this often while a halted move has not answered
_PROBE_MAX_S = 1.0  # longest pause between Ctrl-U probes while waiting for a prompt
# Retry budgets grow with the measured line quality (drivers.line_quality) up to this many
# times the configured ones (reads: _READ_CAP_FACTOR): at 5 % of bytes corrupted and 5 % lost
# each way a 33-character MA line types cleanly once in about 1000 tries, and 10 000 leave it
# failing about once in 20 000 (no typing runs anything: retyping is safe, only slow). What an
# attempt needs to cross the line intact, in echo round trips (one typed character and its
# echo each): its typing, then the CR, its echo and the prompt (about 3). A read's odds are
# measured on reads themselves (its reply rows, used field by field, are not a fixed number of
# round trips).
_BUDGET_CAP_FACTOR = 200
_READ_CAP_FACTOR = 20
_AFTER_CR_ROUND_TRIPS = 3
# A controller that keeps answering Ctrl-U, however damaged its answers, is alive: the resync
# goes on probing, up to this long, instead of giving up after the usual wait.
_RESYNC_ALIVE_MAX_S = 30.0
_RAW_REPEATABLE = frozenset({"W0", "W2", "STATUS", "SPEED", "HELP", "NOHELP", "HALT", "LIMP", "NOLIMP"})


def _known_verb(line: str) -> tuple[str, list[str]]:
    """``line``'s verb and arguments; ``LimitViolation`` for a verb the driver does not know."""
    verb, args = rapl.split_command(line)
    if verb not in rapl.KNOWN_VERBS:
        raise LimitViolation(f"crsplus: {verb!r} is not a verb this driver knows (docs/protocols/crsplus.md); "
                             "another RAPL-II verb may move the arm past its limits and the hold, so it is not sent")
    return verb, args


class _Unconfirmed:
    """An ``accept`` function saw a well-formed reading that still needs a second opinion."""


_UNCONFIRMED = _Unconfirmed()


def _hundredths(degrees: float) -> int:
    return int(round(degrees * 100.0))


class _FieldVote:
    """Fixed-width fields of a reply that read the same every time, confirmed one by one.

    A field is trusted when it equals a value the driver expects, when the same
    value is read twice (sound only for fixed-width fields, where a lost
    character breaks the field's form), or when ``certain``. Damage to one
    field then costs a re-read of that field only, not of the whole reply: at
    high line-noise rates whole clean replies are rare.
    """

    def __init__(self, count: int, expected: Sequence[Sequence[object]] = ()) -> None:
        self._expected = [list(e) for e in expected]
        self._seen: list[list[object]] = [[] for _ in range(count)]
        self._value: list[object] = [None] * count
        self._done = [False] * count

    def offer(self, index: int, value: object, certain: bool = False) -> None:
        if value is None or self._done[index]:
            return
        if certain or value in self._seen[index] or any(e[index] == value for e in self._expected):
            self._value[index] = value
            self._done[index] = True
        else:
            self._seen[index].append(value)

    def result(self) -> list[object] | None:
        return list(self._value) if all(self._done) else None


class _Kind(enum.Enum):
    READ = "read"  # idempotent query: repeated on any doubt
    SETTING = "setting"  # idempotent state change: repeated on any doubt
    MOTION = "motion"  # arm motion: W0 decides whether it ran before anything is repeated
    GRIPPER = "gripper"  # gripper motion: idempotent, but waits like a motion
    RAW = "raw"  # a power user's line: never repeated once it may have run


_LONG_WAIT = (_Kind.MOTION, _Kind.GRIPPER, _Kind.RAW)


@dataclass
class _Attempt:
    """What happened to one typing of a command line."""

    sent: bool  # the CR went out after every echo matched
    maybe_ran: bool  # the controller may have executed the line (or a piece of it)
    reply: rapl.Reply | None  # the reply, if it was well formed
    data: bytes  # everything received after the CR (for lenient parsing of reads)


def _may_have_run(data: bytes) -> bool:
    """Did the controller end a line while we were recovering? (A CR echo or a prompt
    that is not the answer to our own Ctrl-U means some line was executed.)"""
    rest = data.replace(rapl.KILL_ANSWER, b"")
    return b"\r" in rest or rapl.PROMPT in rest


def _move_line(target: Sequence[float], before: Sequence[float] | None) -> str:
    """The shortest line that takes the arm to ``target`` (in 0.01 deg) from ``before``, the
    commanded position when the driver knows it exactly: MA, or MI or JOINT with the same
    coordinated path. Every character is one more that line noise can damage, and a damaged
    one costs typing the whole line again: a 6-degree descent is ``MI 0,-6,6,0,0`` rather than
    ``MA 0.63,34.39,-17.57,-106.82,0.63``, about 70 times likelier to cross a bad line intact."""
    lines = [rapl.move_absolute(target)]
    if before is not None:
        steps = [_hundredths(t) - _hundredths(b) for t, b in zip(target, before)]
        lines.append(rapl.move_incremental([s / 100.0 for s in steps]))
        moving = [joint for joint, step in enumerate(steps) if step]
        if len(moving) == 1:
            lines.append(rapl.move_joint(moving[0] + 1, steps[moving[0]] / 100.0))
    return min(lines, key=len)


def _piece_may_move(line: str, failed_at: int) -> bool:
    """Could the piece of a motion ``line`` left in the controller's buffer, when the echo of
    character ``failed_at`` failed, have run as a motion?

    The buffer holds ``line[:failed_at]`` (every echo before matched), then that character,
    as typed, damaged or lost, then whatever the recovery's damaged Ctrl-U bytes became. To
    run, the piece needs one of those bytes damaged into a CR (1 in 255 damaged bytes), and
    each character it lacks (``rapl.motion_completion``) another damaged into a digit or a
    separator (about 1 in 20): a piece two or more short runs as a motion less than once in
    1e9 failed typings at 5 % of bytes corrupted. One short, or none, is treated as run.
    """
    needs = [rapl.motion_completion(line[:end]) for end in (failed_at, failed_at + 1)]
    return any(n is not None and n <= 1 for n in needs)


class CrsPlusArm(Arm):
    """A CRS Plus arm on a serial line (device path, PTY symlink or any pyserial URL)."""

    def __init__(
        self,
        url: str,
        limits: JointLimits | None = None,
        echo_timeout_s: float = 0.08,
        max_retries: int = 10,
        home: bool = True,
        motion_timeout_s: float = 60.0,
    ) -> None:
        super().__init__(limits)
        if not echo_timeout_s > 0 or not motion_timeout_s > 0 or max_retries < 0:
            raise ValueError("echo_timeout_s and motion_timeout_s must be > 0, max_retries >= 0")
        self.url = url
        self.echo_timeout_s = float(echo_timeout_s)
        self.max_retries = int(max_retries)
        self.motion_timeout_s = float(motion_timeout_s)
        self._home_on_connect = home
        self._reply_gap_s = max(0.1, 2.0 * self.echo_timeout_s)
        self._port: serial.Serial | None = None
        self._closed = False
        self._lock = threading.RLock()  # one transaction at a time
        self._write_lock = threading.Lock()  # halt() writes Ctrl-C without the transaction lock
        self._motion_active = False
        self._maybe_moving = True  # until the controller has shown it is idle
        self._halt_requested = threading.Event()
        self._needs_resync = True
        # Re-sends after a damaged or ambiguous outcome are limited by max_retries;
        # retyping before the CR is harmless (nothing ran), so it gets more room:
        # at 2 % of bytes lost each way a 30-character line types cleanly only
        # about one time in four. On a worse line both grow with its measured quality
        # (_budget), so that a job slows down instead of failing.
        self._typing_attempts = 5 * self.max_retries + 1
        # Each typed character's echo is a trial of the line both ways: the budgets follow it.
        self._echoes = SuccessRate(window=200)
        self._echo_times: collections.deque[float] = collections.deque(maxlen=_ECHO_SAMPLES)
        self._echo_wait_s = self.echo_timeout_s  # until the line's echoes have been timed
        self._echoes_timed = 0
        self._reads = SuccessRate(window=50)  # read attempts that gave something usable
        self._most_attempts = 0  # typings of one line
        # What the driver knows of the controller's state (None: unknown, read it).
        self._commanded: list[float] | None = None
        self._requested: list[float] | None = None  # the caller's exact target (see _requested_from)
        self._known_speed: int | None = None
        self._known_homed: bool | None = None
        self._known_limp: tuple[bool, ...] | None = None
        self._known_last_error: int | None = None
        # A collision stop latched in the controller (STATUS then shows 025 whatever ran last);
        # None when unknown (after a reconnect).
        self._fault_latched: bool | None = False
        # Link statistics.
        self._frames_sent = 0
        self._frames_received = 0
        self._retransmits = 0
        self._validation_errors = 0
        self._timeouts = 0
        self._echo_errors = 0
        self._repeats_avoided = 0
        self._reconnects = 0
        self._rtt_last = 0.0
        self._rtt_sum = 0.0
        self._rtt_count = 0
        self._rtt_max = 0.0
        self._bytes_sent = 0
        self._bytes_received = 0

    # ======================================================================================
    # Lifecycle
    # ======================================================================================
    @classmethod
    def open(
        cls,
        url: str,
        limits: JointLimits | None = None,
        echo_timeout_s: float = 0.08,
        max_retries: int = 10,
        home: bool = True,
        motion_timeout_s: float = 60.0,
    ) -> CrsPlusArm:
        """Open the port, get a prompt, send NOHELP, HOME if the controller is not homed.

        The first prompt is waited for up to ``motion_timeout_s``: the arm may be
        finishing a move, and a moving controller does not answer.
        """
        arm = cls(url, limits, echo_timeout_s, max_retries, home, motion_timeout_s)
        try:
            with arm._lock:
                arm._open_port()
                arm._guarded(arm._handshake)
        except BaseException:
            arm.close()
            raise
        return arm

    def close(self) -> None:
        self._closed = True
        with self._write_lock:
            port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except Exception as exc:  # noqa: BLE001 - closing a dead port must not hide the reason we close
                log.debug("crsplus: error closing %s: %s", self.url, exc)

    def reconnect(self, timeout_s: float = 10.0) -> None:
        """Reopen the port and redo the handshake, retrying until it works or ``timeout_s`` passes."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while True:
                try:
                    self._reopen()
                    return
                except DriverError as exc:
                    if time.monotonic() >= deadline:
                        raise Disconnected(f"crsplus: could not reconnect to {self.url}: {exc}") from exc
                time.sleep(0.1)

    def _open_port(self) -> None:
        try:
            port = serial.serial_for_url(
                self.url,
                baudrate=9600,
                bytesize=8,
                parity="N",
                stopbits=1,
                xonxoff=False,
                rtscts=False,
                dsrdtr=False,
                timeout=_POLL_S,
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise Disconnected(f"crsplus: cannot open {self.url}: {exc}") from exc
        with self._write_lock:
            self._port = port

    def _reopen(self) -> None:
        if self._closed:
            raise Disconnected("crsplus: driver closed")
        self._drop_port()
        self._open_port()
        try:
            self._guarded(self._handshake)
        except DriverError:
            self._drop_port()
            raise
        self._reconnects += 1
        log.info("crsplus: reconnected to %s", self.url)

    def _handshake(self) -> None:
        self._forget_state()
        self._resync(time.monotonic() + self.motion_timeout_s)
        self._setting(rapl.NOHELP)
        status = self._status()
        if self._home_on_connect and not status.homed:
            self._home()

    def _forget_state(self) -> None:
        self._needs_resync = True
        self._maybe_moving = True
        self._commanded = None
        self._known_speed = self._known_homed = self._known_limp = self._known_last_error = None
        self._fault_latched = None

    def _drop_port(self) -> None:
        with self._write_lock:
            port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except Exception as exc:  # noqa: BLE001 - the port is already broken; closing it is best effort
                log.debug("crsplus: error closing broken port: %s", exc)

    def _ensure_open(self) -> None:
        if self._closed:
            raise Disconnected("crsplus: driver closed")
        if self._port is None:
            try:
                self._reopen()
            except DriverError as exc:
                raise Disconnected(f"crsplus: {self.url} is gone and reopening failed: {exc}") from exc

    def _guarded(self, fn: Callable[[], T]) -> T:
        """Run ``fn``; serial failures close the port and become Disconnected."""
        try:
            return fn()
        except (serial.SerialException, OSError) as exc:
            self._drop_port()
            raise Disconnected(f"crsplus: link to {self.url} lost: {exc}") from exc
        except (TypeError, AttributeError, ValueError) as exc:
            # pyserial raises these when the port is closed under a running read.
            if self._closed or self._port is None:
                self._drop_port()
                raise Disconnected(f"crsplus: port closed during an operation: {exc}") from exc
            raise

    def _call(self, fn: Callable[[], T]) -> T:
        with self._lock:
            self._ensure_open()
            return self._guarded(fn)

    # ======================================================================================
    # Bytes
    # ======================================================================================
    def _live_port(self) -> serial.Serial:
        port = self._port
        if port is None:
            raise Disconnected("crsplus: port is closed")
        return port

    def _write(self, data: bytes) -> None:
        with self._write_lock:
            self._live_port().write(data)
            self._bytes_sent += len(data)

    def _read_some(self, timeout: float) -> bytes:
        """Whatever arrives first within ``timeout`` (b"" if nothing)."""
        port = self._live_port()
        deadline = time.monotonic() + max(0.0, timeout)
        while True:
            data = port.read(port.in_waiting or 1)
            if data:
                self._bytes_received += len(data)
                return bytes(data)
            if time.monotonic() >= deadline:
                return b""

    def _resync(self, deadline: float) -> bytes:
        """Kill any partial line and wait until the controller is idle at an empty prompt.

        Sends Ctrl-U until the answer ``^U CR LF >>`` arrives followed by
        silence. A moving controller discards Ctrl-U, so this also waits for a
        motion to end. Returns everything received, as evidence of what ran.
        """
        stream = bytearray()
        base_interval = interval = max(self.echo_timeout_s, 0.05)
        alive_until = time.monotonic() + _RESYNC_ALIVE_MAX_S
        while True:
            heard = len(stream)
            if self._halt_requested.is_set() and self._motion_active:
                self._write(rapl.CTRL_C)
                time.sleep(0.003)  # or the receiver, still busy with the Ctrl-C, drops the Ctrl-U
            self._write(rapl.CTRL_U)
            probe_end = time.monotonic() + interval
            while (left := probe_end - time.monotonic()) > 0:
                answered = len(stream) > heard
                chunk = self._read_some(min(left, _QUIET_S) if answered else left)
                if not chunk:
                    if answered:
                        break  # a damaged answer, then quiet: probe again without waiting out the interval
                    continue
                stream += chunk
                while stream.endswith(rapl.KILL_ANSWER):
                    more = self._read_some(_QUIET_S)
                    if not more:
                        self._needs_resync = False
                        self._maybe_moving = False  # it answered Ctrl-U: idle
                        return bytes(stream)
                    stream += more
            now = time.monotonic()
            if len(stream) > heard and now < alive_until:
                # It answered, damaged: a noisy line, not a silent controller. Probe again at
                # once, and give it the usual wait again from now.
                deadline = max(deadline, now + max(2.0, 10.0 * self.echo_timeout_s))
                interval = base_interval
                continue
            if now >= deadline:
                self._timeouts += 1
                raise DriverTimeout(f"crsplus: no prompt from the controller on {self.url} (Ctrl-U unanswered)")
            interval = min(interval * 2.0, _PROBE_MAX_S)

    # ======================================================================================
    # One command line
    # ======================================================================================
    def _budget(self, floor: int, round_trips: int) -> int:
        """Attempts for something that needs ``round_trips`` echo round trips intact, on the
        line as its recent echoes measure it (``floor`` on a clean one)."""
        return attempts_for(self._echoes.lower_bound() ** round_trips, floor, floor * _BUDGET_CAP_FACTOR)

    def _after_cr_attempts(self, line: str) -> Attempts:
        """The re-sends of a line whose outcome after the CR was damaged or ambiguous. Each
        is a whole attempt: its typing too, whose recoveries can make it ambiguous (an answer
        to Ctrl-U damaged into a CR or a prompt: a piece of the line may have run)."""
        return Attempts(lambda: self._budget(self.max_retries + 1, len(line) + _AFTER_CR_ROUND_TRIPS))

    def _resync_deadline(self) -> float:
        # A moving controller ignores Ctrl-U until the motion ends; an idle one
        # answers within milliseconds, so a silent one is gone: do not wait a minute.
        wait = self.motion_timeout_s if self._maybe_moving else max(2.0, 10.0 * self.echo_timeout_s)
        return time.monotonic() + wait

    def _type(self, line: str, kind: _Kind) -> tuple[bool, bytes] | None:
        """Type ``line`` one character at a time, each checked against its echo.

        None when every echo matched (the CR is not sent). Otherwise the line
        is killed (resync), and returned are whether the piece the controller
        held could have moved the arm or the gripper, had it run, and what came
        back, as evidence.
        """
        for index, char in enumerate(line.encode("ascii")):
            written = time.monotonic()
            self._write(bytes([char]))
            echo = self._read_some(self._echo_wait_s)
            self._echoes.record(echo == bytes([char]))
            if echo == bytes([char]):
                self._note_echo(time.monotonic() - written)
                continue
            self._echo_errors += 1
            if not echo:
                self._timeouts += 1
            log.debug("crsplus: echo of %r was %r while typing %r", chr(char), echo, line)
            may_move = kind is _Kind.GRIPPER or (kind is _Kind.MOTION and _piece_may_move(line, index))
            if may_move:
                # A damaged character may have become a CR and started a piece of
                # this move; Ctrl-U is ignored until it ends.
                self._maybe_moving = True
            return may_move, echo + self._resync(self._resync_deadline())
        return None

    def _note_echo(self, seconds: float) -> None:
        self._echo_times.append(seconds)
        self._echoes_timed += 1
        if len(self._echo_times) >= _ECHO_SAMPLES // 4 and self._echoes_timed % 25 == 0:
            slow = sorted(self._echo_times)[int(0.98 * (len(self._echo_times) - 1))]
            self._echo_wait_s = min(self.echo_timeout_s, max(_ECHO_WAIT_MIN_S, _ECHO_WAIT_FACTOR * slow))

    def _attempt(self, line: str, kind: _Kind) -> _Attempt:
        """Type ``line`` paced on the echo (retyping it as often as the echo check
        fails: nothing runs before the CR), send the CR, collect the reply."""
        started = time.monotonic()
        typings = Attempts(lambda: self._budget(self._typing_attempts, len(line)))
        for typing in typings:
            if self._needs_resync or self._live_port().in_waiting:
                self._resync(self._resync_deadline())
            if typing:
                self._retransmits += 1
                started = time.monotonic()
            if kind in (_Kind.MOTION, _Kind.GRIPPER) and self._halt_requested.is_set():
                return _Attempt(sent=False, maybe_ran=False, reply=None, data=b"")
            failure = self._type(line, kind)
            self._most_attempts = max(self._most_attempts, typings.count)
            if failure is None:
                break
            may_move, evidence = failure
            if _may_have_run(evidence):
                # A damaged character became a CR (or a recovery byte did): a piece
                # of the line may have run.
                self._known_last_error = None
                if may_move or kind is not _Kind.MOTION:
                    return _Attempt(sent=False, maybe_ran=True, reply=None, data=b"")
                # The piece the controller held could not have been a motion: if it ran, it
                # was refused (013). Nothing moved, so the line is simply typed again,
                # without reading W0 first, which on a noisy line costs more than the typing.
        else:
            raise ProtocolError(
                f"crsplus: could not type {line!r}: the echo check failed {typings.count} times "
                f"({self._echoes.rate:.0%} of recent echoes intact)"
            )
        is_status = line == rapl.STATUS
        if not is_status:
            self._known_last_error = None
        with self._write_lock:
            if kind in (_Kind.MOTION, _Kind.GRIPPER) and self._halt_requested.is_set():
                # A halt came while the line was typed: its Ctrl-C discards the line, no CR.
                self._needs_resync = True
                return _Attempt(sent=False, maybe_ran=False, reply=None, data=b"")
            self._live_port().write(rapl.CR)
            self._bytes_sent += 1
            if kind in (_Kind.MOTION, _Kind.GRIPPER):
                self._motion_active = True
                self._maybe_moving = True
        self._frames_sent += 1
        data = bytearray()
        while len(data) < len(rapl.CR_ECHO):
            chunk = self._read_some(self.echo_timeout_s)
            if not chunk:
                break
            data += chunk
        if not data.startswith(rapl.CR_ECHO):
            # The CR or its echo was lost or damaged: did the line run? Collect what
            # comes (a read's rows may have survived), then get back to a clean prompt.
            self._echo_errors += 1
            if not data:
                self._timeouts += 1
            log.debug("crsplus: CR echo for %r was %r", line, bytes(data))
            if data:  # something came back: the line ran and a read's rows may be intact
                self._collect(data, kind, search_from=0)
            self._needs_resync = True
            self._resync(self._resync_deadline())
            return _Attempt(sent=True, maybe_ran=True, reply=None, data=bytes(data))
        if not self._collect(data, kind, search_from=len(rapl.CR_ECHO)):
            self._needs_resync = True
            return _Attempt(sent=True, maybe_ran=True, reply=None, data=bytes(data))
        self._frames_received += 1
        self._maybe_moving = False  # the prompt came: nothing is moving
        try:
            reply = rapl.parse_reply(bytes(data))
        except ProtocolError as exc:
            # The prompt came, so the controller is idle at an empty line: no resync needed.
            log.debug("crsplus: damaged reply to %r: %s", line, exc)
            self._validation_errors += 1
            return _Attempt(sent=True, maybe_ran=True, reply=None, data=bytes(data))
        if kind not in (_Kind.MOTION, _Kind.GRIPPER):
            self._note_rtt(time.monotonic() - started)
        if not is_status:
            self._known_last_error = reply.error[0] if reply.error else 0
        if reply.error and reply.error[0] == rapl.COLLISION_STOP:
            self._fault_latched = True
        return _Attempt(sent=True, maybe_ran=True, reply=reply, data=bytes(data))

    def _collect(self, data: bytearray, kind: _Kind, search_from: int) -> bool:
        """Read into ``data`` until the prompt; True if it came.

        Quick replies end after a silence of ``_reply_gap_s``. Motions wait up to
        ``motion_timeout_s``; after a silence, Ctrl-U probes find out whether a
        lost prompt is the reason (a moving controller discards them), and a
        pending halt request re-sends Ctrl-C.
        """
        long_wait = kind in _LONG_WAIT
        now = time.monotonic()
        last_rx = now
        deadline = now + (self.motion_timeout_s if long_wait else 5.0)
        probe_interval = max(0.15, 2.0 * self.echo_timeout_s)
        probe_at = now + probe_interval
        last_ctrl_c = 0.0
        while True:
            index = data.find(rapl.PROMPT, search_from)
            if index >= 0:
                if len(data) > index + len(rapl.PROMPT):
                    self._needs_resync = True  # something followed the prompt
                del data[index + len(rapl.PROMPT) :]
                return True
            now = time.monotonic()
            if now >= deadline:
                self._timeouts += 1
                if kind is _Kind.MOTION or kind is _Kind.GRIPPER:
                    # A move that never ends is a fault: stop the arm before giving up.
                    self._write(rapl.CTRL_C * 3)
                    self._needs_resync = True
                    raise DriverTimeout(f"crsplus: no prompt {self.motion_timeout_s} s after a motion command")
                return False
            if not long_wait and now - last_rx >= self._reply_gap_s:
                self._timeouts += 1
                return False
            if (long_wait and self._halt_requested.is_set() and self._motion_active
                    and now - last_ctrl_c >= _HALT_REPEAT_S):
                self._write(rapl.CTRL_C)
                last_ctrl_c = now
            if long_wait and now >= probe_at and now - last_rx >= probe_interval:
                self._write(rapl.CTRL_U)
                self._needs_resync = True  # its answer may trail the prompt
                probe_interval = min(probe_interval * 2.0, _PROBE_MAX_S)
                probe_at = now + probe_interval
            chunk = self._read_some(0.02)
            if chunk:
                data += chunk
                last_rx = time.monotonic()

    def _note_rtt(self, seconds: float) -> None:
        self._rtt_last = seconds
        self._rtt_sum += seconds
        self._rtt_count += 1
        self._rtt_max = max(self._rtt_max, seconds)

    @staticmethod
    def _raise_device_error(error: tuple[int, str]) -> None:
        code, text = error
        if code == rapl.COLLISION_STOP:
            raise ArmCollision(rapl.DEVICE, code, text, faults=("collision",))
        raise DeviceError(rapl.DEVICE, code, text)

    # -- kinds of transaction ---------------------------------------------------------------------
    def _setting(self, line: str, fine_after_doubt: frozenset[int] = frozenset()) -> None:
        """An idempotent command with no output: repeated until a clean reply.

        ``fine_after_doubt``: error codes that mean success when they answer a
        repetition of a line that may already have run (HOME -> ALREADY HOMED).
        """
        doubt = False
        attempts = self._after_cr_attempts(line)
        for attempt in attempts:
            if attempt:
                self._retransmits += 1
            result = self._attempt(line, _Kind.SETTING)
            reply = result.reply
            if reply is not None and (not reply.lines or reply.error and len(reply.lines) == 1):
                if reply.error:
                    if doubt and reply.error[0] in fine_after_doubt:
                        return
                    self._raise_device_error(reply.error)
                return
            if reply is not None:
                self._validation_errors += 1
                self._needs_resync = True
            doubt = doubt or result.maybe_ran
        raise ProtocolError(f"crsplus: no clean reply to {line!r} after {attempts.count} attempts")

    def _read(self, line: str, accept: Callable[[list[str]], T | _Unconfirmed | None]) -> T:
        """An idempotent query: repeated until ``accept`` finds a trustworthy answer in the lines.

        ``accept`` returns the value, _UNCONFIRMED (a good reading that needs a
        second one to agree) or None (nothing usable in the lines).
        """
        failed = False
        floor = self.max_retries * 2 + 2
        attempts = Attempts(lambda: attempts_for(self._reads.rate, floor, floor * _READ_CAP_FACTOR))
        for _attempt in attempts:
            if failed:
                self._retransmits += 1
            result = self._attempt(line, _Kind.READ)
            if result.reply is not None:
                if result.reply.error:
                    self._raise_device_error(result.reply.error)
                lines = list(result.reply.lines)
            else:
                lines = rapl.complete_lines(result.data)
            value = accept(lines) if result.sent else None
            self._reads.record(value is not None)
            if value is not None and line != rapl.STATUS:
                self._known_last_error = 0  # the query ran (W0, W2 and SPEED cannot fail)
            if value is _UNCONFIRMED:
                failed = False
                continue
            if value is not None:
                return value  # type: ignore[return-value]
            if result.reply is not None:
                self._validation_errors += 1  # well framed, but not what was asked for
            failed = True
        raise ProtocolError(f"crsplus: no trustworthy reply to {line!r} after {attempts.count} attempts")

    def _read_w0(self, candidates: Sequence[Sequence[float]], strict: bool) -> tuple[list[float], int | None]:
        """Commanded joints from W0 and the index of the candidate they equal (or None).

        Each joint is confirmed on its own, from whichever reading first gives
        it intact. Its angle field can lose a digit and still look like an angle,
        so it is never trusted alone: it needs its PULSES field to agree or to
        equal a candidate the driver expects; ``strict`` (deciding whether a
        motion ran) needs the PULSES field and, in addition, a candidate or the
        same value from an earlier reading.
        """
        expected = [[_hundredths(c) for c in candidate] for candidate in candidates]
        confirmed: list[int | None] = [None] * rapl.JOINT_COUNT
        pulse_backed: list[set[int]] = [set() for _ in range(rapl.JOINT_COUNT)]

        def accept(lines: list[str]) -> tuple[list[float], int | None] | _Unconfirmed | None:
            intact = False
            for index, line in enumerate(lines):
                joints = rapl.joints_fields(line)
                if joints is None:
                    continue
                pulses = rapl.pulses_fields(lines[index - 1]) if index > 0 else None
                for joint, value in enumerate(joints):
                    if value is None or confirmed[joint] is not None:
                        continue
                    hundredths = _hundredths(value)
                    count = pulses[joint] if pulses is not None else None
                    backed = count is not None and rapl.pulse_agrees(joint, count, value)
                    expected_value = any(e[joint] == hundredths for e in expected)
                    if strict:
                        ok = backed and (expected_value or hundredths in pulse_backed[joint])
                    else:
                        ok = backed or expected_value
                    if ok:
                        confirmed[joint] = hundredths
                    elif backed:
                        pulse_backed[joint].add(hundredths)
                intact = None not in joints and pulses is not None and None not in pulses
                break
            if None in confirmed:
                return _UNCONFIRMED if intact else None
            result = [int(h) for h in confirmed]  # type: ignore[arg-type]
            which = next((k for k, e in enumerate(expected) if e == result), None)
            return [h / 100.0 for h in result], which

        return self._read(rapl.W0, accept)

    def _read_w2_joints(self) -> list[float]:
        """Actual joints from W2, each confirmed by its PULSES field (joints may come
        from consecutive readings when line noise damages some fields)."""
        confirmed: list[float | None] = [None] * rapl.JOINT_COUNT

        def accept(lines: list[str]) -> list[float] | None:
            for index, line in enumerate(lines):
                joints = rapl.joints_fields(line)
                pulses = rapl.pulses_fields(lines[index - 1]) if index > 0 else None
                if joints is None or pulses is None:
                    continue
                for joint, (value, count) in enumerate(zip(joints, pulses)):
                    if (value is not None and count is not None and rapl.pulse_agrees(joint, count, value)
                            and confirmed[joint] is None):
                        confirmed[joint] = value
                break
            if None in confirmed:
                return None
            return [float(v) for v in confirmed]  # type: ignore[arg-type]

        return self._read(rapl.W2, accept)

    def known_faults(self) -> tuple[str, ...]:
        return ("collision",) if self._fault_latched else ()

    def known_posture(self) -> list[float] | None:
        commanded = self._commanded
        return list(commanded) if commanded is not None else None

    def _commanded_strict(self) -> list[float]:
        """The commanded position, known exactly (from our own commands or a confirmed W0)."""
        if self._commanded is None:
            joints, _ = self._read_w0([], strict=True)
            self._commanded = joints
        return list(self._commanded)

    def _status(self) -> ArmStatus:
        expected = [
            (rapl.COLLISION_STOP if self._fault_latched
             else None if self._fault_latched is None else self._known_last_error),
            self._known_speed,
            self._known_homed,
            (True,) * rapl.JOINT_COUNT,  # STATUS is only answered between motions
            self._known_limp,
        ]
        vote = _FieldVote(5, [expected])

        def accept(lines: list[str]) -> ArmStatus | _Unconfirmed | None:
            intact = False
            for line in lines:
                fields = rapl.status_fields(line)
                if fields is None:
                    continue
                for index, value in enumerate(
                    (fields.last_error, fields.speed_pct, fields.homed, fields.done, fields.limp)
                ):
                    vote.offer(index, value)
                intact = fields.complete() is not None
                break
            result = vote.result()
            if result is None:
                return _UNCONFIRMED if intact else None
            return ArmStatus(*result)  # type: ignore[arg-type]

        status = self._read(rapl.STATUS, accept)
        self._known_speed, self._known_homed = status.speed_pct, status.homed
        self._known_limp, self._known_last_error = status.limp, status.last_error
        self._fault_latched = status.last_error == rapl.COLLISION_STOP
        return status

    def _home(self) -> None:
        try:
            self._setting(rapl.HOME, fine_after_doubt=frozenset({rapl.ALREADY_HOMED}))
        except DeviceError as exc:
            if exc.code == rapl.ALREADY_HOMED:
                self._known_homed = True
            raise
        self._known_homed = True

    def _motion(self, line: str, expected: list[float] | None, before: list[float] | None,
                kind: _Kind = _Kind.MOTION) -> None:
        """Run a motion (or gripper) line; returns once it has stopped.

        ``expected``/``before``: the commanded position after/before the move,
        when the driver knows them; they decide, after an ambiguous outcome,
        whether the move ran (W0 equals ``expected``), did not run (equals
        ``before``: retype) or ran differently (halted or a damaged line: finish
        with MA to ``expected``). Absolute moves without ``before`` are repeated.
        """
        try:
            attempts = self._after_cr_attempts(line)
            for attempt in attempts:
                if attempt:
                    self._retransmits += 1
                result = self._attempt(line, kind)
                reply = result.reply
                if reply is not None and not reply.lines:
                    if kind is not _Kind.GRIPPER:  # the gripper moves no joint: the posture stays known
                        self._commanded = list(expected) if expected is not None else None
                    return
                if reply is not None and reply.error and len(reply.lines) == 1:
                    if reply.error[0] in (rapl.MOTION_HALTED, rapl.COLLISION_STOP):
                        self._commanded = None  # stopped short (or refused while held): read W0
                    self._raise_device_error(reply.error)
                if reply is not None:
                    self._validation_errors += 1
                    self._needs_resync = True
                halted = self._halt_requested.is_set()
                if not result.maybe_ran:
                    if halted:
                        raise DeviceError(rapl.DEVICE, rapl.MOTION_HALTED, rapl.ERROR_TEXTS[rapl.MOTION_HALTED])
                    continue
                if kind is _Kind.GRIPPER or expected is None:
                    self._commanded = None
                    if halted:
                        raise DeviceError(rapl.DEVICE, rapl.MOTION_HALTED, rapl.ERROR_TEXTS[rapl.MOTION_HALTED])
                    continue  # idempotent (gripper, READY): do it again
                candidates = [expected] + ([before] if before is not None else [])
                joints, which = self._read_w0(candidates, strict=True)
                if which == 0:
                    self._repeats_avoided += 1
                    self._commanded = list(expected)
                    log.info("crsplus: %r ran although its reply was lost; not repeated", line)
                    return
                self._commanded = joints
                if halted:
                    raise DeviceError(rapl.DEVICE, rapl.MOTION_HALTED, rapl.ERROR_TEXTS[rapl.MOTION_HALTED])
                if which is None and before is not None:
                    # Halted by line noise or a damaged line ran: finish the job absolutely.
                    log.warning("crsplus: %r ended at %s, not %s; completing with MA", line, joints, expected)
                    line, before = _move_line(expected, joints), joints
                # Otherwise it did not run (or an absolute move ran short): type it again.
            raise ProtocolError(f"crsplus: motion {line!r} not confirmed after {attempts.count} attempts")
        finally:
            self._motion_active = False
            if self._halt_requested.is_set():
                self._needs_resync = True  # Ctrl-C answers may trail
                self._halt_requested.clear()

    # ======================================================================================
    # Arm hooks
    # ======================================================================================
    def _move_absolute(self, joints_deg: list[float]) -> None:
        rapl.move_absolute(joints_deg)  # refused before anything is sent
        expected = [rapl.quantize(j) for j in joints_deg]

        def run() -> None:
            before = self._commanded  # known exactly, or None: then MA, without reading W0 first
            self._motion(_move_line(expected, before), expected, before)
            self._requested = list(joints_deg)

        self._call(run)

    def _requested_from(self, before: list[float]) -> list[float]:
        """Where the caller meant the arm to be, to better than the wire's 0.01 deg.

        Relative moves are sent as the step from the commanded position to the
        nearest 0.01 deg of the caller's cumulative target, so the rounding of
        many small increments does not add up.
        """
        requested = self._requested
        if requested is not None and [_hundredths(r) for r in requested] == [_hundredths(b) for b in before]:
            return list(requested)
        return list(before)

    def _move_incremental(self, deltas_deg: list[float]) -> None:
        for delta in deltas_deg:
            rapl.format_number(delta, "MI increment")  # refused before anything is sent

        def run() -> None:
            before = self._commanded_strict()
            target = [r + d for r, d in zip(self._requested_from(before), deltas_deg)]
            expected = [_hundredths(t) / 100.0 for t in target]
            self.limits.check(expected)  # against what the controller will really do
            steps = [(_hundredths(t) - _hundredths(b)) / 100.0 for t, b in zip(target, before)]
            self._motion(rapl.move_incremental(steps), expected, before)
            self._requested = target

        self._call(run)

    def _move_joint(self, joint: int, delta_deg: float) -> None:
        rapl.format_number(delta_deg, "JOINT increment")

        def run() -> None:
            before = self._commanded_strict()
            target = self._requested_from(before)
            target[joint - 1] += delta_deg
            expected = [_hundredths(t) / 100.0 for t in target]
            self.limits.check(expected)
            step = (_hundredths(target[joint - 1]) - _hundredths(before[joint - 1])) / 100.0
            self._motion(rapl.move_joint(joint, step), expected, before)
            self._requested = target

        self._call(run)

    def _ready(self) -> None:
        self._call(lambda: self._motion(rapl.READY, None, None))

    def _grip(self, width_mm: float) -> None:
        line = rapl.grip(width_mm)
        self._call(lambda: self._motion(line, None, None, _Kind.GRIPPER))

    def _open(self) -> None:
        self._call(lambda: self._motion(rapl.OPEN, None, None, _Kind.GRIPPER))

    def _close(self) -> None:
        self._call(lambda: self._motion(rapl.CLOSE, None, None, _Kind.GRIPPER))

    def _set_speed(self, percent: int) -> None:
        line = rapl.set_speed(percent)

        def run() -> None:
            self._setting(line)
            self._known_speed = percent

        self._call(run)

    def _read_commanded(self) -> list[float]:
        def run() -> list[float]:
            candidates = [self._commanded] if self._commanded is not None else []
            joints, _ = self._read_w0(candidates, strict=False)
            return joints

        return self._call(run)

    def _read_actual(self) -> list[float]:
        return self._call(self._read_w2_joints)

    def _read_status(self) -> ArmStatus:
        return self._call(self._status)

    def _clear_faults(self) -> None:
        """CLEAR: acknowledge a collision stop so the controller takes motion again (doc 5.1).
        Idempotent, so it is simply repeated after an ambiguous outcome."""
        def run() -> None:
            self._setting(rapl.CLEAR)
            self._known_last_error = 0
            self._fault_latched = False

        self._call(run)

    def _halt(self) -> None:
        if self._closed:
            raise Disconnected("crsplus: driver closed")
        # Ctrl-C stops all motion at once and discards a line being typed, moving or idle
        # (docs/protocols/crsplus.md 2.2, 2.3), so it goes out now, ahead of any exchange in
        # flight and without its lock: a motion being typed is then never sent (_attempt
        # checks the request before the CR), one that runs is halted. Idempotent, so a lost
        # or overrun copy is harmless. Its echo is cleared by the next exchange's resync.
        self._halt_requested.set()
        self._needs_resync = True
        try:
            self._write(rapl.CTRL_C * 3)
        except (DriverError, serial.SerialException, OSError) as exc:
            log.warning("crsplus: could not send Ctrl-C: %s", exc)
        while True:
            if self._closed:
                raise Disconnected("crsplus: driver closed")
            if self._motion_active:
                # The moving thread holds the lock and waits for its prompt: it sees the
                # 023 and ends the request (its resync sends Ctrl-C again if need be).
                return
            # Idle: the HALT line too, once the line is free (the controller's own word
            # that nothing moves; it also ends the request).
            if self._lock.acquire(timeout=0.01):
                try:
                    self._ensure_open()
                    self._guarded(self._halt_idle)
                finally:
                    self._lock.release()
                return

    def _halt_idle(self) -> None:
        self._halt_requested.clear()
        self._setting(rapl.HALT)
        self._commanded = None

    # ======================================================================================
    # More of the controller
    # ======================================================================================
    def home(self) -> None:
        """Set the homed reference (RAPL-II HOME: once per power-up; no motion)."""
        self._call(self._home)

    def limp(self, joint: int | None = None) -> None:
        """Motors off for all joints (or one): the arm can be moved by hand; motion is refused."""
        line = rapl.limp(joint)
        self._call(lambda: self._set_limp(line, joint, True))

    def nolimp(self, joint: int | None = None) -> None:
        """Motors on again."""
        line = rapl.nolimp(joint)
        self._call(lambda: self._set_limp(line, joint, False))

    def _set_limp(self, line: str, joint: int | None, limp: bool) -> None:
        self._setting(line)
        self._commanded = None  # a limp arm may be pushed around
        if joint is None:
            self._known_limp = (limp,) * rapl.JOINT_COUNT
        elif self._known_limp is not None:
            flags = list(self._known_limp)
            flags[joint - 1] = limp
            self._known_limp = tuple(flags)

    def speed(self) -> int:
        """The controller's speed setting (RAPL-II ``SPEED``), in percent."""

        def run() -> int:
            vote = _FieldVote(1, [[self._known_speed]])

            def accept(lines: list[str]) -> int | _Unconfirmed | None:
                for line in lines:
                    try:
                        vote.offer(0, rapl.parse_speed(line))
                    except ProtocolError:
                        continue
                    result = vote.result()
                    if result is None:
                        return _UNCONFIRMED
                    speed = result[0]
                    assert isinstance(speed, int)  # what rapl.parse_speed offered
                    return speed
                return None

            value = self._read(rapl.SPEED_QUERY, accept)
            self._known_speed = value
            return value

        return self._call(run)

    def position(self, actual: bool = False) -> rapl.PositionReport:
        """The full W0 (commanded) or W2 (actual) report: pulses, joints and world pose."""
        return self._call(lambda: self._position(rapl.W2 if actual else rapl.W0, require_world=True))

    def _position(self, line: str, require_world: bool) -> rapl.PositionReport:
        def accept(lines: list[str]) -> rapl.PositionReport | None:
            for index in range(len(lines) - 1):
                rows = lines[index : index + 3]
                try:
                    return rapl.parse_position(rows, require_world=require_world)
                except ProtocolError:
                    continue
            return None

        return self._read(line, accept)

    def command(self, text: str) -> list[str]:
        """Send one RAPL-II line and return its output lines; an error line raises DeviceError.

        Moves go through the same limit checks as the typed methods (and are
        run by them); continuous prints (W1/W3/W5) are refused: they never end.
        A verb docs/protocols/crsplus.md does not list is refused before the wire
        (``LimitViolation``): the firmware's other verbs may move the arm past the
        limits and the hold. A line whose outcome is ambiguous is not repeated: ProtocolError.
        """
        line = rapl.check_command_text(text)
        verb, args = _known_verb(line)
        if verb in rapl.CONTINUOUS_VERBS:
            raise LimitViolation(f"crsplus: {verb} prints until interrupted; the driver does not use it")
        if verb in rapl.MOTION_VERBS or verb in rapl.GRIPPER_VERBS:
            self._typed_command(verb, args)
            return []
        if verb == "SPEED" and args:
            if len(args) != 1:
                raise LimitViolation(f"crsplus: SPEED takes one argument, got {args}")
            self.set_speed(rapl.parse_integer_argument(args[0]))
            return []

        if verb == rapl.HOME and not args:
            self.home()
            return []

        def run() -> list[str]:
            attempts = self._after_cr_attempts(line)
            for attempt in attempts:
                if attempt:
                    self._retransmits += 1
                result = self._attempt(line, _Kind.RAW)
                if verb in ("LIMP", "NOLIMP", "HALT"):
                    self._commanded = None
                    self._known_limp = None
                if result.reply is not None:
                    if result.reply.error:
                        self._raise_device_error(result.reply.error)
                    return list(result.reply.lines)
                if result.maybe_ran and verb not in _RAW_REPEATABLE:
                    raise ProtocolError(f"crsplus: reply to {line!r} lost; the line may or may not have run")
            raise ProtocolError(f"crsplus: no clean reply to {line!r} after {attempts.count} attempts")

        return self._call(run)

    def _typed_command(self, verb: str, args: list[str]) -> None:
        numbers = [rapl.parse_number_argument(a) for a in args]
        if verb == "MA":
            self.move_to(numbers)
        elif verb == "MI":
            self.move_by(numbers)
        elif verb == "JOINT":
            if len(args) != 2:
                raise LimitViolation(f"crsplus: JOINT takes a joint number and an angle, got {args}")
            self.move_joint(rapl.parse_integer_argument(args[0]), numbers[1])
        elif verb == "GRIP":
            if len(numbers) != 1:
                raise LimitViolation(f"crsplus: GRIP takes one width, got {args}")
            self.grip(numbers[0])
        elif args:
            raise LimitViolation(f"crsplus: {verb} takes no arguments, got {args}")
        elif verb == "READY":
            self.ready()
        elif verb == "OPEN":
            self.open_gripper()
        else:
            self.close_gripper()

    def write_unpaced(self, text: str, listen_s: float = 0.3) -> bytes:
        """Diagnostics: write a whole line at once, without echo pacing, and return what came back.

        Demonstrates the controller's receiver overrun (characters are lost).
        Moves are checked against the limits as if typed, and a move or a gripper
        command is refused while the arm is held by a protective stop, as every
        motion method is (``MotionInhibited``); the firmware limits still apply to
        whatever a damaged line turns into. The driver resynchronises before its
        next command.
        """
        line = rapl.check_command_text(text)
        verb, args = _known_verb(line)
        if verb in rapl.CONTINUOUS_VERBS:
            raise LimitViolation(f"crsplus: {verb} prints until interrupted; the driver does not use it")
        if verb in rapl.MOTION_VERBS or verb in rapl.GRIPPER_VERBS:
            _check_held("arm", self.inhibited)

        def run() -> bytes:
            self._check_motion_text(verb, args)
            self._write(line.encode("ascii") + rapl.CR)
            received = bytearray()
            while chunk := self._read_some(listen_s):
                received += chunk
            self._needs_resync = True
            self._commanded = None
            self._known_last_error = None
            return bytes(received)

        return self._call(run)

    def _check_motion_text(self, verb: str, args: list[str]) -> None:
        if verb not in rapl.MOTION_VERBS:
            return
        numbers = [rapl.parse_number_argument(a) for a in args]
        if verb == "MA":
            self.limits.check([rapl.quantize(n) for n in numbers])
        elif verb == "MI":
            current = self._commanded_strict()
            if len(numbers) != len(current):
                raise LimitViolation(f"crsplus: MI needs {len(current)} increments, got {len(numbers)}")
            self.limits.check([c + rapl.quantize(n) for c, n in zip(current, numbers)])
        elif verb == "JOINT":
            if len(args) != 2:
                raise LimitViolation(f"crsplus: JOINT takes a joint number and an angle, got {args}")
            joint = rapl.parse_integer_argument(args[0])
            if not 1 <= joint <= rapl.JOINT_COUNT:
                raise LimitViolation(f"crsplus: joint number {joint} outside 1..{rapl.JOINT_COUNT}")
            target = self._commanded_strict()
            target[joint - 1] += rapl.quantize(numbers[1])
            self.limits.check(target)
        elif args:
            raise LimitViolation(f"crsplus: {verb} takes no arguments, got {args}")

    # ======================================================================================
    # Statistics
    # ======================================================================================
    def link_stats(self) -> LinkStats:
        """Counters of the link. ``frames_sent`` counts command lines sent (CRs),
        ``frames_received`` prompts received, ``crc_errors`` replies rejected by
        validation (framing or cross-checks: RAPL-II has no CRC), ``timeouts``
        echoes, replies or prompts that did not come, ``duplicates`` motions found
        to have run after their reply was lost (and therefore not repeated).
        RTT is per command line, first character to prompt, motions excluded. ``quality`` is
        the fraction of recent typed characters whose echo came back intact, ``most_attempts``
        the most typings one line has needed."""
        return LinkStats(
            frames_sent=self._frames_sent,
            frames_received=self._frames_received,
            retransmits=self._retransmits,
            crc_errors=self._validation_errors,
            timeouts=self._timeouts,
            echo_errors=self._echo_errors,
            duplicates=self._repeats_avoided,
            reconnects=self._reconnects,
            rtt_last_s=self._rtt_last,
            rtt_mean_s=self._rtt_sum / self._rtt_count if self._rtt_count else 0.0,
            rtt_max_s=self._rtt_max,
            quality=self._echoes.rate,
            most_attempts=self._most_attempts,
        )

    @property
    def wire_bytes(self) -> tuple[int, int]:
        """(bytes written, bytes read) on the port since the driver was created."""
        return self._bytes_sent, self._bytes_received


__all__ = ["CrsPlusArm"]

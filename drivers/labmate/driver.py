"""The TRC Labmate platform driver: serial link, transactions, retransmission, reconnection.

``LabmateBase`` implements :class:`drivers.interfaces.MobileBase` over a 9600 baud
8N1 line opened by pyserial URL (a device path, the rig's PTY symlink, or
``spy://PATH?file=trace.txt`` for a wire trace). It owns the transaction
layer of ``docs/protocols/labmate.md``: one request in flight at a time under a
lock, a sequence number per request, retransmission of the SAME frame on a
timeout or a corrupt reply (the device suppresses duplicates, so no motion
runs twice), NAKs turned into :class:`drivers.DeviceError`, link failures into
:class:`drivers.Disconnected` with one reopen attempt on the next call, and the
connect handshake (HELLO, SET_GEOMETRY, SET_WATCHDOG). Every byte it sends or
parses goes through ``drivers.labmate.codec``, the one module to swap for
TRC's own protocol.
"""

from __future__ import annotations

import logging
import math
import sys
import threading
import time

import serial

from drivers import DeviceError, Disconnected, DriverTimeout, LimitViolation, ProtocolError
from drivers.interfaces import BaseLimits, BaseStatus, LinkStats, MobileBase, Odometry
from drivers.labmate import codec
from drivers.line_quality import Attempts, SuccessRate, attempts_for

log = logging.getLogger(__name__)

DEVICE = "labmate"
READ_SLICE_S = 0.005  # pyserial read timeout: how often a waiting transaction looks at its deadline
WAIT_POLL_S = 0.02  # wall-time period of GET_STATUS polls while waiting for a move/turn to end
RECONNECT_RETRY_S = 0.05
# A line that keeps answering but damages frames gets up to this many times max_retries + 1
# attempts per exchange, as its measured quality needs (drivers.line_quality).
_BUDGET_CAP_FACTOR = 10
# Faults that a completed wait reports as an interrupted motion (low battery is informational).
_MOTION_COMMANDS = frozenset({codec.Command.MOVE, codec.Command.TURN, codec.Command.SET_VELOCITY})
_MOTION_FAULTS = frozenset({"bumper", "estop", "motor", "encoder", "other"})


class LabmateBase(MobileBase):
    """A Labmate platform on a serial line. Create it with :meth:`open`.

    Thread safety: every public method may be called from any thread. One
    transaction runs at a time; ``move(wait=True)`` and ``turn(wait=True)``
    release the lock between their status polls, so ``stop()`` from another
    thread goes out after at most the transaction in flight (normally one
    round trip, < 60 ms at 9600 baud; on a line that loses every frame,
    ``(max_retries + 1) * (line time + reply_timeout_s)``, about 2 s with the
    defaults, which keep a transaction's failure odds on a line losing 2 % of its
    bytes near 1e-7). On a line that answers but damages more than that, the resends grow
    with its measured quality (``drivers.line_quality``, up to ten times as many), so a
    noisy cable slows a job down instead of failing it; a silent device still counts as
    lost after ``max_retries`` on a clean line (on a noisy one, after as many silent attempts
    as a live device there could take to hear a request intact). The device's watchdog is the
    backstop for a host that goes silent in velocity mode; this driver deliberately sends no
    heartbeat of its own.

    ``move``/``turn`` with ``wait=True`` return once GET_STATUS reports the
    platform stopped; if it stopped with a motion-blocking fault latched
    (bumper, estop, ...) they raise :class:`drivers.DeviceError` with code
    FAULT_ACTIVE naming the fault. A ``stop()`` from another thread ends the
    wait normally.
    """

    def __init__(
        self,
        url: str,
        ticks_per_mm: float,
        wheelbase_mm: float,
        limits: BaseLimits | None,
        watchdog_s: float,
        reply_timeout_s: float,
        max_retries: int,
        default_speed_mm_s: float,
        default_turn_deg_s: float,
    ) -> None:
        super().__init__(limits)
        _require(ticks_per_mm > 0 and math.isfinite(ticks_per_mm), f"ticks_per_mm {ticks_per_mm!r} must be > 0")
        _require(wheelbase_mm > 0 and math.isfinite(wheelbase_mm), f"wheelbase_mm {wheelbase_mm!r} must be > 0")
        _require(0 <= watchdog_s <= 60 and math.isfinite(watchdog_s), f"watchdog_s {watchdog_s!r} outside 0..60 s")
        _require(0 < reply_timeout_s <= 10, f"reply_timeout_s {reply_timeout_s!r} outside (0, 10] s")
        _require(isinstance(max_retries, int) and 0 <= max_retries <= 100,
                 f"max_retries {max_retries!r} outside 0..100")
        _require(
            0 < default_speed_mm_s <= self.limits.max_linear_mm_s,
            f"default_speed_mm_s {default_speed_mm_s!r} outside (0, {self.limits.max_linear_mm_s}]",
        )
        _require(
            0 < default_turn_deg_s <= self.limits.max_angular_deg_s,
            f"default_turn_deg_s {default_turn_deg_s!r} outside (0, {self.limits.max_angular_deg_s}]",
        )
        self.url = url
        self.ticks_per_mm = float(ticks_per_mm)
        self.wheelbase_mm = float(wheelbase_mm)
        self.watchdog_s = float(watchdog_s)
        self.reply_timeout_s = float(reply_timeout_s)
        self.max_retries = max_retries
        self.default_speed_mm_s = float(default_speed_mm_s)
        self.default_turn_deg_s = float(default_turn_deg_s)
        # Encode the connect-time requests now: a geometry that does not fit the wire fails open().
        self._geometry = codec.SetGeometry.from_units(ticks_per_mm, wheelbase_mm)
        self._watchdog = codec.SetWatchdog.from_seconds(watchdog_s)
        self.firmware: codec.HelloReply | None = None
        self._lock = threading.RLock()
        # A stop goes on the wire at once, even while another exchange holds the line (its
        # frame is written between that exchange's bytes, never inside them), and then waits
        # for its acknowledgement like any request; meanwhile other callers hold back, so
        # its acknowledgement is the next exchange. See _stop.
        self._urgent = 0
        self._gate = threading.Condition()
        self._write_lock = threading.Lock()
        self._seq_lock = threading.Lock()
        self._presend: dict[int, codec.Frame | None] = {}  # early-sent seq -> its reply, if seen
        self._stops_sent = 0
        self._port: serial.Serial | None = None
        self._closed = False
        self._decoder = codec.FrameDecoder()
        self._seq = 0
        self._frames_sent = 0
        self._frames_received = 0
        self._retransmits = 0
        self._timeouts = 0
        self._stale_replies = 0
        self._reconnects = 0
        self._rtt_last = 0.0
        self._rtt_sum = 0.0
        self._rtt_count = 0
        self._rtt_max = 0.0
        # Each attempt of an exchange is a trial of the line both ways; past max_retries the
        # resends grow with the measured quality, while the line answers (see _attempts).
        self._replies = SuccessRate(window=100)
        # Of the attempts of exchanges a live device answered in the end, those after which
        # anything came back at all: a device answers only a request it received intact, so
        # on a line that damages requests a live one is silent for a while (see _attempts).
        self._heard = SuccessRate(window=100)
        self._bytes_received = 0
        self._most_attempts = 0

    @classmethod
    def open(
        cls,
        url: str,
        ticks_per_mm: float = 20.0,
        wheelbase_mm: float = 340.0,
        limits: BaseLimits | None = None,
        watchdog_s: float = 0.5,
        reply_timeout_s: float = 0.08,
        max_retries: int = 16,
        default_speed_mm_s: float = 200,
        default_turn_deg_s: float = 45,
    ) -> LabmateBase:
        """Open the line, run the connect handshake and return the driver.

        ``reply_timeout_s`` is the slack allowed for the device on top of the
        line time of the request and of the longest possible reply; after it
        the same frame is sent again, at most ``max_retries`` times while the device is
        silent (more on a line that answers with damaged frames: see the class).
        """
        base = cls(url, ticks_per_mm, wheelbase_mm, limits, watchdog_s, reply_timeout_s, max_retries,
                   default_speed_mm_s, default_turn_deg_s)
        with base._lock:
            try:
                base._connect()
            except BaseException:
                base.close()
                raise
        return base

    # -- MobileBase hooks ----------------------------------------------------
    def _move(self, distance_mm: float, speed_mm_s: float | None, wait: bool) -> None:
        speed = self.default_speed_mm_s if speed_mm_s is None else speed_mm_s
        if not speed > 0:
            raise LimitViolation(
                f"{DEVICE}: move speed {speed!r} mm/s must be > 0 (the sign of the distance sets the direction)")
        request = codec.Move.from_units(distance_mm, speed)
        if request.speed_mm_s < 1:
            raise LimitViolation(f"{DEVICE}: move speed {speed!r} mm/s rounds to 0 mm/s on the wire")
        self._start_motion(request)
        if wait:
            self._wait_until_idle("MOVE")

    def _turn(self, angle_deg: float, speed_deg_s: float | None, wait: bool) -> None:
        rate = self.default_turn_deg_s if speed_deg_s is None else speed_deg_s
        if not rate > 0:
            raise LimitViolation(
                f"{DEVICE}: turn rate {rate!r} deg/s must be > 0 (the sign of the angle sets the direction)")
        request = codec.Turn.from_units(angle_deg, rate)
        if request.rate_centideg_s < 1:
            raise LimitViolation(f"{DEVICE}: turn rate {rate!r} deg/s rounds to 0 on the wire")
        self._start_motion(request)
        if wait:
            self._wait_until_idle("TURN")

    def _set_velocity(self, linear_mm_s: float, angular_deg_s: float) -> None:
        self._start_motion(codec.SetVelocity.from_units(linear_mm_s, angular_deg_s))

    def _start_motion(self, request: codec.Message) -> None:
        """Send a motion command; refused for a latched fault, the error names that fault.

        A fault can latch after a motion has been reported complete (a bumper switch that
        closes as the platform comes to rest against the table): the next motion is then
        refused with FAULT_ACTIVE, and the caller needs to know which fault, as it does
        for a motion ended by one.
        """
        try:
            self._transact(request)
        except DeviceError as exc:
            if exc.code != int(codec.ErrorCode.FAULT_ACTIVE) or exc.faults:
                raise
            latched = tuple(sorted(self._read_status().faults))
            raise DeviceError(DEVICE, exc.code, f"{exc.text} (latched: {', '.join(latched) or 'none'})",
                              faults=latched) from exc

    def _stop(self) -> None:
        request = codec.Stop()
        seq = self._take_seq()
        frame = codec.encode_request(seq, request)
        with self._seq_lock:
            self._presend[seq] = None
            self._stops_sent += 1
        sent_at = None
        try:
            if self._port is not None:
                try:
                    self._write(frame)
                    sent_at = time.monotonic()
                    self._frames_sent += 1
                except Disconnected:
                    pass  # the transaction below reopens the line and sends it again
            self._transact(request, urgent=True, seq=seq, sent_at=sent_at)
        finally:
            with self._seq_lock:
                self._presend.pop(seq, None)

    def _read_odometry(self) -> Odometry:
        reply = self._transact(codec.GetOdometry())
        assert isinstance(reply, codec.OdometryReply)
        return Odometry(reply.x_mm, reply.y_mm, reply.heading_rad, reply.timestamp_s)

    def _read_status(self) -> BaseStatus:
        reply = self._transact(codec.GetStatus())
        assert isinstance(reply, codec.StatusReply)
        names = reply.fault_names
        return BaseStatus(
            moving=reply.moving,
            faults=names,
            battery_v=reply.battery_mv / 1000.0,
            watchdog_tripped="watchdog" in names,
        )

    def _clear_faults(self) -> None:
        """CLEAR_FAULTS: the device's latched faults (a fault whose cause persists latches again)."""
        self._transact(codec.ClearFaults())

    def link_stats(self) -> LinkStats:
        decoded = self._decoder.stats
        mean = self._rtt_sum / self._rtt_count if self._rtt_count else 0.0
        return LinkStats(
            frames_sent=self._frames_sent,
            frames_received=self._frames_received,
            retransmits=self._retransmits,
            # Replies lost to line noise: failed CRC, or failed framing (LEN / end marker).
            crc_errors=decoded.crc_errors + decoded.framing_errors,
            timeouts=self._timeouts,
            duplicates=self._stale_replies,
            reconnects=self._reconnects,
            rtt_last_s=self._rtt_last,
            rtt_mean_s=mean,
            rtt_max_s=self._rtt_max,
            quality=self._replies.rate,
            most_attempts=self._most_attempts,
        )

    def close(self) -> None:
        with self._lock:
            self._closed = True
            self._drop_port()

    # -- reconnection ----------------------------------------------------------
    def reconnect(self, timeout_s: float) -> None:
        """Reopen the line and redo the handshake, retrying until ``timeout_s`` has passed."""
        deadline = time.monotonic() + timeout_s
        last_error: Exception | None = None
        while True:
            with self._lock:
                if self._closed:
                    raise Disconnected(f"{DEVICE}: driver for {self.url} is closed")
                self._drop_port()
                try:
                    self._connect()
                    self._reconnects += 1
                    log.info("%s: reconnected to %s", DEVICE, self.url)
                    return
                except (Disconnected, DriverTimeout, ProtocolError) as exc:
                    last_error = exc
                    self._drop_port()
            if time.monotonic() + RECONNECT_RETRY_S > deadline:
                raise Disconnected(f"{DEVICE}: could not reconnect to {self.url} within {timeout_s} s: {last_error}")
            time.sleep(RECONNECT_RETRY_S)

    def _connect(self) -> None:
        """Open the port and run the handshake (lock held). HELLO resets the device's duplicate memory."""
        try:
            self._port = serial.serial_for_url(
                self.url, baudrate=codec.BAUD, bytesize=8, parity="N", stopbits=1,
                xonxoff=False, rtscts=False, dsrdtr=False, timeout=READ_SLICE_S,
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            self._port = None
            raise Disconnected(f"{DEVICE}: cannot open {self.url}: {exc}") from exc
        self._decoder.reset()
        try:
            hello = self._exchange(codec.Hello())
            assert isinstance(hello, codec.HelloReply)
            if hello.protocol_version != codec.PROTOCOL_VERSION:
                raise ProtocolError(
                    f"{DEVICE}: device speaks protocol version {hello.protocol_version}, "
                    f"this codec speaks {codec.PROTOCOL_VERSION}"
                )
            self.firmware = hello
            if (self.limits.max_linear_mm_s > hello.max_linear_mm_s
                    or self.limits.max_angular_deg_s > hello.max_angular_deg_s):
                log.warning(
                    "%s: configured limits (%.0f mm/s, %.1f deg/s) exceed the firmware's (%d mm/s, %.1f deg/s); "
                    "the device will refuse faster commands", DEVICE, self.limits.max_linear_mm_s,
                    self.limits.max_angular_deg_s, hello.max_linear_mm_s, hello.max_angular_deg_s,
                )
            self._exchange(self._geometry)
            self._exchange(self._watchdog)
        except BaseException:
            self._drop_port()
            raise
        log.info("%s: connected on %s (firmware 0x%04X)", DEVICE, self.url, hello.firmware_version)

    def _ensure_connected(self) -> None:
        if self._closed:
            raise Disconnected(f"{DEVICE}: driver for {self.url} is closed")
        if self._port is None:
            # One reopen attempt per call: a real device comes back at the same (udev) path.
            self._connect()
            self._reconnects += 1
            log.info("%s: reopened %s", DEVICE, self.url)

    def _drop_port(self) -> None:
        port, self._port = self._port, None
        if port is None:
            return
        try:
            port.close()
        except (serial.SerialException, OSError) as exc:
            log.debug("%s: error closing %s: %s", DEVICE, self.url, exc)
        _close_spy_trace(port)

    # -- transactions ------------------------------------------------------------
    def _take_seq(self) -> int:
        with self._seq_lock:
            seq, self._seq = self._seq, (self._seq + 1) & 0xFF
        return seq

    def _transact(self, request: codec.Message, urgent: bool = False, seq: int | None = None,
                  sent_at: float | None = None) -> codec.Reply:
        with self._gate:
            if urgent:
                self._urgent += 1
            else:
                self._gate.wait_for(lambda: self._urgent == 0)
        try:
            with self._lock:
                if self._port is None:
                    sent_at = None  # the early copy went nowhere: the line is reopened below
                self._ensure_connected()
                return self._exchange(request, seq, sent_at)
        finally:
            if urgent:
                with self._gate:
                    self._urgent -= 1
                    self._gate.notify_all()

    def _exchange(self, request: codec.Message, seq: int | None = None, sent_at: float | None = None) -> codec.Reply:
        """One request/reply with retransmission (lock held, port open). ``seq`` and
        ``sent_at``: the request was already written once then, with that sequence number."""
        assert request.COMMAND is not None
        command = request.COMMAND
        name = codec.Command(command).name
        if seq is None:
            seq = self._take_seq()
        frame = codec.encode_request(seq, request)  # LimitViolation here: nothing was sent
        stops_before = self._stops_sent
        window = codec.line_time_s(len(frame) + codec.reply_frame_size(command)) + self.reply_timeout_s
        attempts = self._attempts()
        heard: list[bool] = []
        for attempt in attempts:
            if attempt:
                if command in _MOTION_COMMANDS and self._stops_sent != stops_before:
                    # The device's duplicate memory holds only the last sequence number: after
                    # a stop, a copy of this motion would be executed again, after the stop.
                    raise DriverTimeout(f"{DEVICE}: no reply to {name} (seq {seq}) before a STOP was sent; "
                                        "not sent again")
                self._retransmits += 1
                log.debug("%s: retransmit %s seq %d (attempt %d)", DEVICE, name, seq, attempt + 1)
            bytes_before = self._bytes_received
            if attempt == 0 and sent_at is not None:
                # Its reply may have come while another exchange held the line (kept for us),
                # or be on its way: a full reply window from now, not from the early send.
                reply_frame = self._presend.get(seq) or self._await_reply(
                    seq, max(sent_at + window, time.monotonic() + self.reply_timeout_s))
            else:
                sent_at = time.monotonic()
                self._write(frame)
                self._frames_sent += 1
                reply_frame = self._await_reply(seq, sent_at + window)
            self._replies.record(reply_frame is not None)
            heard.append(self._bytes_received != bytes_before)
            if reply_frame is None:
                continue
            self._most_attempts = max(self._most_attempts, attempts.count)
            for outcome in heard:  # the device is alive: its silences were the line's
                self._heard.record(outcome)
            if attempt == 0:  # Karn: a retransmitted exchange gives no trustworthy RTT sample
                self._record_rtt(time.monotonic() - sent_at)
            reply = codec.decode_reply(command, reply_frame)
            if isinstance(reply, codec.Nak):
                raise DeviceError(DEVICE, reply.code, reply.describe())
            return reply
        raise DriverTimeout(
            f"{DEVICE}: no valid reply to {name} (seq {seq}) after {attempts.count} attempts on {self.url} "
            f"({self._replies.rate:.0%} of recent attempts answered)"
        )

    def _attempts(self) -> Attempts:
        """The attempts of one exchange: ``max_retries`` resends, and more on a line that keeps
        answering but damages what it carries, as many as its measured quality needs (up to
        ``_BUDGET_CAP_FACTOR`` times as many).

        While nothing at all has come back during the exchange, the device may be lost, or
        alive with every request so far damaged on its way (it answers only what it receives
        intact: at 5 % of bytes corrupted and 5 % lost, a MOVE's 14 bytes arrive one time in
        four, and 17 silent attempts in a row came once in 100 MOVEs). It then gets as many
        attempts as a live device on this line needs to be heard once in a million, judged
        by the silences of exchanges a live device answered (the lower bound of that rate, so
        a lost device's own silence does not lengthen its wait). On a clean line that is
        ``max_retries``: a silent device counts as lost as soon as before."""
        floor = self.max_retries + 1
        cap = floor * _BUDGET_CAP_FACTOR
        heard_before = self._bytes_received
        silent_budget = attempts_for(self._heard.lower_bound(), floor, cap)

        def budget() -> int:
            if self._bytes_received == heard_before:
                return silent_budget
            return attempts_for(self._replies.rate, floor, cap)

        return Attempts(budget)

    def _await_reply(self, seq: int, deadline: float) -> codec.Frame | None:
        """The reply frame with ``seq``, or None (timeout, or a corrupt reply: retransmit now)."""
        while True:
            if time.monotonic() >= deadline:
                self._timeouts += 1
                # A partial frame left now would swallow the start of the next reply.
                self._decoder.reset()
                return None
            before = self._decoder.stats
            for frame in self._decoder.feed(self._read()):
                self._frames_received += 1
                if frame.seq == seq and frame.is_reply:
                    return frame
                if frame.is_reply and frame.seq in self._presend:
                    self._presend[frame.seq] = frame  # a stop's acknowledgement: kept for it
                    continue
                # A reply to an earlier attempt of an earlier request (its retransmission was answered twice).
                self._stale_replies += 1
                log.debug("%s: discarded stale reply seq %d (waiting for %d)", DEVICE, frame.seq, seq)
            after = self._decoder.stats
            if after.crc_errors > before.crc_errors or after.framing_errors > before.framing_errors:
                return None

    def _write(self, frame: bytes) -> None:
        port = self._port
        if port is None:
            raise Disconnected(f"{DEVICE}: {self.url} is not open")
        try:
            with self._write_lock:
                port.write(frame)
        except (serial.SerialException, OSError) as exc:
            self._lost(exc)

    def _read(self) -> bytes:
        port = self._port
        assert port is not None
        try:
            data = port.read(port.in_waiting or 1)
        except (serial.SerialException, OSError) as exc:
            self._lost(exc)
            return b""  # not reached
        self._bytes_received += len(data)
        return data

    def _lost(self, exc: BaseException) -> None:
        log.warning("%s: link to %s lost: %s", DEVICE, self.url, exc)
        self._drop_port()
        raise Disconnected(f"{DEVICE}: link to {self.url} lost: {exc}") from exc

    def _record_rtt(self, rtt: float) -> None:
        self._rtt_last = rtt
        self._rtt_sum += rtt
        self._rtt_count += 1
        self._rtt_max = max(self._rtt_max, rtt)

    def _wait_until_idle(self, what: str) -> None:
        """Poll GET_STATUS (lock released in between) until the platform has stopped."""
        while True:
            status = self._read_status()
            if not status.moving:
                stopped_by = sorted(_MOTION_FAULTS.intersection(status.faults))
                if stopped_by:
                    raise DeviceError(
                        DEVICE, int(codec.ErrorCode.FAULT_ACTIVE), f"{what} ended by fault: {', '.join(stopped_by)}",
                        faults=tuple(stopped_by),
                    )
                return
            time.sleep(WAIT_POLL_S)


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise LimitViolation(f"{DEVICE}: {message}")


def _close_spy_trace(port: object) -> None:
    """pyserial's spy:// handler opens its trace file and never closes it; close it with the port."""
    output = getattr(getattr(port, "formatter", None), "output", None)
    if output is not None and output not in (sys.stdout, sys.stderr) and hasattr(output, "close"):
        try:
            output.close()
        except OSError:
            pass


__all__ = ["LabmateBase"]

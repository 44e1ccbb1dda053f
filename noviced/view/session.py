"""The daemon's view session: its channels on the bus's taps and the daemon's log, the
recorder when ``record.enabled``, the live server when ``live.enabled``, and, on the rig, a
sampler of the rig's truth for ``/rig/truth`` (plain HTTP to the rig's control URL; the
daemon imports nothing of the rig). A recording or a live view that cannot start is
reported, in ``status()`` and the log, and the daemon runs on without it."""

from __future__ import annotations

import datetime as _dt
import json
import logging
import threading
import urllib.error
import urllib.request
from collections.abc import Mapping, Sequence
from typing import Any

from noviced import config as configuration
from noviced.bus import Bus
from noviced.view import ViewError
from noviced.view.channels import ViewChannels
from noviced.view.live import LiveServer
from noviced.view.recorder import Recorder

log = logging.getLogger(__name__)

_TRUTH_TIMEOUT_S = 2.0


class ViewSession:
    """Built from the configuration; ``start()`` attaches everything, ``close()`` detaches it
    and finishes the recording."""

    def __init__(self, cfg: configuration.Config, bus: Bus, rig_info: Mapping[str, Any] | None = None,
                 verbs: Sequence[str] = ()) -> None:
        self.cfg = cfg
        self.bus = bus
        rig_url = (rig_info or {}).get("control")
        self._truth_url = f"{str(rig_url).rstrip('/')}/truth" if rig_url and cfg.record.truth_hz > 0 else None
        self.channels = ViewChannels(cfg.view.arm_mount_mm, cfg.view.arm_links_mm, truth=self._truth_url is not None)
        self.recorder: Recorder | None = None
        self.error: str | None = None
        if cfg.record.enabled:
            record = cfg.record
            start = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
            self.recorder = Recorder(self.channels, configuration.recording_path(cfg),
                                     name=record.name.format(robot=cfg.robot, start=start), robot=cfg.robot,
                                     max_file_bytes=int(record.max_file_mb * 1e6),
                                     max_file_age_s=record.max_file_age_s, budget_bytes=int(record.budget_mb * 1e6),
                                     flush_s=record.flush_s)
        self.live: LiveServer | None = None
        self.live_error: str | None = None
        if cfg.live.enabled:
            self.live = LiveServer(self.channels, robot=cfg.robot, endpoint=own_endpoint(cfg), verbs=verbs,
                                   host=cfg.live.host, port=cfg.live.port, auth=cfg.auth.enabled)
        self._stop = threading.Event()
        self._truth_thread: threading.Thread | None = None

    @property
    def active(self) -> bool:
        """Whether anything consumes the channels."""
        return self.recorder is not None or self.live is not None

    def start(self) -> None:
        if not self.active:
            return
        if self.recorder is not None:
            try:
                self.recorder.start()
            except ViewError as exc:
                self.error = str(exc)
                log.error("%s; running without a recording", exc)
                self.recorder = None
        if self.live is not None:
            try:
                self.live.start()
            except ViewError as exc:
                self.live_error = str(exc)
                log.error("%s; running without the live view", exc)
                self.live = None
        if self.recorder is None and self.live is None:
            return
        self.bus.add_publication_tap(self.channels.publication)
        self.bus.add_command_tap(self.channels.command)
        logging.getLogger().addHandler(self.channels.log_handler)
        if self._truth_url is not None:
            self._truth_thread = threading.Thread(target=self._sample_truth, name="noviced-truth", daemon=True)
            self._truth_thread.start()

    def status(self) -> dict[str, Any] | None:
        """For ``status`` and ``state/health``: the recording's state (None when none is configured)."""
        if self.recorder is not None:
            return self.recorder.status()
        if self.error is not None:
            return {"recording": False, "error": self.error}
        return None

    def live_status(self) -> dict[str, Any] | None:
        """The live view's state (None when it is not configured)."""
        if self.live is not None:
            return self.live.status()
        if self.live_error is not None:
            return {"serving": False, "error": self.live_error}
        return None

    def close(self) -> None:
        self._stop.set()
        logging.getLogger().removeHandler(self.channels.log_handler)
        self.bus.remove_taps(self.channels.publication, self.channels.command)
        if self._truth_thread is not None:
            self._truth_thread.join(_TRUTH_TIMEOUT_S + 1.0)
        if self.live is not None:
            self.live.close()
        if self.recorder is not None:
            self.recorder.close()

    def _sample_truth(self) -> None:
        assert self._truth_url is not None
        period = 1.0 / self.cfg.record.truth_hz
        failures = 0
        while not self._stop.wait(period):
            try:
                with urllib.request.urlopen(self._truth_url, timeout=_TRUTH_TIMEOUT_S) as reply:
                    body = json.loads(reply.read())
                truth = body.get("result") if isinstance(body, dict) and body.get("ok") is True else None
                if isinstance(truth, dict):
                    self.channels.truth(truth)
                failures = 0
            except (OSError, ValueError, urllib.error.URLError) as exc:
                failures += 1
                if failures == 1:
                    log.warning("rig truth from %s: %s (retrying)", self._truth_url, exc)


def own_endpoint(cfg: configuration.Config) -> str:
    """Where a client on this machine reaches the daemon's bus: its first listening endpoint
    (an unspecified address as loopback), else the router it connects to."""
    if cfg.zenoh.listen:
        endpoint = cfg.zenoh.listen[0]
        for unspecified in ("/0.0.0.0:", "/[::]:"):
            endpoint = endpoint.replace(unspecified, "/127.0.0.1:")
        return endpoint
    return cfg.zenoh.connect[0]

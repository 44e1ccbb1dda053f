"""``novice-router`` (``noviced.router``) as a child process, for the tests and benchmarks that
put a fleet's Zenoh router between daemons and clients."""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Sequence
from typing import Self

from harness.errors import HarnessError


class RouterProcess:
    """``novice-router --listen LISTEN [--connect ENDPOINT ...] [OPTIONS]``, once it says it is
    up. ``kill()`` ends it without a goodbye (SIGKILL), ``close()`` with SIGTERM."""

    def __init__(self, listen: str, connect: Sequence[str] = (), options: Sequence[str] = ()) -> None:
        args = [sys.executable, "-m", "noviced.router", "--listen", listen, *options]
        for endpoint in connect:
            args += ["--connect", endpoint]
        self.endpoint = listen
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line.startswith("novice-router: up"):
            self.kill()
            raise HarnessError(f"novice-router on {listen} did not start (it said {line!r})")

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                pass
        self.kill()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

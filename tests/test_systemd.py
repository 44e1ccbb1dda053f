"""The systemd unit: `systemd-analyze verify` passes and the offline security rating is at
most 3.0 (issue 4). ExecStart is pointed at this checkout's noviced for the check."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parent.parent / "systemd" / "noviced.service"
ANALYZE = shutil.which("systemd-analyze")
pytestmark = pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze is not installed on this machine")


def _local_unit(tmp_path: Path) -> Path:
    noviced = Path(sys.executable).parent / "noviced"
    assert noviced.exists(), noviced
    text = UNIT.read_text().replace("/opt/novice/.venv/bin/noviced", str(noviced))
    unit = tmp_path / "noviced.service"
    unit.write_text(text)
    return unit


def test_the_unit_is_notify_with_a_watchdog_and_verifies(tmp_path):
    text = UNIT.read_text()
    for line in ("Type=notify", "Restart=on-failure", "DynamicUser=yes", "StateDirectory=noviced",
                 "DevicePolicy=closed"):
        assert re.search(rf"^{re.escape(line)}$", text, re.MULTILINE), line
    assert re.search(r"^WatchdogSec=\d+s$", text, re.MULTILINE)
    done = subprocess.run([ANALYZE, "verify", str(_local_unit(tmp_path))], capture_output=True, text=True,
                          timeout=60, check=False)
    assert done.returncode == 0, done.stderr
    assert "noviced.service" not in done.stderr, done.stderr  # no warnings about our unit


def test_the_security_exposure_is_at_most_3(tmp_path):
    done = subprocess.run([ANALYZE, "security", "--offline=true", str(_local_unit(tmp_path))],
                          capture_output=True, text=True, timeout=60, check=False)
    found = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", done.stdout)
    assert found, done.stdout[-500:] + done.stderr
    assert float(found.group(1)) <= 3.0, found.group(0)

"""``pytest --robot=CONFIG``: the HIL suite on the devices a configuration names, as a lab
runs it on its robot. Here the robot is the rig started by hand (``novice-rig`` as a
process of its own, on an open floor) and the configuration is the one written for it
(``harness.sim``), so the suite reaches it only through that file: the serial lines and
camera streams it names, opened by the registry. The hardware-safe subset must pass on it;
everything else is skipped, each skip saying why.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from xml.etree import ElementTree

import pytest

from harness import RigProcess
from harness.toml import to_toml
from noviced import config as configuration

pytestmark = [pytest.mark.hil, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
SUITE = ["tests/test_contract_base.py", "tests/test_contract_arm.py", "tests/test_contract_cameras.py",
         "tests/test_labmate_hil.py"]
# The table 8 m ahead: room for the platform contract's drives and turns.
OPEN_FLOOR = "[table]\nx_mm = 8000.0\n[target]\nx_mm = 7780.0\n"


def test_the_hil_suite_runs_its_hardware_safe_subset_on_a_configuration(tmp_path: Path) -> None:
    scene = tmp_path / "open-floor.toml"
    scene.write_text(OPEN_FLOOR)
    robot = tmp_path / "robot.toml"
    report = tmp_path / "report.xml"
    with RigProcess(["--scene", str(scene), "--time-scale", "20", "--workdir", str(tmp_path / "rig")]) as rig:
        robot.write_text(to_toml(configuration.to_dict(configuration.for_rig(configuration.default(), rig.info))))
        done = subprocess.run(
            [sys.executable, "-m", "pytest", "-p", "no:xdist", "-p", "no:cacheprovider", "-q", "-rs",
             f"--robot={robot}", f"--junitxml={report}", *SUITE],
            cwd=ROOT, capture_output=True, text=True, timeout=900, check=False)
    assert done.returncode == 0, done.stdout[-6000:] + done.stderr[-2000:]
    cases = ElementTree.parse(report).getroot().iter("testcase")
    outcome: dict[str, str] = {}
    reasons: dict[str, str] = {}
    for case in cases:
        name = f"{case.get('classname')}.{case.get('name')}"
        skipped = case.find("skipped")
        failed = case.find("failure") is not None or case.find("error") is not None
        outcome[name] = "failed" if failed else "skipped" if skipped is not None else "passed"
        if skipped is not None:
            reasons[name] = skipped.get("message", "")
    on_robot = {name: state for name, state in outcome.items() if "[robot]" in name or "[robot-" in name}
    # Every contract test ran on the configured devices: passed, or a truth check skipped with its reason.
    assert len(on_robot) >= 30 and "failed" not in outcome.values(), outcome
    assert [n for n, s in on_robot.items() if s == "passed"] and all(
        "truth check skipped on the --robot devices" in reasons[n] for n, s in on_robot.items() if s == "skipped")
    truth_skips = sorted(n for n, s in on_robot.items() if s == "skipped")
    assert any("latched_fault" in n for n in truth_skips) and any("collision_stop" in n for n in truth_skips), \
        truth_skips
    # The rig-internals suite was collected and skipped as a whole, saying why.
    labmate = [n for n in outcome if "test_labmate_hil" in n]
    assert labmate and all(outcome[n] == "skipped" and "sim only" in reasons[n] for n in labmate)
    # pytest printed each skip and its reason (-rs), as a lab would read them.
    assert "truth check skipped on the --robot devices: it latches a bumper fault" in done.stdout
    assert "sim only (run it with --robot=sim)" in done.stdout
    passed = sum(state == "passed" for state in on_robot.values())
    print(f"\n--robot={robot.name}: {passed} contract tests passed on the configured devices, "
          f"{len(truth_skips)} truth checks skipped ({', '.join(n.rsplit('.', 1)[1] for n in truth_skips)}), "
          f"{len(labmate)} sim-only tests skipped")


def test_a_broken_robot_configuration_is_a_usage_error_naming_the_key(tmp_path: Path) -> None:
    robot = tmp_path / "robot.toml"
    robot.write_text('[devices.base]\ninterface = "labmate"\nport = "/dev/ttyS0"\nspeed = 3\n')
    done = subprocess.run([sys.executable, "-m", "pytest", "-p", "no:xdist", "-p", "no:cacheprovider", "-q",
                           f"--robot={robot}", "tests/test_contract_base.py"],
                          cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 4, (done.returncode, done.stdout[-2000:], done.stderr[-2000:])  # usage error
    assert "devices.base.speed" in done.stderr + done.stdout, done.stderr[-2000:]

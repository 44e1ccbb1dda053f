"""The backend registry: every backend opened from its configuration section as the daemon
reads it (a TOML file through ``noviced.config.load``), a bad section failing with the key
named, the keys every backend of a kind shares, no PyBullet in the virtual backends, and
an all-virtual daemon configuration opening and supervising with no hardware and no rig."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import drivers
from drivers import DriverError, SectionError, registry
from drivers.camera import StereoCamera
from drivers.crsplus import CrsPlusArm
from drivers.interfaces import Arm, MobileBase, StereoPair
from drivers.labmate import LabmateBase
from drivers.virtual import VirtualArm, VirtualBase, VirtualCameras
from noviced import config as configuration
from noviced.config import ConfigError

REPO = Path(__file__).resolve().parents[1]

ALL_VIRTUAL = """
[devices.base]
interface = "virtual"
max_move_mm = 1500.0

[devices.arm]
interface = "virtual"
speed_pct = 40

[devices.arm.joint_limits_deg]
waist = [-90.0, 90.0]

[devices.cameras]
interface = "virtual"
width = 128
"""

ON_THE_RIG = """
[devices.base]
port = "{labmate}"
max_retries = 20

[devices.arm]
interface = "crsplus"
port = "{crsplus}"
home_on_connect = true

[devices.cameras]
left = "{left}"
right = "{right}"
width = 256
open_timeout_s = 3.0
"""


def load(tmp_path: Path, text: str) -> configuration.Config:
    path = tmp_path / "noviced.toml"
    path.write_text(text)
    return configuration.load(path)


@pytest.fixture
def rig_devices(tmp_path: Path) -> Iterator[dict[str, Any]]:
    """The Labmate and CRS Plus emulators on PTYs and a camera server: the rig without PyBullet."""
    from simrig.camera_server import CameraServer
    from simrig.clock import SimClock
    from simrig.crsplus_emu import CrsPlusEmulator
    from simrig.labmate_emu import LabmateEmulator
    from simrig.models import ArmModel, BaseModel
    from simrig.pty_link import PtyLink

    clock = SimClock(50.0)
    labmate_link = PtyLink(str(tmp_path / "labmate"), 9600, seed=1)
    crsplus_link = PtyLink(str(tmp_path / "crsplus"), 9600, seed=1)
    labmate = LabmateEmulator(labmate_link, BaseModel(clock, seed=1), clock)
    crsplus = CrsPlusEmulator(crsplus_link, ArmModel(clock, seed=1), clock)
    labmate.start()
    crsplus.start()
    try:
        with CameraServer(("left", "right"), max_fps=30.0) as server:
            for name in server.names:
                server.publish(name, np.full((192, 256, 3), 90, dtype=np.uint8))
            yield {"labmate": labmate_link.link_path, "crsplus": crsplus_link.link_path,
                   "left": server.url("left"), "right": server.url("right")}
    finally:
        for emulator, link in ((labmate, labmate_link), (crsplus, crsplus_link)):
            emulator.close()
            link.close()


# -- opening every backend from the file ------------------------------------------------------
def test_an_all_virtual_file_opens_the_virtual_backends(tmp_path: Path) -> None:
    cfg = load(tmp_path, ALL_VIRTUAL)
    assert (cfg.devices.base.interface, cfg.devices.arm.interface, cfg.devices.cameras.interface) == \
        ("virtual", "virtual", "virtual")
    with drivers.open_base(cfg.devices.base) as base, drivers.open_arm(cfg.devices.arm) as arm:
        cameras = drivers.open_cameras(cfg.devices.cameras)
        try:
            assert isinstance(base, VirtualBase) and isinstance(base, MobileBase)
            assert isinstance(arm, VirtualArm) and isinstance(arm, Arm)
            assert isinstance(cameras, VirtualCameras) and isinstance(cameras, StereoPair)
            assert base.limits.max_distance_mm == 1500.0
            assert arm.limits.bounds_deg[0] == (-90.0, 90.0) and arm.status().speed_pct == 40
            assert cameras.grab().left.image.shape == (96, 128, 3)  # height: 3/4 of the width
        finally:
            cameras.close()


def test_the_real_backends_open_from_the_file_on_the_rig(tmp_path: Path, rig_devices: dict[str, Any]) -> None:
    cfg = load(tmp_path, ON_THE_RIG.format(**rig_devices))
    assert (cfg.devices.base.interface, cfg.devices.arm.interface, cfg.devices.cameras.interface) == \
        ("labmate", "crsplus", "videocapture")  # the base and cameras by default
    with drivers.open_base(cfg.devices.base) as base, drivers.open_arm(cfg.devices.arm) as arm:
        cameras = drivers.open_cameras(cfg.devices.cameras)
        try:
            assert isinstance(base, LabmateBase) and base.max_retries == 20
            assert isinstance(arm, CrsPlusArm) and arm.status().homed
            assert isinstance(cameras, StereoCamera)
            base.move(50.0)
            assert base.odometry().x_mm == pytest.approx(50.0, abs=3.0)
            arm.move_joint(1, 5.0)
            assert arm.commanded()[0] == pytest.approx(5.0, abs=0.01)
            assert cameras.grab(timeout=3.0).left.image.shape == (192, 256, 3)
        finally:
            cameras.close()


def test_a_plain_table_opens_as_a_parsed_section_does() -> None:
    with registry.open_base({"interface": "virtual", "max_turn_deg": 30.0}) as base:
        assert base.limits.max_turn_deg == 30.0
        with pytest.raises(drivers.LimitViolation, match="30"):
            base.turn(31.0)


# -- bad sections name their key ----------------------------------------------------------------
@pytest.mark.parametrize("opener, table, key, words", [
    (registry.open_base, {"interface": "virtual", "port": "/dev/ttyS0"}, "devices.base.port", "unknown key"),
    (registry.open_base, {"interface": "labmat"}, "devices.base.interface", "is not one of labmate, virtual"),
    (registry.open_base, {"interface": 3}, "devices.base.interface", "expected a string"),
    (registry.open_base, {"interface": "virtual", "duration_scale": 20}, "devices.base.duration_scale",
     "out of range 0..10"),
    (registry.open_base, {"ticks_per_mm": "many"}, "devices.base.ticks_per_mm", "expected a number"),
    (registry.open_base, {"interface": "virtual", "speed_mm_s": 600.0}, "devices.base.speed_mm_s",
     "above devices.base.max_speed_mm_s (500)"),
    (registry.open_arm, {"interface": "virtual", "joint_limits_deg": {"waist": [10, -10]}},
     "devices.arm.joint_limits_deg.waist", "low end"),
    (registry.open_arm, {"echo_timeout": 0.1}, "devices.arm.echo_timeout", "unknown key"),
    (registry.open_arm, {"interface": "virtual", "speed_pct": 0}, "devices.arm.speed_pct", "out of range 1..100"),
    (registry.open_cameras, {"interface": "virtual", "left": "/dev/video0"}, "devices.cameras.left", "unknown key"),
    (registry.open_cameras, {"left": "COM3"}, "devices.cameras.left", "neither a V4L2 device"),
    (registry.open_cameras, {"interface": "v4l2"}, "devices.cameras.interface", "videocapture, virtual"),
])
def test_a_bad_section_fails_naming_the_key(opener: Any, table: dict[str, Any], key: str, words: str) -> None:
    with pytest.raises(SectionError) as caught:
        opener(table)
    assert isinstance(caught.value, DriverError) and isinstance(caught.value, ValueError)
    assert len(caught.value.problems) == 1, caught.value.problems
    assert caught.value.problems[0].startswith(f"config key {key}: ") and words in caught.value.problems[0]


def test_every_problem_of_a_section_is_reported_together() -> None:
    with pytest.raises(SectionError) as caught:
        registry.open_base({"interface": "virtual", "port": "/dev/x", "watchdog_s": 0, "max_move_mm": -1})
    keys = sorted(p.split(":")[0].removeprefix("config key ") for p in caught.value.problems)
    assert keys == ["devices.base.max_move_mm", "devices.base.port", "devices.base.watchdog_s"]


def test_the_daemon_file_names_a_bad_device_key(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as caught:
        load(tmp_path, '[devices.base]\ninterface = "virtual"\nport = "/dev/ttyS0"\n'
                       '[devices.arm]\ninterface = "scara"\n[devices.cameras]\ninterface = "virtual"\nfps = 3\n')
    assert [p.split(":")[0] for p in caught.value.problems] == [
        "config key devices.base.port", "config key devices.arm.interface", "config key devices.cameras.fps"]
    assert "crsplus, virtual" in caught.value.problems[1]
    # A bad interface hides the table's other keys, and no check across sections fires on it.
    with pytest.raises(ConfigError) as caught:
        configuration.from_dict({"devices": {"base": {"interface": "tank", "max_speed_mm_s": 50.0}}})
    assert caught.value.problems == ['config key devices.base.interface: "tank" is not one of labmate, virtual']


def test_a_parsed_section_of_another_device_is_refused() -> None:
    arm_section = configuration.default().devices.arm
    with pytest.raises(SectionError, match="devices.base"):
        registry.open_base(arm_section)  # type: ignore[arg-type]


def test_a_virtual_config_round_trips() -> None:
    cfg = configuration.from_dict({"devices": {"base": {"interface": "virtual", "duration_scale": 0.5},
                                               "cameras": {"interface": "virtual", "frame_rate_hz": 15}}})
    data = configuration.to_dict(cfg)
    assert data["devices"]["base"]["interface"] == "virtual" and "port" not in data["devices"]["base"]
    assert configuration.from_dict(data) == cfg


# -- the shape every backend of a kind shares -------------------------------------------------
@pytest.mark.parametrize("table, shared", [
    (registry.BASES, ("interface", "speed_mm_s", "turn_speed_deg_s", "max_speed_mm_s", "max_turn_speed_deg_s",
                      "max_move_mm", "max_turn_deg")),
    (registry.ARMS, ("interface", "gripper_mm", "speed_pct", "joint_limits_deg")),
    (registry.CAMERAS, ("interface", "width", "height")),
], ids=["base", "arm", "cameras"])
def test_every_backend_of_a_kind_has_the_shared_keys_alike(table: dict[str, type], shared: tuple[str, ...]) -> None:
    specs: dict[str, Any] = {}
    for interface, section in table.items():
        made = section()
        assert made.interface == interface
        by_name = {f.name: f for f in dataclasses.fields(section)}
        for name in shared:
            assert name in by_name, (interface, name)
            if name == "interface":
                continue
            f = by_name[name]
            described = (f.default if f.default_factory is dataclasses.MISSING else f.default_factory(),
                         f.metadata.get("spec"), f.metadata.get("unit"))
            assert specs.setdefault(name, described) == described, (interface, name)
        # The sub-table, where there is one, comes last (in TOML it ends its parent's keys).
        names = list(by_name)
        assert all(name != "joint_limits_deg" for name in names[:-1])


def test_the_virtual_backends_import_neither_pybullet_nor_simrig() -> None:
    code = ("import sys, drivers.virtual, drivers.registry, noviced.devices; "
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('pybullet', 'simrig')); "
            "print(bad); sys.exit(1 if bad else 0)")
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                            timeout=60, check=False)
    assert result.returncode == 0, result.stdout + result.stderr


# -- the daemon's devices, all virtual ------------------------------------------------------------
def test_the_daemons_devices_open_an_all_virtual_config_and_supervise_it(tmp_path: Path) -> None:
    from noviced.devices import Devices

    devices = Devices(load(tmp_path, ALL_VIRTUAL))
    try:
        assert devices.open(threading.Event())
        assert devices.down() == []
        devices.start(idle=lambda: True, period_s=0.02)
        assert devices.base is not None and devices.arm is not None and devices.cameras is not None
        assert devices.arm.status().speed_pct == 40  # the daemon set the section's speed after its halt
        devices.base.move(120.0)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and (devices.odometry is None or devices.odometry.x_mm < 119.0):
            time.sleep(0.02)
        assert devices.odometry is not None and devices.odometry.x_mm == pytest.approx(120.0, abs=1e-6)
        assert devices.base_status is not None and devices.base_status.faults == ()
        while time.monotonic() < deadline and devices.arm_actual_deg is None:
            time.sleep(0.02)
        assert devices.arm_actual_deg == [0.0, 90.0, 0.0, 0.0, 0.0]
        devices.hold("test e-stop")
        with pytest.raises(drivers.MotionInhibited):
            devices.base.move(10.0)
        devices.release("test e-stop")
        assert devices.as_dict()["cameras"]["state"] == "up"
    finally:
        devices.close()

"""The daemon's configuration: the example file, round trips, each kind of error naming its
key, several errors at once, the mappings onto drivers and controller, credentials, --check."""

from __future__ import annotations

import dataclasses
import inspect
import json
import logging
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from noviced import NovicedError, config
from noviced.config import ConfigError

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "systemd" / "noviced.example.toml"
DOC = REPO / "docs" / "configuration.md"


def problems_of(data: dict) -> list[str]:
    with pytest.raises(ConfigError) as caught:
        config.from_dict(data)
    assert str(caught.value) == "\n".join(caught.value.problems)
    return caught.value.problems


def only_problem(data: dict) -> str:
    problems = problems_of(data)
    assert len(problems) == 1, problems
    return problems[0]


# -- the example, the docs and the defaults -------------------------------------------------
def test_example_loads_unchanged_and_is_the_defaults() -> None:
    assert config.load(EXAMPLE) == config.default()


def test_example_and_docs_name_every_key() -> None:
    example, doc = EXAMPLE.read_text(), DOC.read_text()
    for info in config.schema():
        assert f"`{info.key}`" in doc, info.key
        name = info.key.rsplit(".", 1)[-1]
        assert re.search(rf"^(# )?(\[\[auth\.)?{re.escape(name)}\b", example, re.MULTILINE), info.key


def test_the_docs_key_tables_are_the_schemas(tmp_path: Path) -> None:
    text = DOC.read_text()
    assert text.count("<!-- reference: ") == len(config.REFERENCE_TABLES) == 2
    assert config.with_reference(text) == text, "run python -m noviced.config --reference docs/configuration.md"
    every = config.reference_table("every")
    assert "| `controller.navigation.bumper_retries` | integer | `3` | 0..20 |" in every
    assert "| `auth.users[].name` | string | (required) | `[A-Za-z0-9_.@-]{1,64}` |" in every
    assert "devices.cameras.frame_rate_hz" in config.reference_table("virtual") and "frame_rate_hz" not in every
    stale = tmp_path / "configuration.md"
    stale.write_text(text.replace("| `robot` | string |", "| `robot` | text |"))
    command = [sys.executable, "-m", "noviced.config", "--reference", str(stale)]
    rewritten = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=60, check=False)
    assert (rewritten.returncode, rewritten.stdout) == (0, f"{stale}: rewritten\n") and stale.read_text() == text
    again = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=60, check=False)
    assert (again.returncode, again.stdout) == (0, f"{stale}: up to date\n")


def test_default_round_trips_through_to_dict_and_json() -> None:
    cfg = config.default()
    data = config.to_dict(cfg)
    assert config.from_dict(data) == cfg
    assert config.from_dict(json.loads(json.dumps(data))) == cfg
    assert data["devices"]["arm"]["joint_limits_deg"]["waist"] == [-175.0, 175.0]
    assert data["sim"]["seed"] is None


def test_a_changed_config_round_trips() -> None:
    cfg = config.from_dict({
        "robot": "lab-2", "devices": {"arm": {"speed_pct": 40, "joint_limits_deg": {"waist": [-90, 90]}},
                                      "cameras": {"height": 240}},
        "zenoh": {"mode": "client", "connect": ["tcp/[::1]:7447"]},
        "auth": {"enabled": True, "users": [{"name": "op", "password_file": "/etc/noviced/op", "role": "commander"}]},
        "sim": {"seed": 8, "time_scale": 10},
    })
    assert cfg.zenoh.listen == ()  # the router's default listen endpoint does not apply to a client
    assert cfg.devices.arm.joint_limits_deg.waist == (-90.0, 90.0)
    assert config.from_dict(config.to_dict(cfg)) == cfg


def test_config_error_is_a_noviced_error_and_a_value_error() -> None:
    assert issubclass(ConfigError, NovicedError) and issubclass(ConfigError, ValueError)


# -- each kind of error names its key -------------------------------------------------------
def test_out_of_range_names_key_and_range() -> None:
    assert only_problem({"devices": {"arm": {"speed_pct": 150}}}) == \
        "config key devices.arm.speed_pct: 150 is out of range 1..100"
    assert only_problem({"loop": {"rate_hz": 0.5}}) == "config key loop.rate_hz: 0.5 is out of range 1..200"
    assert "(0, 10]" in only_problem({"devices": {"base": {"reply_timeout_s": 0}}})


def test_unknown_key_at_top_level_and_nested() -> None:
    top = only_problem({"robots": "novice"})
    assert top.startswith("config key robots: unknown key") and "robot" in top
    nested = only_problem({"devices": {"arm": {"sped_pct": 50}}})
    assert nested.startswith("config key devices.arm.sped_pct: unknown key") and "speed_pct" in nested
    deep = only_problem({"devices": {"arm": {"joint_limits_deg": {"wrist": [0, 1]}}}})
    assert deep.startswith("config key devices.arm.joint_limits_deg.wrist: unknown key")
    user = only_problem({"auth": {"users": [{"name": "a", "pasword_file": "/x"}]}})
    assert user.startswith("config key auth.users[0].pasword_file: unknown key")


@pytest.mark.parametrize("data, key, expected", [
    ({"loop": {"rate_hz": "fast"}}, "loop.rate_hz", 'expected a number, got string "fast"'),
    ({"devices": {"base": {"max_retries": 2.5}}}, "devices.base.max_retries", "expected an integer, got float 2.5"),
    ({"devices": {"arm": {"home_on_connect": 1}}}, "devices.arm.home_on_connect", "expected true or false"),
    ({"devices": {"arm": {"speed_pct": True}}}, "devices.arm.speed_pct", "expected an integer, got boolean"),
    ({"devices": {"base": {"port": 3}}}, "devices.base.port", "expected a string"),
    ({"devices": {"cameras": "left"}}, "devices.cameras", "expected a table"),
    ({"controller": {"rotor_deg": [1, 2, 3]}}, "controller.rotor_deg", "expected an array of 2 numbers"),
    ({"zenoh": {"listen": "tcp/127.0.0.1:7447"}}, "zenoh.listen", "expected an array"),
    ({"publish": {"pose": float("nan")}}, "publish.pose", "finite"),
])
def test_wrong_type_names_key(data: dict, key: str, expected: str) -> None:
    problem = only_problem(data)
    assert problem.startswith(f"config key {key}: ") and expected in problem, problem


@pytest.mark.parametrize("name", ["Novice", "", "a" * 33, "robot/1", "ro bot", "novice*"])
def test_bad_robot_name(name: str) -> None:
    problem = only_problem({"robot": name})
    assert problem.startswith("config key robot: ") and "[a-z0-9_-]{1,32}" in problem


@pytest.mark.parametrize("endpoint", [
    "tcp/127.0.0.1", "127.0.0.1:7447", "tls/127.0.0.1:7447", "tcp/127.0.0.1:0", "tcp/127.0.0.1:70000",
    "tcp/300.1.1.1:7447", "tcp/[::g]:7447", "tcp/::1:7447", "tcp/127.0.0.1:7447#iface=lo", "tcp/-bad-:7447",
])
def test_bad_endpoint(endpoint: str) -> None:
    problem = only_problem({"zenoh": {"listen": ["tcp/127.0.0.1:7447", endpoint]}})
    assert problem.startswith("config key zenoh.listen[1]: "), problem


@pytest.mark.parametrize("endpoint", ["tcp/127.0.0.1:7447", "udp/127.0.0.1:7448", "tcp/[::1]:7447",
                                      "tcp/localhost:7447", "tls/zenohd.lab.example:7447"])
def test_good_endpoint(endpoint: str) -> None:
    assert config.from_dict({"zenoh": {"mode": "client", "connect": [endpoint]}}).zenoh.connect == (endpoint,)


def test_a_plain_endpoint_off_loopback_needs_the_explicit_opt_in() -> None:
    remote = "tcp/zenohd.lab.example:7447"
    assert "is not on loopback and not TLS" in only_problem({"zenoh": {"mode": "client", "connect": [remote]}})
    allowed = config.from_dict({"zenoh": {"mode": "client", "connect": [remote], "allow_plain_remote": True}})
    assert allowed.zenoh.connect == (remote,)


def test_duplicate_endpoint() -> None:
    assert "listed twice" in only_problem({"zenoh": {"listen": ["tcp/127.0.0.1:7447", "tcp/127.0.0.1:7447"]}})


def test_multicast_scouting_cannot_be_enabled() -> None:
    problem = only_problem({"zenoh": {"scouting": {"multicast": {"enabled": True}}}})
    assert problem.startswith("config key zenoh.scouting.multicast.enabled: ")
    assert "always off" in problem and "cannot be enabled" in problem
    assert config.from_dict({"zenoh": {"scouting": {"multicast": {"enabled": False}}}}) == config.default()
    other = only_problem({"zenoh": {"multicast_scouting": True}})
    assert other.startswith("config key zenoh.multicast_scouting: unknown key") and "cannot be enabled" in other
    assert "zenoh.scouting.gossip" in only_problem({"zenoh": {"scouting": {"gossip": {"enabled": True}}}})


def test_duplicate_auth_user() -> None:
    users = [{"name": "op", "password_file": "/a", "role": "commander"}, {"name": "op", "password_file": "/b"}]
    problem = only_problem({"auth": {"enabled": True, "users": users}})
    assert problem.startswith("config key auth.users[1].name: ") and "auth.users[0]" in problem


def test_enabled_auth_without_users() -> None:
    assert only_problem({"auth": {"enabled": True}}).startswith("config key auth.users: ")


def test_enabled_auth_needs_password_files_but_disabled_does_not() -> None:
    users = [{"name": "op", "role": "commander"}]
    assert config.from_dict({"auth": {"enabled": False, "users": users}}).auth.users[0].password_file == ""
    problem = only_problem({"auth": {"enabled": True, "users": users}})
    assert problem.startswith("config key auth.users[0].password_file: ") and "auth.enabled" in problem


def test_auth_user_fields() -> None:
    problems = problems_of({"auth": {"users": [{"role": "admin", "password_file": "hunter2"}]}})
    assert any(p.startswith("config key auth.users[0].name: missing") for p in problems)
    assert any(p.startswith("config key auth.users[0].role: ") and "commander" in p for p in problems)
    assert any(p.startswith("config key auth.users[0].password_file: ") and "not the password" in p
               for p in problems)
    assert len(problems) == 3


def test_several_errors_are_reported_together() -> None:
    problems = problems_of({
        "robot": "Bad Name",
        "colour": "red",
        "devices": {"arm": {"speed_pct": 0, "joint_limits_deg": {"waist": [10, -10]}}, "base": {"port": "COM1"}},
        "loop": {"rate_hz": "x"},
        "zenoh": {"mode": "broker", "listen": ["nowhere"], "scouting": {"multicast": {"enabled": True}}},
        "auth": {"enabled": True},
    })
    keys = [p.split(":", 1)[0].removeprefix("config key ") for p in problems]
    assert sorted(keys) == sorted([
        "robot", "colour", "devices.arm.speed_pct", "devices.arm.joint_limits_deg.waist", "devices.base.port",
        "loop.rate_hz", "zenoh.mode", "zenoh.listen[0]", "zenoh.scouting.multicast.enabled", "auth.users"])


def test_load_reports_every_problem_of_a_file(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text('robot = "x y"\n[devices.arm]\nspeed_pct = 150\n[publish]\ncamera = 31.0\n')
    with pytest.raises(ConfigError) as caught:
        config.load(path)
    assert len(caught.value.problems) == 3
    assert "config key devices.arm.speed_pct: 150 is out of range 1..100" in caught.value.problems


def test_unreadable_or_invalid_toml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        config.load(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[devices\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        config.load(broken)


# -- checks across keys ---------------------------------------------------------------------
@pytest.mark.parametrize("data, key, words", [
    ({"devices": {"base": {"speed_mm_s": 600}}}, "devices.base.speed_mm_s", "devices.base.max_speed_mm_s"),
    ({"devices": {"base": {"turn_speed_deg_s": 100}}}, "devices.base.turn_speed_deg_s", "max_turn_speed_deg_s (90)"),
    ({"controller": {"rotor_deg": [-30, 30]}, "devices": {"arm": {"joint_limits_deg": {"waist": [-20, 20]}}}},
     "controller.rotor_deg", "devices.arm.joint_limits_deg.waist"),
    ({"devices": {"arm": {"joint_limits_deg": {"wrist_roll": [10, 20]}}}}, "controller.park_deg", "joint 5"),
    ({"controller": {"gripper_closed_mm": 80}}, "controller.gripper_closed_mm", "0..75"),
    ({"controller": {"gripper_open_mm": 10, "gripper_closed_mm": 20}}, "controller.gripper_closed_mm", "below"),
    ({"controller": {"grasp_tolerance_mm": 3}}, "controller.grasp_tolerance_mm", "reach_threshold_mm"),
    ({"controller": {"navigation": {"past_table_mm": 3000}}, "devices": {"base": {"max_move_mm": 2000}}},
     "controller.navigation.past_table_mm", "max_move_mm"),
    ({"publish": {"pose": 50}}, "publish.pose", "loop.rate_hz (20)"),
    ({"zenoh": {"mode": "client"}}, "zenoh.connect", "client"),
    ({"zenoh": {"mode": "client", "listen": ["tcp/127.0.0.1:7447"], "connect": ["tcp/127.0.0.1:7447"]}},
     "zenoh.listen", "client"),
    ({"zenoh": {"listen": []}}, "zenoh.listen", "zenoh.connect"),
    ({"sim": {"scene": "scene.toml", "seed": 3}}, "sim.seed", "sim.scene"),
])
def test_cross_key_checks(data: dict, key: str, words: str) -> None:
    problem = only_problem(data)
    assert problem.startswith(f"config key {key}: ") and words in problem, problem


def test_a_lower_speed_limit_names_every_speed_above_it() -> None:
    problems = problems_of({"devices": {"base": {"max_speed_mm_s": 100}}})
    assert [p.split(":")[0] for p in problems] == [
        "config key devices.base.speed_mm_s", "config key controller.approach_speed_mm_s",
        "config key controller.navigation.speed_mm_s", "config key controller.navigation.creep_speed_mm_s"]
    assert all(p.endswith("is above devices.base.max_speed_mm_s (100)") for p in problems)


def test_cross_checks_skip_keys_that_are_already_wrong() -> None:
    # A bad maximum must not also produce "speed above the maximum" noise.
    assert only_problem({"devices": {"base": {"max_speed_mm_s": -1}}}).startswith(
        "config key devices.base.max_speed_mm_s: ")


def test_non_loopback_listen_is_refused_unless_allowed_then_a_warning(caplog: pytest.LogCaptureFixture) -> None:
    listen = ["tcp/127.0.0.1:7447", "tcp/0.0.0.0:7448", "tcp/[::1]:7449"]
    assert only_problem({"zenoh": {"listen": listen}}).startswith("config key zenoh.listen[1]: ")
    with caplog.at_level(logging.WARNING, logger="noviced.config"):
        cfg = config.from_dict({"zenoh": {"listen": listen, "allow_plain_remote": True}})
    assert cfg.zenoh.listen[1] == "tcp/0.0.0.0:7448"
    warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warned) == 1 and "tcp/0.0.0.0:7448" in warned[0] and "auth.enabled is false" in warned[0]
    assert "UNENCRYPTED" in warned[0]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="noviced.config"):
        config.default()
        config.load(EXAMPLE)
    assert not caplog.records


# -- property tests -------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(st.text(alphabet="abcXYZ09_-/. ", max_size=40))
def test_robot_name_is_accepted_exactly_when_it_matches(name: str) -> None:
    if re.fullmatch(r"[a-z0-9_-]{1,32}", name):
        assert config.from_dict({"robot": name}).robot == name
    else:
        assert only_problem({"robot": name}).startswith("config key robot: ")


@settings(max_examples=60, deadline=None)
@given(st.integers(min_value=-10**6, max_value=10**6))
def test_speed_pct_is_accepted_exactly_in_range(value: int) -> None:
    if 1 <= value <= 100:
        assert config.from_dict({"devices": {"arm": {"speed_pct": value}}}).devices.arm.speed_pct == value
    else:
        assert only_problem({"devices": {"arm": {"speed_pct": value}}}) == \
            f"config key devices.arm.speed_pct: {value} is out of range 1..100"


@pytest.mark.parametrize("key, interface", [(i.key, i.interface) for i in config.schema()
                                            if i.type in ("float", "integer")],
                         ids=lambda v: v or "-")
def test_every_numeric_key_names_itself_on_a_wrong_type(key: str, interface: str) -> None:
    data: dict = {}
    node = data
    *sections, name = key.split(".")
    for section in sections:
        node = node.setdefault(section, {})
    if interface:  # a key of one backend's section: that backend chosen
        data["devices"][sections[1]]["interface"] = interface
    node[name] = "nine"
    assert only_problem(data).startswith(f"config key {key}: expected ")


# -- mapping onto the controller and the drivers --------------------------------------------
def test_the_controller_section_is_the_controllers_own_config() -> None:
    from noviced.master import NavigationConfig
    from noviced.robot import ControllerConfig

    assert type(config.default().controller) is ControllerConfig
    assert config.default().controller == ControllerConfig()
    assert config.default().controller.navigation == NavigationConfig()
    cfg = config.from_dict({"controller": {"approach_step_mm": 40, "rotor_deg": [-20, 20], "probe_deg": 2.5,
                                           "navigation": {"search_legs": 3, "bumper_retries": 1}},
                            "devices": {"arm": {"speed_pct": 30}}})
    ctl = cfg.controller
    assert (ctl.approach_step_mm, ctl.rotor_deg, ctl.probe_deg) == (40.0, (-20.0, 20.0), 2.5)
    assert ctl.bounds()[0] == (-20.0, 20.0)
    assert (ctl.navigation.search_legs, ctl.navigation.bumper_retries) == (3, 1)
    # One source for the arm's speed: the arm's own section (the daemon sets it when the arm opens).
    assert cfg.devices.arm.speed_pct == 30 and not hasattr(ctl, "arm_speed_pct")
    # Every field of the runtime classes is a key of the file, with a documented meaning.
    documented = {info.key for info in config.schema()}
    for prefix, cls in (("controller", ControllerConfig), ("controller.navigation", NavigationConfig)):
        for f in dataclasses.fields(cls):
            assert f"{prefix}.{f.name}" in documented or f.name == "navigation", f.name


def test_the_networks_section_and_the_image_size_reach_the_daemons_networks(tmp_path: Path) -> None:
    from noviced.daemon import controller_for, store_fingerprint
    from noviced.nets import DEFAULT_IMAGE_SIZE, PAPER_SIZES, NetworksConfig
    from noviced.robot import Robot
    from noviced.vision import Vision

    assert config.default().networks == PAPER_SIZES == NetworksConfig()
    assert config.image_size(config.default()) == DEFAULT_IMAGE_SIZE == (256, 240)
    cfg = config.from_dict({"data_dir": str(tmp_path), "networks": {"reaching_hidden": 24, "approaching_hidden": 5},
                            "devices": {"cameras": {"width": 320, "height": 200}}})
    assert (cfg.networks.reaching_hidden, cfg.networks.approaching_hidden, cfg.networks.adjusting_hidden) == (24, 5, 16)
    assert config.image_size(cfg) == (320, 200)
    robot = Robot(base=None, arm=None, cameras=None, vision=Vision(), config=cfg.controller)  # type: ignore[arg-type]
    with controller_for(cfg, robot) as controller:
        assert controller.fingerprint == store_fingerprint(cfg)
        assert controller.store is not None and controller.store.data_dir == tmp_path
        nets = controller.nets
        assert (nets.reaching.hidden, nets.approaching.hidden, nets.adjusting.hidden) == ([24], [5], [16])
        assert nets.reaching.in_scaler.hi.tolist() == [319.0, 199.0, 319.0, 199.0]
        assert nets.approaching.in_scaler.hi.tolist() == [199.0, 199.0]
    # Only the width given: the networks keep the rig's 240 rows.
    assert config.image_size(config.from_dict({"devices": {"cameras": {"width": 320}}})) == (320, 240)
    assert only_problem({"networks": {"reaching_hidden": 0}}) == \
        "config key networks.reaching_hidden: 0 is out of range 1..256"
    assert only_problem({"networks": {"adjusting_hidden": 16.5}}) == \
        "config key networks.adjusting_hidden: expected an integer, got float 16.5"
    assert only_problem({"networks": {"hidden": 16}}).startswith("config key networks.hidden: unknown key")


def test_the_reaching_fit_reaches_the_daemons_network_and_not_the_store_fingerprint(tmp_path: Path) -> None:
    """How reaching fits does not size a network, and a stored network keeps its own fit, so a
    store trained under either still loads; the daemon's fresh reaching network fits as configured."""
    from noviced.daemon import controller_for, store_fingerprint
    from noviced.robot import Robot
    from noviced.vision import Vision

    assert config.default().networks.reaching_fit == "adam"
    for fit in ("adam", "paper"):
        cfg = config.from_dict({"data_dir": str(tmp_path / fit), "networks": {"reaching_fit": fit}})
        assert store_fingerprint(cfg) == store_fingerprint(config.default())
        robot = Robot(base=None, arm=None, cameras=None, vision=Vision(), config=cfg.controller)  # type: ignore[arg-type]
        with controller_for(cfg, robot) as controller:
            assert controller.nets.reaching.options.method == fit
            assert controller.nets.adjusting.options.method == "paper"
    assert only_problem({"networks": {"reaching_fit": "sgd"}}) == \
        'config key networks.reaching_fit: "sgd" is not one of adam, paper'


def test_the_store_fingerprint_changes_with_the_network_and_image_sizes() -> None:
    """A store trained at other sizes is refused on load, not taken as if it fitted; the
    default configuration's fingerprint is what it was before the sizes were configurable
    (stores trained then still load)."""
    from noviced.daemon import store_fingerprint
    from noviced.nets import NetworksConfig

    default = store_fingerprint(config.default())
    limits = ("{'waist': (-175.0, 175.0), 'shoulder': (-90.0, 110.0), 'elbow': (-125.0, 125.0), "
              "'wrist_pitch': (-110.0, 110.0), 'wrist_roll': (-180.0, 180.0)}")
    assert default == f"noviced:{limits}:256xNone"
    changes = [{"devices": {"cameras": {"width": 320}}}, {"devices": {"cameras": {"height": 240}}},
               {"devices": {"cameras": {"height": 200}}},
               *({"networks": {f"{name}_hidden": 7}} for name in NetworksConfig().hidden()),
               {"devices": {"arm": {"joint_limits_deg": {"waist": [-90, 90]}}}}]
    prints = [store_fingerprint(config.from_dict(change)) for change in changes]
    assert default not in prints and len(set(prints)) == len(prints), prints
    # What does not size the networks leaves it alone.
    assert store_fingerprint(config.from_dict({"vision": {"coarse_step": 2}, "robot": "lab-2"})) == default


def test_driver_options_fit_the_open_signatures_and_defaults() -> None:
    """Each real backend's section maps onto its driver's open() with the driver's own defaults."""
    from drivers.camera import StereoCamera
    from drivers.camera.grabber import VideoCaptureGrabber
    from drivers.crsplus import CrsPlusArm
    from drivers.interfaces import BaseLimits, JointLimits
    from drivers.labmate import LabmateBase

    cfg = config.default()
    base, arm, cams = cfg.devices.base, cfg.devices.arm, cfg.devices.cameras
    assert (base.interface, arm.interface, cams.interface) == ("labmate", "crsplus", "videocapture")
    for opener, port, options in ((LabmateBase.open, base.port, base.options()),
                                  (CrsPlusArm.open, arm.port, arm.options())):
        signature = inspect.signature(opener)
        signature.bind(port, **options)
        for name, value in options.items():
            if name != "limits":
                assert value == signature.parameters[name].default, (opener, name)
    assert base.limits() == BaseLimits()
    assert arm.limits() == JointLimits()
    options = cams.options()
    inspect.signature(StereoCamera.open).bind("/dev/video0", "/dev/video2", **options)
    grabber = inspect.signature(VideoCaptureGrabber.__init__).parameters
    assert all(grabber[name].default == value for name, value in options.items())


def test_for_rig_points_the_devices_at_the_rig() -> None:
    info = {"labmate": "/tmp/simrig-x/labmate", "crsplus": "/tmp/simrig-x/crsplus",
            "cameras": {"left": "http://127.0.0.1:1/left.mjpg", "right": "http://127.0.0.1:1/right.mjpg"}}
    cfg = config.for_rig(config.default(), info)
    assert (cfg.devices.base.port, cfg.devices.arm.port) == (info["labmate"], info["crsplus"])
    assert (cfg.devices.cameras.left, cfg.devices.cameras.right) == (info["cameras"]["left"], info["cameras"]["right"])
    assert config.from_dict(config.to_dict(cfg)) == cfg
    with pytest.raises(ConfigError, match="crsplus"):
        config.for_rig(config.default(), {"labmate": "/x", "cameras": {}})
    # A virtual device is not on the rig: it stays virtual, the others are pointed at the rig.
    mixed = config.for_rig(config.from_dict({"devices": {"cameras": {"interface": "virtual"}}}), info)
    assert mixed.devices.cameras == config.from_dict({"devices": {"cameras": {"interface": "virtual"}}}).devices.cameras
    assert mixed.devices.base.port == info["labmate"]


def test_data_path(tmp_path: Path) -> None:
    cfg = config.default()
    assert config.data_path(cfg, {"STATE_DIRECTORY": "/var/lib/noviced:/var/lib/other"}) == \
        Path("/var/lib/noviced/noviced-data")
    assert config.data_path(cfg, {}) == Path.cwd() / "noviced-data"
    absolute = config.from_dict({"data_dir": str(tmp_path)})
    assert config.data_path(absolute, {"STATE_DIRECTORY": "/var/lib/noviced"}) == tmp_path


# -- credentials ----------------------------------------------------------------------------
def auth_config(*users: tuple[str, str, str]) -> config.Config:
    return config.from_dict({"auth": {"enabled": True, "users": [
        {"name": n, "password_file": f, "role": r} for n, f, r in users]}})


def test_read_credentials(tmp_path: Path) -> None:
    (tmp_path / "op").write_text("s3cret:with colon\n")
    (tmp_path / "view").write_text("look")
    os.chmod(tmp_path / "op", 0o600)
    os.chmod(tmp_path / "view", 0o600)
    cfg = auth_config(("op", str(tmp_path / "op"), "commander"), ("viewer", "$CREDS/view", "observer"))
    found = config.read_credentials(cfg, {"CREDS": str(tmp_path)})
    assert [(c.name, c.role, c.password) for c in found] == [
        ("op", "commander", "s3cret:with colon"), ("viewer", "observer", "look")]
    assert "s3cret" not in repr(found)
    assert config.read_credentials(config.default()) == []


def test_read_credentials_names_every_bad_file(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    (tmp_path / "empty").write_text("\n")
    (tmp_path / "two").write_text("a\nb\n")
    (tmp_path / "open").write_text("pw\n")
    os.chmod(tmp_path / "open", 0o644)
    cfg = auth_config(("a", str(tmp_path / "missing"), "commander"), ("b", str(tmp_path / "empty"), "observer"),
                      ("c", str(tmp_path / "two"), "observer"), ("d", "$NOT_SET_ANYWHERE/x", "observer"),
                      ("e", str(tmp_path / "open"), "observer"))
    with caplog.at_level(logging.WARNING, logger="noviced.config"), pytest.raises(ConfigError) as caught:
        config.read_credentials(cfg, {})
    problems = caught.value.problems
    assert len(problems) == 4
    assert str(tmp_path / "missing") in problems[0] and "auth.users[0].password_file" in problems[0]
    assert str(tmp_path / "empty") in problems[1] and "empty" in problems[1]
    assert str(tmp_path / "two") in problems[2]
    assert "NOT_SET_ANYWHERE" in problems[3]
    assert any(str(tmp_path / "open") in r.getMessage() for r in caplog.records)


# -- python -m noviced.config --check -------------------------------------------------------
def run_check(path: Path) -> subprocess.CompletedProcess[str]:
    # run() waits for the child, so nothing is left behind even when the check fails.
    return subprocess.run([sys.executable, "-m", "noviced.config", "--check", str(path)], cwd=REPO,
                          capture_output=True, text=True, timeout=60, check=False)


def test_check_command_exit_codes(tmp_path: Path) -> None:
    good = run_check(EXAMPLE)
    assert (good.returncode, good.stdout) == (0, "ok\n"), good.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text('[devices.arm]\nspeed_pct = 150\n[zenoh]\nlisten = ["tcp/0.0.0.0:7447"]\nmode = "hub"\n')
    result = run_check(bad)
    assert result.returncode == 2
    assert result.stdout.splitlines() == [
        "config key devices.arm.speed_pct: 150 is out of range 1..100",
        'config key zenoh.mode: "hub" is not one of router, peer, client',
        ('config key zenoh.listen[0]: "tcp/0.0.0.0:7447" is not on loopback and not TLS: Zenoh would carry '
        "commands unencrypted across the network. Use tls/HOST:PORT with zenoh.tls_certificate and "
        "tls_private_key (and tls_root_ca on the side that connects), or set zenoh.allow_plain_remote = true"),
    ]
    exposed = tmp_path / "exposed.toml"
    exposed.write_text('[zenoh]\nlisten = ["tcp/0.0.0.0:7447"]\n')
    refused = run_check(exposed)
    assert refused.returncode == 2 and "not on loopback and not TLS" in refused.stdout, refused.stdout
    exposed.write_text('[zenoh]\nlisten = ["tcp/0.0.0.0:7447"]\nallow_plain_remote = true\n')
    warned = run_check(exposed)
    assert (warned.returncode, warned.stdout) == (0, "ok\n") and "0.0.0.0" in warned.stderr
    missing = run_check(tmp_path / "missing.toml")
    assert missing.returncode == 2 and "cannot read" in missing.stdout


# -- the vision's thresholds ------------------------------------------------------------------
def test_the_vision_section_is_the_visions_own_config() -> None:
    from noviced.vision import HsvRange, Vision, VisionConfig

    assert type(config.default().vision) is VisionConfig and config.default().vision == VisionConfig()
    cfg = config.from_dict({"vision": {"target_hsv_low": [170, 120, 40], "max_pad_area_frac": 0.01,
                                       "max_edge_slope": 0.8, "target_fringe_hsv_high": [20, 255, 255],
                                       "max_fringe_fraction": 0.5, "min_pad_px": 20, "coarse_step": 2,
                                       "gripper_point": "union", "single_pad_blob": True}})
    vision = cfg.vision
    assert vision.target_hsv == HsvRange((170, 120, 40), (6, 255, 255))
    assert vision.target_fringe_hsv == HsvRange((150, 170, 30), (20, 255, 255))
    assert vision.max_pad_area_frac == 0.01 and vision.max_edge_slope == 0.8
    assert (vision.max_fringe_fraction, vision.min_pad_px, vision.coarse_step) == (0.5, 20, 2)
    assert (vision.gripper_point, vision.single_pad_blob) == ("union", True)
    assert Vision(vision).config is vision  # what the daemon hands its one Vision
    # The colour ranges keep the file's low/high keys; with_colours sets both from a range.
    assert VisionConfig().with_colours(edge=HsvRange((1, 2, 3), (4, 5, 6))).edge_hsv_low == (1, 2, 3)
    documented = {info.key for info in config.schema()}
    assert all(f"vision.{f.name}" in documented for f in dataclasses.fields(VisionConfig))


def test_every_configuration_the_repository_shows_still_loads() -> None:
    """The example file and the daemon configuration snippets of the README and the docs."""
    import tomllib

    assert config.load(EXAMPLE) == config.default()
    snippets = [block for doc in (REPO / "README.md", DOC)
                for block in re.findall(r"```toml\n(.*?)```", doc.read_text(), re.DOTALL)]
    assert len(snippets) >= 3
    for snippet in snippets:
        config.from_dict(tomllib.loads(snippet))


def test_bad_controller_keys_are_named() -> None:
    assert only_problem({"controller": {"probe_deg": 0}}) == \
        "config key controller.probe_deg: 0 is out of range (0, 10]"
    assert only_problem({"controller": {"navigation": {"bumper_retries": -1}}}) == \
        "config key controller.navigation.bumper_retries: -1 is out of range 0..20"
    assert only_problem({"controller": {"turn_training_deg": [-30, 10]}}).startswith(
        "config key controller.turn_training_deg: [-30, 10] is out of range -20..20")
    assert only_problem({"controller": {"navigation": {"accept_offset_px": "wide"}}}).startswith(
        "config key controller.navigation.accept_offset_px: expected a number")
    assert only_problem({"controller": {"arm_speed_pct": 50}}).startswith(
        "config key controller.arm_speed_pct: unknown key")  # the arm's speed is devices.arm.speed_pct


def test_bad_vision_keys_are_named() -> None:
    assert "vision.gripper_hsv_low" in only_problem({"vision": {"gripper_hsv_low": [45, 100]}})
    assert "out of range" in only_problem({"vision": {"edge_hsv_high": [200, 255, 255]}})
    assert "even" in only_problem({"vision": {"pad_closing_px": 4}})
    assert "vision.min_pad_separation" in only_problem({"vision": {"min_pad_separation": 20.0}})
    assert "S and V" in only_problem({"vision": {"edge_hsv_low": [20, 150, 60], "edge_hsv_high": [34, 100, 255]}})
    assert only_problem({"vision": {"gripper_point": "centroid"}}) == \
        'config key vision.gripper_point: "centroid" is not one of outline, midpoint, union'
    assert only_problem({"vision": {"coarse_step": 0}}) == "config key vision.coarse_step: 0 is out of range 1..32"
    assert only_problem({"vision": {"single_pad_blob": 1}}).startswith(
        "config key vision.single_pad_blob: expected true or false")

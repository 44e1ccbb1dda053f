"""The harness's own pieces that need no rig: the configuration it writes (``harness.toml``)
reads back as the same configuration, and the launcher's rig arguments come from the
command line, else the ``[sim]`` section."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from harness.sim import rig_arguments
from harness.toml import to_toml
from noviced import config as configuration

RIG = {"labmate": "/tmp/rig/labmate", "crsplus": "/tmp/rig/crsplus",
       "cameras": {"left": "http://127.0.0.1:9/left.mjpg", "right": "http://127.0.0.1:9/right.mjpg"}}


def test_the_written_configuration_reads_back_as_the_same(tmp_path: Path) -> None:
    secret = tmp_path / "op.pw"
    secret.write_text("op-secret\n")
    secret.chmod(0o600)
    source = tmp_path / "source.toml"
    source.write_text(
        'robot = "lab"\n[zenoh]\nlisten = ["tcp/127.0.0.1:7555"]\n[vision]\ntarget_hsv_low = [170, 150, 50]\n'
        f'[auth]\nenabled = true\n[[auth.users]]\nname = "op"\npassword_file = "{secret}"\nrole = "commander"\n'
        "[controller.navigation]\nbumper_backoff_mm = 150.0\n")
    cfg = configuration.for_rig(configuration.load(source), RIG)
    written = tmp_path / "written.toml"
    written.write_text(to_toml(configuration.to_dict(cfg)))
    assert configuration.load(written) == cfg
    text = written.read_text()
    assert '[[auth.users]]\nname = "op"' in text and 'port = "/tmp/rig/labmate"' in text
    assert "None" not in text  # unset keys are left out, not written as a string


def test_a_value_toml_cannot_hold_is_refused() -> None:
    with pytest.raises(ValueError, match="nan"):
        to_toml({"x": float("nan")})
    with pytest.raises(TypeError, match="object"):
        to_toml({"x": object()})


def test_the_rig_arguments_come_from_the_command_line_else_the_sim_section() -> None:
    cfg = configuration.default()
    seeded = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, seed=8, time_scale=5.0))
    assert rig_arguments(seeded) == ["--time-scale", "5.0", "--seed", "8"]
    assert rig_arguments(seeded, seed=3, time_scale=10.0) == ["--time-scale", "10.0", "--seed", "3"]
    assert rig_arguments(seeded, scene=Path("open.toml")) == ["--time-scale", "5.0", "--scene", "open.toml"]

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


def test_the_rig_client_raises_the_rigs_refusal_and_returns_its_result() -> None:
    import json
    import threading
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    from harness import HarnessError, RigClient

    class Control(BaseHTTPRequestHandler):
        def _reply(self, code: int, body: dict) -> None:
            data = json.dumps(body).encode()
            self.send_response(code)
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

        def do_GET(self) -> None:
            self._reply(200, {"ok": True, "result": {"time_s": 1.5}} if self.path == "/truth"
                        else {"ok": False, "error": "refused, with a 200"})

        def do_POST(self) -> None:
            self.rfile.read(int(self.headers["Content-Length"]))
            self._reply(400, {"ok": False, "error": "no such fault"})

        def log_message(self, *args: object) -> None:
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Control)
    thread = threading.Thread(target=server.serve_forever, name="fake-rig-control")
    thread.start()
    try:
        rig = RigClient(f"http://127.0.0.1:{server.server_address[1]}")
        assert rig.truth() == {"time_s": 1.5}
        with pytest.raises(HarnessError, match="refused, with a 200"):
            rig.get("/scene")
        with pytest.raises(HarnessError, match="no such fault"):
            rig.post("/fault/unplug", device="nothing")
    finally:
        server.shutdown()
        server.server_close()
        thread.join()

"""Zenoh over TLS on loopback with certificates made here (issue 15), and plain endpoints off
loopback refused unless explicitly allowed: by the bus's session config, by the daemon's
configuration, by ``novice``. Nothing is sent to any address but 127.0.0.1."""

from __future__ import annotations

import datetime as dt
import io
import ipaddress
import logging
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID
from test_bus import ROBOT

from harness import free_port
from noviced import config
from noviced.bus import Bus, BusConfigError, BusTls, BusUnavailable, Client, zenoh_config
from noviced.client import main as novice

REMOTE = "tcp/192.0.2.10:7447"  # TEST-NET-1: documentation only; never connected to here


def _name(common: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common)])


def _pem(path: Path, data: bytes) -> str:
    path.write_bytes(data)
    return str(path)


def _certificates(where: Path) -> tuple[str, str, str]:
    """(root CA, server certificate, server key) as PEM files: the server's names are
    localhost and 127.0.0.1, signed by the CA."""
    now = dt.datetime.now(dt.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (x509.CertificateBuilder().subject_name(_name("novice test CA")).issuer_name(_name("novice test CA"))
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=1))
          .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
          .sign(ca_key, hashes.SHA256()))
    key = ec.generate_private_key(ec.SECP256R1())
    names = x509.SubjectAlternativeName([x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))])
    server = (x509.CertificateBuilder().subject_name(_name("localhost")).issuer_name(ca.subject)
              .public_key(key.public_key()).serial_number(x509.random_serial_number())
              .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=1))
              .add_extension(names, critical=False)
              .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
              .sign(ca_key, hashes.SHA256()))
    key_pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                serialization.NoEncryption())
    return (_pem(where / "ca.pem", ca.public_bytes(serialization.Encoding.PEM)),
            _pem(where / "server.pem", server.public_bytes(serialization.Encoding.PEM)),
            _pem(where / "server.key", key_pem))


def test_commands_over_tls_on_loopback_with_certificates_made_here(tmp_path: Path) -> None:
    root_ca, certificate, private_key = _certificates(tmp_path)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    bus = Bus(ROBOT, listen=[endpoint], tls=BusTls(certificate=certificate, private_key=private_key))
    try:
        bus.serve("status", lambda args, reply: {"over": "tls"})
        with Client(ROBOT, connect=endpoint, tls_root_ca=root_ca) as client:
            assert client.call("status", timeout=5.0) == {"ok": True, "over": "tls"}
        # Without the authority that signed it, the router's certificate is not trusted.
        with pytest.raises(BusUnavailable):
            Client(ROBOT, connect=endpoint).close()
        # And plain TCP does not speak to a TLS listener.
        with pytest.raises(BusUnavailable):
            Client(ROBOT, connect=endpoint.replace("tls/", "tcp/")).close()
    finally:
        bus.close()
    with pytest.raises(BusConfigError, match="certificate and its private key"):
        zenoh_config("router", [endpoint])


def test_a_plain_endpoint_off_loopback_is_refused_unless_allowed_and_then_loudly_warned(
        caplog: pytest.LogCaptureFixture) -> None:
    with pytest.raises(BusConfigError, match="not on loopback and not TLS"):
        zenoh_config("client", connect=[REMOTE])
    with caplog.at_level(logging.WARNING, logger="noviced.bus.session"):
        zenoh_config("client", connect=[REMOTE], allow_plain_remote=True)  # a config only: nothing is sent
    assert any("UNENCRYPTED" in r.getMessage() for r in caplog.records)
    assert zenoh_config("client", connect=["tls/192.0.2.10:7447"])  # TLS off loopback: allowed

    with pytest.raises(config.ConfigError, match="not on loopback and not TLS"):
        config.from_dict({"zenoh": {"listen": ["tcp/0.0.0.0:7447"]}})
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="noviced.config"):
        allowed = config.from_dict({"zenoh": {"listen": ["tcp/0.0.0.0:7447"], "allow_plain_remote": True}})
    assert allowed.zenoh.listen == ("tcp/0.0.0.0:7447",)
    assert any("UNENCRYPTED" in r.getMessage() for r in caplog.records)
    with pytest.raises(config.ConfigError, match="needs zenoh.tls_certificate"):
        config.from_dict({"zenoh": {"listen": ["tls/127.0.0.1:7447"]}})

    # novice refuses before opening anything, with the reason.
    err = io.StringIO()
    assert novice(["--connect", REMOTE, "status"], err=err) == 3
    assert "not on loopback and not TLS" in err.getvalue()

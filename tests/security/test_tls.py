"""TLS on a lab network: ``pihr cert`` makes a certificate whose printed fingerprint is its SHA-256,
``pihr serve --tls-cert/--tls-key`` serves https and wss with it, and the clients connect with the
pinned fingerprint or with the certificate as their CA, are refused (for good, not retried) with a
wrong pin, and cannot speak plain ws:// to the TLS port."""

from __future__ import annotations

import asyncio
import hashlib
import json
import os
import re
import ssl
import stat
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
import websockets

pytest.importorskip("cryptography")

from cryptography import x509
from cryptography.hazmat.primitives import serialization

from pihr.clients.netbot import NetBot
from pihr.clients.tls import PinMismatch, client_context, normalize_fingerprint
from pihr.clients.track import GiveUp, MockRoles, Streamer
from pihr.clients.trackers.mock import MockConfig, MockTracker
from pihr.server.cli import main
from tests.support import REPO
from tests.support.crashes import free_port

PIHR = [sys.executable, "-m", "pihr.server.cli"]


def _make_cert(out: Path, capsys, *names: str) -> str:
    assert main(["cert", "--out", str(out), *(a for n in names for a in ("--name", n))]) == 0
    printed = capsys.readouterr().out
    m = re.search(r"SHA-256 fingerprint ((?:[0-9A-F]{2}:){31}[0-9A-F]{2})\b", printed)
    assert m, printed
    return m[1]


def test_cert_writes_a_certificate_its_key_0600_and_prints_its_sha256(tmp_path, capsys):
    fp = _make_cert(tmp_path / "tls", capsys, "10.0.0.5", "lab-server.local")
    cert_pem, key_pem = (tmp_path / "tls" / "cert.pem").read_bytes(), tmp_path / "tls" / "key.pem"
    assert stat.S_IMODE(os.stat(key_pem).st_mode) == 0o600
    cert = x509.load_pem_x509_certificate(cert_pem)
    der = cert.public_bytes(serialization.Encoding.DER)
    assert fp == ":".join(f"{b:02X}" for b in hashlib.sha256(der).digest())
    sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(ip) for ip in sans.get_values_for_type(x509.IPAddress)] == ["10.0.0.5"]
    assert sans.get_values_for_type(x509.DNSName) == ["lab-server.local"]
    days = (cert.not_valid_after_utc - cert.not_valid_before_utc).days
    assert 824 <= days <= 826
    key = serialization.load_pem_private_key(key_pem.read_bytes(), None)
    assert key.public_key().public_numbers() == cert.public_key().public_numbers()  # the pair matches
    assert main(["cert", "--out", str(tmp_path / "tls"), "--name", "x"]) == 2  # no silent overwrite
    assert (tmp_path / "tls" / "cert.pem").read_bytes() == cert_pem


def test_cert_without_the_tls_extra_says_in_one_line_what_to_install(monkeypatch, tmp_path):
    import importlib.util
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "cryptography" else real(name, *a))
    with pytest.raises(SystemExit) as e:
        main(["cert", "--out", str(tmp_path / "c"), "--name", "h"])
    assert "\n" not in str(e.value) and "pip install 'pihr[tls]'" in str(e.value)
    assert not (tmp_path / "c").exists()


def test_serve_wants_both_tls_flags(tmp_path, capsys):
    _make_cert(tmp_path, capsys, "127.0.0.1")
    code = main(["serve", "--scene", "two-user-seed0", "--db", str(tmp_path / "s.db"),
                 "--tls-cert", str(tmp_path / "cert.pem")])
    assert code == 2 and "--tls-cert and --tls-key go together" in capsys.readouterr().err
    assert not (tmp_path / "s.db").exists()  # refused before anything was opened


# --- a TLS server, and clients ------------------------------------------------------------------

class TlsServer:
    def __init__(self, tmp: Path, fingerprint: str) -> None:
        self.dir, self.fingerprint, self.port = tmp, fingerprint, free_port()
        self.proc = subprocess.Popen([*PIHR, "serve", "--scene", "two-user-seed0", "--mode", "free",
                                      "--port", str(self.port), "--db", str(tmp / "s.db"),
                                      "--tls-cert", str(tmp / "cert.pem"), "--tls-key", str(tmp / "key.pem")],
                                     cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines: list[str] = []
        for line in self.proc.stdout:  # the tokens are printed before uvicorn starts
            self.lines.append(line)
            if "live view" in line:
                break
        assert self.proc.poll() is None, "".join(self.lines)
        self.tokens = dict(re.findall(r"pihr: user (\S+) token (\S+)", "".join(self.lines)))
        deadline = time.monotonic() + 30
        while True:
            try:
                self.health()
                break
            except OSError:
                assert time.monotonic() < deadline and self.proc.poll() is None, "pihr serve did not start"
                time.sleep(0.05)

    def health(self) -> dict:
        ctx = ssl.create_default_context(cafile=str(self.dir / "cert.pem"))
        with urllib.request.urlopen(f"https://127.0.0.1:{self.port}/health", context=ctx, timeout=5) as r:
            return json.loads(r.read())

    def url(self, host: str = "127.0.0.1") -> str:
        return f"wss://{host}:{self.port}/ws"

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)
        self.proc.stdout.close()


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tls")
    assert main(["cert", "--out", str(tmp), "--name", "127.0.0.1", "--name", "localhost"]) == 0
    cert = x509.load_pem_x509_certificate((tmp / "cert.pem").read_bytes())
    fp = hashlib.sha256(cert.public_bytes(serialization.Encoding.DER)).hexdigest()
    s = TlsServer(tmp, fp)
    yield s
    s.stop()


def test_serve_prints_wss_and_https_urls_and_serves_https_health(server):
    text = "".join(server.lines)
    assert f"wss://127.0.0.1:{server.port}/ws" in text and f"https://127.0.0.1:{server.port}/health" in text
    assert f"https://127.0.0.1:{server.port}/view?token=" in text
    assert "ws://127.0.0.1" not in text.replace("wss://", "") and "http://" not in text
    assert server.health()["status"] == "ok"


def _stream_until_offsets(url: str, user: str, token: str, n: int = 5, **tls) -> Streamer:
    backend = MockTracker(user, MockConfig(rate_hz=60.0, seed=1))
    streamer = Streamer(url, user, token, backend, MockRoles(), max_attempts=2, backoff=(0.05, 0.1), **tls)

    async def go():
        stop = asyncio.Event()
        task = asyncio.create_task(streamer.run(stop))
        deadline = time.monotonic() + 60
        while len(streamer.offsets) < n and not task.done():
            assert time.monotonic() < deadline, "no offsets came back"
            await asyncio.sleep(0.02)
        stop.set()
        return await task

    try:
        assert asyncio.run(go()) == "stopped"
    finally:
        backend.close()
    return streamer


@pytest.mark.parametrize("style", ["hex", "colons"])
def test_a_streamer_with_the_pinned_fingerprint_joins_and_gets_offsets(server, style):
    fp = server.fingerprint if style == "hex" else ":".join(
        server.fingerprint[i:i + 2] for i in range(0, 64, 2)).upper()
    s = _stream_until_offsets(server.url(), "u1", server.tokens["u1"], ssl_context=client_context(fingerprint=fp),
                              tls_fingerprint=fp)
    assert s.phase != "connecting" and len(s.offsets) >= 5 and s.connections == 1


def test_a_streamer_with_the_certificate_as_ca_connects_by_the_name_it_was_made_for(server):
    ctx = client_context(ca_file=server.dir / "cert.pem")
    assert ctx.check_hostname and ctx.verify_mode == ssl.CERT_REQUIRED
    s = _stream_until_offsets(server.url("localhost"), "u2", server.tokens["u2"], ssl_context=ctx)
    assert len(s.offsets) >= 5


def test_the_ca_mode_checks_the_hostname(server):
    ctx = client_context(ca_file=server.dir / "cert.pem")

    async def go():
        async with websockets.connect(server.url(), ssl=ctx, server_hostname="elsewhere.lab", open_timeout=10):
            pass

    with pytest.raises(ssl.SSLCertVerificationError, match="[Hh]ostname"):
        asyncio.run(go())


def test_a_streamer_with_another_ca_gives_up_at_once(server, tmp_path, capsys):
    _make_cert(tmp_path, capsys, "127.0.0.1")
    ctx = client_context(ca_file=tmp_path / "cert.pem")  # a CA that did not sign the server's: not transient
    backend = MockTracker("u1", MockConfig(seed=2))
    streamer = Streamer(server.url(), "u1", server.tokens["u1"], backend, MockRoles(), max_attempts=50,
                        ssl_context=ctx)
    with pytest.raises(GiveUp, match="certificate is not trusted"):
        asyncio.run(streamer.run())
    backend.close()
    assert streamer.connections == 0 and streamer.seq == 0


def test_pihr_track_with_a_wrong_fingerprint_is_refused_in_one_line_without_retrying(server):
    wrong = "AB:" * 31 + "CD"
    p = subprocess.run([*PIHR, "track", "--backend", "mock", "--server", server.url(), "--user", "u1",
                        "--token", server.tokens["u1"], "--tls-fingerprint", wrong, "--max-attempts", "1000"],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert p.returncode == 1, p.stdout + p.stderr
    err = [line for line in p.stderr.splitlines() if line.strip()]
    assert len(err) == 1 and "not the pinned one" in err[0] and wrong in err[0], p.stderr
    assert _colons(server.fingerprint) in err[0]  # says what it got
    assert "retrying" not in p.stdout + p.stderr


def test_pihr_track_with_the_right_fingerprint_streams_and_gets_offsets(server):
    p = subprocess.run([*PIHR, "track", "--backend", "mock", "--server", server.url(), "--user", "u2",
                        "--token", server.tokens["u2"], "--tls-fingerprint", _colons(server.fingerprint),
                        "--duration", "3"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "joined wss://" in p.stdout
    m = re.search(r"stopped after (\d+) poses, (\d+) offsets", p.stdout)
    assert m and int(m[2]) > 0, p.stdout


def test_pihr_track_refuses_tls_flags_on_ws_and_a_bad_pin(server):
    base = [*PIHR, "track", "--backend", "mock", "--user", "u1", "--token", "t"]
    p = subprocess.run([*base, "--server", f"ws://127.0.0.1:{server.port}/ws", "--tls-fingerprint", "ab" * 32],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "need a wss://" in p.stderr
    p = subprocess.run([*base, "--server", server.url(), "--tls-fingerprint", "not-hex"],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "not a SHA-256 fingerprint" in p.stderr


def test_a_bot_with_a_wrong_pin_never_sends_its_hello(server):
    class NoBot:
        user = "u1"

        def connection_lost(self) -> None:
            pass

        def hello(self):
            raise AssertionError("the hello (with the token) must not be built before the pin is checked")

    ctx = client_context(fingerprint="00" * 32)
    with pytest.raises(PinMismatch):
        asyncio.run(NetBot(server.url(), NoBot(), ssl=ctx, tls_fingerprint="00" * 32).run(asyncio.Event()))


def test_plain_ws_to_the_tls_port_fails(server):
    async def go():
        async with websockets.connect(f"ws://127.0.0.1:{server.port}/ws", open_timeout=10):
            pass

    with pytest.raises((OSError, websockets.WebSocketException, asyncio.TimeoutError, EOFError)):
        asyncio.run(go())
    with pytest.raises(OSError):
        urllib.request.urlopen(f"http://127.0.0.1:{server.port}/health", timeout=10).read()
    assert server.health()["status"] == "ok"  # and the server is still fine


def test_fingerprints_are_read_in_either_notation():
    assert normalize_fingerprint("AB:" * 31 + "CD") == "ab" * 31 + "cd"
    assert normalize_fingerprint("sha256:" + "0F" * 32) == "0f" * 32
    with pytest.raises(ValueError):
        normalize_fingerprint("ab" * 31)  # a SHA-256 is 32 bytes
    with pytest.raises(ValueError):
        client_context(fingerprint="ab" * 32, ca_file="x.pem")


def _colons(hexdigest: str) -> str:
    return ":".join(hexdigest[i:i + 2] for i in range(0, len(hexdigest), 2)).upper()

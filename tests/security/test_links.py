"""Links as an attacker: the secured router speaks mutual TLS only. A plain TCP client, a TLS
client without a certificate and one whose certificate another CA signed (with a genuine common
name) are not let in; the user/password fallback refuses a wrong password and keeps per-process
rules on user names."""

from __future__ import annotations

import json
import socket
import ssl
import time

import pytest
import zenoh
from probes import Inbox, client_config, deliver, open_session, settle
from stack_helpers import ServiceProcess

from services.common.net import free_tcp_port
from services.security import pki
from services.security.setup import write_profile

pytestmark = pytest.mark.system  # a secured or a password router as a process

# A refusal comes in well under a second (0.04-0.16 s measured with a CPU-bound process beside the
# router on the shared 2-core machine): 10 s holds on a loaded machine, and still fails a link that
# is left hanging until some timeout instead of being turned away.
CONNECT_LIMIT_S = 10.0


def _refused(endpoint: str, transport: dict | None) -> None:
    started = time.monotonic()
    with pytest.raises(zenoh.ZError):
        zenoh.open(client_config(endpoint, transport)).close()
    assert time.monotonic() - started < CONNECT_LIMIT_S


def test_plain_tcp_is_not_opened(secure_router):
    port = secure_router.endpoint.rsplit(":", 1)[1]
    _refused(f"tcp/127.0.0.1:{port}", None)


def test_tls_without_a_certificate_is_not_opened(secure_router):
    ca = str(secure_router.folder("monitor") / "ca.pem")
    _refused(secure_router.endpoint, {"link": {"tls": {"root_ca_certificate": ca}}})


def test_certificate_of_another_ca_is_not_opened(secure_router, tmp_path):
    rogue_ca = pki.make_ca(1)
    forged = pki.issue(rogue_ca, "controller.panda.a3cqp", 1)
    (tmp_path / "cert.pem").write_bytes(forged.cert_pem)
    (tmp_path / "key.pem").write_bytes(forged.key_pem)
    tls = {"root_ca_certificate": str(secure_router.folder("monitor") / "ca.pem"),
           "connect_certificate": str(tmp_path / "cert.pem"),
           "connect_private_key": str(tmp_path / "key.pem"), "enable_mtls": True}
    _refused(secure_router.endpoint, {"link": {"tls": tls}})


def test_the_link_is_tls_with_the_project_ca(secure_router):
    """What crosses the wire is TLS: the router presents the project CA's certificate for
    127.0.0.1 and asks for the client's."""
    folder = secure_router.folder("controller")
    context = ssl.create_default_context(cafile=str(folder / "ca.pem"))
    context.load_cert_chain(folder / "cert.pem", folder / "key.pem")
    host, port = secure_router.endpoint.removeprefix("tls/").rsplit(":", 1)
    with socket.create_connection((host, int(port)), timeout=5) as raw, \
            context.wrap_socket(raw, server_hostname=host) as tls:
        assert tls.version() in ("TLSv1.2", "TLSv1.3")
        subject = dict(item for rdn in tls.getpeercert()["subject"] for item in rdn)
        assert subject["commonName"] == "router.a3cqp"


@pytest.fixture(scope="module")
def password_router(tmp_path_factory):
    out = tmp_path_factory.mktemp("password") / "profile"
    write_profile(out, ["panda"], "password")
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    proc = ServiceProcess(["router", "--access", str(out / "router" / "access.json"),
                           "--listen", endpoint], endpoint)
    try:
        proc.wait_for_line("listening on", timeout=30)
        yield endpoint, out
    finally:
        proc.stop()


def test_password_fallback_refuses_strangers_and_keeps_per_process_rules(password_router):
    endpoint, out = password_router
    _refused(endpoint, None)
    _refused(endpoint, {"auth": {"usrpwd": {"user": "agent-x.panda.a3cqp", "password": "guess"}}})
    controller = open_session(endpoint, out / "panda" / "controller")
    agent_y = open_session(endpoint, out / "panda" / "agent-y")
    try:
        inbox = Inbox()
        controller.declare_subscriber("a3cqp/panda/agent/*/out", inbox)

        def send():
            agent_y.put("a3cqp/panda/agent/x/out", b"forged")
            agent_y.put("a3cqp/panda/agent/y/out", b"genuine")

        deliver(send, inbox, "a3cqp/panda/agent/y/out")
        settle(inbox, "a3cqp/panda/agent/y/out")
        assert "a3cqp/panda/agent/x/out" not in inbox.keys
    finally:
        agent_y.close()
        controller.close()
    assert json.loads((out / "panda" / "agent-y" / "identity.json").read_text())["auth"] == "password"

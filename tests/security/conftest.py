"""The secured router as an attacker meets it: a real `a3cqp router` with the profile of
`a3cqp secure init` (mutual TLS, the access control of services.security) on a free loopback port,
and real Zenoh client sessions, each with one identity of that profile.

The profile holds two robots (panda, ur5) and two identities that exist for the probes only
(``querier``, ``server``): the one may query and receive replies, the other may serve a queryable
and reply, so that a refused queryable is told apart from a refused query.

With ``A3CQP_PROBE_WITHOUT_ACL=1`` the same router runs without its access control (TLS only):
every probe of a rule then fails, showing what it catches."""

from __future__ import annotations

import json
import os

import pytest
import zenoh
from probes import open_session
from stack_helpers import ServiceProcess

from services.common.identity import CA, CERT, KEY, MANIFEST
from services.common.net import free_tcp_port
from services.common.private_files import make_private_dir, read_private, write_private
from services.security import pki
from services.security.setup import write_profile

ROBOTS = ("panda", "ur5")
BASELINE_VAR = "A3CQP_PROBE_WITHOUT_ACL"  # set: the router runs without its rules (probes then fail)
PROBE_QUERY_KEYS = ["a3cqp/panda/**"]


def _probe_identities(out, days: int = 1) -> list[dict]:
    """Two test-only identities, signed by the profile's CA, and their rules."""
    ca = pki.Issued(read_private(out / "ca" / "ca.pem"), read_private(out / "ca" / "ca.key"))
    for name in ("querier", "server"):
        folder = make_private_dir(make_private_dir(out / "probes") / name)
        issued = pki.issue(ca, f"{name}.test", days)
        write_private(folder / MANIFEST, json.dumps({"name": f"{name}.test", "auth": "tls"}))
        write_private(folder / CA, ca.cert_pem)
        write_private(folder / CERT, issued.cert_pem)
        write_private(folder / KEY, issued.key_pem)
    rule = lambda rid, flow, msgs: {"id": rid, "permission": "allow", "flows": [flow],  # noqa: E731
                                    "messages": msgs, "key_exprs": PROBE_QUERY_KEYS}
    return [
        ("querier.test", [rule("probe-query", "ingress", ["query"]),
                          rule("probe-replies", "egress", ["reply"])]),
        ("server.test", [rule("probe-serve", "ingress", ["declare_queryable", "reply"]),
                         rule("probe-asked", "egress", ["query"])]),
    ]


@pytest.fixture(scope="package")
def profile(tmp_path_factory):
    """The secured profile's folder (TLS, panda and ur5, plus the probe identities)."""
    out = tmp_path_factory.mktemp("secure") / "profile"
    write_profile(out, list(ROBOTS), "tls", days=2)
    access_path = out / "router" / "access.json"
    access = json.loads(access_path.read_text())
    acl = access["access_control"]
    for name, rules in _probe_identities(out):
        acl["rules"] += rules
        acl["subjects"].append({"id": name, "cert_common_names": [name]})
        acl["policies"].append({"id": name, "rules": [r["id"] for r in rules], "subjects": [name]})
    if os.environ.get(BASELINE_VAR):  # the "before" column: the same probes, no access control
        del access["access_control"]
    access_path.unlink()
    write_private(access_path, json.dumps(access))
    return out


class SecureRouter:
    def __init__(self, profile, endpoint: str, proc: ServiceProcess):
        self.profile, self.endpoint, self.proc = profile, endpoint, proc

    def folder(self, service: str, robot: str = "panda"):
        return self.profile / ("probes" if robot == "test" else robot) / service


@pytest.fixture(scope="package")
def secure_router(profile):
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    proc = ServiceProcess(["router", "--access", str(profile / "router" / "access.json"),
                           "--listen", endpoint], endpoint)
    try:
        proc.wait_for_line("listening on", timeout=30)
        yield SecureRouter(profile, endpoint, proc)
    finally:
        proc.stop()


@pytest.fixture
def connect(secure_router):
    """``connect(service, robot="panda")``: a Zenoh client session with that identity; all are
    closed at the end of the test."""
    sessions: list[zenoh.Session] = []

    def open_as(service: str, robot: str = "panda") -> zenoh.Session:
        session = open_session(secure_router.endpoint, secure_router.folder(service, robot))
        sessions.append(session)
        return session

    yield open_as
    for session in reversed(sessions):
        session.close()

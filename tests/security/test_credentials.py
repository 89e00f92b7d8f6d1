"""Credentials as an attacker on the same machine: every secret of the profile is created with
mode 0600 (folders 0700) whatever the umask, a secret that others can read is refused, and a
service started by `a3cqp up -f deploy/compose.secure.yaml` has no secret in its environment or
command line, only the path of its own identity."""

from __future__ import annotations

import json
import os
import shutil
import stat
from pathlib import Path

import pytest
from stack_helpers import REPO, ServiceProcess

from services.common.identity import ENV_IDENTITY, IdentityError, transport_config
from services.common.net import free_tcp_port
from services.common.private_files import InsecureFile, write_private
from services.launcher.compose import load_compose
from services.security.identities import RIGHTS
from services.security.setup import write_profile


def _secrets(profile: Path) -> list[bytes]:
    """Every secret of a profile: private keys, passwords, the dashboard token."""
    found = []
    for path in profile.rglob("*"):
        if path.name in ("key.pem", "ca.key", "password", "dashboard-token", "credentials.txt"):
            text = path.read_bytes()
            found.append(b"".join(text.split(b"-----")[2].split()) if b"-----" in text else text.strip())
    return found


@pytest.mark.parametrize("auth", ["tls", "password"])
def test_every_file_is_private_from_the_start(tmp_path, auth):
    old = os.umask(0)  # the worst umask: anything not created private would be world-writable
    try:
        write_profile(tmp_path / "p", ["panda"], auth, days=1)
    finally:
        os.umask(old)
    paths = [tmp_path / "p", *(tmp_path / "p").rglob("*")]
    assert len(paths) > 40
    for path in paths:
        mode = stat.S_IMODE(path.stat().st_mode)
        assert mode == (0o700 if path.is_dir() else 0o600), (path, oct(mode))
    assert {p.name for p in (tmp_path / "p" / "panda").iterdir()} == set(RIGHTS)


def test_a_secret_is_never_overwritten_or_followed(tmp_path):
    target = write_private(tmp_path / "key", "secret")
    with pytest.raises(FileExistsError):
        write_private(target, "other")
    (tmp_path / "link").symlink_to(tmp_path / "elsewhere")
    with pytest.raises(OSError):
        write_private(tmp_path / "link", "secret")
    assert not (tmp_path / "elsewhere").exists()


@pytest.mark.parametrize("auth,secret", [("tls", "key.pem"), ("password", "password")])
def test_a_secret_others_can_read_is_refused(tmp_path, auth, secret):
    write_profile(tmp_path / "p", ["panda"], auth, days=1)
    folder = tmp_path / "p" / "panda" / "sim"
    assert transport_config(folder)
    (folder / secret).chmod(0o644)
    with pytest.raises(IdentityError, match="0644"):
        transport_config(folder)
    (folder / secret).chmod(0o600)
    folder.chmod(0o755)
    with pytest.raises(IdentityError):
        transport_config(folder)
    assert issubclass(InsecureFile, PermissionError)


def test_secure_compose_gives_each_process_its_own_identity_and_no_secret():
    specs = load_compose(REPO / "deploy/compose.secure.yaml", profiles=("operator", "record"),
                         base_env={"SECURE_DIR": "/s"})
    identities = {}
    for spec in specs:
        assert not any("PASSWORD" in k or "USER" in k for k in spec.environment), spec.name
        if spec.name == "router":
            assert ENV_IDENTITY not in spec.environment
            continue
        assert spec.environment["A3CQP_MODE"] == "client", spec.name  # peers would bypass the ACL
        identities[spec.name] = spec.environment[ENV_IDENTITY]
    assert len(set(identities.values())) == len(identities)  # never shared
    assert identities["agents-rz"] == "/s/panda/agent-rz"
    assert {Path(v).name for v in identities.values()} <= set(RIGHTS)


@pytest.mark.system  # `a3cqp up` with a router and the dashboard
def test_a_secured_stack_hands_no_secret_to_its_processes(tmp_path):
    """`a3cqp up -f deploy/compose.secure.yaml` (router and dashboard, the web-facing service):
    /proc/<pid>/environ and cmdline of every process hold no secret, and the dashboard gets its
    own identity, not the launcher's (monitor)."""
    profile = tmp_path / "secure"
    write_profile(profile, ["panda"], "tls", days=1)
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    run_dir = tmp_path / "stack"
    launcher = ServiceProcess(
        ["up", "-f", str(REPO / "deploy/compose.secure.yaml"), "dashboard", "--router", endpoint,
         "--set", f"SECURE_DIR={profile}", "--set", f"DASHBOARD_PORT={free_tcp_port()}",
         "--run-dir", str(run_dir)],
        endpoint, env={ENV_IDENTITY: str(profile / "panda" / "monitor"), "A3CQP_MODE": "client"})
    try:
        launcher.wait_for_line("services healthy", timeout=90)
        # the launcher echoes a service's line after writing and flushing it to the service's log
        launcher.wait_for_line("dashboard: serving on http://127.0.0.1:", timeout=30)
        state = json.loads((run_dir / "state.json").read_text())
        pids = {name: s["pid"] for name, s in state["services"].items()}
        secrets = _secrets(profile)
        assert len(secrets) > 15
        for name, pid in [*pids.items(), ("launcher", launcher.proc.pid)]:
            environ = Path(f"/proc/{pid}/environ").read_bytes()
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
            for secret in secrets:
                assert secret not in environ and secret not in cmdline, name
        dash_env = dict(item.split(b"=", 1) for item in
                        Path(f"/proc/{pids['dashboard']}/environ").read_bytes().split(b"\0") if b"=" in item)
        assert dash_env[ENV_IDENTITY.encode()] == str(profile / "panda" / "dashboard").encode()
        router_env = Path(f"/proc/{pids['router']}/environ").read_bytes()
        assert ENV_IDENTITY.encode() not in router_env  # the launcher's identity is not handed down
        log = (run_dir / "logs" / "dashboard.log")
        assert stat.S_IMODE(log.stat().st_mode) == 0o600
        assert "serving on http://127.0.0.1:" in log.read_text()
    finally:
        launcher.stop(timeout=30)
    shutil.rmtree(profile)


def test_an_identity_runs_as_a_client_never_as_a_peer(tmp_path, monkeypatch):
    """A peer would link to other peers directly, past the router's rules."""
    from services.common.bus import ENV_MODE, zenoh_config
    from services.common.config import load_config

    write_profile(tmp_path / "p", ["panda"], "tls", days=1)
    monkeypatch.setenv(ENV_IDENTITY, str(tmp_path / "p" / "panda" / "job"))
    monkeypatch.delenv(ENV_MODE, raising=False)
    bus_cfg = load_config().bus
    assert json.loads(str(zenoh_config(bus_cfg).get_json("mode"))) == "client"
    monkeypatch.setenv(ENV_MODE, "peer")
    with pytest.raises(IdentityError, match="client"):
        zenoh_config(bus_cfg)

"""The dashboard as an attacker's way in: beyond loopback (or with ``dashboard.login: always``)
its controls do nothing for a browser client that has not entered the access token; with it, they
publish. The real Dashboard with its real Viser server on loopback and a real bus session as the
dashboard identity; a click is the registered callback called with the clicking client's id."""

from __future__ import annotations

import threading
from types import SimpleNamespace

import pytest
from probes import Inbox

from services.common.bus import ENV_MODE, Bus
from services.common.config import load_config
from services.common.identity import ENV_IDENTITY
from services.common.net import free_tcp_port
from services.dashboard.login import MAX_FAILURES, TOKEN_FILE, Login, is_loopback
from services.dashboard.state import LiveState


def test_login_is_required_beyond_loopback(tmp_path):
    for host in ("127.0.0.1", "localhost", "::1", "127.0.0.2"):
        assert is_loopback(host) and not Login.for_host(host, "auto", None)[0].required
    for host in ("0.0.0.0", "192.0.2.1", "robot-pc.lan", "::"):
        login, printed = Login.for_host(host, "auto", None)
        assert login.required and printed == login.token and len(printed) >= 32
    assert Login.for_host("127.0.0.1", "always", None)[0].required
    (tmp_path / TOKEN_FILE).write_text("from-the-profile\n")
    (tmp_path / TOKEN_FILE).chmod(0o600)
    login, printed = Login.for_host("0.0.0.0", "auto", tmp_path)
    assert login.token == "from-the-profile" and printed is None  # not printed: it is in a file


def test_wrong_tokens_are_counted_and_bounded():
    login = Login("s3cret-token")
    assert not login.allowed(1) and not login.allowed(None)
    for _ in range(MAX_FAILURES):
        assert not login.attempt(1, "guess")
    assert not login.attempt(1, "s3cret-token")  # this connection has no tries left
    assert login.attempt(2, " s3cret-token ") and login.allowed(2) and not login.allowed(1)
    login.forget(2)
    assert not login.allowed(2)


def test_dashboard_controls_publish_only_for_a_logged_in_client(secure_router, connect, monkeypatch):
    import viser

    from services.dashboard.node import Dashboard

    monkeypatch.setenv(ENV_MODE, "client")
    monkeypatch.setenv(ENV_IDENTITY, str(secure_router.folder("dashboard")))
    sim_up = threading.Event()
    on_alive = LiveState.on_alive
    monkeypatch.setattr(LiveState, "on_alive", lambda self, name, up: (
        on_alive(self, name, up), name == "sim" and up and sim_up.set()))
    wrench = Inbox()
    sim = connect("sim")
    sim.declare_subscriber("a3cqp/panda/operator/wrench", wrench)
    token = sim.liveliness().declare_token("a3cqp/panda/alive/sim")
    cfg = load_config(overrides={"bus": {"router_endpoint": secure_router.endpoint}})
    login = Login("the-token")
    server = viser.ViserServer(host="127.0.0.1", port=free_tcp_port(), verbose=False)
    try:
        with Bus("dashboard", cfg, announce=False) as bus:
            dash = Dashboard(cfg, bus, server, login=login)
            assert sim_up.wait(10), "the dashboard never saw the sim"
            release = dash.panels.btn_release._impl.update_cb
            assert len(release) == 1
            release[0](SimpleNamespace(client_id=1))            # a stranger clicks: refused
            assert "locked" in dash.panels.feedback.content
            assert login.attempt(2, "the-token")
            release[0](SimpleNamespace(client_id=2))            # the logged-in client: sent
            assert wrench.wait_for("a3cqp/panda/operator/wrench", 10)
            release[0](SimpleNamespace(client_id=3))            # another stranger, after it
            assert "locked" in dash.panels.feedback.content
            dash.close()
    finally:
        server.stop()
        token.undeclare()
    assert wrench.keys == ["a3cqp/panda/operator/wrench"]  # one push: the logged-in client's


@pytest.mark.parametrize("control", ["btn_start", "btn_reset_sim", "btn_push", "btn_rec", "btn_replay",
                                     "handle_on", "btn_recover"])
def test_every_control_is_guarded(control):
    """Each control's callback is the login's guard (checked without a server: fakes record it)."""
    from services.dashboard import node

    registered = {}

    class Control:
        def __init__(self, name):
            self.name = name

        def on_click(self, fn):
            registered[self.name] = fn

        on_update = on_click

    panels = SimpleNamespace(**{name: Control(name) for name in (
        "btn_start", "btn_stop", "btn_reset_job", "btn_reset_sim", "btn_push", "btn_release",
        "handle_on", "btn_rec", "btn_rec_stop", "btn_replay", "btn_replay_stop", "btn_recover")})
    said = []
    panels.say = said.append
    dash = node.Dashboard.__new__(node.Dashboard)
    dash.panels, dash.server, dash.login = panels, None, Login("t")
    dash.login.attach = lambda _server: None
    dash._wire_controls()
    assert set(registered) == set(vars(panels)) - {"say"}
    registered[control](SimpleNamespace(client_id=9))
    assert said and "locked" in said[-1]

"""Who may use the dashboard's controls: a login per browser client.

Served on loopback only (the default), the controls are open, as is any program of this host's
user.  Served beyond loopback (``--host 0.0.0.0``), or with ``dashboard.login: always``, every
browser client sees the bus read-only until it enters the access token in its own login field
(a per-client GUI element: what one client types is never shown to another).  The token is the
secured profile's ``dashboard-token`` in the dashboard's identity folder, or else a fresh random
one printed at start on the dashboard's console.  After ``MAX_FAILURES`` wrong tokens a
connection gets no more tries (a new connection starts over: the bound is on the pace of guesses,
not a lock; a 192-bit random token is not guessed either way).  The page itself is plain HTTP:
beyond loopback, put it behind a TLS reverse proxy so that the token does not cross the network
in clear.
"""

from __future__ import annotations

import hmac
import ipaddress
import logging
import secrets
import threading
from collections.abc import Callable
from pathlib import Path

from services.common.private_files import read_private

log = logging.getLogger("a3cqp.dashboard")

MAX_FAILURES = 5
TOKEN_FILE = "dashboard-token"


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: assume it is reachable from elsewhere


class Login:
    def __init__(self, token: str | None):
        """``token`` None: no login, the controls are open to every client."""
        self.token = token
        self._allowed: set[int] = set()
        self._failures: dict[int, int] = {}
        self._lock = threading.Lock()

    @classmethod
    def for_host(cls, host: str, mode: str, identity: Path | None) -> tuple[Login, str | None]:
        """The login for a dashboard served on ``host``; also the token to print at start when it
        was made here (None when it comes from the identity folder, or when there is no login)."""
        if mode != "always" and is_loopback(host):
            return cls(None), None
        stored = identity / TOKEN_FILE if identity is not None else None
        if stored is not None and stored.exists():
            return cls(read_private(stored).decode().strip()), None
        token = secrets.token_urlsafe(24)
        return cls(token), token

    @property
    def required(self) -> bool:
        return self.token is not None

    def allowed(self, client_id: int | None) -> bool:
        if self.token is None:
            return True
        with self._lock:
            return client_id is not None and client_id in self._allowed

    def attempt(self, client_id: int, text: str) -> bool:
        """Check a token typed by ``client_id``; True when that client may now use the controls."""
        if self.token is None:
            return True
        with self._lock:
            if self._failures.get(client_id, 0) >= MAX_FAILURES:
                return False
            if hmac.compare_digest(text.strip().encode(), self.token.encode()):
                self._allowed.add(client_id)
                return True
            self._failures[client_id] = self._failures.get(client_id, 0) + 1
            log.warning("dashboard: wrong access token from client %s (%d)", client_id,
                        self._failures[client_id])
            return False

    def forget(self, client_id: int) -> None:
        with self._lock:
            self._allowed.discard(client_id)
            self._failures.pop(client_id, None)

    def guard(self, action: Callable, refused: Callable[[], None]) -> Callable:
        """``action(event)`` for a client that may use the controls, else ``refused()``."""

        def run(event) -> None:
            if self.allowed(getattr(event, "client_id", None)):
                action(event)
            else:
                refused()

        return run

    def attach(self, server) -> None:
        """Give each browser client its own login field (when a login is required)."""
        if self.token is None:
            return

        @server.on_client_connect
        def _(client) -> None:
            with client.gui.add_folder("Login"):
                note = client.gui.add_markdown("🔒 controls locked: enter the access token")
                field = client.gui.add_text("Access token", "")
                button = client.gui.add_button("Unlock controls")

            @button.on_click
            def _(_event) -> None:
                ok = self.attempt(client.client_id, field.value)
                field.value = ""
                note.content = "🔓 controls unlocked" if ok else "🔒 wrong token (or locked out)"

        @server.on_client_disconnect
        def _(client) -> None:
            self.forget(client.client_id)

"""Helpers for the attacker probes: client sessions, an inbox that can be awaited, and delivery
of a positive control (a sample that must arrive) before any refusal is asserted."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable

import zenoh

from services.common.identity import transport_config

DELIVERY_TIMEOUT_S = 10.0
GRACE_S = 0.3  # after a later sample on the same path arrived: the refused one had its chance


def client_config(endpoint: str, transport: dict | None) -> zenoh.Config:
    conf = {"mode": "client", "connect": {"endpoints": [endpoint]},
            "scouting": {"multicast": {"enabled": False}}}
    if transport is not None:
        conf["transport"] = transport
    return zenoh.Config.from_json5(json.dumps(conf))


def open_session(endpoint: str, identity_folder) -> zenoh.Session:
    return zenoh.open(client_config(endpoint, transport_config(identity_folder)))


class Inbox:
    """Every sample (or liveliness change) a callback receives, by key, awaitable."""

    def __init__(self):
        self.keys: list[str] = []
        self._changed = threading.Condition()

    def __call__(self, sample) -> None:
        with self._changed:
            self.keys.append(str(sample.key_expr))
            self._changed.notify_all()

    def has(self, key: str) -> bool:
        with self._changed:
            return key in self.keys

    def wait_for_other(self, key: str, timeout: float) -> bool:
        """Until a sample on a key other than ``key`` arrives after this call, or ``timeout``."""
        with self._changed:
            seen = len(self.keys)
            return self._changed.wait_for(lambda: any(k != key for k in self.keys[seen:]), timeout)

    def wait_for(self, key: str, timeout: float) -> bool:
        with self._changed:
            return self._changed.wait_for(lambda: key in self.keys, timeout)


def deliver(send: Callable[[], None], inbox: Inbox, key: str, timeout: float = DELIVERY_TIMEOUT_S) -> None:
    """Call ``send()`` until ``key`` is in ``inbox`` (routes are declared asynchronously: the first
    samples may go before the subscriber's route reaches the publisher); fail after ``timeout``."""
    deadline = time.monotonic() + timeout
    while True:
        send()
        if inbox.wait_for(key, 0.05):
            return
        assert time.monotonic() < deadline, f"positive control: {key} never arrived"


def settle(inbox: Inbox, marker: str) -> None:
    """The marker has arrived after the refused sample was sent on the same path: give the
    refused one a bounded moment more (returning as soon as anything but the marker arrives),
    then the caller asserts it is absent."""
    assert inbox.has(marker)
    inbox.wait_for_other(marker, GRACE_S)

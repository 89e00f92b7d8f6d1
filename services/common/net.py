"""Loopback helpers: free ports and endpoints (tests, benchmarks), and whether an endpoint is taken."""

from __future__ import annotations

import errno
import socket


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that is free now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def loopback_endpoint(port: int | None = None) -> str:
    return f"tcp/127.0.0.1:{port or free_tcp_port()}"


def endpoint_in_use(endpoint: str) -> bool:
    """Whether a ``tcp/HOST:PORT`` endpoint's port is already bound on this machine (a listener
    there could not start); False for other protocols or an address this machine cannot bind."""
    proto, _, address = endpoint.partition("/")
    if proto != "tcp" or ":" not in address:
        return False
    host, _, port = address.split("#", 1)[0].rpartition(":")
    host = host.strip("[]")
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the router binds
        try:
            sock.bind((host, int(port)))
        except OSError as exc:
            return exc.errno == errno.EADDRINUSE
        except ValueError:
            return False
    return False

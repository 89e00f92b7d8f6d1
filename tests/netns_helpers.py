"""Three test hosts made of Linux network namespaces, shared by tests/system/test_multihost.py and
benchmarks/closed_loop.py ``--hosts netns`` (import as ``from netns_helpers import Hosts``).

h1 is the hub, where the router runs: one veth pair h1<->h2 (10.200.12.0/24) and one h1<->h3
(10.200.13.0/24); h1 forwards between the two (a routed LAN, as between machines: peers that learn
each other's addresses from the router's gossip may then connect directly); there is no default
route anywhere. Both ends of each pair are created directly inside the namespaces, so nothing
appears in the machine's own namespace; :meth:`Hosts.remove` kills what still runs in them and
deletes them (their veths go with them). Needs root and `ip` (Debian's iproute2).
"""

from __future__ import annotations

import os
import shutil
import subprocess

from services.common.bus import ENV_CONNECT, ENV_LISTEN

ROUTER_PORT = 7447  # the namespaces are fresh: nothing else listens there
LEAVES = {"h2": ("10.200.12.1", "10.200.12.2"), "h3": ("10.200.13.1", "10.200.13.2")}  # (hub, leaf)
TEST_NET = "10.200.0.0/16"


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20, check=check)


def netns_unavailable() -> str | None:
    """None if `ip netns` works here, else why not (installs Debian's iproute2 if `ip` is missing)."""
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns add)"
    if shutil.which("ip") is None and shutil.which("apt-get"):
        subprocess.run(
            "apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq iproute2",
            shell=True,
            capture_output=True,
            timeout=300,
        )
    if shutil.which("ip") is None:
        return "`ip` (Debian's iproute2) is not installed and could not be installed"
    probe = f"a3cqp-probe-{os.getpid()}"
    result = ip("netns", "add", probe, check=False)
    if result.returncode != 0:
        return f"the kernel refuses network namespaces: ip netns add: {result.stderr.strip()}"
    ip("netns", "del", probe, check=False)
    return None


class Hosts:
    """h1 (router hub), h2, h3: namespaces and veth pairs, all removed by :meth:`remove`.

    Use as a context manager (``with Hosts() as hosts:``) or call :meth:`make` / :meth:`remove`.
    """

    def __init__(self):
        tag = os.getpid() % 100000
        self.ns = {h: f"a3cqp{tag}{h}" for h in ("h1", "h2", "h3")}
        # (hub end, leaf end) of each pair, by leaf
        self.veths = {"h2": (f"a3v{tag}a", f"a3v{tag}b"), "h3": (f"a3v{tag}d", f"a3v{tag}c")}
        self.made: list[str] = []

    def __enter__(self) -> Hosts:
        try:
            self.make()
        except BaseException:
            self.remove()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.remove()

    def make(self) -> None:
        for ns in self.ns.values():
            ip("netns", "add", ns)
            self.made.append(ns)
            ip("-n", ns, "link", "set", "lo", "up")
        hub = self.ns["h1"]
        for leaf, (hub_ip, leaf_ip) in LEAVES.items():
            a, b = self.veths[leaf]
            ip("-n", hub, "link", "add", a, "type", "veth", "peer", "name", b, "netns", self.ns[leaf])
            ip("-n", hub, "addr", "add", f"{hub_ip}/24", "dev", a)
            ip("-n", self.ns[leaf], "addr", "add", f"{leaf_ip}/24", "dev", b)
            ip("-n", hub, "link", "set", a, "up")
            ip("-n", self.ns[leaf], "link", "set", b, "up")
            # h1 routes between the two test subnets (and nowhere else: no default route).
            ip("-n", self.ns[leaf], "route", "add", TEST_NET, "via", hub_ip)
        self.exec("h1", "sysctl", "-qw", "net.ipv4.ip_forward=1")

    # -- addresses and environments -------------------------------------------------------------
    @staticmethod
    def address(leaf: str) -> str:
        return LEAVES[leaf][1]

    @staticmethod
    def router_endpoint(leaf: str) -> str:
        """The router as ``leaf`` reaches it: h1's address on the leaf's subnet."""
        return f"tcp/{LEAVES[leaf][0]}:{ROUTER_PORT}"

    @staticmethod
    def router_listen() -> str:
        return ",".join(f"tcp/{hub}:{ROUTER_PORT}" for hub, _ in LEAVES.values())

    def env(self, host: str) -> dict[str, str]:
        """A3CQP_CONNECT / A3CQP_LISTEN for a service in ``host`` (h1: the router's listen)."""
        if host == "h1":
            return {ENV_LISTEN: self.router_listen()}
        return {ENV_CONNECT: self.router_endpoint(host), ENV_LISTEN: f"tcp/{self.address(host)}:0"}

    # -- running things -------------------------------------------------------------------------
    def command(self, host: str, argv: list[str]) -> list[str]:
        """``argv`` run inside ``host``'s namespace."""
        return ["ip", "netns", "exec", self.ns[host], *argv]

    def exec(self, host: str, *cmd: str) -> subprocess.CompletedProcess:
        return subprocess.run(self.command(host, list(cmd)), capture_output=True, text=True, timeout=20)

    def set_link(self, leaf: str, up: bool) -> None:
        """Cut or restore ``leaf``'s cable to the hub (its end of the pair)."""
        ip("-n", self.ns[leaf], "link", "set", self.veths[leaf][1], "up" if up else "down")
        if up:
            # A link going down takes its gateway routes with it: restore the leaf's, as a host's
            # network configuration would when the cable is back.
            ip("-n", self.ns[leaf], "route", "replace", TEST_NET, "via", LEAVES[leaf][0])

    def remove(self) -> None:
        for ns in reversed(self.made):
            for pid in ip("netns", "pids", ns, check=False).stdout.split():
                try:
                    os.kill(int(pid), 9)
                except (ProcessLookupError, ValueError):
                    pass
            ip("netns", "del", ns, check=False)
        self.made.clear()

    def leftover(self) -> set[str]:
        """Namespaces of this object still present (empty after :meth:`remove`)."""
        return set(ip("netns", "list", check=False).stdout.split()) & set(self.ns.values())

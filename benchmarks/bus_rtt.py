"""Round trip between two processes: the project's typed publisher/subscriber vs raw Zenoh.

Both paths carry the same payload (a 7-joint JointState, as at 1 kHz), peer to peer on loopback
(discovered through a router), on the same two sessions.  The raw path is what a Zenoh user writes:
a declared publisher (the project's quality of service: congestion control BLOCK, express) and a
subscriber callback, the far end sending each sample's payload straight back.  The typed path is
what every service does: ``Bus.publisher(...).put(msg)`` (a fresh step in the stamp each time) and
``Bus.subscribe(key, JointState, callback)``, which decodes, validates and counts on both ends.

The two paths alternate ping by ping (raw then typed, then typed then raw, ...) within each round:
the load of a shared machine changes within a fraction of a second, and blocks of a thousand pings
of one path after the other gave ratios anywhere from 1.2 to 2.4 for the same code.

    .venv/bin/python benchmarks/bus_rtt.py [--pings 5000] [--rounds 5]
Target: p50 of the project layer <= 1.3 x raw Zenoh's p50.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import threading
import time

import numpy as np
import zenoh
from _common import REPO, report, router_process

from a3cqp.v1 import state_pb2
from services.common.bus import Bus
from services.common.config import load_config

QOS = zenoh.CongestionControl.BLOCK  # the same quality of service as the project's publishers


def joint_state(step: int) -> state_pb2.JointState:
    msg = state_pb2.JointState(q=np.linspace(-1, 1, 7), dq=np.zeros(7), tau_ext=np.full(7, 0.1),
                               tau=np.full(7, 1.5))
    msg.stamp.step = step
    msg.stamp.sim_time = step * 1e-3
    return msg


def echo(endpoint: str) -> None:
    """The far end: sends every ping back, on both paths."""
    cfg = load_config()
    bus = Bus("bench-echo", cfg, health=False, connect=[endpoint])
    k = bus.keys.prefix
    raw_pong = bus.session.declare_publisher(f"{k}/bench/raw/pong", express=True, congestion_control=QOS)
    keep = [bus.session.declare_subscriber(f"{k}/bench/raw/ping", lambda s: raw_pong.put(s.payload))]
    typed_pong = bus.publisher(f"{k}/bench/typed/pong")
    bus.subscribe(f"{k}/bench/typed/ping", state_pb2.JointState, lambda m, _k: typed_pong.put(m))
    keep.append(bus.session.liveliness().declare_token(f"{k}/bench/echo-ready"))
    sys.stdin.read()  # until the client closes our stdin
    del keep
    bus.close()


def measure(endpoint: str, pings: int, rounds: int) -> dict:
    cfg = load_config()
    bus = Bus("bench-client", cfg, health=False, connect=[endpoint])
    k = bus.keys.prefix
    ready = threading.Event()
    keep = [bus.session.liveliness().declare_subscriber(f"{k}/bench/echo-ready", lambda s: ready.set(),
                                                        history=True)]
    proc = subprocess.Popen([sys.executable, __file__, "--echo", endpoint], cwd=REPO,
                            stdin=subprocess.PIPE)
    if not ready.wait(30):
        raise RuntimeError("echo process did not come up")
    got = threading.Event()
    raw_ping = bus.session.declare_publisher(f"{k}/bench/raw/ping", express=True, congestion_control=QOS)
    keep.append(bus.session.declare_subscriber(f"{k}/bench/raw/pong", lambda s: got.set()))
    typed_ping = bus.publisher(f"{k}/bench/typed/ping")
    bus.subscribe(f"{k}/bench/typed/pong", state_pb2.JointState, lambda m, _k: got.set())
    message = joint_state(0)
    payload = message.SerializeToString()
    raw, typed = [], []

    def typed_put(step: int) -> None:
        message.stamp.step = step
        typed_ping.put(message)

    def ping(send, step: int) -> float:
        got.clear()
        t0 = time.perf_counter()
        send(step)
        if not got.wait(2.0):
            raise RuntimeError("pong lost")
        return time.perf_counter() - t0

    def raw_put(_step: int) -> None:
        raw_ping.put(payload)

    for i in range(200):  # warm-up: connections, caches
        ping(raw_put, i)
        ping(typed_put, i)
    step = 0
    for _ in range(rounds):
        for i in range(pings // rounds):
            step += 1
            if i % 2:
                typed.append(ping(typed_put, step))
                raw.append(ping(raw_put, step))
            else:
                raw.append(ping(raw_put, step))
                typed.append(ping(typed_put, step))
    proc.stdin.close()
    proc.wait(10)
    del keep
    bus.close()
    raw_us, typed_us = np.array(raw) * 1e6, np.array(typed) * 1e6
    return {
        "p50_us": round(float(np.percentile(typed_us, 50)), 1),
        "p99_us": round(float(np.percentile(typed_us, 99)), 1),
        "max_us": round(float(typed_us.max()), 1),
        "raw_p50_us": round(float(np.percentile(raw_us, 50)), 1),
        "raw_p99_us": round(float(np.percentile(raw_us, 99)), 1),
        "raw_max_us": round(float(raw_us.max()), 1),
        "ratio_p50": round(float(np.percentile(typed_us, 50) / np.percentile(raw_us, 50)), 3),
        "pings": len(typed),
        "target_ratio_p50": 1.3,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pings", type=int, default=5000)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--echo", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.echo:
        echo(args.echo)
        return
    with router_process() as endpoint:
        report(measure(endpoint, args.pings, args.rounds))


if __name__ == "__main__":
    main()

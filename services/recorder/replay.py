"""``a3cqp replay run.mcap``: republish a recording on the bus.

Every message goes out on its original key (or ``<prefix><key>`` with ``--prefix``, so that a
replay does not collide with a live system), byte for byte, in the order the recorder received
them (file order).  At ``--speed 1.0`` the wall-clock spacing of the recording (its
``publish_time``, the wall clock at reception) is reproduced; ``--speed 2`` is twice as fast,
``--speed max`` does not wait.  ``--loop`` starts again at the end until SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from collections.abc import Callable, Iterable

from services.common.config import load_config
from services.common.lifecycle import on_first_signal
from services.recorder.mcapio import RawMessage, RecordingError, read_all

log = logging.getLogger("a3cqp.replay")


def _speed(text: str) -> float:
    if text == "max":
        return float("inf")
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is neither a number nor 'max'") from None
    if not value > 0:
        raise argparse.ArgumentTypeError("the speed must be > 0")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", help="MCAP file written by `a3cqp record`")
    parser.add_argument("--speed", type=_speed, default=1.0, metavar="1.0|max",
                        help="time factor: 1.0 = the recording's timing, max = as fast as possible")
    parser.add_argument("--loop", action="store_true", help="start again at the end")
    parser.add_argument("--prefix", default="", help="publish on PREFIX + key (e.g. replay/)")
    parser.add_argument("--topics", action="append", default=None, metavar="KEY",
                        help="replay only these topics (repeatable; default: all)")
    parser.add_argument("--service", default="replay", help="service name (liveliness, health)")


def schedule(publish_times: list[int], speed: float) -> list[float]:
    """Seconds after the start at which each message goes out (file order, never backwards)."""
    if not publish_times:
        return []
    if speed == float("inf"):
        return [0.0] * len(publish_times)
    t0, out, last = publish_times[0], [], 0.0
    for t in publish_times:
        last = max(last, (t - t0) / 1e9 / speed)
        out.append(last)
    return out


class Replayer:
    """Publishes recorded messages through ``put(key, data)`` at the scheduled times."""

    def __init__(self, messages: list[RawMessage], put: Callable[[str, bytes], None], speed: float,
                 prefix: str = "", clock: Callable[[], float] = time.monotonic,
                 wait: Callable[[float], bool] | None = None):
        self.messages, self.put, self.speed, self.prefix = messages, put, speed, prefix
        self.offsets = schedule([m.publish_time for m in messages], speed)
        self.clock = clock
        self.stop = threading.Event()
        self.wait = wait or self.stop.wait   # wait(seconds) -> True when asked to stop
        self.sent = 0
        self.late_s = 0.0                    # the worst lag behind the schedule

    def run_once(self) -> int:
        start = self.clock()
        for msg, offset in zip(self.messages, self.offsets, strict=True):
            if self.stop.is_set():
                break
            delay = start + offset - self.clock()
            if delay > 0 and self.wait(delay):
                break
            self.late_s = max(self.late_s, -delay)
            self.put(self.prefix + msg.topic, msg.data)
            self.sent += 1
        return self.sent


def wait_for_routes(pubs, timeout_s: float, stop: threading.Event) -> int:
    """Wait (at most ``timeout_s``) until every publisher has a matching subscriber; how many do."""
    deadline = time.monotonic() + timeout_s
    for pub in pubs:
        matched = threading.Event()
        listener = pub._pub.declare_matching_listener(lambda st, ev=matched: st.matching and ev.set())
        try:
            if pub._pub.matching_status.matching:
                matched.set()
            remaining = deadline - time.monotonic()
            if remaining > 0 and not stop.is_set():
                matched.wait(remaining)
        finally:
            listener.undeclare()
    return sum(1 for pub in pubs if pub._pub.matching_status.matching)


def topics_of(messages: Iterable[RawMessage]) -> list[str]:
    return sorted({m.topic for m in messages})


def main(args) -> int:
    from services.common.bus import Bus

    try:
        messages = read_all(args.input, warn=lambda text: print(f"a3cqp replay: warning: {text}",
                                                                file=sys.stderr, flush=True))
    except RecordingError as exc:
        print(f"a3cqp replay: {exc}", file=sys.stderr)
        return 2
    if args.topics:
        wanted = set(args.topics)
        messages = [m for m in messages if m.topic in wanted]
    if not messages:
        print(f"a3cqp replay: {args.input}: no message to replay", file=sys.stderr)
        return 2
    cfg = load_config(args.config)
    with Bus(args.service, cfg, announce=False) as bus:
        pubs = {topic: bus.publisher(args.prefix + topic) for topic in topics_of(messages)}
        replayer = Replayer(messages, lambda topic, data: pubs[topic].put_bytes(data), args.speed)
        on_first_signal(replayer.stop.set)
        bus.announce()
        matched = wait_for_routes(list(pubs.values()), cfg.recorder.replay_start_delay_s, replayer.stop)
        span = (messages[-1].publish_time - messages[0].publish_time) / 1e9
        print(f"a3cqp replay: {len(messages)} messages on {len(pubs)} topics, {span:.1f} s recorded, "
              f"speed {args.speed}, prefix {args.prefix!r}, {matched}/{len(pubs)} topics with a "
              "subscriber", flush=True)
        t0, rounds = time.monotonic(), 0
        while not replayer.stop.is_set():
            replayer.run_once()
            rounds += 1
            if not args.loop:
                break
        elapsed = time.monotonic() - t0
        threading.Event().wait(cfg.recorder.replay_linger_s)  # let Zenoh send what it still holds
        print(f"a3cqp replay: done: {replayer.sent} messages in {elapsed:.2f} s, {rounds} round(s), "
              f"worst lag {replayer.late_s * 1e3:.1f} ms", flush=True)
    return 0

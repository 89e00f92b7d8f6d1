"""The bus: the only module of the project that touches Zenoh.

A :class:`Bus` is one service's Zenoh session with typed publishers and subscribers (protobuf in,
protobuf out, every payload validated by :mod:`services.common.codec`), a liveliness token, and a
``health/<service>`` publisher at 1 Hz with the service's counters.  A payload that does not decode
or fails validation is dropped, counted (``rejected/<key>``) and logged at most once a second; an
exception raised by a callback is counted (``errors/<key>``) and logged the same way.  Neither ever
reaches Zenoh's threads or kills the service.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from collections.abc import Callable
from typing import NamedTuple

import zenoh
from google.protobuf.message import Message

from a3cqp.v1 import health_pb2
from services.common import codec
from services.common.identity import ENV_IDENTITY, IdentityError, identity_from_env, transport_config
from services.common.keys import Keys
from services.common.memory import memory_levels
from services.common.sequence import StreamCounter
from services.common.stats import Counters, LoopTimer

log = logging.getLogger("a3cqp.bus")

ENV_CONNECT = "A3CQP_CONNECT"   # comma-separated endpoints, overrides bus.connect
ENV_LISTEN = "A3CQP_LISTEN"     # comma-separated endpoints, overrides bus.listen
ENV_MODE = "A3CQP_MODE"         # peer | client | router
ENV_ROBOT = "A3CQP_ROBOT"


def env_list(name: str) -> list[str] | None:
    value = os.environ.get(name)
    if value is None:
        return None
    return [item.strip() for item in value.split(",") if item.strip()]


def zenoh_config(bus_cfg, *, mode: str | None = None, connect: list[str] | None = None,
                 listen: list[str] | None = None) -> zenoh.Config:
    """A Zenoh config from the ``bus`` section, the environment and explicit arguments.

    Defaults are safe for a lab network: multicast scouting off, peers listen on loopback only
    and connect to the router at ``bus.router_endpoint``.  With ``$A3CQP_IDENTITY`` (the secured
    profile, :mod:`services.security`) the session authenticates with that identity's own
    certificate or password, read from its private folder.
    """
    identity = identity_from_env()  # the secured profile: this process's own credentials
    mode = mode or os.environ.get(ENV_MODE) or ("client" if identity is not None else bus_cfg.mode)
    if identity is not None and mode == "peer":  # a peer links to peers, past the router's rules
        raise IdentityError(f"{ENV_IDENTITY} is set: run as a Zenoh client ({ENV_MODE}=client), "
                            "not as a peer")
    if connect is None:
        connect = env_list(ENV_CONNECT) or list(bus_cfg.connect) or (
            [] if mode == "router" else [bus_cfg.router_endpoint])
    if listen is None:
        listen = env_list(ENV_LISTEN) or list(bus_cfg.listen) or (
            [bus_cfg.router_endpoint] if mode == "router" else
            ["tcp/127.0.0.1:0"] if mode == "peer" else [])
    retry_ms = round(bus_cfg.reconnect_period_s * 1000)
    conf = {
        "mode": mode,
        "connect": {"endpoints": connect, "retry": {"period_init_ms": min(250, retry_ms),
                                                    "period_max_ms": retry_ms, "period_increase_factor": 2}},
        "listen": {"endpoints": listen},
        "scouting": {"multicast": {"enabled": bool(bus_cfg.multicast_scouting)}},
    }
    if mode == "client":
        conf["connect"]["timeout_ms"] = round(bus_cfg.client_connect_timeout_s * 1000)
    if identity is not None and mode != "router":
        conf["transport"] = transport_config(identity)
    return zenoh.Config.from_json5(json.dumps(conf))


class RateLimitedLog:
    """Log a recurring problem at most once per period, with the number suppressed meanwhile."""

    def __init__(self, logger: logging.Logger, period_s: float):
        self.logger, self.period = logger, period_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def warning(self, topic: str, message: str) -> None:
        now = time.monotonic()
        if now - self._last.get(topic, -1e9) >= self.period:
            extra = self._suppressed.pop(topic, 0)
            suffix = f" (+{extra} more since last report)" if extra else ""
            self.logger.warning("%s%s", message, suffix)
            self._last[topic] = now
        else:
            self._suppressed[topic] = self._suppressed.get(topic, 0) + 1


class TypedPublisher:
    """Publishes protobuf messages of one type on one key, each sample sequenced
    (:mod:`services.common.sequence`: a recorder detects every gap)."""

    def __init__(self, bus: Bus, key: str, express: bool):
        self.key = key
        self._bus = bus
        self._counter = f"published/{key}"
        self._pub = bus.session.declare_publisher(
            key, congestion_control=zenoh.CongestionControl.BLOCK, express=express)
        self.stream = StreamCounter()
        # looked up once, not per put
        self._send, self._count, self._stamp = self._pub.put, bus.counters.add, self.stream.next_attachment

    def put(self, msg: Message) -> None:
        self._send(msg.SerializeToString(), attachment=self._stamp())
        self._count(self._counter)

    def put_bytes(self, data: bytes) -> None:
        """Publish an already-encoded payload (replay, fault injection tests)."""
        self._send(data, attachment=self._stamp())
        self._count(self._counter)

    def wait_matched(self, timeout: float) -> bool:
        """Block until a subscriber matches this key (its route reached this session) or
        ``timeout`` s; True if one does.  A sample put before that reaches no one: a service that
        starts after its subscribers (a sim joining a running stack) would lose its first state."""
        matched = threading.Event()
        listener = self._pub.declare_matching_listener(lambda status: status.matching and matched.set())
        try:
            return self._pub.matching_status.matching or matched.wait(timeout)
        finally:
            listener.undeclare()

    def undeclare(self) -> None:
        self._pub.undeclare()


class _Injected(NamedTuple):
    """What :meth:`Bus.inject` hands a subscriber's handler: the fields of a
    :class:`zenoh.Sample` that the handlers read (an injected sample is not sequenced)."""

    key_expr: zenoh.KeyExpr
    payload: zenoh.ZBytes
    attachment: zenoh.ZBytes | None = None


class Bus:
    """One service's connection to the system."""

    def __init__(self, service: str, cfg, *, health: bool = True, announce: bool = True,
                 mode: str | None = None, connect: list[str] | None = None, listen: list[str] | None = None):
        """``announce=False`` defers the liveliness token to :meth:`announce`: a service declares
        itself alive (healthy, for the launcher) once it is ready to work."""
        self.service = service
        self.cfg = cfg
        self.keys = Keys(os.environ.get(ENV_ROBOT) or cfg.bus.robot)
        self.counters = Counters()
        self.loop = LoopTimer()
        self.step = 0
        self.sim_time = 0.0
        self._rejections = RateLimitedLog(logging.getLogger(f"a3cqp.{service}"),
                                          cfg.bus.reject_log_period_s)
        self._started = time.monotonic()
        self._closing = threading.Event()
        self._entities: list = []
        self._handlers: list = []  # (key expression, its sample handler) for :meth:`inject`
        self._levels: dict[str, Callable[[], float]] = {}
        self.session = zenoh.open(zenoh_config(cfg.bus, mode=mode, connect=connect, listen=listen))
        self._token = None
        if announce:
            self.announce()
        self._health_thread = None
        if health:
            self._health_pub = self.publisher(self.keys.health(service))
            self._health_thread = threading.Thread(target=self._health_loop, daemon=True,
                                                   name=f"{service}-health")
            self._health_thread.start()

    def announce(self) -> None:
        """Declare this service's liveliness token: from now on others see it alive."""
        if self._token is None:
            self._token = self.session.liveliness().declare_token(self.keys.alive(self.service))

    # -- publishing and subscribing -------------------------------------------------------
    def publisher(self, key: str, *, express: bool = True) -> TypedPublisher:
        pub = TypedPublisher(self, key, express)
        self._entities.append(pub)
        return pub

    def subscribe(self, key: str, cls: type, callback: Callable[[Message, str], None],
                  check: Callable[[Message], None] | None = None):
        """Call ``callback(msg, key)`` for each valid sample on ``key`` (a key expression).

        ``check`` may raise :class:`codec.Rejected` for a service-specific rule (a stale step, an
        out-of-range value); such samples are counted as rejected like undecodable ones.
        """

        concrete = not any(c in key for c in "*$")  # then every sample's key is ``key`` itself
        received = f"received/{key}"
        decode, count, rejected = codec.decoder(cls), self.counters.add, codec.Rejected

        def handler(sample: zenoh.Sample) -> None:
            key_str = key if concrete else str(sample.key_expr)
            try:
                msg = decode(sample.payload.to_bytes())
                if check is not None:
                    check(msg)
            except rejected as exc:
                self.reject(key_str, str(exc))
                return
            count(received if concrete else f"received/{key_str}")
            try:
                callback(msg, key_str)
            except Exception as exc:  # noqa: BLE001 - a bad sample must never kill the service
                self.counters.add(f"errors/{key_str}")
                self._rejections.warning(f"error:{key_str}",
                                         f"{self.service}: callback on {key_str} failed: {exc!r}")

        return self._declare(key, handler)

    def _declare(self, key: str, handler: Callable[[zenoh.Sample], None]):
        sub = self.session.declare_subscriber(key, handler)
        self._entities.append(sub)
        self._handlers.append((zenoh.KeyExpr(key), handler))
        return sub

    def inject(self, key: str, payload: bytes) -> int:
        """Hand ``payload`` to this bus's own subscribers whose key expression matches the concrete
        ``key``, synchronously and through the same handler as a sample from Zenoh (bad-input and
        fault-injection tests drive a service's handlers this way).  Returns how many got it."""
        target = zenoh.KeyExpr(key)
        handlers = [handler for expr, handler in self._handlers if expr.intersects(target)]
        sample = _Injected(target, zenoh.ZBytes(payload))
        for handler in handlers:
            handler(sample)
        return len(handlers)

    def reject(self, key: str, reason: str) -> None:
        """Count and (rate-limited) log a rejected sample."""
        self.counters.add(f"rejected/{key}")
        self._rejections.warning(f"reject:{key}", f"{self.service}: rejected sample on {key}: {reason}")

    def subscribe_raw(self, key: str, callback: Callable[..., None], *, attachment: bool = False):
        """Receive every payload undecoded (recorder, bus tools): ``callback(key, payload)``, or
        with ``attachment=True`` ``callback(key, payload, attachment_bytes_or_None)``."""

        def handler(sample: zenoh.Sample) -> None:
            key_str, payload = str(sample.key_expr), sample.payload.to_bytes()
            try:
                if attachment:
                    extra = sample.attachment
                    callback(key_str, payload, None if extra is None else extra.to_bytes())
                else:
                    callback(key_str, payload)
            except Exception as exc:  # noqa: BLE001
                self.counters.add("errors/raw")
                self._rejections.warning("error:raw", f"{self.service}: raw callback failed: {exc!r}")

        return self._declare(key, handler)

    # -- liveliness --------------------------------------------------------------------------
    def watch_alive(self, on_change: Callable[[str, bool], None], service: str = "*"):
        """Call ``on_change(service, alive)`` as services come and go (current ones included)."""
        prefix = self.keys.alive("")

        def handler(sample: zenoh.Sample) -> None:
            name = str(sample.key_expr)[len(prefix):]
            on_change(name, sample.kind == zenoh.SampleKind.PUT)

        sub = self.session.liveliness().declare_subscriber(self.keys.alive(service), handler,
                                                           history=True)
        self._entities.append(sub)
        return sub

    def alive_services(self, timeout_s: float = 1.0) -> set[str]:
        prefix = self.keys.alive("")
        replies = self.session.liveliness().get(self.keys.alive("*"), timeout=timeout_s)
        return {str(r.ok.key_expr)[len(prefix):] for r in replies if r.ok is not None}

    # -- health ------------------------------------------------------------------------------
    def set_step(self, step: int, sim_time: float) -> None:
        self.step, self.sim_time = step, sim_time

    def level(self, name: str, read: Callable[[], float]) -> None:
        """Report ``read()`` as ``levels[name]`` in every health message: a current value (a
        queue's backlog), where the counters only go up."""
        self._levels[name] = read

    def health_message(self) -> health_pb2.Health:
        counts = self.counters.snapshot()
        p50, p99 = self.loop.percentiles_us()
        uptime = time.monotonic() - self._started
        msg = health_pb2.Health(
            service=self.service,
            received=sum(v for k, v in counts.items() if k.startswith("received/")),
            rejected=sum(v for k, v in counts.items() if k.startswith("rejected/")),
            late=counts.get("late", 0),
            published=sum(v for k, v in counts.items() if k.startswith("published/")),
            loop_p50_us=p50, loop_p99_us=p99, pid=os.getpid(), uptime_s=uptime,
            rate_hz=self.loop.count / uptime if uptime > 0 else 0.0)
        msg.stamp.step, msg.stamp.sim_time, msg.stamp.wall_time = self.step, self.sim_time, time.time()
        msg.counters.update(counts)
        msg.levels.update(memory_levels())
        msg.levels.update({name: float(read()) for name, read in self._levels.items()})
        return msg

    def _health_loop(self) -> None:
        period = self.cfg.clock.health_period_s
        while not self._closing.wait(period):
            try:
                self._health_pub.put(self.health_message())
            except Exception as exc:  # noqa: BLE001 - session closing under us
                if not self._closing.is_set():
                    log.warning("%s: health publication failed: %r", self.service, exc)

    # -- lifetime ----------------------------------------------------------------------------
    def close(self, timeout_s: float = 5.0) -> None:
        """Undeclare everything and close the session, waiting at most ``timeout_s``: a session
        close can hang in Zenoh now and then, and a stopping service must not hang with it."""
        if self._closing.is_set():
            return
        self._closing.set()
        if self._health_thread is not None:
            self._health_thread.join(timeout=2.0)
        closer = threading.Thread(target=self._close_session, daemon=True, name=f"{self.service}-close")
        closer.start()
        closer.join(timeout_s)
        if closer.is_alive():
            log.warning("%s: the Zenoh session did not close within %.0f s; leaving it", self.service,
                        timeout_s)

    def _close_session(self) -> None:
        for entity in reversed(self._entities):
            try:
                entity.undeclare()
            except Exception:  # noqa: BLE001 - already gone with the session
                pass
        try:
            if self._token is not None:
                self._token.undeclare()
        finally:
            self.session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def run_router(bus_cfg, listen: list[str] | None = None, stop: threading.Event | None = None,
               extra: dict | None = None, ready: threading.Event | None = None) -> None:
    """Run a Zenoh router from the eclipse-zenoh package until ``stop`` is set."""
    conf = {
        "mode": "router",
        "listen": {"endpoints": listen or env_list(ENV_LISTEN) or [bus_cfg.router_endpoint]},
        "scouting": {"multicast": {"enabled": bool(bus_cfg.multicast_scouting)}},
    }
    if extra:
        conf.update(extra)
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    robot = os.environ.get(ENV_ROBOT) or bus_cfg.robot
    token = session.liveliness().declare_token(Keys(robot).alive("router"))
    if ready is not None:
        ready.set()
    try:
        (stop or threading.Event()).wait()
    finally:
        token.undeclare()
        session.close()

"""``a3cqp ftsensor``: an ATI Net F/T's readings on ``state/ft``, for a real robot (no simulator).

pynetft streams the sensor's RDT records (UDP) and checks them: a lost datagram (a gap in the RDT
sequence) is counted, a duplicated or out-of-order one, a stalled or backward F/T sequence, a
malformed datagram or a record with a serious device status is counted and never delivered.  Each
record it delivers is published as one ``FtWrench`` (N, N m, the ``tool`` frame: config.py):
``stamp.step`` counts the readings this service published (0, 1, 2, …; it never goes back, across
restarts of the stream too), ``stamp.sim_time`` is the record's arrival [s on the monotonic clock]
since the service started, ``stamp.wall_time`` the wall clock at publication.

No record for ``ftsensor.silence_timeout_s``: the sensor is silent.  Nothing is published (a stale
reading is never sent again as a new one; a record that waited longer than that in the queue is
dropped too), the silence is counted and logged once, and ``levels["sensor/silent"]`` is 1 in
health until records come back; pynetft restarts the stream after ``receive_timeout_s``.  Every
counter of pynetft is in ``health/ftsensor`` (sensor_health.py).  The liveliness token is declared
with the first reading published.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time

import pynetft

from services.common.bus import Bus
from services.common.codec import Rejected
from services.common.config import load_config
from services.common.lifecycle import stop_on_signals
from services.ftsensor.config import FtSensorConfig
from services.ftsensor.conversion import client_config, wrench_message
from services.ftsensor.sensor_health import HealthMirror

log = logging.getLogger("a3cqp.ftsensor")
HEALTH_SYNC_S = 0.1  # pynetft's counters are copied into the bus's this often (health goes at 1 Hz)
# Records that arrive within this of the bias command are dropped: the sensor sampled some of them
# before it got the command (those in flight, well under 1 ms on a sensor network; a test on
# loopback saw them), and the controller must not see the unbiased offset for a step.
BIAS_SETTLE_S = 0.02


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sensor-host", help="the Net F/T's address (default: ftsensor.sensor_host)")


class FtSensorNode:
    def __init__(self, ft: FtSensorConfig, bus: Bus, client: pynetft.Client | None = None):
        self.ft, self.bus = ft, bus
        self.client = client or pynetft.Client(client_config(ft), queue_size=ft.queue_size)
        self.pub = bus.publisher(bus.keys.ft)
        self.mirror = HealthMirror(bus.counters)
        self.step = 0
        self.silence_ns = round(ft.silence_timeout_s * 1e9)
        self.poll_s = min(ft.silence_timeout_s / 4, 0.02)  # the silence is seen within this
        self.t0_ns = time.monotonic_ns()
        self.last_record_ns = self.t0_ns  # arrival of the last record (the start, before any)
        self.silent = True                # no reading published within silence_timeout_s
        self._silence_logged = False
        self._silent_from_ns = self.t0_ns
        self._bias_ns = None if ft.bias_at_start else 0  # records that arrive before it are dropped
        self._synced_ns = 0
        bus.level("sensor/silent", lambda: float(self.silent))
        bus.level("sensor/silent_ms", self.silent_ms)
        bus.level("sensor/receive_rate_hz", lambda: self.mirror.rate("receive_rate_hz"))
        bus.level("sensor/delivery_rate_hz", lambda: self.mirror.rate("delivery_rate_hz"))
        bus.level("sensor/streaming", self.mirror.streaming)

    def silent_ms(self) -> float:
        return (time.monotonic_ns() - self.last_record_ns) / 1e6 if self.silent else 0.0

    # -- the loop --------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> int:
        """Publish until ``stop`` is set (0), or until a fault under ``fail_stop`` (1)."""
        try:
            self.client.start()
        except pynetft.NetFTError as exc:
            log.error("ftsensor: the F/T client does not start: %r", exc)
            return 1
        log.info("ftsensor: streaming from %s:%d (%s, bias at start: %s)", self.ft.sensor_host,
                 self.ft.rdt_port, "calibration override" if self.ft.calibration_override
                 else "calibration from the sensor", self.ft.bias_at_start)
        try:
            return self._loop(stop)
        finally:
            self.client.stop()
            self.sync_health(force=True)

    def _loop(self, stop: threading.Event) -> int:
        samples = self.client.samples(timeout=self.poll_s)
        while not stop.is_set():
            try:
                sample = next(samples)
            except TimeoutError:
                samples = self.client.samples(timeout=self.poll_s)  # a timeout ends the iterator
                self.check_silence()
                continue
            except StopIteration:
                return 0  # stopped
            except pynetft.SensorFaultError as exc:
                self.mirror.update(exc.health)
                log.error("ftsensor: F/T sensor fault %s (%s); recovery_policy fail_stop: stopping",
                          exc.fault_code.value, exc.health.last_error)
                return 1
            self.on_sample(sample)
            self.check_silence()
        return 0

    def on_sample(self, sample: pynetft.Sample) -> bool:
        """Publish one delivered record unless it is stale, unbiased or bad; True if published."""
        t0 = time.perf_counter()
        now = time.monotonic_ns()
        if now - sample.received_at_ns > self.silence_ns:
            self.bus.counters.add("sensor/stale")  # waited too long in the queue: not news
            return False
        if self._bias_ns is None:
            self._bias()
        if self._bias_ns is None or sample.received_at_ns < self._bias_ns:
            self.bus.counters.add("sensor/before_bias")
            return False
        try:
            msg = wrench_message(sample, self.step, (sample.received_at_ns - self.t0_ns) * 1e-9,
                                 self.ft.frame)
        except Rejected as exc:
            self.bus.reject("sensor", str(exc))
            return False
        self.pub.put(msg)
        self.bus.set_step(self.step, msg.stamp.sim_time)
        self.step += 1
        self.last_record_ns = sample.received_at_ns
        if self.silent:
            if self._silence_logged:
                log.info("ftsensor: F/T sensor streaming again after %.0f ms silent",
                         (now - self._silent_from_ns) / 1e6)
            self.silent, self._silence_logged = False, False
            self.bus.announce()  # (once: later calls do nothing)
        self.bus.loop.record(time.perf_counter() - t0)
        return True

    def _bias(self) -> None:
        try:
            self.client.bias()
        except pynetft.NotConnectedError:
            return  # not streaming (a restart of the stream under way): on the next record
        self._bias_ns = time.monotonic_ns() + round(BIAS_SETTLE_S * 1e9)
        self.bus.counters.add("sensor/bias")
        log.info("ftsensor: bias command sent to the sensor (readings of the next %.0f ms are dropped)",
                 BIAS_SETTLE_S * 1e3)

    def check_silence(self) -> None:
        now = time.monotonic_ns()
        if now - self.last_record_ns >= self.silence_ns:
            self.silent = True
            if not self._silence_logged:
                self._silence_logged, self._silent_from_ns = True, self.last_record_ns
                self.bus.counters.add("sensor/silences")
                self.sync_health(force=True)
                h = self.mirror.last
                log.warning("ftsensor: F/T sensor silent for %.0f ms: no valid record from %s:%d "
                            "(pynetft: %s, %d received, last error %r); state/ft is not published "
                            "until records come back", (now - self.last_record_ns) / 1e6,
                            self.ft.sensor_host, self.ft.rdt_port, h.state.value, h.received_count,
                            h.last_error)
        self.sync_health()

    def sync_health(self, force: bool = False) -> None:
        now = time.monotonic_ns()
        if force or now - self._synced_ns >= HEALTH_SYNC_S * 1e9:
            self._synced_ns = now
            self.mirror.update(self.client.health())


def main(args) -> int:
    overrides = {"ftsensor": {"sensor_host": args.sensor_host}} if args.sensor_host else None
    cfg = load_config(args.config, overrides=overrides)
    stop = stop_on_signals()
    with Bus("ftsensor", cfg, announce=False) as bus:
        node = FtSensorNode(cfg.ftsensor, bus)
        return node.run(stop)

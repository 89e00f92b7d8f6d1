"""``a3cqp record run.mcap``: every sample on the selected keys into an MCAP file.

The Zenoh callback only appends ``(key, payload, wall clock)`` to a bounded queue; a writer thread
decodes each payload (to read its stamp and check it), writes it and closes a zstd chunk at least
every ``recorder.flush_period_s`` (so a SIGKILL loses at most that much).  Every
``recorder.split_period_s`` it closes the file and goes on in ``NAME.1.mcap``, ``NAME.2.mcap``, ...:
an MCAP writer keeps the index of every chunk in memory until its file is closed, so one endless
file would grow the recorder without bound.  A sample that finds the
queue full is a *drop*: counted per key (``dropped/<key>``), printed in the summary and published
in ``health/recorder``, like ``recorded/<key>`` and ``bytes/<key>``; the health's levels give the
samples waiting now (``backlog``) and the most that ever waited (``backlog_peak``): a writer that
falls behind (a machine short of CPU) shows there, and in the recorder's memory, before it drops.

Every sample of the project's publishers carries its stream's sequence number: a hole in it, a
sample lost anywhere between the publisher and the file, is a *gap* (:mod:`services.recorder.gaps`),
written into the file as a ``Metadata`` record (topic, stream, from, to, count), counted
(``lost/<key>``) and reported at stop: "N samples lost on K channels" or "nothing lost".  A clean
stop drains first: it keeps receiving until nothing has arrived for ``recorder.drain_quiet_s`` (at
most ``recorder.drain_max_s``), so that what was in flight is in the file.

Times: ``publish_time`` is the wall clock at reception; ``log_time`` is the simulation time of the
message's stamp, in ns.  The simulation time restarts at 0 on each reset of the simulator, so the
recording keeps one *epoch* per episode: a channel whose stamp goes back starts the next epoch, whose
base is the end of the previous one, which keeps ``log_time`` non-decreasing per channel across
resets.  A message without a stamp (or whose channel never had a non-zero one, e.g. the health of a
service that does not follow the simulation) takes the latest ``log_time`` of the recording.
Payloads of keys outside the key table, or that do not decode, are counted (``unknown/<key>``,
``rejected/<key>``) and not written: every message of a recording decodes with its schema.
"""

from __future__ import annotations

import argparse
import logging
import os
import queue
import sys
import threading
import time
from dataclasses import dataclass, field

from services.common.config import load_config
from services.common.lifecycle import stop_on_signals
from services.common.sequence import read_stamp
from services.recorder.gaps import GAP_RECORD, Gap, GapTracker
from services.recorder.mcapio import MESSAGE_ENCODING, SCHEMA_ENCODING, message_class, schema_data

log = logging.getLogger("a3cqp.recorder")

_STOP = object()
_SPLIT = object()
EPOCH_GAP_NS = 1_000_000  # between the end of an episode and the start of the next one
MAX_SIM_TIME_S = 1e8       # ~3 years of simulation: a larger stamp is corrupt


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("output", help="MCAP file to write (its folder is created; an existing file is "
                                       "kept: then NAME.1.mcap, NAME.2.mcap, ...)")
    parser.add_argument("--keys", action="append", default=None, metavar="KEY_EXPR",
                        help="key expression to record (repeatable; default: a3cqp/<robot>/**)")
    parser.add_argument("--duration", type=float, default=0.0, metavar="S",
                        help="stop after S seconds of wall clock (default: until SIGINT/SIGTERM)")
    parser.add_argument("--service", default="recorder", help="service name (liveliness, health)")


@dataclass
class ChannelStats:
    messages: int = 0
    bytes: int = 0
    dropped: int = 0


@dataclass
class _Channel:
    channel_id: int
    cls: type
    sequence: int = 0
    epoch: int = 0
    last_sim_ns: int = -1


@dataclass
class LogClock:
    """log_time from the simulation stamps, one epoch per episode (see the module docstring)."""

    bases: list[int] = field(default_factory=lambda: [0])
    highs: list[int] = field(default_factory=lambda: [0])

    def latest(self) -> int:
        return self.bases[-1] + self.highs[-1]

    def log_time(self, ch: _Channel, stamped: bool, sim_ns: int, step: int) -> int:
        if not stamped or (sim_ns <= 0 and step == 0 and ch.last_sim_ns <= 0):
            return max(self.latest(), self.bases[ch.epoch] + max(ch.last_sim_ns, 0))
        if sim_ns < ch.last_sim_ns:  # the simulation was reset: next epoch
            if ch.epoch < len(self.bases) - 1:
                ch.epoch = len(self.bases) - 1
            else:
                self.bases.append(self.latest() + EPOCH_GAP_NS)
                self.highs.append(0)
                ch.epoch += 1
        ch.last_sim_ns = sim_ns
        if sim_ns > self.highs[ch.epoch]:
            self.highs[ch.epoch] = sim_ns
        return self.bases[ch.epoch] + sim_ns


class Recorder:
    """Records raw samples of a :class:`~services.common.bus.Bus` into an MCAP file.

    Usable in-process (the dashboard's "record" button): ``Recorder(bus, path, rcfg).start()``,
    then :meth:`close`.
    """

    def __init__(self, bus, path: str, rcfg, key_exprs: list[str] | None = None):
        self.bus, self.path, self.rcfg = bus, path, rcfg
        self.key_exprs = key_exprs or [bus.keys.all]
        self.stats: dict[str, ChannelStats] = {}
        self.unknown: dict[str, int] = {}
        self.rejected: dict[str, int] = {}
        self._queue: queue.Queue = queue.Queue(maxsize=rcfg.queue_size)
        self._channels: dict[str, _Channel] = {}
        self._schemas: dict[str, int] = {}
        self._clock = LogClock()
        self._lock = threading.Lock()
        self._subs: list = []
        self._thread: threading.Thread | None = None
        self._writer = None
        self._file = None
        self.paths: list[str] = []  # the files written, in order (more than one after a split)
        self.error: BaseException | None = None
        self.started_wall = 0.0
        self.backlog_peak = 0  # the most samples ever waiting for the writer
        self.gaps = GapTracker(time.time_ns())
        self._pending_gaps: list[Gap] = []  # written at the next chunk flush (a Metadata record
        self._last_arrival = 0.0            # closes the chunk), monotonic time of the last sample

    # -- lifetime ----------------------------------------------------------------------------
    def start(self) -> Recorder:
        self.gaps.started_ns = time.time_ns()
        self._open(self.path)
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
        self._thread.start()
        self.started_wall = time.time()
        self.bus.level("backlog", self._queue.qsize)
        self.bus.level("backlog_peak", lambda: self.backlog_peak)
        self.bus.level("lost", self.gaps.total_lost)
        for expr in self.key_exprs:
            self._subs.append(self.bus.subscribe_raw(expr, self._on_sample, attachment=True))
        return self

    def split(self) -> None:
        """Close the current file (with its summary) and go on in the next one, ``NAME.1.mcap``,
        ``NAME.2.mcap``, ...: the samples received before this call are in the current file, the
        ones after in the next."""
        self._queue.put(_SPLIT)

    def drain(self) -> None:
        """Go on receiving until nothing has arrived for ``drain_quiet_s`` (at most
        ``drain_max_s``): the samples in flight when a clean stop began reach the file."""
        quiet, deadline = self.rcfg.drain_quiet_s, time.monotonic() + self.rcfg.drain_max_s
        idle = threading.Event()  # never set: a wait that no signal handler can cut short
        while (now := time.monotonic()) < deadline:
            left = self._last_arrival + quiet - now
            if left <= 0:
                return
            idle.wait(min(left, deadline - now))

    def close(self) -> None:
        """Drain, stop receiving, write what is queued, close the file with its summary."""
        if self._subs:
            self.drain()
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:  # noqa: BLE001 - the session may be closing already
                pass
        self._subs.clear()
        if self._thread is not None:
            self._queue.put(_STOP)
            self._thread.join()
            self._thread = None
        if self._writer is not None:
            self._finish()

    # -- files -------------------------------------------------------------------------------
    def _open(self, path: str) -> None:
        from mcap.writer import CompressionType, Writer

        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        compression = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                       "none": CompressionType.NONE}[self.rcfg.compression]
        self._file = open(path, "wb")  # noqa: SIM115 - closed in _finish()
        self._writer = Writer(self._file, chunk_size=self.rcfg.chunk_size, compression=compression)
        self._writer.start(profile="", library="a3cqp recorder")
        self._file.flush()
        self._schemas.clear()
        for ch in self._channels.values():  # registered again, in this file, on their next message
            ch.channel_id = -1
        self.paths.append(path)

    def _finish(self) -> None:
        self._write_gaps()
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        self._writer = None

    def _split_now(self) -> None:
        self._finish()
        self._open(fresh_path(self.path))
        log.info("recorder: went on in %s", self.paths[-1])

    # -- the Zenoh side: never blocks ----------------------------------------------------------
    def _on_sample(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        self._last_arrival = time.monotonic()
        try:
            self._queue.put_nowait((key, payload, time.time_ns(), attachment))
            waiting = len(self._queue.queue)  # no lock: a deque's length, read under the GIL
            if waiting > self.backlog_peak:
                self.backlog_peak = waiting
        except queue.Full:
            with self._lock:
                self.stats.setdefault(key, ChannelStats()).dropped += 1
            self.bus.counters.add(f"dropped/{key}")

    # -- the writer thread ---------------------------------------------------------------------
    def _run(self) -> None:
        period, split_period = self.rcfg.flush_period_s, self.rcfg.split_period_s
        next_flush = time.monotonic() + period
        next_split = time.monotonic() + split_period if split_period > 0 else float("inf")
        dirty = False
        try:
            while True:
                if time.monotonic() >= next_split:
                    next_split += split_period
                    self._split_now()
                    dirty = False
                try:
                    item = self._queue.get(timeout=max(next_flush - time.monotonic(), 0.001))
                except queue.Empty:
                    item = None
                if item is _STOP:
                    break
                if item is _SPLIT:
                    self._split_now()
                    dirty, item = False, None
                if item is not None:
                    dirty |= self._write(*item)
                if time.monotonic() >= next_flush:
                    if self._pending_gaps:
                        self._write_gaps()
                        dirty = False
                    if dirty:
                        self._writer.flush()
                        dirty = False
                    next_flush = time.monotonic() + period
        except BaseException as exc:  # noqa: BLE001 - reported by main, the file is still closed
            self.error = exc
            log.exception("recorder: writer thread failed")

    def _channel(self, key: str) -> _Channel | None:
        """The key's channel, registered in the current file (its log clock and sequence carry
        on from file to file)."""
        ch = self._channels.get(key)
        if ch is None:
            cls = message_class(key)
            if cls is None:
                return None
            ch = self._channels[key] = _Channel(-1, cls)
        if ch.channel_id < 0:
            name = ch.cls.DESCRIPTOR.full_name
            schema_id = self._schemas.get(name)
            if schema_id is None:
                schema_id = self._writer.register_schema(name, SCHEMA_ENCODING, schema_data(ch.cls))
                self._schemas[name] = schema_id
            ch.channel_id = self._writer.register_channel(key, MESSAGE_ENCODING, schema_id)
        return ch

    def _write_gaps(self) -> None:
        """The gaps noticed since the last flush, one Metadata record each (the first closes the
        current chunk: they are written at a flush, not as they come)."""
        for gap in self._pending_gaps:
            self._writer.add_metadata(GAP_RECORD, gap.metadata())
        self._pending_gaps.clear()

    def _note_gap(self, key: str, attachment: bytes | None, wall_ns: int) -> int | None:
        """Follow the sample's stream; its sequence number (None if it carries none)."""
        stamp = read_stamp(attachment)
        gap = self.gaps.observe(key, stamp, wall_ns)
        if gap is not None:
            self._pending_gaps.append(gap)
            self.bus.counters.add(f"lost/{key}", gap.count)
            log.warning("recorder: %d sample(s) lost on %s (sequence %d to %d)", gap.count, key,
                        gap.first, gap.last)
        return None if stamp is None else stamp.sequence

    def _write(self, key: str, payload: bytes, wall_ns: int, attachment: bytes | None = None) -> bool:
        sequence = self._note_gap(key, attachment, wall_ns)
        ch = self._channel(key)
        if ch is None:
            self.unknown[key] = self.unknown.get(key, 0) + 1
            self.bus.counters.add(f"unknown/{key}")
            return False
        try:
            msg = ch.cls.FromString(payload)
        except Exception:  # noqa: BLE001 - protobuf DecodeError and friends
            self.rejected[key] = self.rejected.get(key, 0) + 1
            self.bus.counters.add(f"rejected/{key}")
            return False
        stamp = msg.stamp
        # A sim time that is no time (NaN, inf, negative, beyond any run) is taken as no stamp.
        stamped = msg.HasField("stamp") and 0.0 <= stamp.sim_time <= MAX_SIM_TIME_S
        sim_ns = round(stamp.sim_time * 1e9) if stamped else 0
        log_time = self._clock.log_time(ch, stamped, sim_ns, stamp.step)
        # MCAP's sequence is the publisher's counter where the sample carries one (as the format
        # intends), else the recorder's own count of the channel; both are 32-bit there.
        self._writer.add_message(ch.channel_id, log_time=log_time, data=payload, publish_time=wall_ns,
                                 sequence=(ch.sequence if sequence is None else sequence) & 0xFFFFFFFF)
        ch.sequence += 1
        with self._lock:
            st = self.stats.setdefault(key, ChannelStats())
            st.messages += 1
            st.bytes += len(payload)
        self.bus.counters.add(f"recorded/{key}")
        self.bus.counters.add(f"bytes/{key}", len(payload))
        return True

    # -- reporting -----------------------------------------------------------------------------
    def totals(self) -> tuple[int, int, int]:
        with self._lock:
            values = list(self.stats.values())
        return (sum(s.messages for s in values), sum(s.bytes for s in values),
                sum(s.dropped for s in values))

    def summary(self) -> str:
        with self._lock:
            items = sorted((k, ChannelStats(s.messages, s.bytes, s.dropped)) for k, s in self.stats.items())
        width = max([len(k) for k, _ in items] + [5])
        lines = [f"{'topic':<{width}}  {'messages':>9}  {'bytes':>11}  {'dropped':>7}  {'lost':>6}"]
        lines += [f"{k:<{width}}  {s.messages:>9}  {s.bytes:>11}  {s.dropped:>7}  "
                  f"{self.gaps.lost.get(k, 0):>6}" for k, s in items]
        n, b, d = self.totals()
        lines.append(f"{'total':<{width}}  {n:>9}  {b:>11}  {d:>7}  {self.gaps.total_lost():>6}")
        for label, table in (("not in the key table (not written)", self.unknown),
                             ("undecodable (not written)", self.rejected)):
            lines += [f"{label}: {k} x{v}" for k, v in sorted(table.items())]
        return "\n".join(lines)


def fresh_path(path: str) -> str:
    """``path``, or ``<stem>.<n><suffix>`` with the first free ``n`` if a file is there: a recorder
    restarted after a crash (``restart: on-failure``) never overwrites the recording it died in."""
    if not os.path.exists(path):
        return path
    stem, suffix = os.path.splitext(path)
    n = 1
    while os.path.exists(f"{stem}.{n}{suffix}"):
        n += 1
    return f"{stem}.{n}{suffix}"


def prepare(args) -> None:
    """A standby's head start: the MCAP writer and the schemas' builder."""
    import mcap.writer  # noqa: F401
    import mcap_protobuf.schema  # noqa: F401

    import services.common.bus  # noqa: F401


def main(args) -> int:
    from services.common.bus import Bus

    cfg = load_config(args.config)
    stop = stop_on_signals()
    output = fresh_path(args.output)
    with Bus(args.service, cfg, announce=False) as bus:
        recorder = Recorder(bus, output, cfg.recorder, args.keys).start()
        bus.announce()
        print(f"a3cqp record: recording {', '.join(recorder.key_exprs)} to {output}", flush=True)
        deadline = time.monotonic() + args.duration if args.duration > 0 else None
        period = cfg.recorder.stats_period_s
        next_stats = time.monotonic() + period
        while not stop.is_set() and recorder.error is None:
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                break
            stop.wait(min(next_stats, deadline or next_stats) - now)
            if time.monotonic() >= next_stats:
                n, b, d = recorder.totals()
                print(f"a3cqp record: {n} messages, {b} bytes, {d} dropped, "
                      f"{recorder.gaps.total_lost()} lost, {len(recorder.stats)} channels", flush=True)
                next_stats += period
        recorder.close()
        n, b, d = recorder.totals()
        print(recorder.summary(), flush=True)
        print(f"a3cqp record: closed {', '.join(recorder.paths)}: {n} messages, {b} bytes, {d} dropped, "
              f"{time.time() - recorder.started_wall:.1f} s; {recorder.gaps.verdict()}", flush=True)
    if recorder.error is not None:
        print(f"a3cqp record: writer failed: {recorder.error!r}", file=sys.stderr)
        return 1
    return 1 if d or recorder.gaps.total_lost() else 0  # the recording is incomplete

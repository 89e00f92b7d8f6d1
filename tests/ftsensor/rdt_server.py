"""A Net F/T's RDT side on loopback, written from ATI's public description of the protocol.

Requests (UDP, to the sensor's port 49152, big-endian): ``uint16 header = 0x1234, uint16 command,
uint32 sample_count``; command 2 starts real-time streaming (sample_count 0: until stopped), 0 stops
it, 0x42 sets the software bias (the current reading becomes zero).  Each record (36 bytes,
big-endian): ``uint32 rdt_sequence, uint32 ft_sequence, uint32 status, int32 Fx Fy Fz Tx Ty Tz``
in counts (value x counts per unit).  ``rdt_sequence`` is 1 for the first record after a start
command; ``ft_sequence`` is the sensor's internal sample number, counting since power-up.
(pynetft 2.1.3 packs and parses the same layout: ``>HHI`` and ``>III6i`` in its fake sensor.)

The server streams at ``rate_hz`` to the address of the last start command.  A test changes the
reading (:meth:`set_wrench`, or ``pattern="sequence"``: Fx = ft_sequence / 1000 N, so that a
reading names its record), mutes the sensor (:meth:`mute`: it keeps sampling but sends nothing),
and injects faults into the next records (:meth:`inject`): a gap in the RDT sequence, a duplicated
datagram, two datagrams swapped (the first one late), a malformed datagram.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
from collections import deque

HEADER = 0x1234
STOP, START, BIAS = 0x0000, 0x0002, 0x0042
REQUEST = struct.Struct(">HHI")
RECORD = struct.Struct(">III6i")


class RdtServer:
    def __init__(self, counts_per_force: float = 1e6, counts_per_torque: float = 1e6,
                 rate_hz: float = 500.0, pattern: str = "constant"):
        self.cpf, self.cpt = counts_per_force, counts_per_torque
        self.period, self.pattern = 1 / rate_hz, pattern
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.cond = threading.Condition()
        self.requests: list[tuple[int, int, int]] = []
        self.sent: list[tuple[int, int, tuple[int, ...]]] = []  # (rdt, ft, counts) of each record
        self.late: list[tuple[int, int]] = []  # (rdt, ft) of each record sent after its successor
        self._dest: tuple[str, int] | None = None
        self._rdt = 0
        self._ft = 1000
        self._wrench = (0.0,) * 6
        self._bias = (0,) * 6
        self._muted = False
        self._faults: deque[str] = deque()
        self._closed = threading.Event()
        self._threads = [threading.Thread(target=self._serve, daemon=True, name="rdt-requests"),
                         threading.Thread(target=self._stream, daemon=True, name="rdt-stream")]
        for thread in self._threads:
            thread.start()

    # -- what a test does --------------------------------------------------------------------
    def set_wrench(self, wrench) -> None:
        with self.cond:
            self._wrench = tuple(float(v) for v in wrench)

    def mute(self, muted: bool = True) -> None:
        with self.cond:
            self._muted = muted

    def inject(self, *faults: str) -> None:
        """``skip`` (the next RDT sequence number is not sent), ``duplicate`` (the next datagram goes
        twice), ``swap`` (the next two go in reverse order), ``malformed`` (a 10-byte datagram)."""
        with self.cond:
            self._faults.extend(faults)

    def commands(self) -> list[int]:
        with self.cond:
            return [command for _header, command, _count in self.requests]

    def wait_for(self, predicate, timeout: float = 10.0) -> bool:
        """Wait until ``predicate(server)`` holds (checked at each request and record)."""
        with self.cond:
            return self.cond.wait_for(lambda: predicate(self), timeout)

    def close(self) -> None:
        self._closed.set()
        self.sock.close()
        for thread in self._threads:
            thread.join(timeout=2)

    def __enter__(self) -> RdtServer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the sensor ---------------------------------------------------------------------------
    def counts(self, wrench) -> tuple[int, ...]:
        return tuple(round(v * self.cpf) for v in wrench[:3]) + tuple(round(v * self.cpt) for v in wrench[3:])

    def _serve(self) -> None:
        while not self._closed.is_set():
            try:
                payload, address = self.sock.recvfrom(64)
            except OSError:
                return
            if len(payload) != REQUEST.size:
                continue
            header, command, count = REQUEST.unpack(payload)
            if header != HEADER:
                continue
            with self.cond:
                self.requests.append((header, command, count))
                if command == START:
                    self._dest, self._rdt = address, 0  # a new stream: rdt_sequence starts at 1
                elif command == STOP:
                    self._dest = None
                elif command == BIAS:
                    self._bias = self._raw()
                self.cond.notify_all()

    def _raw(self) -> tuple[int, ...]:
        if self.pattern == "sequence":
            return (self._ft * 1000, 0, 0, 0, 0, 0)  # Fx = ft_sequence / 1000 N at 1e6 counts/N
        return self.counts(self._wrench)

    def _stream(self) -> None:
        deadline = time.monotonic()
        while not self._closed.is_set():
            deadline += self.period
            self._closed.wait(max(0.0, deadline - time.monotonic()))  # pacing, not waiting for a result
            with self.cond:
                self._ft += 1  # the sensor samples whether or not anyone listens
                if self._dest is None or self._muted:
                    continue
                self._rdt += 1
                fault = self._faults.popleft() if self._faults else None
                if fault == "skip":
                    self._rdt += 1
                counts = tuple(c - b for c, b in zip(self._raw(), self._bias, strict=True))
                record = (self._rdt, self._ft, counts)
                datagrams = [RECORD.pack(self._rdt, self._ft, 0, *counts)]
                if fault == "duplicate":
                    datagrams.append(datagrams[0])
                elif fault == "malformed":
                    datagrams.insert(0, b"\x12\x34malformed"[:10])
                elif fault == "swap":  # this record goes after the next one: late
                    self._rdt += 1
                    self._ft += 1
                    counts2 = tuple(c - b for c, b in zip(self._raw(), self._bias, strict=True))
                    datagrams.insert(0, RECORD.pack(self._rdt, self._ft, 0, *counts2))
                    self.sent.append((self._rdt - 1, self._ft - 1, counts))
                    self.late.append((self._rdt - 1, self._ft - 1))
                    record = (self._rdt, self._ft, counts2)
                self.sent.append(record)
                dest = self._dest
                self.cond.notify_all()
            for datagram in datagrams:
                try:
                    self.sock.sendto(datagram, dest)
                except OSError:  # the client's old socket is gone (ICMP): it will start again
                    break

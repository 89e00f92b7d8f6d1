"""The channel between the 1 kHz loop's process and the controller's bus side, in shared memory.

The loop runs alone in a process of its own (:mod:`.loop_process`): no Zenoh session, no other
Python thread, so nothing ever holds the interpreter when ``readOnce`` returns. It talks to the bus
side (:mod:`.node`) through one block of shared memory, without a lock on its side:

- **inputs** (bus side writes, loop reads): the six agents' latest answers, the job's latest target,
  the latest F/T reading with its arrival time, and the stop and recover flags. Each is a slot
  behind a sequence number (a seqlock: odd while written); the loop retries a read that a write
  overlapped, and reads only the latest value: nothing queues.
- **outputs** (loop writes, bus side reads): a ring of fixed-size records, ``state/joints`` rows and
  the 100 Hz step records (the :class:`~services.controller.step_result.StepResult` fields the
  messages need, flattened by :data:`STEP_LAYOUT`); when the bus side falls behind, the oldest
  records are overwritten and counted as dropped, the loop never waits.
- **figures**: the loop's counters, libfranka's success rate, the compute-time ring.
"""

from __future__ import annotations

import math
import time
from multiprocessing import shared_memory
from types import SimpleNamespace

import numpy as np

AGENT_WIDTH = 6       # seq, step, w1, w2, w3, f_d
TARGET_WIDTH = 9      # seq, step, position (3), quaternion xyzw (4)
FT_WIDTH = 8          # seq, arrival time (time.monotonic), wrench (6)
FLAGS = ("stop", "recover")
FIGURES = ("cycles", "faults", "recoveries", "state", "success_rate", "success_rate_min", "min_epoch",
           "ft_available", "contract_limited", "head")
STATES = ("stopped", "running", "fault", "recovering")
COMPUTE_RING = 10_000

# The StepResult fields the bus side turns into agent/obs and controller/status, with their shapes,
# then the step's joint positions, the tcp pose (xyz, quaternion xyzw) and the target (NaN: none).
STEP_LAYOUT = (("tau", (7,)), ("qdd_star", (7,)), ("f_star", (6,)), ("e_x_L", (6,)), ("f_env_L", (6,)),
               ("f_ope_L", (6,)), ("xdot_L", (6,)), ("weights_L", (6, 3)), ("weights_W_diag", (3, 6)),
               ("f_d_L", (6,)), ("power", ()), ("power_violations", ()), ("solve_us_a", ()),
               ("solve_us_b", ()), ("fallbacks", ()), ("safe_share", ()), ("dominant", (6,)),
               ("q", (7,)), ("pose", (7,)), ("x_d", (7,)))
INTEGER_FIELDS = frozenset({"power_violations", "fallbacks", "dominant"})
JOINTS_LAYOUT = (("q", (7,)), ("dq", (7,)), ("tau_ext", (7,)), ("tau", (7,)))
KIND_JOINTS, KIND_STEP = 1.0, 2.0
RECORD_HEAD = 3       # seq, kind, step


def _size(layout) -> int:
    return sum(math.prod(shape) for _, shape in layout)


RECORD_WIDTH = RECORD_HEAD + max(_size(STEP_LAYOUT), _size(JOINTS_LAYOUT))


class SharedChannel:
    """The block of shared memory and its views. ``SharedChannel.create(ring)`` on the bus side,
    ``SharedChannel.attach(name, ring)`` in the loop's process."""

    def __init__(self, shm: shared_memory.SharedMemory, ring: int, owner: bool):
        self.shm, self.ring, self.owner = shm, ring, owner
        offset = 0

        def take(*shape):
            nonlocal offset
            view = np.ndarray(shape, dtype=np.float64, buffer=shm.buf, offset=offset)
            offset += view.nbytes
            return view

        self.agents = take(6, AGENT_WIDTH)
        self.target = take(TARGET_WIDTH)
        self.ft = take(FT_WIDTH)
        self.flags = take(len(FLAGS))
        self.figures = take(len(FIGURES))
        self.compute = take(COMPUTE_RING)
        self.records = take(ring, RECORD_WIDTH)
        self._fig = {name: i for i, name in enumerate(FIGURES)}

    @staticmethod
    def nbytes(ring: int) -> int:
        return 8 * (6 * AGENT_WIDTH + TARGET_WIDTH + FT_WIDTH + len(FLAGS) + len(FIGURES) + COMPUTE_RING
                    + ring * RECORD_WIDTH)

    @classmethod
    def create(cls, ring: int) -> SharedChannel:
        shm = shared_memory.SharedMemory(create=True, size=cls.nbytes(ring))
        channel = cls(shm, ring, owner=True)
        np.frombuffer(shm.buf, dtype=np.float64)[:] = 0.0
        channel.figures[channel._fig["success_rate_min"]] = 1.0
        return channel

    @classmethod
    def attach(cls, name: str, ring: int) -> SharedChannel:
        return cls(shared_memory.SharedMemory(name=name), ring, owner=False)

    @property
    def name(self) -> str:
        return self.shm.name

    def close(self) -> None:
        for attr in ("agents", "target", "ft", "flags", "figures", "compute", "records"):
            setattr(self, attr, None)  # the views go before the buffer
        self.shm.close()
        if self.owner:
            self.shm.unlink()

    # -- seqlocked slots ---------------------------------------------------------------------------
    @staticmethod
    def write_slot(slot: np.ndarray, values) -> None:
        """Bus side (one writer per slot): seq odd, the values, seq even."""
        slot[0] += 1.0
        slot[1:] = values
        slot[0] += 1.0

    @staticmethod
    def read_slot(slot: np.ndarray) -> np.ndarray | None:
        """Loop side: a consistent copy of the slot (retried while a write overlaps); None if never set."""
        for _ in range(100):
            seq = slot[0]
            if seq % 2.0:
                continue
            copy = slot.copy()
            if slot[0] == seq:
                return None if seq == 0.0 else copy
        return None

    # -- figures ---------------------------------------------------------------------------------
    def figure(self, name: str) -> float:
        return float(self.figures[self._fig[name]])

    def set_figure(self, name: str, value: float) -> None:
        self.figures[self._fig[name]] = value

    def flag(self, name: str) -> float:
        return float(self.flags[FLAGS.index(name)])

    def raise_flag(self, name: str) -> None:
        self.flags[FLAGS.index(name)] += 1.0

    # -- the output ring -------------------------------------------------------------------------
    def put(self, kind: float, step: int, values: np.ndarray) -> None:
        """Loop side: one record (the slot is invalid while written)."""
        head = int(self.figures[self._fig["head"]])
        record = self.records[head % self.ring]
        record[0] = -1.0
        record[1], record[2] = kind, step
        record[RECORD_HEAD:RECORD_HEAD + len(values)] = values
        record[0] = head
        self.figures[self._fig["head"]] = head + 1

    def take(self, tail: int) -> tuple[list[np.ndarray], int, int]:
        """Bus side: the records from ``tail`` on, the new tail and how many were lost (overwritten)."""
        head = int(self.figures[self._fig["head"]])
        lost = max(0, head - tail - self.ring)
        tail += lost
        out = []
        while tail < head:
            record = self.records[tail % self.ring]
            copy = record.copy()
            if copy[0] == tail and record[0] == tail:
                out.append(copy)
            else:
                lost += 1
            tail += 1
        return out, tail, lost


def pack(layout, source) -> np.ndarray:
    """The layout's fields of ``source`` (attributes or a dict) in one flat row."""
    get = source.get if isinstance(source, dict) else lambda name: getattr(source, name)
    return np.concatenate([np.ravel(np.asarray(get(name), dtype=float)) for name, _ in layout])


def unpack(layout, row: np.ndarray) -> SimpleNamespace:
    """The fields of one row, shaped as the layout says."""
    out, i = {}, 0
    for name, shape in layout:
        n = math.prod(shape)
        value = row[i:i + n]
        if name in INTEGER_FIELDS:
            value = value.astype(np.int64)
        out[name] = value[0].item() if shape == () else value.reshape(shape).copy()
        i += n
    return SimpleNamespace(**out)


def monotonic() -> float:
    """The clock the F/T slot's arrival time is in: CLOCK_MONOTONIC, the same in every process."""
    return time.monotonic()

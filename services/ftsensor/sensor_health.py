"""pynetft's stream health in the service's ``health/ftsensor``.

pynetft counts everything it sees on the RDT stream (``pynetft.Health``); this mirrors those counts
into the bus's counters (which only go up, so each snapshot adds what grew since the last one) under
names that the ``Health`` message sums: ``received/sensor`` (datagrams), ``rejected/sensor/*``
(malformed datagrams, records with a serious device status), ``late`` (out-of-order datagrams,
dropped by pynetft), and ``sensor/*`` for the rest.  The current state (rates, silent or not) goes
into the levels.
"""

from __future__ import annotations

import pynetft

from services.common.stats import Counters

# bus counter <- pynetft.Health field
MIRRORED = {
    "received/sensor": "received_count",
    "rejected/sensor/malformed": "malformed_count",
    "rejected/sensor/device_error": "device_error_count",
    "late": "out_of_order_count",
    "sensor/delivered": "delivered_count",
    "sensor/lost": "lost_count",
    "sensor/duplicate": "duplicate_count",
    "sensor/out_of_order": "out_of_order_count",
    "sensor/warning": "warning_count",
    "sensor/rate_limited": "rate_limited_count",
    "sensor/queue_dropped": "python_queue_dropped_count",
    "sensor/reconnect": "reconnect_count",
    "sensor/timeout": "timeout_count",
    "sensor/ft_stall": "ft_stall_count",
    "sensor/ft_backward": "ft_backward_count",
    "sensor/ft_restart": "ft_restart_count",
    "sensor/calibration_change": "calibration_change_count",
}


class HealthMirror:
    """Adds the growth of pynetft's counters to the bus's counters; keeps the last snapshot."""

    def __init__(self, counters: Counters):
        self.counters = counters
        self.last: pynetft.Health | None = None
        self._seen: dict[str, int] = {}

    def update(self, health: pynetft.Health) -> None:
        for name, field in MIRRORED.items():
            value = int(getattr(health, field))
            seen = self._seen.get(name, 0)
            grown = value - seen if value >= seen else value  # a counter that restarts: a new client
            if grown:
                self.counters.add(name, grown)
            self._seen[name] = value
        self.last = health

    def rate(self, field: str) -> float:
        return float(getattr(self.last, field)) if self.last is not None else 0.0

    def streaming(self) -> float:
        return float(self.last is not None and self.last.state is pynetft.ClientState.STREAMING)

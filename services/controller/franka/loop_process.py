"""The process that runs the 1 kHz loop: one Python thread, no bus, the shared channel its only link.

Started by the controller's bus side (:mod:`.node`) with the ``spawn`` method (a fresh interpreter:
no Zenoh session or thread is inherited). A SIGTERM or SIGINT, or the death of the bus side
(``PR_SET_PDEATHSIG``), raises the channel's stop flag: the motion ends cleanly (the command back
to zero within the rate limit, then ``motion_finished``).
"""

from __future__ import annotations

import logging
import signal
import sys

from services.common.lifecycle import signal_on_parent_death
from services.controller.franka.loop import FrankaLoop
from services.controller.franka.shared import SharedChannel


def loop_main(cfg, channel_name: str, ring: int, events, log_level: int) -> None:
    logging.basicConfig(level=log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    signal_on_parent_death(signal.SIGTERM)  # the bus side died: stop the motion cleanly
    sys.setswitchinterval(cfg.franka.gil_switch_interval_s)  # the events queue's feeder thread yields fast
    channel = SharedChannel.attach(channel_name, ring)

    def stop(*_):
        channel.raise_flag("stop")

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    try:
        FrankaLoop(cfg, channel, events.put_nowait).run()
    finally:
        events.close()
        events.join_thread()
        channel.close()

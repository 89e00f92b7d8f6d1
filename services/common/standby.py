"""A warm standby: a service process started ahead of need, waiting to be told to run.

``a3cqp up`` keeps beside each service that it restarts on failure a second process of the same
command, started with ``A3CQP_STANDBY=1`` (:data:`ENV`).  That process does what comes before the
service's work: Python's start, the service's imports, its arguments, and the module's
``prepare(args)`` when it has one (work that needs no bus: a robot model, a policy file); then it
prints :data:`READY_LINE` and blocks on its stdin.  When the service fails, the launcher writes
:data:`START_WORD` there and the standby becomes the service: the restart costs only what the
service does on the bus (its session, its subscriptions, its token).  A standby whose stdin
closes without the word (its launcher stopped or died) exits quietly.
"""

from __future__ import annotations

import os
import sys

ENV = "A3CQP_STANDBY"
READY_LINE = "a3cqp: standby ready"
START_WORD = b"start\n"


def standing_by() -> bool:
    """This process was started as a standby."""
    return os.environ.get(ENV) == "1"


def wait_for_start() -> bool:
    """Say ready, then block until the launcher's start word (True) or the end of stdin (False).
    The processes the service starts later are not standbys."""
    os.environ.pop(ENV, None)
    print(READY_LINE, flush=True)
    return sys.stdin.buffer.readline() == START_WORD

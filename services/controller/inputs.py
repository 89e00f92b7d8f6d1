"""The controller's inputs, checked once, where they enter; the controller's step trusts them.

Where each input is checked, with one tolerance each:

- every message from the bus (``services.common.codec``, at decode): the lengths of its arrays,
  every float finite and within its physical range, a pose's quaternion unit within
  ``codec.QUATERNION_TOLERANCE`` (the step normalizes it);
- an agent's output (:func:`agent_output_problem`, by both controller nodes): on its own axis's
  key, the weights on the simplex within :data:`SIMPLEX_TOLERANCE`, f_d in [0, controller.fd_max];
- a job's target (:func:`target_problem`): within ``controller.target_max_distance`` of the tool;
- the robot's state on a real arm: the command contract (``franka.contract.CommandContract``).

A refused message is logged and counted by the bus (``rejected/<key>``); the node keeps the last
good value (a refused agent output leaves that agent's weights stale: they blend toward IK).
"""

from __future__ import annotations

import numpy as np

from services.common.keys import AXES

SIMPLEX_TOLERANCE = 1e-6   # |w1 + w2 + w3 - 1|: the weights travel as float32-rounded sums


def agent_output_problem(msg, axis: str, fd_max) -> str | None:
    """Why an agent's output on ``axis``'s key cannot be used (None: it can): another axis's, weights
    off the simplex, or f_d outside [0, controller.fd_max]."""
    w = (msg.w1, msg.w2, msg.w3)
    if msg.axis != axis:
        return f"axis {msg.axis!r} on the key of agent {axis!r}"
    if min(w) < 0.0 or abs(sum(w) - 1.0) > SIMPLEX_TOLERANCE:
        return f"weights {w} are not on the simplex"
    if not 0.0 <= msg.f_d <= fd_max[AXES.index(axis)]:
        return f"f_d {msg.f_d:g} outside [0, controller.fd_max]"
    return None


def target_problem(position, tcp, max_distance: float) -> str | None:
    """Why a job's target at ``position`` cannot be used with the tool at ``tcp`` (None: it can, or
    the tool's position is not known yet)."""
    if tcp is None:
        return None
    distance = float(np.linalg.norm(np.asarray(position) - tcp))
    if distance > max_distance:
        return f"target {distance:.2f} m from the tool"
    return None

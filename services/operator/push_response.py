"""What a constant push on link 7 did to the robot: the figures of hand guidance under admittance.

The closed loop of eq. 17, Lambda_d xdd + C_d xdot = F, gives the tool a steady speed F / C_d along a
constant push F once the agents have moved the pushed axis to AC; over a push of T seconds the tool
then travels up to F T / C_d. :func:`push_figures` reads that off recorded samples: the tool
positions of ``controller/status``, the weights of ``agent/<axis>/out`` and the pushes of
``operator/wrench``, all stamped with the simulation time. Used by the whole-stack test and
``benchmarks/blend.py``.
"""

from __future__ import annotations

import dataclasses
import math
import threading

import numpy as np
import pinocchio as pin

from a3cqp.v1 import agent_pb2, control_pb2
from services.common.keys import AXES

W2_SWITCHED = 0.9  # the pushed axis counts as switched to AC from this agent weight on


@dataclasses.dataclass(frozen=True)
class Push:
    """One constant push: ``force`` [N] along world axis ``axis`` (0 x, 1 y, 2 z), sign included."""

    axis: int
    force: float
    start_s: float  # onset, sim time [s]
    duration_s: float


@dataclasses.dataclass(frozen=True)
class PushFigures:
    push: Push
    local_axis: str  # the tool's local axis most aligned with the push
    switch_s: float  # onset -> the agent of that axis outputs w2 >= W2_SWITCHED [s] (nan: never)
    reference_speed: float  # min(|F| / C_d, tool-speed bound) [m/s]
    speed_ratio_min: float  # tool speed along the push / reference, switch + settle_s to the end (nan: none)
    speed_ratio_max: float  # ... from the switch to the end
    speed_ratio_median: float  # ... from the switch to the end
    end_speed_ratio: float  # ... over the push's last window
    displacement_m: float  # along the push, onset -> end of the push
    displacement_ratio: float  # displacement / (|F| T / C_d)

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.update(d.pop("push"))
        return d


def pushed_local_axis(R: np.ndarray, world_axis: int) -> str:
    """The name of the local (tool) translational axis closest to the world axis ``world_axis``."""
    return AXES[int(np.argmax(np.abs(R[world_axis, :3])))]


def push_figures(push: Push, times, positions, rotation: np.ndarray, agent_w2: dict[str, list],
                 c_d: float, speed_bound: float, settle_s: float, window_s: float = 0.05) -> PushFigures:
    """Figures of one push.

    ``times`` (N) [s] and ``positions`` (N x 3) [m]: the tool tip, sorted by time, evenly sampled;
    ``rotation``: the tool's orientation at the onset (picks the pushed local axis);
    ``agent_w2``: per local axis name, ``(sim_time, w2)`` pairs of the agent's outputs;
    ``settle_s``: the part after the switch left out of the speed band (a few Lambda_d / C_d:
    eq. 17's own transient); ``window_s``: the speed is the displacement over this window."""
    t = np.asarray(times, dtype=float)
    x = np.asarray(positions, dtype=float)[:, push.axis] * math.copysign(1.0, push.force)
    end = push.start_s + push.duration_s
    local = pushed_local_axis(rotation, push.axis)
    switched = [ts for ts, w2 in sorted(agent_w2.get(local, ())) if ts >= push.start_s and w2 >= W2_SWITCHED
                and ts <= end]
    switch = switched[0] - push.start_s if switched else math.nan
    reference = min(abs(push.force) / c_d, speed_bound)
    during = (t >= push.start_s) & (t <= end)
    displacement = float(np.interp(end, t, x) - np.interp(push.start_s, t, x)) if during.any() else 0.0
    ratios = settled = np.array([math.nan])
    if switched:
        grid = np.arange(switched[0], end - window_s, window_s / 5)
        if grid.size:
            speed = (np.interp(grid + window_s, t, x) - np.interp(grid, t, x)) / window_s
            ratios = speed / reference
            if (grid >= switched[0] + settle_s).any():
                settled = ratios[grid >= switched[0] + settle_s]
    end_speed = float(np.interp(end, t, x) - np.interp(end - window_s, t, x)) / window_s
    return PushFigures(push=push, local_axis=local, switch_s=switch, reference_speed=reference,
                       speed_ratio_min=float(np.min(settled)), speed_ratio_max=float(np.max(ratios)),
                       speed_ratio_median=float(np.median(ratios)), end_speed_ratio=end_speed / reference,
                       displacement_m=displacement,
                       displacement_ratio=displacement / (abs(push.force) * push.duration_s / c_d))


def scenario_segments(pushes: list[Push]) -> dict:
    """An operator scenario (services/operator/scenario.py) of constant wrenches for ``pushes``
    (their ``start_s`` counted from the operator's first sample)."""
    segments = []
    for p in pushes:
        wrench = [0.0] * 6
        wrench[p.axis] = p.force
        segments.append({"kind": "constant", "start_s": p.start_s, "duration_s": p.duration_s,
                         "wrench": wrench})
    return {"name": "pushes", "segments": segments}


class PushRecorder:
    """Subscribes a :class:`~services.common.bus.Bus` to what :func:`push_figures` reads (status at
    100 Hz, the translational agents' outputs, the operator's pushes) until sim time ``end_s``."""

    def __init__(self, bus, end_s: float):
        self.end_s = end_s
        self.times: list[float] = []
        self.positions: list[list[float]] = []
        self.quats: list[list[float]] = []
        self.f_ope: list[float] = []  # |f_ope| translational, as the controller measures it [N]
        self.pushes: list[tuple[float, list[float]]] = []
        self.w2: dict[str, list] = {axis: [] for axis in AXES[:3]}
        self.done = threading.Event()
        bus.subscribe(bus.keys.controller_status, control_pb2.ControllerStatus, self._on_status)
        for axis in AXES[:3]:
            bus.subscribe(bus.keys.agent_out(axis), agent_pb2.AgentOutput, self._on_agent)
        bus.subscribe(bus.keys.operator_wrench, control_pb2.OperatorWrench, self._on_push)

    def _on_status(self, msg, _key) -> None:
        if msg.stamp.step % 10 or len(msg.pose.position) != 3:
            return
        self.times.append(msg.stamp.sim_time)
        self.positions.append(list(msg.pose.position))
        self.quats.append(list(msg.pose.quaternion))
        self.f_ope.append(float(np.linalg.norm(msg.f_ope_local[:3])) if len(msg.f_ope_local) == 6 else 0.0)
        if msg.stamp.sim_time >= self.end_s:
            self.done.set()

    def _on_agent(self, msg, _key) -> None:
        if msg.axis in self.w2:
            self.w2[msg.axis].append((msg.stamp.sim_time, msg.w2))

    def _on_push(self, msg, _key) -> None:
        if any(msg.wrench):
            self.pushes.append((msg.stamp.sim_time, list(msg.wrench)))

    def figures(self, cfg, planned: list[Push]) -> list[PushFigures]:
        """The figures of each planned push, its onset read from the force the controller measures."""
        c = cfg.controller
        bound = c.tcp_speed_share * cfg.robot.tcp_speed_max
        t = np.array(self.times)
        out = []
        f_ope = np.array(self.f_ope)
        for p in planned:
            # the onset is when the controller measures the push (the operator is outside lockstep: its
            # wrench reaches the sim some steps after the sim time it was computed for)
            sent = min(ts for ts, w in self.pushes if w[p.axis] * p.force > 0)
            felt = np.flatnonzero((t >= sent) & (f_ope > 0.5 * abs(p.force)))
            onset = float(t[felt[0]]) if felt.size else sent
            x, y, z, w = self.quats[min(int(np.searchsorted(t, onset)), len(t) - 1)]
            R = pin.Quaternion(w, x, y, z).toRotationMatrix()
            # the speed band holds from the switch itself (no settling allowance)
            out.append(push_figures(Push(p.axis, p.force, onset, p.duration_s), t, self.positions, R, self.w2,
                                    c.cd_lin, bound, settle_s=0.0))
        return out

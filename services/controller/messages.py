"""The controller node's outputs: ``cmd/torque`` every step, ``controller/status`` every 10th.

``controller/status`` is read by the job, the operator, the dashboard and the evaluation at 100 Hz
(``clock.agent_decimation``), so it is published at that rate; what the contact force did at
1 kHz in between (its peak, and its peak 10 ms mean) travels with it, from :class:`ContactPeaks`.
"""

from __future__ import annotations

import math

import pinocchio as pin

from a3cqp.v1 import agent_pb2, control_pb2
from services.controller.contact import observed_f_env


class ContactPeaks:
    """The sensed contact force |f_env| (force part) of every step, summarized between two statuses:
    its largest value and the largest mean over ``window`` consecutive steps of the episode."""

    def __init__(self, window: int = 10):
        self.window = window
        self.reset()

    def reset(self) -> None:
        """A new episode: the sliding window starts empty."""
        self._ring = [0.0] * self.window
        self._next, self._filled, self._sum = 0, 0, 0.0
        self.peak = self.peak_mean = 0.0

    def add(self, f_env_local) -> None:
        f = math.hypot(f_env_local[0], f_env_local[1], f_env_local[2])
        i = self._next
        self._sum += f - self._ring[i]
        self._ring[i] = f
        self._next = (i + 1) % self.window
        if self._next == 0:
            self._sum = math.fsum(self._ring)  # no drift of the running sum
        self._filled = min(self._filled + 1, self.window)
        if f > self.peak:
            self.peak = f
        if self._filled == self.window and self._sum / self.window > self.peak_mean:
            self.peak_mean = self._sum / self.window

    def take(self) -> tuple[float, float]:
        """(peak, peak 10 ms mean) since the last call; the window slides on."""
        peaks = (self.peak, self.peak_mean)
        self.peak = self.peak_mean = 0.0
        return peaks


def torque_message(step: int, sim_time: float, r) -> control_pb2.TorqueCommand:
    """``cmd/torque`` of a step's result."""
    cmd = control_pb2.TorqueCommand(tau=r.tau.tolist())
    cmd.stamp.step, cmd.stamp.sim_time = step, sim_time
    return cmd


def observation_message(step: int, sim_time: float, r, c, episode) -> agent_pb2.AgentObservation:
    """``agent/obs`` of a step's result ``r`` (``c``: the controller section): what the agents see of
    the contact is ``observed_f_env`` unless ``c.agents_see_friction``."""
    f_env = (r.f_env_L if c.agents_see_friction
             else observed_f_env(r.f_env_L, c.mu, c.contact_force, c.fd_default_sign))
    obs = agent_pb2.AgentObservation(e_x=r.e_x_L.tolist(), f_env=f_env.tolist(), f_ope=r.f_ope_L.tolist(),
                                     xdot=r.xdot_L.tolist(), episode=episode)
    obs.stamp.step, obs.stamp.sim_time = step, sim_time
    return obs


def status_message(step: int, sim_time: float, r, model, phase: str, episode, x_d,
                   peaks: tuple[float, float] = (0.0, 0.0)) -> control_pb2.ControllerStatus:
    """``controller/status`` of a step's result ``r`` (model: the controller's, at that step;
    ``peaks``: :meth:`ContactPeaks.take` of the steps it covers)."""
    msg = control_pb2.ControllerStatus(
        weights_local=r.weights_L.ravel().tolist(), weights_world=r.weights_W_diag.ravel().tolist(),
        f_d=r.f_d_L.tolist(), f_star=r.f_star.tolist(), qdd_star=r.qdd_star.tolist(),
        tau=r.tau.tolist(), e_x_local=r.e_x_L.tolist(), f_env_local=r.f_env_L.tolist(),
        f_ope_local=r.f_ope_L.tolist(), power=r.power, power_violations=r.power_violations,
        solve_us_a=r.solve_us_a, solve_us_b=r.solve_us_b, fallbacks=r.fallbacks,
        safe_weights=r.safe_share > 0.0, dominant_task=(r.dominant + 1).tolist(), phase=phase,
        episode=episode, q=model.q.tolist(), contact_force_peak=peaks[0],
        contact_force_peak_10ms=peaks[1])
    msg.stamp.step, msg.stamp.sim_time = step, sim_time
    xyzquat = pin.SE3ToXYZQUAT(model.oMf).tolist()  # the tcp pose, quaternion (x, y, z, w)
    msg.pose.position.extend(xyzquat[:3])
    msg.pose.quaternion.extend(xyzquat[3:])
    if x_d is not None:
        msg.target.position.extend(x_d[0].tolist())
        msg.target.quaternion.extend(x_d[1].tolist())
    return msg

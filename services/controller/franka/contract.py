"""What the controller may send to a real arm, checked every cycle (the command contract).

libfranka's FCI aborts a motion whose torque changes faster than its rate limit, and the arm's own
reflexes stop it at its joint position and velocity limits. The contract keeps the command inside
those limits itself and turns what it cannot keep into a clean stop instead of a burst:

- every commanded torque is finite (a NaN or inf raises :class:`ContractViolation`);
- within ``tau_max`` and, per cycle, within ``tau_rate_share * tau_rate_max * dt`` of the last one;
- the measured state is checked first: a joint within ``q_guard`` of its limit, or faster than
  ``dq_guard_share * dq_max``, raises :class:`ContractViolation` before any torque is computed.

After a violation :meth:`CommandContract.stopping` gives the torques that bring the command to
zero within the rate limit (the arm, whose gravity the robot compensates, then rests on its
friction and brakes).
"""

from __future__ import annotations

import math

import numpy as np

_sum = np.add.reduce


class ContractViolation(RuntimeError):
    """The state or the command breaks the contract: the motion stops (``kind``: limit or command)."""

    def __init__(self, kind: str, detail: str):
        super().__init__(detail)
        self.kind = kind


class CommandContract:
    def __init__(self, tau_max, tau_rate_max: float, tau_rate_share: float, dt: float,
                 q_min, q_max, q_guard: float, dq_max, dq_guard_share: float):
        self.tau_max = np.asarray(tau_max, dtype=float)
        self.step_max = tau_rate_share * tau_rate_max * dt  # [N m] per cycle
        self.q_lo = np.asarray(q_min, dtype=float) + q_guard
        self.q_hi = np.asarray(q_max, dtype=float) - q_guard
        self.dq_guard = dq_guard_share * np.asarray(dq_max, dtype=float)
        self.last = np.zeros(len(self.tau_max))
        self.limited = 0  # cycles whose torque the rate or the torque limit changed
        self._lo, self._hi = np.zeros_like(self.last), np.zeros_like(self.last)

    def reset(self) -> None:
        """A new motion: libfranka starts from a zero command."""
        self.last[:] = 0.0

    def check_state(self, q: np.ndarray, dq: np.ndarray, tau_ext: np.ndarray | None = None) -> None:
        """Raise :class:`ContractViolation` for a non-finite state (q, dq, the estimated external
        torque), a joint at its limit or too fast."""
        if not (math.isfinite(_sum(q)) and math.isfinite(_sum(dq))
                and (tau_ext is None or math.isfinite(_sum(tau_ext)))):
            raise ContractViolation("limit", "the measured joint state is not finite")
        if (q < self.q_lo).any() or (q > self.q_hi).any():
            i = int(np.argmax(np.maximum(self.q_lo - q, q - self.q_hi)))
            raise ContractViolation("limit", f"joint {i + 1} at {q[i]:.4f} rad is within the guard of its "
                                             f"limits [{self.q_lo[i]:.4f}, {self.q_hi[i]:.4f}]")
        fast = np.abs(dq) > self.dq_guard
        if fast.any():
            i = int(np.argmax(np.abs(dq) - self.dq_guard))
            raise ContractViolation("limit", f"joint {i + 1} moves at {dq[i]:.3f} rad/s, above "
                                             f"{self.dq_guard[i]:.3f} rad/s")

    def command(self, tau: np.ndarray) -> np.ndarray:
        """The torque to send for the controller's ``tau`` (gravity excluded): finite, within the torque
        and rate limits. Raises :class:`ContractViolation` for a non-finite ``tau``."""
        if not math.isfinite(_sum(tau)):
            raise ContractViolation("command", f"the controller's torque is not finite: {np.asarray(tau)}")
        last = self.last
        np.subtract(last, self.step_max, out=self._lo)
        np.add(last, self.step_max, out=self._hi)
        np.maximum(self._lo, -self.tau_max, out=self._lo)
        np.minimum(self._hi, self.tau_max, out=self._hi)
        out = np.clip(tau, self._lo, self._hi)
        if (out != tau).any():
            self.limited += 1
        last[:] = out
        return out

    def stopping(self) -> tuple[np.ndarray, bool]:
        """One cycle of the stop: the last command moved toward zero within the rate limit; and whether
        it has reached zero."""
        last = self.last
        np.clip(np.zeros_like(last), last - self.step_max, last + self.step_max, out=last)
        return last.copy(), not last.any()

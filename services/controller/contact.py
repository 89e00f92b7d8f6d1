"""What the sensed contact wrench means, in one place (``controller.contact_force``, ``mu``).

Per local axis of ``f_env^L``, the wrench the environment exerts on the tool:

- :func:`touching` — the tool touches something along the axis: ``|f_env^L_i| > contact_force``.
  Force control's contact state (:meth:`ContactForceTask.update_local
  <services.controller.tasks.ContactForceTask.update_local>`: which way it presses, where its force
  loop runs) and the friction cone of eq. 9 (along the tool axis) read it;
- :func:`tangential_friction` — of the touching tangential axes (x, y), those whose reaction is
  friction, inside the cone of the normal one (eq. 9 read as a test): nothing to press there
  (``controller.fc_friction_aware``);
- :func:`observed_f_env` — what the agents observe of the contact (eq. 25): only the reactions of
  a surface the axis could press (not friction, not a forward pull along the pressing direction).
"""

from __future__ import annotations

import numpy as np


def touching(f_env_L, contact_force, out=None, abs_out=None):
    """``|f_env^L| > contact_force`` per axis (``out``, ``abs_out``: buffers for the result and for
    ``|f_env^L|``)."""
    return np.greater(np.abs(f_env_L, out=abs_out), contact_force, out=out)


def tangential_friction(f_env_L, mu: float, contact_force: float) -> tuple[int, ...]:
    """The local tangential axes (0 = x, 1 = y) whose sensed reaction is friction: the tool presses
    along z (|f_env^L_z| > contact_force) and the tangential reaction lies inside the friction cone
    of the normal one, contact_force < |f_env^L_t| <= mu |f_env^L_z| (eq. 9 read as a test)."""
    normal = abs(f_env_L[2])
    if normal <= contact_force:
        return ()
    cone = mu * normal
    return tuple(t for t in (0, 1) if contact_force < abs(f_env_L[t]) <= cone)


def observed_f_env(f_env_L, mu: float, contact_force: float, pressing_sign=None) -> np.ndarray:
    """f_env^L as the agents observe it (eq. 25), reading 0 where the reaction is no surface that
    axis could press:

    * a tangential reaction that is friction (:func:`tangential_friction`). Otherwise the x-y agents
      take rim friction under the pressing peg for a contact of their own and leave IK, and the peg
      stops short of the hole instead of being guided to it (VI-B-1);
    * along an axis with a pressing direction (``pressing_sign``, the controller's
      ``fd_default_sign``), a reaction that pulls the tool *forward*, toward the work. A contact only
      pushes; a forward pull is the bore's friction holding a peg that the operator pulls out, and
      read as contact it keeps that axis in FC, pressing the peg back in against the hand (Fig. 7)."""
    out = np.array(f_env_L, dtype=float, copy=True)
    for t in tangential_friction(out, mu, contact_force):
        out[t] = 0.0
    if pressing_sign is not None:
        out[np.asarray(pressing_sign) * out > contact_force] = 0.0
    return out

"""The operator's hand as a job sees it: through the sensed operator force |f_ope| alone."""

from __future__ import annotations


class OperatorHand:
    """``|f_ope|`` above ``guide_force`` = the hand leads the tool; below it for ``release_s`` = let go.

    :meth:`update` returns ``"grabbed"`` on the tick the hand starts leading, ``"released"`` on the
    tick it is judged to have let go, otherwise ``""``.
    """

    def __init__(self, guide_force: float, release_s: float):
        self.guide_force, self.release_s = guide_force, release_s
        self.leading = False
        self.quiet_since: float | None = None

    def update(self, t: float, f_ope_norm: float) -> str:
        pushing = f_ope_norm > self.guide_force
        if pushing:
            self.quiet_since = None
            if not self.leading:
                self.leading = True
                return "grabbed"
            return ""
        if not self.leading:
            return ""
        if self.quiet_since is None:
            self.quiet_since = t
        if t - self.quiet_since >= self.release_s:
            self.leading, self.quiet_since = False, None
            return "released"
        return ""

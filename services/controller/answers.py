"""The lockstep answer protocol (README, "Two clocks"), without the bus.

Every ``decimation`` steps the controller sends an observation (``agent/obs``, and the status the
job reads).  Each answering source (the six agents, the job) replies with the step it answers; the
controller applies the answer to observation ``k`` from step ``k + decimation`` on — one period
late, as a real 100 Hz node would be — so that a run does not depend on when answers arrive.
"""

from __future__ import annotations

import bisect


class DelayedAnswers:
    """Answers per source, applied ``delay`` steps after the observation they answer."""

    def __init__(self, sources: tuple[str, ...], delay: int, keep: int = 8):
        self.sources = sources
        self.delay = delay
        self.keep = keep
        self.reset()

    def reset(self) -> None:
        self._answers: dict[str, dict[int, object]] = {s: {} for s in self.sources}
        self._steps: dict[str, list[int]] = {s: [] for s in self.sources}  # the answered steps, sorted
        self.sent: dict[int, frozenset[str]] = {}  # observation step -> sources expected to answer

    def observation_sent(self, step: int, expected: set[str]) -> None:
        self.sent[step] = frozenset(s for s in expected if s in self._answers)
        for old in [s for s in self.sent if s < step - self.keep * self.delay]:
            del self.sent[old]

    def put(self, source: str, step: int, value) -> None:
        answers, steps = self._answers[source], self._steps[source]
        if step not in answers:
            bisect.insort(steps, step)
        answers[step] = value
        if len(steps) > self.keep:
            for old in steps[: len(steps) - self.keep]:
                del answers[old]
            del steps[: len(steps) - self.keep]

    def missing(self, step: int, alive: set[str]) -> list[str]:
        """Sources that were expected to answer the observation applied at ``step``, are still
        alive, and have not answered: the controller waits for them in lockstep."""
        obs = step - self.delay
        expected = self.sent.get(obs, ())
        return sorted(s for s in expected if s in alive and obs not in self._answers[s])

    def at(self, source: str, step: int):
        """The newest answer of ``source`` to an observation at or before ``step - delay``:
        ``(answered_step, value)``, or ``(None, None)``."""
        steps = self._steps[source]
        i = bisect.bisect_right(steps, step - self.delay)  # every control step, for 7 sources: no scan
        if not i:
            return None, None
        newest = steps[i - 1]
        return newest, self._answers[source][newest]

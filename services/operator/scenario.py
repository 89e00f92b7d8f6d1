"""Operator scenarios: small YAML files of timed segments, each a wrench on link 7 (world frame).

```yaml
name: relocate
segments:
  - kind: spring            # a hand that grabbed the tool and moves: F = K (hand - tool), capped
    start_s: 2.0            # sim time from the scenario's start [s]
    duration_s: 1.5
    offset: [0.05, 0.0, 0.0]  # the hand moves this far from where it grabbed [m], min-jerk
    move_s: 1.0             # optional: the hand moves over this long, then holds (default duration_s)
    stiffness: 600.0        # [N/m]
    max_force: 30.0         # [N]
  - kind: constant          # a fixed wrench [N, N m]
    start_s: 5.0
    duration_s: 0.5
    wrench: [0, 0, 10, 0, 0, 0]
  - kind: random            # seeded random pushes, a new one every period_s
    start_s: 7.0
    duration_s: 2.0
    max_force: 10.0
    period_s: 0.25
    seed: 1
```
Errors name the segment and the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from services.job.trajectory import min_jerk

SCENARIO_DIR = Path(__file__).with_name("scenarios")
KINDS = {
    "spring": {"offset": 3, "stiffness": None, "max_force": None},
    "constant": {"wrench": 6},
    "random": {"max_force": None, "period_s": None, "seed": None},
}
COMMON = ("kind", "start_s", "duration_s")
OPTIONAL = {"spring": ("move_s",)}  # optional positive numbers per kind


class ScenarioError(ValueError):
    """A scenario file is invalid; the message names the segment and field."""


@dataclass(frozen=True)
class Segment:
    kind: str
    start_s: float
    duration_s: float
    params: dict

    def active(self, t: float) -> bool:
        return self.start_s <= t < self.start_s + self.duration_s


def _finite(value) -> bool:
    try:
        return math.isfinite(float(value))
    except OverflowError:  # an int beyond any float
        return False


def _number(where: str, value, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not _finite(value):
        raise ScenarioError(f"{where}: expected a finite number, got {value!r}")
    if positive and value <= 0:
        raise ScenarioError(f"{where}: must be > 0, got {value!r}")
    return float(value)


def parse(doc, source: str = "scenario") -> tuple[str, list[Segment]]:
    if not isinstance(doc, dict) or not isinstance(doc.get("segments"), list) or not doc["segments"]:
        raise ScenarioError(f"{source}: needs a non-empty `segments:` list")
    segments = []
    for i, raw in enumerate(doc["segments"]):
        where = f"{source}: segments[{i}]"
        if not isinstance(raw, dict):
            raise ScenarioError(f"{where}: must be a mapping")
        kind = raw.get("kind")
        if not isinstance(kind, str) or kind not in KINDS:
            raise ScenarioError(f"{where}.kind: {kind!r} is not one of {sorted(KINDS)}")
        unknown = set(raw) - set(COMMON) - set(KINDS[kind]) - set(OPTIONAL.get(kind, ()))
        if unknown:
            raise ScenarioError(f"{where}: unknown field(s) {sorted(unknown)} for kind {kind!r}")
        params = {}
        for name, length in KINDS[kind].items():
            if name not in raw:
                raise ScenarioError(f"{where}.{name}: missing")
            value = raw[name]
            if length is None:
                params[name] = _number(f"{where}.{name}", value, positive=name != "seed")
            else:
                if not isinstance(value, list) or len(value) != length:
                    raise ScenarioError(f"{where}.{name}: expected a list of {length} numbers")
                params[name] = np.array([_number(f"{where}.{name}[{j}]", v) for j, v in enumerate(value)])
        duration = _number(f"{where}.duration_s", raw.get("duration_s"), positive=True)
        for name in OPTIONAL.get(kind, ()):
            if name in raw:
                params[name] = _number(f"{where}.{name}", raw[name], positive=True)
        if params.get("move_s", 0.0) > duration:
            raise ScenarioError(f"{where}.move_s: {params['move_s']} is longer than duration_s {duration}")
        segments.append(Segment(kind, _number(f"{where}.start_s", raw.get("start_s")), duration, params))
    return str(doc.get("name", source)), segments


def load(name_or_path: str) -> tuple[str, list[Segment]]:
    """A shipped scenario by name (``relocate``) or a file path."""
    path = Path(name_or_path)
    if not path.exists():
        path = SCENARIO_DIR / f"{name_or_path}.yaml"
    if not path.exists():
        shipped = sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))
        raise ScenarioError(f"no scenario {name_or_path!r} (a file, or one of {shipped})")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{path}: not valid YAML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot be read: {exc}") from None
    return parse(doc, str(path))


class Operator:
    """Evaluates a scenario: the wrench at sim time ``t`` for the tool at ``tcp``."""

    def __init__(self, segments: list[Segment]):
        self.segments = segments
        self._grab: dict[int, np.ndarray] = {}

    def wrench(self, t: float, tcp) -> np.ndarray:
        total = np.zeros(6)
        for i, seg in enumerate(self.segments):
            if not seg.active(t):
                self._grab.pop(i, None)
                continue
            p = seg.params
            if seg.kind == "constant":
                total += p["wrench"]
            elif seg.kind == "spring":
                grab = self._grab.setdefault(i, np.asarray(tcp, dtype=float).copy())
                hand = grab + p["offset"] * min_jerk((t - seg.start_s) / p.get("move_s", seg.duration_s))
                force = p["stiffness"] * (hand - np.asarray(tcp))
                norm = np.linalg.norm(force)
                if norm > p["max_force"]:
                    force *= p["max_force"] / norm
                total[:3] += force
            else:
                tick = int((t - seg.start_s) / p["period_s"])
                rng = np.random.default_rng([int(p["seed"]), i, tick])
                direction = rng.normal(size=3)
                total[:3] += p["max_force"] * rng.uniform() * direction / np.linalg.norm(direction)
        return total

    @property
    def end_s(self) -> float:
        return max(s.start_s + s.duration_s for s in self.segments)

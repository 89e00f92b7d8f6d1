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
    damping: 40.0           # optional [N s/m]: the arm's damping, F -= damping * (tool speed - hand speed)
    angular_stiffness: 5.0  # optional [N m/rad]: the grip holds the tool's orientation from the grab
    angular_damping: 0.5    # optional [N m s/rad]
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
  - kind: spring            # any segment may wait for a job phase: the hand pulls the inserted peg out
    on_phase: inserted      # start_s counts from each time the job enters this phase (controller/status)
    start_s: 0.5
    duration_s: 2.0
    offset: [0.0, 0.0, 0.08]
    stiffness: 600.0
    max_force: 30.0
```
Errors name the segment and the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from services.common.trajectory import min_jerk, quat_multiply

SCENARIO_DIR = Path(__file__).with_name("scenarios")
KINDS = {
    "spring": {"offset": 3, "stiffness": None, "max_force": None},
    "constant": {"wrench": 6},
    "random": {"max_force": None, "period_s": None, "seed": None},
}
COMMON = ("kind", "start_s", "duration_s")
OPTIONAL = {"spring": ("move_s", "damping", "angular_stiffness", "angular_damping")}  # positive numbers


class ScenarioError(ValueError):
    """A scenario file is invalid; the message names the segment and field."""


@dataclass(frozen=True)
class Segment:
    kind: str
    start_s: float
    duration_s: float
    params: dict

    on_phase: str = ""  # "": start_s counts from the scenario's start; else from entering that job phase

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
        unknown = set(raw) - set(COMMON) - set(KINDS[kind]) - set(OPTIONAL.get(kind, ())) - {"on_phase"}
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
        on_phase = raw.get("on_phase", "")
        if not isinstance(on_phase, str):
            raise ScenarioError(f"{where}.on_phase: expected a job phase name, got {on_phase!r}")
        segments.append(Segment(kind, _number(f"{where}.start_s", raw.get("start_s")), duration, params,
                                on_phase))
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
        self.reset()

    def reset(self) -> None:
        """Start the scenario again (a new sim episode): no grab, no phase seen."""
        self._grab: dict[int, tuple[np.ndarray, np.ndarray | None]] = {}  # segment -> tcp, quaternion
        self._last: tuple[float, np.ndarray, np.ndarray | None] | None = None  # t, tcp, quat: the speeds
        self._phase = ""
        self._entered: dict[str, float] = {}  # job phase -> when it was last entered

    def wrench(self, t: float, tcp, phase: str = "", quat=None) -> np.ndarray:
        """The wrench at scenario time ``t`` for the tool at ``tcp`` oriented ``quat`` (xyzw), the job
        being in ``phase``."""
        if phase != self._phase:
            self._phase = phase
            self._entered[phase] = t
        tcp = np.asarray(tcp, dtype=float)
        quat = None if quat is None else np.asarray(quat, dtype=float)
        speed, omega = self._speeds(t, tcp, quat)
        total = np.zeros(6)
        for i, seg in enumerate(self.segments):
            since = self._entered.get(seg.on_phase) if seg.on_phase else 0.0
            local = t - since if since is not None else -1.0
            if not seg.active(local):
                self._grab.pop(i, None)
                continue
            p = seg.params
            if seg.kind == "constant":
                total += p["wrench"]
            elif seg.kind == "spring":
                total += self._hand(seg, i, local, tcp, quat, speed, omega)
            else:
                tick = int((local - seg.start_s) / p["period_s"])
                rng = np.random.default_rng([int(p["seed"]), i, tick])
                direction = rng.normal(size=3)
                total[:3] += p["max_force"] * rng.uniform() * direction / np.linalg.norm(direction)
        return total

    def _speeds(self, t: float, tcp, quat) -> tuple[np.ndarray, np.ndarray]:
        """The tool's linear and angular speed, by finite differences of successive calls."""
        speed, omega = np.zeros(3), np.zeros(3)
        if self._last is not None and t > self._last[0]:
            dt = t - self._last[0]
            speed = (tcp - self._last[1]) / dt
            if quat is not None and self._last[2] is not None:
                omega = _rotation_vector(quat, self._last[2]) / dt
        self._last = (t, tcp.copy(), None if quat is None else quat.copy())
        return speed, omega

    def _hand(self, seg: Segment, i: int, local: float, tcp, quat, speed, omega) -> np.ndarray:
        """A hand that grabbed the tool: a spring-damper to a point moving by ``offset`` over
        ``move_s``, capped at ``max_force``, and a grip that holds the grabbed orientation."""
        p = seg.params
        grab, grip = self._grab.setdefault(i, (tcp.copy(), None if quat is None else quat.copy()))
        move_s = p.get("move_s", seg.duration_s)
        s = (local - seg.start_s) / move_s
        hand = grab + p["offset"] * min_jerk(s)
        hand_speed = (p["offset"] * (min_jerk(s + 1e-3) - min_jerk(s - 1e-3)) / (2e-3 * move_s)
                      if s < 1 else 0.0)
        force = p["stiffness"] * (hand - tcp) - p.get("damping", 0.0) * (speed - hand_speed)
        norm = np.linalg.norm(force)
        if norm > p["max_force"]:
            force *= p["max_force"] / norm
        out = np.zeros(6)
        out[:3] = force
        if quat is not None and grip is not None:
            out[3:] = (p.get("angular_stiffness", 0.0) * _rotation_vector(grip, quat)
                       - p.get("angular_damping", 0.0) * omega)
        return out

    @property
    def end_s(self) -> float:
        """When the timed segments end (those waiting for a job phase do not count)."""
        return max((s.start_s + s.duration_s for s in self.segments if not s.on_phase), default=0.0)


def _rotation_vector(to, frm) -> np.ndarray:
    """The world-frame rotation vector [rad] that turns the xyzw orientation ``frm`` into ``to``."""
    inv = np.array([-frm[0], -frm[1], -frm[2], frm[3]])
    q = quat_multiply(to, inv)
    if q[3] < 0:
        q = -q
    sin = np.linalg.norm(q[:3])
    return 2.0 * np.arctan2(sin, q[3]) * q[:3] / sin if sin > 1e-12 else 2.0 * q[:3]

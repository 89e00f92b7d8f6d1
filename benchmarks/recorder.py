"""Messages per second that the MCAP recorder sustains without a drop, against the full-stack rate.

A publisher process sends the full stack's mix of messages (per simulation step: joints, F/T,
torque, controller status; every 10 steps: agent observation, 6 agent outputs, job target, truth)
as fast as Zenoh takes them, through a router, to a :class:`~services.recorder.record.Recorder`
in this process (the same code as ``a3cqp record``: Zenoh callback -> queue -> writer thread ->
zstd chunks).  ``msgs_per_s`` is the number of messages written divided by the time from the first
reception to the last write; ``dropped`` counts what the recorder lost.  The full stack's rate is
its messages per simulated second (from the key table) times 3 (target: >= 3x real time).

    .venv/bin/python benchmarks/recorder.py [--steps 10000]
Target: 0 dropped at the full-stack rate.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from _common import REPO, report, router_process

from services.common.bus import Bus
from services.common.config import load_config
from services.recorder.mcapio import iter_records
from services.recorder.record import Recorder

PER_STEP = 3            # state/joints, state/ft, cmd/torque
PER_AGENT_TICK = 10     # agent/obs, 6 x agent/<axis>/out, job/target, truth, controller/status
FULL_STACK_PER_SIM_S = 1000 * PER_STEP + 100 * PER_AGENT_TICK + 30 + 10   # + scene, health
TARGET_REALTIME_FACTOR = 3.0

PUBLISHER = r"""
import sys, threading
sys.path.insert(0, sys.argv[1])
from a3cqp.v1 import agent_pb2, control_pb2, job_pb2, state_pb2
from services.common.bus import Bus
from services.common.config import load_config
from services.common.keys import AXES
cfg = load_config(overrides={"bus": {"router_endpoint": sys.argv[2]}})
steps = int(sys.argv[3])
bus = Bus("bench-pub", cfg, health=False)
k = bus.keys
def stamp(m, s):
    m.stamp.step, m.stamp.sim_time = s, s * 1e-3
    return m
pubs = {n: bus.publisher(key) for n, key in [("j", k.joints), ("f", k.ft), ("c", k.cmd_torque),
        ("s", k.controller_status), ("o", k.agent_obs), ("t", k.job_target), ("r", k.truth("peg_in_hole"))]}
outs = [bus.publisher(k.agent_out(a)) for a in AXES]
listeners = []
for p in [*pubs.values(), *outs]:   # wait until each route to the recorder exists: nothing is lost
    matched = threading.Event()
    listeners.append(p._pub.declare_matching_listener(lambda st, ev=matched: st.matching and ev.set()))
    if p._pub.matching_status.matching:
        matched.set()
    assert matched.wait(10), "no recorder"
status = control_pb2.ControllerStatus(weights_local=[0.5] * 18, weights_world=[0.5] * 18, f_d=[1.0] * 6,
    f_star=[1.0] * 6, qdd_star=[0.1] * 7, tau=[1.0] * 7, e_x_local=[0.01] * 6, f_env_local=[1.0] * 6,
    f_ope_local=[0.0] * 6, dominant_task=[1] * 6, phase="insert")
status.pose.position[:] = [0.3, 0.0, 0.4]; status.pose.quaternion[:] = [1, 0, 0, 0]
joints = state_pb2.JointState(q=[0.1] * 7, dq=[0.0] * 7, tau_ext=[0.1] * 7, tau=[1.0] * 7)
ft = state_pb2.FtWrench(wrench=[0.1] * 6)
cmd = control_pb2.TorqueCommand(tau=[1.0] * 7)
obs = agent_pb2.AgentObservation()
out = agent_pb2.AgentOutput()
target = job_pb2.JobTarget(phase="insert")
truth = state_pb2.Truth(scene="peg_in_hole")
print("publishing", flush=True)
for s in range(steps):
    for name, msg in (("j", joints), ("f", ft), ("c", cmd)):
        pubs[name].put(stamp(msg, s))
    if s % 10 == 0:
        pubs["s"].put(stamp(status, s))
        pubs["o"].put(stamp(obs, s))
        for p in outs:
            p.put(stamp(out, s))
        pubs["t"].put(stamp(target, s))
        pubs["r"].put(stamp(truth, s))
print("sent", steps * 3 + (steps + 9) // 10 * 10, flush=True)
for listener in listeners:
    listener.undeclare()
bus.close()
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10_000, help="simulation steps of traffic")
    args = parser.parse_args()
    with router_process() as endpoint, tempfile.TemporaryDirectory() as tmp:
        cfg = load_config(overrides={"bus": {"router_endpoint": endpoint}})
        path = str(Path(tmp) / "bench.mcap")
        bus = Bus("recorder", cfg)
        prefix = bus.keys.prefix
        exprs = [f"{prefix}/{part}/**" for part in ("state", "cmd", "controller", "agent", "job", "truth")]
        recorder = Recorder(bus, path, cfg.recorder, exprs).start()
        first = [0.0]
        original = recorder._on_sample

        def on_sample(key, payload):
            if not first[0]:
                first[0] = time.perf_counter()
            original(key, payload)

        recorder._on_sample = on_sample
        for sub in recorder._subs:
            sub.undeclare()
        recorder._subs = [bus.subscribe_raw(e, on_sample) for e in recorder.key_exprs]
        proc = subprocess.run([sys.executable, "-c", PUBLISHER, str(REPO), endpoint, str(args.steps)],
                              capture_output=True, text=True, timeout=300)
        if proc.returncode != 0:
            raise SystemExit(f"publisher failed:\n{proc.stdout}\n{proc.stderr}")
        sent = int(proc.stdout.split("sent")[-1].split()[0])
        done = threading.Event()
        last, seen = [time.perf_counter()], -1
        while time.perf_counter() - last[0] < 2.0:   # until all is written, or nothing moves for 2 s
            n, _, d = recorder.totals()
            if n + d != seen:
                seen, last[0] = n + d, time.perf_counter()
            if n + d >= sent:
                break
            done.wait(0.005)
        queue_peak = recorder._queue.qsize()
        recorder.close()
        n, nbytes, dropped = recorder.totals()
        bus.close()
        written = sum(1 for _ in iter_records(path))
        span = max(last[0] - first[0], 1e-9)
        full_stack = FULL_STACK_PER_SIM_S * TARGET_REALTIME_FACTOR
        report({
            "sent": sent,
            "recorded": n,
            "in_file": written,
            "lost_in_transport": sent - n - dropped,
            "bytes": nbytes,
            "queue_at_end": queue_peak,
            "full_stack_msgs_per_s": full_stack,
            "ratio_vs_full_stack": round(n / span / full_stack, 2),
            "msgs_per_s": round(n / span),
            "dropped": dropped,
        })


if __name__ == "__main__":
    main()

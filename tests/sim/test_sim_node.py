"""The simulator as a process on the bus: lockstep, realtime pacing, bad commands."""

import threading

import numpy as np

from a3cqp.v1 import control_pb2, health_pb2, state_pb2
from services.common.bus import Bus


class Driver:
    """Answers every state with a torque (a PD hold computed from the state: deterministic)."""

    def __init__(self, bus, q_ref, steps, tau_fn=None):
        self.bus, self.q_ref, self.steps = bus, np.array(q_ref), steps
        self.states: list[state_pb2.JointState] = []
        self.done = threading.Event()
        self.pub = bus.publisher(bus.keys.cmd_torque)
        self.tau_fn = tau_fn
        self.last = -1
        bus.subscribe(bus.keys.joints, state_pb2.JointState, self.on_state)

    def on_state(self, msg, _key):
        if msg.stamp.step < self.last:
            return
        if msg.stamp.step > self.last:  # (a republished state is answered again: ours was lost)
            self.states.append(msg)
        self.last = msg.stamp.step
        if len(self.states) >= self.steps:
            self.done.set()
            return
        q, dq = np.array(msg.q), np.array(msg.dq)
        tau = self.tau_fn(msg) if self.tau_fn else 200.0 * (self.q_ref - q) - 20.0 * dq
        cmd = control_pb2.TorqueCommand(tau=tau.tolist())
        cmd.stamp.step = msg.stamp.step
        self.pub.put(cmd)


def wait_health(bus, service, predicate, timeout=20):
    got = threading.Event()
    last = {}

    def on_health(msg, _key):
        last["msg"] = msg
        if predicate(msg):
            got.set()

    sub = bus.subscribe(bus.keys.health(service), health_pb2.Health, on_health)
    ok = got.wait(timeout)
    sub.undeclare()
    return ok, last.get("msg")


def test_lockstep_runs_repeat_bit_for_bit(stack_cfg, router, services):
    sim = services.start(["sim", "--scene", "peg_in_hole", "--seed", "4"], router)
    sim.wait_for_line("lockstep clock", 60)
    with Bus("test-driver", stack_cfg, health=False) as bus:
        runs = []
        for _ in range(2):
            driver = Driver(bus, stack_cfg.robot.q_ready, 400)
            episode = len(runs)
            if episode:  # reset to the same seed: the second run must repeat the first
                reset = control_pb2.SimControl(command=control_pb2.SimControl.RESET, seed=4)
                bus.publisher(bus.keys.sim_control).put(reset)
                driver.states.clear()
            assert driver.done.wait(60), (episode, len(driver.states), driver.last, sim.output[-1500:])
            runs.append([m for m in driver.states if m.episode == episode][:300])
        a, b = runs
        assert len(a) == len(b) == 300
        for x, y in zip(a, b, strict=True):
            assert list(x.q) == list(y.q) and list(x.tau_ext) == list(y.tau_ext)


def test_bad_commands_are_counted_not_fatal(stack_cfg, router, services):
    sim = services.start(["sim", "--scene", "empty"], router)
    sim.wait_for_line("lockstep clock", 60)
    with Bus("test-driver", stack_cfg, health=False) as bus:
        first = Driver(bus, stack_cfg.robot.q_ready, 100)
        assert first.done.wait(60)  # the route to the sim's cmd/torque exists now
        raw = first.pub
        future = control_pb2.TorqueCommand(tau=[0.0] * 7)
        future.stamp.step = 10_000
        bad = [b"\x00\xff garbage",
               control_pb2.TorqueCommand(tau=[0.0] * 6).SerializeToString(),
               control_pb2.TorqueCommand(tau=[float("nan")] + [0.0] * 6).SerializeToString(),
               future.SerializeToString()]
        for payload in bad * 5:
            raw.put_bytes(payload)
        ok, msg = wait_health(bus, "sim", lambda m: m.rejected >= 20)
        assert ok, f"rejections not counted: {msg}"
        again = Driver(bus, stack_cfg.robot.q_ready, 100)
        again.last = first.last
        assert again.done.wait(60), "the sim stopped stepping after bad commands"
    assert sim.proc.poll() is None


def test_realtime_pacing_and_brake_without_controller(stack_cfg, router, services):
    sim = services.start(["sim", "--scene", "empty", "--clock", "realtime"], router)
    sim.wait_for_line("realtime clock", 60)
    with Bus("test-watch", stack_cfg, health=False) as bus:
        stamps = []  # (the sim's wall clock when it published the state, step, braking)
        bus.subscribe(bus.keys.joints, state_pb2.JointState,
                      lambda m, _k: stamps.append((m.stamp.wall_time, m.stamp.step, m.braking)))
        ok, msg = wait_health(bus, "sim", lambda m: m.late > 2000)
        assert ok, msg
    # Steps per second of the sim's own wall clock (its stamps), not of this process's arrival
    # times, which a loaded machine delays (919 steps/s measured that way with a CPU-bound process
    # beside a paced sim). On its own clock the sim only falls behind by what it drops: a stall of
    # more than RealtimePacer's max_catchup (20 steps). +-10 % leaves a tenth of the window (~1.9 s)
    # to such stalls and still fails for an unpaced sim (as fast as it can step), a lockstep one
    # (no step without a controller) or a wrong period (500 or 2000 steps/s).
    (t0, s0, _), (t1, s1, _) = stamps[len(stamps) // 4], stamps[-1]
    rate = (s1 - s0) / (t1 - t0)
    assert 900 <= rate <= 1100, f"realtime pacing off: {rate:.0f} steps/s"
    assert all(braking for _, _, braking in stamps[10:]), "no controller: the sim must brake"

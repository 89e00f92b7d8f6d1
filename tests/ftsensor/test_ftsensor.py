"""The F/T sensor service: pynetft samples to ``FtWrench`` (quick), and the service in process on a
real Zenoh session on loopback against an RDT server (rdt_server.py) standing in for the Net F/T
(system: each of those tests opens two Zenoh sessions linked over TCP and a UDP server)."""

from __future__ import annotations

import logging
import math
import threading
import time
from types import SimpleNamespace

import pynetft
import pytest
from rdt_server import BIAS, START, RdtServer

from a3cqp.v1 import health_pb2, state_pb2
from services.common.bus import Bus
from services.common.codec import Rejected
from services.common.config import load_config
from services.common.net import loopback_endpoint
from services.ftsensor import config as _section  # noqa: F401 - registers `ftsensor` (until its entry point)
from services.ftsensor.conversion import client_config, wrench_message, wrench_si
from services.ftsensor.node import FtSensorNode

TIMEOUT = 15.0


def sample(force=(1.0, 2.0, 3.0), torque=(4.0, 5.0, 6.0), force_unit=pynetft.ForceUnit.NEWTON,
           torque_unit=pynetft.TorqueUnit.NEWTON_MILLIMETER, received_at_ns=None) -> pynetft.Sample:
    return pynetft.Sample(
        rdt_sequence=7, ft_sequence=70, status=0, raw_wrench=(0,) * 6, force=force, torque=torque,
        force_unit=force_unit, torque_unit=torque_unit, configuration_revision=1,
        received_at_ns=time.monotonic_ns() if received_at_ns is None else received_at_ns)


# -- quick: the conversion ---------------------------------------------------------------------
def test_a_sample_becomes_an_ftwrench_in_si_units_sensor_order_and_the_tool_frame():
    msg = wrench_message(sample(force=(1.5, -2.0, 10.0), torque=(100.0, -50.0, 300.0)), 42, 1.25, "tool")
    assert isinstance(msg, state_pb2.FtWrench)
    assert list(msg.wrench) == pytest.approx([1.5, -2.0, 10.0, 0.1, -0.05, 0.3], abs=1e-12)
    assert msg.frame == "tool"
    assert (msg.stamp.step, msg.stamp.sim_time) == (42, 1.25)
    assert abs(msg.stamp.wall_time - time.time()) < 5


@pytest.mark.parametrize(("force_unit", "torque_unit", "kf", "kt"), [
    (pynetft.ForceUnit.NEWTON, pynetft.TorqueUnit.NEWTON_METER, 1.0, 1.0),
    (pynetft.ForceUnit.POUND_FORCE, pynetft.TorqueUnit.POUND_FORCE_INCH, 4.4482216152605, 0.1129848290276167),
    (pynetft.ForceUnit.KILOGRAM_FORCE, pynetft.TorqueUnit.KILOGRAM_FORCE_CENTIMETER, 9.80665, 0.0980665),
    (pynetft.ForceUnit.KILO_NEWTON, pynetft.TorqueUnit.POUND_FORCE_FOOT, 1000.0, 1.3558179483314004),
])
def test_every_unit_of_the_sensor_is_converted_to_newtons_and_newton_metres(force_unit, torque_unit, kf, kt):
    wrench = wrench_si(sample((1.0, -2.0, 0.5), (3.0, 0.0, -1.0), force_unit, torque_unit))
    assert wrench == pytest.approx([kf, -2 * kf, 0.5 * kf, 3 * kt, 0.0, -kt])


def test_an_unknown_unit_or_a_non_finite_value_is_rejected():
    with pytest.raises(Rejected, match="no SI conversion"):
        wrench_si(sample(force_unit=pynetft.ForceUnit.UNKNOWN))
    with pytest.raises(Rejected, match="non-finite"):
        wrench_si(sample(force=(math.nan, 0.0, 0.0)))
    with pytest.raises(Rejected):
        wrench_message(sample(force=(1e9, 0.0, 0.0)), 0, 0.0, "tool")  # beyond the codec's range


def test_the_section_becomes_pynetfts_config():
    fields = {"sensor_host": "192.168.1.1", "calibration_override": True, "counts_per_torque": 1000.0,
              "torque_unit": "N-mm", "recovery_policy": "fail_stop", "publish_rate_hz": 500.0}
    ft = load_config(overrides={"ftsensor": fields}).ftsensor
    conf = client_config(ft)
    assert (conf.sensor_host, conf.rdt_port, conf.http_port) == ("192.168.1.1", 49152, 80)
    assert conf.calibration_override == pynetft.Calibration(1e6, 1000.0, pynetft.ForceUnit.NEWTON,
                                                            pynetft.TorqueUnit.NEWTON_MILLIMETER)
    assert conf.recovery_policy is pynetft.RecoveryPolicy.FAIL_STOP
    assert conf.sample_rate_limit_hz == 500.0 and conf.receive_timeout == ft.receive_timeout_s
    assert client_config(load_config().ftsensor).calibration_override is None  # HTTP discovery


class Capture:
    def __init__(self):
        self.items = []

    def put(self, msg):
        self.items.append(msg)


def test_the_node_counts_a_bad_or_stale_sample_publishes_nothing_for_it_and_goes_on():
    cfg = load_config(overrides={"ftsensor": {"bias_at_start": False}})
    with Bus("ftsensor", cfg, health=False, announce=False, connect=[], listen=[]) as bus:
        node = FtSensorNode(cfg.ftsensor, bus, client=SimpleNamespace())
        node.pub = Capture()
        assert not node.on_sample(sample(force=(math.inf, 0.0, 0.0)))
        assert bus.counters.get("rejected/sensor") == 1
        stale = time.monotonic_ns() - round(2 * cfg.ftsensor.silence_timeout_s * 1e9)
        assert not node.on_sample(sample(received_at_ns=stale))
        assert bus.counters.get("sensor/stale") == 1
        assert node.pub.items == []
        assert node.on_sample(sample()) and node.on_sample(sample())
        assert [m.stamp.step for m in node.pub.items] == [0, 1]
        assert not node.silent


# -- system: the service against the RDT server, over Zenoh ------------------------------------
class Probe:
    """A second Zenoh session that reads ``state/ft`` and ``health/ftsensor``."""

    def __init__(self, cfg, endpoint: str):
        self.bus = Bus("probe", cfg, health=False, connect=[endpoint], listen=[])
        self.cond = threading.Condition()
        self.ft: list[state_pb2.FtWrench] = []
        self.health: list[health_pb2.Health] = []
        self.bus.subscribe(self.bus.keys.ft, state_pb2.FtWrench, self._on(self.ft))
        self.bus.subscribe(self.bus.keys.health("ftsensor"), health_pb2.Health, self._on(self.health))

    def _on(self, items):
        def callback(msg, _key):
            with self.cond:
                items.append(msg)
                self.cond.notify_all()
        return callback

    def wait(self, predicate, what: str, timeout: float = TIMEOUT):
        with self.cond:
            assert self.cond.wait_for(lambda: predicate(self), timeout), (
                f"{what}: not within {timeout} s; last health: {self.health[-1:] or None}")

    def last_health(self) -> health_pb2.Health | None:
        return self.health[-1] if self.health else None


def counter(probe: Probe, name: str) -> int:
    h = probe.last_health()
    return h.counters.get(name, 0) if h is not None else 0


def level(probe: Probe, name: str) -> float | None:
    h = probe.last_health()
    return h.levels.get(name) if h is not None else None


@pytest.fixture
def ftsensor():
    """``start(server=..., **ftsensor fields)``: the service in a thread on its own Zenoh session
    (listening on a free loopback port), a probe session linked to it, the RDT server."""
    started = []

    def start(server: RdtServer, **fields):
        endpoint = loopback_endpoint()
        cfg = load_config(overrides={
            "clock": {"health_period_s": 0.1},
            "ftsensor": {"sensor_host": "127.0.0.1", "rdt_port": server.port, "calibration_override": True,
                         "counts_per_force": server.cpf, "counts_per_torque": server.cpt,
                         "bias_at_start": False, **fields}})
        bus = Bus("ftsensor", cfg, announce=False, connect=[], listen=[endpoint])
        probe = Probe(cfg, endpoint)
        node = FtSensorNode(cfg.ftsensor, bus)
        stop, result = threading.Event(), {}
        thread = threading.Thread(target=lambda: result.setdefault("rc", node.run(stop)), daemon=True)
        run = SimpleNamespace(server=server, bus=bus, probe=probe, node=node, stop=stop, thread=thread,
                              result=result)
        started.append(run)
        thread.start()
        return run

    yield start
    for run in reversed(started):
        run.stop.set()
        run.thread.join(timeout=5)
        assert not run.thread.is_alive(), "the service did not stop"
        run.probe.bus.close()
        run.bus.close()
        run.server.close()


@pytest.mark.system
def test_readings_arrive_on_state_ft_as_the_sensor_sent_them(ftsensor):
    # A sensor in N and N mm (ATI's usual): 1e6 counts per N, 1e3 counts per N mm.
    server = RdtServer(counts_per_force=1e6, counts_per_torque=1e3)
    run = ftsensor(server, torque_unit="N-mm")
    sent = (1.5, -2.25, 10.0, 100.0, -50.0, 300.0)  # N, N mm
    server.set_wrench(sent)
    expected = [1.5, -2.25, 10.0, 0.1, -0.05, 0.3]  # N, N m
    resolution = [1e-6] * 3 + [1e-6] * 3  # one count: 1e-6 N, 1e-3 N mm = 1e-6 N m

    def arrived(p):
        return any(all(abs(a - b) <= r for a, b, r in zip(m.wrench, expected, resolution, strict=True))
                   for m in p.ft)

    run.probe.wait(arrived, "the wrench sent")
    run.probe.wait(lambda p: len(p.ft) >= 50, "50 readings")
    with run.probe.cond:
        msgs = list(run.probe.ft)
    assert {m.frame for m in msgs} == {"tool"}
    steps = [m.stamp.step for m in msgs]
    assert steps == list(range(steps[0], steps[0] + len(steps)))  # one step per reading
    times = [m.stamp.sim_time for m in msgs]
    assert all(b > a for a, b in zip(times, times[1:], strict=False))
    run.probe.wait(lambda p: level(p, "sensor/silent") == 0.0 and counter(p, "received/sensor") > 0,
                   "health: streaming")
    h = run.probe.last_health()
    assert h.rejected == 0 and h.levels["sensor/receive_rate_hz"] > 0
    assert run.bus.alive_services(timeout_s=2.0) >= {"ftsensor"}


@pytest.mark.system
def test_lost_duplicated_late_and_malformed_datagrams_are_counted_and_never_published(ftsensor):
    server = RdtServer(pattern="sequence")  # Fx = ft_sequence / 1000 N: each reading names its record
    run = ftsensor(server)
    run.probe.wait(lambda p: len(p.ft) >= 20, "20 readings")
    server.inject("skip", "skip", "skip", "duplicate", "duplicate", "swap", "malformed")
    run.probe.wait(lambda p: (counter(p, "sensor/lost"), counter(p, "sensor/duplicate"), counter(p, "late"),
                              counter(p, "rejected/sensor/malformed")) == (4, 2, 1, 1),
                   "lost 4 (3 skips + the gap before the late one), 2 duplicates, 1 late, 1 malformed")
    n = len(run.probe.ft)
    run.probe.wait(lambda p: len(p.ft) >= n + 20, "readings after the faults")  # it goes on
    with run.probe.cond:
        fx = [round(m.wrench[0] * 1000) for m in run.probe.ft]  # the ft_sequence of each reading
        h = run.probe.last_health()
    assert all(b > a for a, b in zip(fx, fx[1:], strict=False)), "a record published twice or late"
    late_ft = {ft for _rdt, ft in server.late}
    assert late_ft and not late_ft & set(fx)  # pynetft drops an out-of-order datagram
    assert h.late == 1 and h.counters["sensor/out_of_order"] == 1
    assert h.rejected == 1  # the malformed one
    assert counter(run.probe, "sensor/silences") == 0 and level(run.probe, "sensor/silent") == 0.0


@pytest.mark.system
def test_a_silent_sensor_stops_publication_is_reported_then_resumes(ftsensor, caplog):
    caplog.set_level(logging.INFO, logger="a3cqp.ftsensor")
    server = RdtServer()
    server.set_wrench((0.5, 0.0, -1.0, 0.0, 0.01, 0.0))
    run = ftsensor(server)
    run.probe.wait(lambda p: len(p.ft) >= 20 and level(p, "sensor/silent") == 0.0, "streaming")
    server.mute()
    run.probe.wait(lambda p: level(p, "sensor/silent") == 1.0 and counter(p, "sensor/silences") == 1,
                   "health: silent")
    n_silent, n_health = len(run.probe.ft), len(run.probe.health)
    # Three more health periods while silent, past pynetft's receive timeout (it restarts the stream).
    run.probe.wait(lambda p: len(p.health) >= n_health + 3, "health while silent")
    assert all(h.levels["sensor/silent"] == 1.0 for h in run.probe.health[n_health:])
    assert level(run.probe, "sensor/silent_ms") >= 50
    assert len(run.probe.ft) == n_silent, "published while the sensor was silent"
    assert server.commands().count(START) >= 2  # pynetft restarted the stream
    server.mute(False)
    run.probe.wait(lambda p: len(p.ft) > n_silent + 10 and level(p, "sensor/silent") == 0.0, "resumed")
    assert counter(run.probe, "sensor/silences") == 1
    messages = [r.getMessage() for r in caplog.records if r.name == "a3cqp.ftsensor"]
    assert sum("F/T sensor silent for" in m for m in messages) == 1, messages
    assert any("streaming again" in m for m in messages), messages


@pytest.mark.system
def test_the_bias_command_is_sent_at_start_and_zeroes_the_reading(ftsensor):
    server = RdtServer()
    start_wrench = (2.0, -1.0, 5.0, 0.2, 0.1, -0.3)  # the tool's weight and the sensor's offset
    server.set_wrench(start_wrench)
    run = ftsensor(server, bias_at_start=True)
    assert server.wait_for(lambda s: BIAS in s.commands(), TIMEOUT), server.commands()
    commands = server.commands()
    assert commands[0] == START and commands.index(BIAS) > 0  # biased once streaming
    run.probe.wait(lambda p: p.ft and max(map(abs, p.ft[-1].wrench)) < 1e-6, "a zero reading")
    assert all(max(map(abs, m.wrench)) < 1e-6 for m in run.probe.ft)  # nothing unbiased published
    push = (0.0, 0.0, -7.0, 0.0, 0.05, 0.0)
    server.set_wrench(tuple(a + b for a, b in zip(start_wrench, push, strict=True)))
    run.probe.wait(lambda p: p.ft and list(p.ft[-1].wrench) == pytest.approx(push, abs=2e-6), "the push")
    assert server.commands().count(BIAS) == 1
    run.probe.wait(lambda p: counter(p, "sensor/bias") == 1, "health: biased")


@pytest.mark.system
def test_fail_stop_ends_the_service_on_the_first_fault(ftsensor, caplog):
    caplog.set_level(logging.INFO, logger="a3cqp.ftsensor")
    server = RdtServer()
    run = ftsensor(server, recovery_policy="fail_stop")
    run.probe.wait(lambda p: len(p.ft) >= 5, "streaming")
    server.mute()
    run.thread.join(TIMEOUT)
    assert run.result.get("rc") == 1
    assert any("fault timeout" in r.getMessage() for r in caplog.records), caplog.text

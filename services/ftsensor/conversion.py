"""From pynetft's types to the bus's: the units of a Net F/T reading to SI, a sample to ``FtWrench``,
the section's fields to a ``pynetft.Config``.

A Net F/T reports in the units it is configured for (often N and N mm); the controller works in N
and N m, in the order fx fy fz tx ty tz (the RDT record's order, which pynetft keeps).
"""

from __future__ import annotations

import math
import time

import pynetft

from a3cqp.v1 import state_pb2
from services.common import codec
from services.common.codec import Rejected

FORCE_TO_N = {
    pynetft.ForceUnit.NEWTON: 1.0,
    pynetft.ForceUnit.KILO_NEWTON: 1000.0,
    pynetft.ForceUnit.POUND_FORCE: 4.4482216152605,
    pynetft.ForceUnit.KILO_POUND_FORCE: 4448.2216152605,
    pynetft.ForceUnit.KILOGRAM_FORCE: 9.80665,
}
TORQUE_TO_NM = {
    pynetft.TorqueUnit.NEWTON_METER: 1.0,
    pynetft.TorqueUnit.NEWTON_MILLIMETER: 1e-3,
    pynetft.TorqueUnit.KILO_NEWTON_METER: 1000.0,
    pynetft.TorqueUnit.POUND_FORCE_INCH: 0.1129848290276167,
    pynetft.TorqueUnit.POUND_FORCE_FOOT: 1.3558179483314004,
    pynetft.TorqueUnit.KILOGRAM_FORCE_CENTIMETER: 0.0980665,
}


def wrench_si(sample: pynetft.Sample) -> list[float]:
    """fx fy fz [N], tx ty tz [N m] of a sample; :class:`Rejected` for an unknown unit or a
    non-finite value."""
    try:
        kf, kt = FORCE_TO_N[sample.force_unit], TORQUE_TO_NM[sample.torque_unit]
    except KeyError:
        raise Rejected(f"units {sample.force_unit.value}, {sample.torque_unit.value} have no SI "
                       "conversion (set the sensor's units or ftsensor.calibration_override)") from None
    wrench = [f * kf for f in sample.force] + [t * kt for t in sample.torque]
    if len(wrench) != 6 or not all(math.isfinite(v) for v in wrench):
        raise Rejected(f"non-finite or incomplete wrench {wrench}")
    return wrench


def wrench_message(sample: pynetft.Sample, step: int, sim_time: float, frame: str) -> state_pb2.FtWrench:
    """The ``state/ft`` message of one sample, validated as every subscriber will (range, finite)."""
    msg = state_pb2.FtWrench(wrench=wrench_si(sample), frame=frame)
    msg.stamp.step, msg.stamp.sim_time, msg.stamp.wall_time = step, sim_time, time.time()
    codec.validate(msg)
    return msg


def client_config(ft) -> pynetft.Config:
    """The ``pynetft.Config`` of the ``ftsensor`` section."""
    override = None
    if ft.calibration_override:
        override = pynetft.Calibration(
            counts_per_force_unit=ft.counts_per_force, counts_per_torque_unit=ft.counts_per_torque,
            force_unit=pynetft.ForceUnit(ft.force_unit), torque_unit=pynetft.TorqueUnit(ft.torque_unit))
    return pynetft.Config(
        sensor_host=ft.sensor_host, rdt_port=ft.rdt_port, http_port=ft.http_port,
        receive_timeout=ft.receive_timeout_s,
        reconnect_initial_delay=ft.reconnect_initial_delay_s,
        reconnect_max_delay=max(ft.reconnect_max_delay_s, ft.reconnect_initial_delay_s),
        sample_rate_limit_hz=ft.publish_rate_hz,
        recovery_policy=pynetft.RecoveryPolicy(ft.recovery_policy),
        calibration_override=override)

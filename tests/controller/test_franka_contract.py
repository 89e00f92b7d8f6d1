"""The command contract of the real-arm backend (services/controller/franka/contract.py) and the
shared channel between its loop and its bus side (shared.py): quick, no robot, no bus."""

from __future__ import annotations

import numpy as np
import pytest

from services.controller.franka.contract import CommandContract, ContractViolation
from services.controller.franka.loop import fold_force_control_into_ik
from services.controller.franka.shared import JOINTS_LAYOUT, KIND_JOINTS, SharedChannel, pack, unpack

TAU_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
STEP = 0.9 * 1000.0 * 0.001  # N m per cycle at 90 % of the FCI's 1000 N m/s


@pytest.fixture
def contract():
    return CommandContract(TAU_MAX, 1000.0, 0.9, 0.001, np.full(7, -2.0), np.full(7, 2.0), 0.01,
                           np.full(7, 2.0), 0.95)


def test_the_torque_rises_no_faster_than_the_rate_limit(contract):
    sent = [contract.command(np.full(7, 10.0)) for _ in range(20)]
    assert np.allclose(sent[0], STEP)
    assert np.allclose(np.diff(sent, axis=0)[:10], STEP)
    assert np.allclose(sent[-1], np.minimum(10.0, 20 * STEP))
    assert contract.limited == 11  # the ramp: 11 cycles of 0.9 N m, the 12th reaches 10 N m unlimited
    contract.reset()
    assert np.allclose(contract.command(np.zeros(7)), 0.0)


def test_the_torque_stays_within_its_limits(contract):
    for _ in range(200):
        tau = contract.command(np.full(7, 500.0))
    assert np.allclose(tau, TAU_MAX)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_non_finite_torque_is_never_sent(contract, bad):
    contract.command(np.full(7, 5.0))
    tau = np.full(7, 1.0)
    tau[3] = bad
    with pytest.raises(ContractViolation) as info:
        contract.command(tau)
    assert info.value.kind == "command"
    assert np.isfinite(contract.last).all()


def test_stopping_brings_the_command_to_zero_within_the_rate_limit(contract):
    for _ in range(10):
        contract.command(np.array([5.0, -5.0, 3.0, 0.0, 1.0, -1.0, 0.5]))
    previous, cycles = contract.last.copy(), 0
    while True:
        tau, done = contract.stopping()
        assert (np.abs(tau - previous) <= STEP + 1e-12).all()
        previous, cycles = tau, cycles + 1
        if done:
            break
    assert np.allclose(tau, 0.0) and cycles == int(np.ceil(5.0 / STEP))


def test_a_joint_at_its_limit_or_too_fast_stops_the_motion(contract):
    contract.check_state(np.zeros(7), np.zeros(7))
    with pytest.raises(ContractViolation, match="joint 3"):
        contract.check_state(np.array([0, 0, 1.995, 0, 0, 0, 0.0]), np.zeros(7))
    with pytest.raises(ContractViolation, match="joint 5 moves"):
        contract.check_state(np.zeros(7), np.array([0, 0, 0, 0, 1.95, 0, 0.0]))
    with pytest.raises(ContractViolation, match="not finite"):
        contract.check_state(np.full(7, np.nan), np.zeros(7))
    with pytest.raises(ContractViolation, match="not finite"):
        contract.check_state(np.zeros(7), np.zeros(7), np.full(7, np.inf))


def test_without_an_f_t_reading_force_control_goes_to_ik():
    weights = np.array([[0.1, 0.2, 0.7]] * 3 + [[0.98, 0.01, 0.01]] * 3)
    out, f_d = fold_force_control_into_ik(weights, np.full(6, 12.0))
    assert np.allclose(out[:, 2], 0.0) and np.allclose(out.sum(axis=1), 1.0)
    assert np.allclose(out[:3], [0.8, 0.2, 0.0]) and np.allclose(f_d, 0.0)


def test_the_channel_carries_the_latest_values_and_the_records_in_order():
    channel = SharedChannel.create(8)
    try:
        other = SharedChannel.attach(channel.name, 8)  # as the loop's process sees it
        assert SharedChannel.read_slot(other.agents[2]) is None  # nothing written yet
        SharedChannel.write_slot(channel.agents[2], (40, 0.2, 0.3, 0.5, 7.0))
        SharedChannel.write_slot(channel.agents[2], (50, 0.1, 0.1, 0.8, 9.0))
        row = SharedChannel.read_slot(other.agents[2])
        assert row[0] == 4.0 and list(row[1:]) == [50, 0.1, 0.1, 0.8, 9.0]  # the latest, seq even
        joints = {"q": np.arange(7.0), "dq": np.ones(7), "tau_ext": -np.ones(7), "tau": np.full(7, 2.0)}
        for step in range(12):  # 12 records into a ring of 8: the 4 oldest are lost, and counted
            other.put(KIND_JOINTS, step, pack(JOINTS_LAYOUT, joints))
        records, tail, lost = channel.take(0)
        assert lost == 4 and tail == 12 and [int(r[2]) for r in records] == list(range(4, 12))
        back = unpack(JOINTS_LAYOUT, records[-1][3:])
        assert np.array_equal(back.q, joints["q"]) and np.array_equal(back.tau, joints["tau"])
        assert channel.take(tail) == ([], 12, 0)
        other.close()
    finally:
        channel.close()

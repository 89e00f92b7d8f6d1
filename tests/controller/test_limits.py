"""Del Prete (RA-L 2018) joint bounds: from any viable state, any acceleration inside the bounds keeps every
sampled state within position, velocity and acceleration limits; the friction cone of eq. 9."""

import numpy as np
import pinocchio as pin
from hypothesis import given, settings
from hypothesis import strategies as st

from services.controller.limits import FrictionCone, JointAccelerationLimit, ToolSpeedLimit
from services.controller.qp import TorqueLimitQP

Q_MIN = np.array([-2.9, -1.8, -2.9, -3.0, -2.9, 0.0, -2.9])
Q_MAX = np.array([2.9, 1.8, 2.9, -0.1, 2.9, 3.7, 2.9])
DQ_MAX = np.array([2.175] * 4 + [2.61] * 3)
DDQ_MAX = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
DT = 0.001


def _viable_state(u_q, u_dq):
    """Map uniform samples to a viable state (inside the limits, able to stop before them)."""
    q = Q_MIN + (Q_MAX - Q_MIN) * np.asarray(u_q)
    v_up = np.minimum(DQ_MAX, np.sqrt(2 * DDQ_MAX * (Q_MAX - q)))
    v_dn = np.minimum(DQ_MAX, np.sqrt(2 * DDQ_MAX * (q - Q_MIN)))
    u = np.asarray(u_dq)
    dq = np.where(u >= 0, u * v_up, u * v_dn)
    return q, dq


unit7 = st.lists(st.floats(0.0, 1.0), min_size=7, max_size=7)
sym7 = st.lists(st.floats(-1.0, 1.0), min_size=7, max_size=7)


@settings(max_examples=100, deadline=None)
@given(unit7, sym7, st.lists(st.integers(0, 2), min_size=7, max_size=7), st.integers(0, 2**31 - 1))
def test_extreme_accelerations_keep_sampled_states_in_limits(u_q, u_dq, policy, seed):
    lim = JointAccelerationLimit(Q_MIN, Q_MAX, DQ_MAX, DDQ_MAX, DT)
    q, dq = _viable_state(u_q, u_dq)
    assert lim.is_viable(q, dq).all()
    rng = np.random.default_rng(seed)
    pol = np.asarray(policy)
    for _ in range(400):
        lb, ub = lim.bounds(q, dq)
        assert (lb <= ub + 1e-9).all()
        assert (lb >= -DDQ_MAX - 1e-9).all() and (ub <= DDQ_MAX + 1e-9).all()
        # per joint: always max (0), always min (1), or a random extreme (2)
        pick = np.where(pol == 0, ub, np.where(pol == 1, lb, np.where(rng.random(7) < 0.5, lb, ub)))
        q = q + DT * dq + 0.5 * DT * DT * pick
        dq = dq + DT * pick
        assert (q >= Q_MIN - 1e-9).all() and (q <= Q_MAX + 1e-9).all()
        assert (np.abs(dq) <= DQ_MAX + 1e-9).all()


def test_non_viable_state_brakes_at_max_deceleration():
    lim = JointAccelerationLimit(Q_MIN, Q_MAX, DQ_MAX, DDQ_MAX, DT)
    q = Q_MAX - 0.01
    dq = np.full(7, 2.0)  # needs 200 rad/s^2 to stop: impossible
    lb, ub = lim.bounds(q, dq)
    np.testing.assert_allclose(lb, -DDQ_MAX)
    np.testing.assert_allclose(ub, -DDQ_MAX)


def test_far_from_limits_the_bounds_are_the_acceleration_limits():
    lim = JointAccelerationLimit(Q_MIN, Q_MAX, DQ_MAX, DDQ_MAX, DT)
    lb, ub = lim.bounds(0.5 * (Q_MIN + Q_MAX), np.zeros(7))
    assert lim.fast_path
    np.testing.assert_allclose(lb, -DDQ_MAX)
    np.testing.assert_allclose(ub, DDQ_MAX)


@settings(max_examples=300, deadline=None)
@given(unit7, sym7)
def test_fast_path_agrees_with_the_full_computation(u_q, u_dq):
    lim = JointAccelerationLimit(Q_MIN, Q_MAX, DQ_MAX, DDQ_MAX, DT)
    q, dq = _viable_state(u_q, u_dq)
    lb, ub = (b.copy() for b in lim.bounds(q, dq))
    lim._fast_v = -np.ones(7)  # disable the fast path
    lb2, ub2 = lim.bounds(q, dq)
    assert not lim.fast_path
    np.testing.assert_allclose(lb, lb2, atol=1e-9)
    np.testing.assert_allclose(ub, ub2, atol=1e-9)


def test_friction_cone_in_local_frame():
    cone = FrictionCone(0.5)
    R = pin.utils.rpyToMatrix(0.3, -0.2, 1.0)
    G, h = cone.update(R, True, 1.0)
    inside_L = np.array([0.2, -0.2, 1.0])  # |f_t| <= 0.5 f_n along local +z
    outside_L = np.array([0.6, 0.0, 1.0])
    f_in = np.concatenate((R @ inside_L, np.zeros(3)))
    f_out = np.concatenate((R @ outside_L, np.zeros(3)))
    assert (G @ f_in <= h + 1e-12).all()
    assert (G @ f_out > h).any()
    G, h = cone.update(R, False)
    assert (G @ f_out <= h).all()  # inactive: no constraint


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(0.2, 0.8), min_size=7, max_size=7), sym7, st.integers(0, 6))
def test_velocity_path_agrees_with_the_full_computation(u_q, u_dq, fast_joint):
    """Far from the position limits but up to full speed (the fast path's |dq| test fails): the velocity
    path gives exactly the bounds of the full computation (the looser families leave the merge unchanged)."""
    lim = JointAccelerationLimit(Q_MIN, Q_MAX, DQ_MAX, DDQ_MAX, DT)
    q = Q_MIN + (Q_MAX - Q_MIN) * np.asarray(u_q)
    dq = DQ_MAX * np.asarray(u_dq)
    dq[fast_joint] = DQ_MAX[fast_joint] * (1.0 if u_dq[fast_joint] >= 0 else -1.0)  # one joint at full speed
    if (q <= lim._fast_lo).any() or (q >= lim._fast_hi).any():
        return  # too near a position limit for this path (the strategy keeps most samples far)
    lb, ub = (b.copy() for b in lim.bounds(q, dq))
    assert lim.path == "velocity" and not lim.fast_path
    lim.velocity_path = False
    lb2, ub2 = lim.bounds(q, dq)
    assert lim.path == "full"
    np.testing.assert_array_equal(lb, lb2)
    np.testing.assert_array_equal(ub, ub2)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_tool_speed_box_projection_is_the_qp_solution(seed):
    """ToolSpeedLimit.project_box solves min ||a' - a||^2, lo <= a' <= hi, g^T a' <= h exactly: the same
    answer as PIQP on that QP (TorqueLimitQP with the speed row and torque rows that never bind)."""
    rng = np.random.default_rng(seed)
    lim = ToolSpeedLimit(0.45, 2.0, DT)
    lim.row[:] = rng.normal(size=7) * rng.choice([0.0, 1.0], size=7, p=[0.2, 0.8])
    lo = -rng.uniform(0.0, 20.0, 7)
    hi = rng.uniform(0.0, 20.0, 7)
    a = np.clip(rng.normal(scale=15.0, size=7), lo, hi)
    bound = float(lim.row @ a) - rng.uniform(0.0, 40.0)
    ref = TorqueLimitQP(7, speed_row=True)
    solved = ref.project(a, lo, hi, np.eye(7), np.zeros(7), np.full(7, 1e4), lim.row, bound)
    a_box = a.copy()
    met = lim.project_box(a_box, lo, hi, bound)
    assert np.all(a_box >= lo - 1e-12) and np.all(a_box <= hi + 1e-12)
    assert met == solved
    if met:
        assert lim.row @ a_box <= bound + 1e-9
        # no feasible point nearer (PIQP's answer, to its tolerance: near a kink its x can differ a bit)
        assert np.sum((a_box - a) ** 2) <= np.sum((ref.x - a) ** 2) * (1 + 1e-6) + 1e-9
        np.testing.assert_allclose(a_box, ref.x, atol=1e-2)
    else:  # infeasible: the box corner that brakes the most
        np.testing.assert_allclose(a_box, np.where(lim.row > 0, lo, np.where(lim.row < 0, hi, a)))

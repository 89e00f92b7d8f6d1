"""Eq. 8 weight rotation, input sanitizing and the safe blend."""

import numpy as np
import pinocchio as pin
from hypothesis import given, settings
from hypothesis import strategies as st

from services.controller.cost_tasks import block_rotation, world_weights
from services.controller.weights import (
    SAFE_WEIGHTS_L,
    WeightBlender,
    world_weight_diagonals,
)

angles = st.lists(st.floats(-np.pi, np.pi), min_size=3, max_size=3)
raw = st.lists(st.floats(0.0, 1.0), min_size=18, max_size=18)


@settings(max_examples=200, deadline=None)
@given(angles, raw)
def test_rotated_weights_symmetric_psd_and_sums_preserved(rpy, values):
    """Eq. 8, w = D diag(w^L) D^T (the full matrices of cost_tasks.world_weights): symmetric,
    PSD, the local sums kept; the controller's reported diagonals are those of w."""
    R = pin.utils.rpyToMatrix(*rpy)
    w_L = np.array(values).reshape(6, 3) + 1e-3
    w_L /= w_L.sum(axis=1, keepdims=True)
    w = world_weights(R, w_L)
    D = block_rotation(R)
    for i in range(3):
        np.testing.assert_allclose(w[i], w[i].T, atol=1e-12)
        assert np.linalg.eigvalsh(w[i]).min() >= -1e-12
        # per-block trace (the sum of the local diagonal) preserved
        np.testing.assert_allclose(np.trace(w[i][:3, :3]), w_L[:3, i].sum(), atol=1e-12)
    # per-axis sums w1 + w2 + w3 = 1 on every local axis  <=>  sum of world weights = I
    np.testing.assert_allclose(w.sum(axis=0), np.eye(6), atol=1e-12)
    # local view back: D^T w D is diagonal with the local weights
    np.testing.assert_allclose(np.diag(D.T @ w[1] @ D), w_L[:, 1], atol=1e-12)
    diagonals = world_weight_diagonals(R, w_L.T.reshape(6, 3))
    np.testing.assert_allclose(diagonals, np.diagonal(w, axis1=1, axis2=2), atol=1e-12)


def test_blender_ramps_to_safe_and_back():
    dt, tau = 0.001, 0.1
    b = WeightBlender(dt, tau)
    agent = np.tile([0.0, 0.0, 1.0], (6, 1))
    fd = np.full(6, 10.0)
    w, f = b.step(None, None, fresh=False)  # no agent yet: safe
    np.testing.assert_allclose(w, SAFE_WEIGHTS_L)
    for _ in range(100):
        w, f = b.step(agent, fd, fresh=True)
    np.testing.assert_allclose(w, agent, atol=1e-9)
    np.testing.assert_allclose(f, fd)
    prev = w.copy()
    for k in range(100):  # stale: linear, continuous ramp to IK-only
        w, f = b.step(agent, fd, fresh=False)
        assert np.abs(w - prev).max() <= dt / tau + 1e-12
        np.testing.assert_allclose(w.sum(axis=1), 1.0)
        prev = w.copy()
        if k == 49:
            np.testing.assert_allclose(w[:, 0], 0.5, atol=1e-9)
    np.testing.assert_allclose(w, SAFE_WEIGHTS_L, atol=1e-9)
    np.testing.assert_allclose(f, 0.0, atol=1e-9)
    assert b.safe

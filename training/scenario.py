"""The random scenario of one point-mass episode (eq. 35's segments), shared by the batched torch
environment (:mod:`training.pointmass`) and the plain numpy one (:mod:`training.numpy_env`): no torch."""

from __future__ import annotations

import numpy as np

FREE, CONTACT, OPERATOR, CONTACT_OPERATOR = 0, 1, 2, 3
SEGMENT_TYPES = {FREE: "free", CONTACT: "contact", OPERATOR: "operator", CONTACT_OPERATOR: "contact+operator"}
# what a segment type has (a target jump, a wall to press on, a hand): the critic's scene flags
SEGMENT_FLAGS = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
N_UNIFORMS = 6          # per segment: type, jump/wall, wall/grab time, depth/k, k/hold, sign/hand d


def segment_type(u0, p_free: float, p_contact: float, p_contact_operator: float):
    """The segment type of the uniform ``u0`` (scalar or array): free, contact, contact+operator,
    operator, in that order of the unit interval."""
    return np.where(u0 < p_free, FREE, np.where(u0 < p_free + p_contact, CONTACT,
                    np.where(u0 < p_free + p_contact + p_contact_operator, CONTACT_OPERATOR,
                             OPERATOR))).astype(np.int64)


def draw_scenario(seed: int, n_segments: int) -> np.ndarray:
    """All random numbers of one episode, from its seed: ``[4 + n_segments * N_UNIFORMS + 1]``: the
    initial law state (4), each segment's set-up, then the axis's kind (:func:`fc_direction`; last, so
    the numbers before it are those a seed drew before the kind was part of the scenario)."""
    rng = np.random.default_rng(int(seed))
    return rng.random(4 + n_segments * N_UNIFORMS + 1)


def fc_direction(u, tc, press_walls: bool):
    """``(press, latch)`` of the episode(s) of ``u`` (:func:`draw_scenario`'s output, last axis):
    FC's initial direction ``s`` (1.0 along a pressing axis, ``training.p_pressing_axis`` of them;
    0.0 elsewhere) and whether a sensed contact sets it (the other axes, when the controller's
    ``fc_press_walls`` is on)."""
    pressing = np.asarray(u)[..., -1] < tc.p_pressing_axis
    return np.where(pressing, 1.0, 0.0), ~pressing & bool(press_walls)


def check_segment_mix(tc) -> None:
    """The segment-type probabilities of ``training`` must leave a share (≥ 0) for operator segments."""
    total = tc.p_free + tc.p_contact + tc.p_contact_operator
    if total > 1.0 + 1e-12:
        raise ValueError(f"training.p_free + p_contact + p_contact_operator = {total:g} > 1 "
                         f"(the rest is the operator segments' share)")

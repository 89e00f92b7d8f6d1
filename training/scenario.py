"""The random scenario of one point-mass episode (eq. 35's segments), shared by the batched torch
environment (:mod:`training.pointmass`) and the plain numpy one (:mod:`training.numpy_env`): no torch."""

from __future__ import annotations

import numpy as np

FREE, CONTACT, OPERATOR = 0, 1, 2
N_UNIFORMS = 6          # per segment: type, jump/wall, wall, depth/k, k/hold, sign/hand k


def draw_scenario(seed: int, n_segments: int) -> np.ndarray:
    """All random numbers of one episode, from its seed: ``[4 + n_segments * N_UNIFORMS]``."""
    rng = np.random.default_rng(int(seed))
    return rng.random(4 + n_segments * N_UNIFORMS)

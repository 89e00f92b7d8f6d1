"""The controller's recorded fingerprint: 1500 steps of the Python step (``controller.backend:
fused``) in lockstep with the simulator's polishing scene, the inputs as the nodes give them (the
joint state, the sensed tau_ext, the F/T reading in the sensor frame) and the outputs it gave.

The tool approaches the plate on IK, then FC presses along z (f_d 8-12 N) while the target slides
and AC owns x, y with some IK left (the law's softmax weights, changing every 10 steps, stale for
60 steps twice so that the safe blend ramps). ``tests/controller/test_compiled_step.py`` replays the
inputs through the compiled step and the Python one and holds both to the recorded outputs.

Regenerate (after a change of the Python step): ``.venv/bin/python tests/controller/fingerprint.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pinocchio as pin

ROOT = Path(__file__).resolve().parents[2]
FIXTURE = Path(__file__).parent / "fixtures" / "controller_fingerprint.npz"
STEPS = 1500
OUTPUTS = ("tau", "qdd_star", "f_star", "f_env_L", "f_ctc", "weights_L")


def record(path: Path = FIXTURE) -> dict:
    """Run the lockstep loop and save its inputs and outputs to ``path``; returns them."""
    from services.agents import law
    from services.common.config import load_config
    from services.controller.controller import QPController
    from services.sim.world import SimWorld

    cfg = load_config(overrides={"controller": {"backend": "fused"}})
    world = SimWorld(cfg)
    world.reset("polishing", 0)
    ctl = QPController(cfg)
    rng = np.random.default_rng(3)
    q, dq, tau_ext = world.joint_state()
    ctl.model.update(q, np.zeros(7))
    R0 = ctl.model.R.copy()
    quat = pin.Quaternion(R0).coeffs().copy()
    plate = np.array([*cfg.sim.polish.plate_xy, cfg.sim.polish.top_height])
    s = cfg.agents.sigma_w / 2
    rec = {k: [] for k in ("q", "dq", "tau_ext", "ft", "p_d", "quat", "weights", "f_d", "fresh", *OUTPUTS)}
    for k in range(STEPS):
        if k < 400:  # approach: IK on every axis, above the plate
            p_d = plate + np.array([0.0, 0.0, 0.03])
            w_breve = np.tile([s, -s, -s], (6, 1))
        else:  # press: FC on z, AC on x and y (some IK left), the target sliding along x
            p_d = plate + np.array([0.03 * np.sin((k - 400) / 250.0), 0.0, -0.01])
            w_breve = np.array([[-0.5, 1.0, -s], [-0.5, 1.0, -s], [-s, -s, s], [s, -s, -s], [s, -s, -s],
                                [s, -s, -s]])
        if k % 10 == 0:
            w = law.weights(w_breve + rng.uniform(-0.3, 0.3, (6, 3)))
            f_d = np.array([0.0, 0.0, rng.uniform(8.0, 12.0), 0.0, 0.0, 0.0])
            x_d = (p_d, quat)
        fresh = not (700 <= k < 760 or 1100 <= k < 1160)
        ft = world.ft_wrench()
        r = ctl.step(q, dq, tau_ext, ft, x_d, w, f_d, fresh=fresh, f_env_in_sensor=True)
        for name, value in (("q", q), ("dq", dq), ("tau_ext", tau_ext), ("ft", ft), ("p_d", x_d[0]),
                            ("quat", x_d[1]), ("weights", w), ("f_d", f_d), ("fresh", fresh),
                            *((o, getattr(r, o)) for o in OUTPUTS)):
            rec[name].append(np.array(value, copy=True))
        world.step(r.tau)
        q, dq, tau_ext = world.joint_state()
    world.close()
    data = {k: np.asarray(v) for k, v in rec.items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **data)
    return data


def replay(ctl, data, first_step: int = 0):
    """Step ``ctl`` through the recorded inputs; yields (step, StepResult). A new target, weights or
    f_d is passed as a new object where the recording changes it (the controller's inputs are
    treated as immutable)."""
    x_d = w = f_d = None
    for k in range(first_step, len(data["q"])):
        p_d, quat = data["p_d"][k], data["quat"][k]
        if x_d is None or not (np.array_equal(p_d, x_d[0]) and np.array_equal(quat, x_d[1])):
            x_d = (p_d.copy(), quat.copy())
        if w is None or not (np.array_equal(data["weights"][k], w) and np.array_equal(data["f_d"][k], f_d)):
            w, f_d = data["weights"][k].copy(), data["f_d"][k].copy()
        yield k, ctl.step(data["q"][k], data["dq"][k], data["tau_ext"][k], data["ft"][k], x_d, w, f_d,
                          fresh=bool(data["fresh"][k]), f_env_in_sensor=True)


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    out = record()
    f_env_z = np.abs(out["f_env_L"][:, 2])
    print(f"{FIXTURE}: {STEPS} steps, |f_env^L_z| max {f_env_z.max():.1f} N, in contact "
          f"(> 2 N) on {np.count_nonzero(f_env_z > 2.0)} steps")

"""Training throughput of the batched point mass + TorchRL A2C trainer (and, optionally, SB3).

Prints, as its last line, one JSON object: ``steps_per_s`` (env steps per second of A2C training,
default preset, after the warm start), ``env_steps_per_s`` (the batched env alone, random actions),
``sb3_steps_per_s`` (Stable-Baselines3 A2C, 4 envs, Table IV, on the Gymnasium wrapper, when
installed; else null), ``ratio_vs_sb3`` and ``seconds_to_quality`` (wall seconds of the default
training until the validation return beats the Fig. 5 rule; null when not reached or not measured).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import torch

from services.common.config import load_config
from training.cli import validation_seeds
from training.evaluate import baseline, evaluate
from training.trainer import PRESETS, Trainer


def env_throughput(cfg, n=64, steps=300) -> float:
    from training.pointmass import PointMassBatch
    core = PointMassBatch(cfg, n)
    core.reset(range(n))
    a = torch.zeros(n, 4, dtype=torch.float64)
    t0 = time.perf_counter()
    for _ in range(steps):
        core.step(a)
    return n * steps / (time.perf_counter() - t0)


def trainer_throughput(cfg, seconds: float) -> float:
    pre = dataclasses.replace(PRESETS["default"], bc_iters=0, critic_warmup_iters=0)
    tr = Trainer(cfg, pre, seed=0)
    tr._a2c_iter()
    s0, t0 = tr.steps, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        tr._a2c_iter()
    return (tr.steps - s0) / (time.perf_counter() - t0)


def sb3_throughput(cfg, steps: int):
    try:
        from stable_baselines3 import A2C
        from stable_baselines3.common.env_util import make_vec_env
    except ImportError:
        return None
    from training.env import PointMassGym
    venv = make_vec_env(lambda: PointMassGym(cfg), n_envs=4)
    model = A2C("MlpPolicy", venv, learning_rate=4.25339846e-6, n_steps=4, gamma=0.99,
                ent_coef=3.371768978e-4, vf_coef=0.5, max_grad_norm=4.24498881, rms_prop_eps=3.938214948e-5,
                device="cpu", seed=0)
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    return steps / (time.perf_counter() - t0)


def seconds_to_quality(cfg, budget: float):
    val = validation_seeds(cfg, 32)
    bar = evaluate(cfg, baseline("rule"), val)["mean"]
    tr = Trainer(cfg, PRESETS["default"], seed=0)
    t0 = time.perf_counter()
    hit = {"t": None}

    def cb(t):
        if hit["t"] is None and t.iters % 50 == 0 and t.evaluate(val)["mean"] > bar:
            hit["t"] = time.perf_counter() - t0
    tr.imitate()
    tr.warmup_critic()
    while hit["t"] is None and time.perf_counter() - t0 < budget:
        tr._log(tr._a2c_iter())
        cb(tr)
    return hit["t"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0, help="trainer timing window")
    ap.add_argument("--sb3-steps", type=int, default=20000)
    ap.add_argument("--quality-budget", type=float, default=0.0,
                    help="seconds allowed to reach the rule on validation (0: not measured)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    cfg = load_config()
    env_sps = env_throughput(cfg)
    sps = trainer_throughput(cfg, args.seconds)
    sb3 = sb3_throughput(cfg, args.sb3_steps)
    stq = seconds_to_quality(cfg, args.quality_budget) if args.quality_budget > 0 else None
    print(f"env only: {env_sps:.0f} steps/s; A2C training: {sps:.0f} steps/s; SB3: {sb3}")
    print(json.dumps({"steps_per_s": round(sps, 1), "env_steps_per_s": round(env_sps, 1),
                      "sb3_steps_per_s": None if sb3 is None else round(sb3, 1),
                      "ratio_vs_sb3": None if not sb3 else round(sps / sb3, 2),
                      "seconds_to_quality": None if stq is None else round(stq, 1)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Training throughput of the batched point mass + TorchRL A2C trainer, against SB3 on a numpy peer.

Prints, as its last line, one JSON object: ``steps_per_s`` (env steps per second of A2C training,
default preset, after the warm start), ``env_steps_per_s`` (the batched env alone, random actions),
``sb3_steps_per_s`` (the peer: Stable-Baselines3's A2C with Table IV's settings on 4 environments
of the plain numpy point mass, :class:`training.numpy_env.PointMassNumpyEnv`, in SB3's
``DummyVecEnv`` through ``make_vec_env``, as an SB3 user writes it; ``sb3_env``, ``sb3_n_envs``,
``sb3_version`` and ``numpy_env_steps_per_s`` (one numpy environment alone) describe it; null, with
a message, when stable-baselines3 is not installed: the test extras install it), ``ratio_vs_sb3``
(``steps_per_s`` over ``sb3_steps_per_s``); learning from scratch (:mod:`training.quality`):
``--quality-seeds`` runs of ``--quality-preset`` (no imitation, nothing of the rule), each given
``--quality-budget`` wall seconds, with per seed ``seconds_to_quality_per_seed`` (when its
validation return first beat the better of the Fig. 5 rule and always-IK by 2 %, ``quality_bar``;
null: never) and ``heldout_per_seed`` (its best validation snapshot on the 64 held-out scenarios,
against ``heldout_rule``), ``quality_seeds_beating_rule`` (seeds that did both) and
``seconds_to_quality`` (the median over the seeds; null when most never got there); and
``zenoh_steps_per_s`` / ``zenoh_ratio``: A2C rounds with ``--workers`` `a3cqp rollout-worker`
processes over a loopback router, each with its default environments (the preset's ``num_envs``,
as ``a3cqp rollout-worker`` starts them: an update sees ``workers`` times the in-process batch), against
the in-process ``steps_per_s``; ``zenoh_same_batch_steps_per_s`` / ``zenoh_same_batch_ratio``: the
same with ``num_envs / workers`` environments each, so that an update sees the in-process batch.
That one is bounded by the machine, not the bus: a rollout's cost is a per-step one (the small array
operations of the environment and the policy), nearly independent of the number of environments, so
four workers of a quarter of the batch pay it four times over on two cores (0.34 in one run here).
``steps_per_s_by_envs``: the same in-process figure with the default preset's batch changed to
each of ``--envs-scaling`` environments (nothing else; the preset trains with 128), for the
trade-off between batch and throughput.

    .venv/bin/python benchmarks/train_throughput.py            # ≈ 14 min on the 2-core machine
    .venv/bin/python benchmarks/train_throughput.py --quality-budget 0  # throughput only, ≈ 3-4 min
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time

import numpy as np
import torch
from _common import REPO, router_process

from services.common.config import load_config
from training.cli import validation_seeds
from training.figures import fig4
from training.quality import QUALITY_MARGIN, quality_bar, quality_run, summary_line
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


def trainer_throughput(cfg, seconds: float, num_envs: int | None = None) -> float:
    """Env steps/s of A2C iterations (rollout and update) of the default preset, or of the same
    preset with ``num_envs`` environments."""
    pre = dataclasses.replace(PRESETS["default"], bc_iters=0, critic_warmup_iters=0)
    if num_envs:
        pre = dataclasses.replace(pre, num_envs=num_envs)
    tr = Trainer(cfg, pre, seed=0)
    tr._a2c_iter()
    s0, t0 = tr.steps, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        tr._a2c_iter()
    return (tr.steps - s0) / (time.perf_counter() - t0)


def numpy_env_throughput(cfg, steps=5000) -> float:
    """Steps/s of one :class:`~training.numpy_env.PointMassNumpyEnv` alone (zero actions)."""
    from training.numpy_env import PointMassNumpyEnv
    env = PointMassNumpyEnv(cfg)
    env.reset(seed=0)
    a = np.zeros(4)
    t0 = time.perf_counter()
    for _ in range(steps):
        if env.step(a)[3]:
            env.reset()
    return steps / (time.perf_counter() - t0)


SB3_N_ENVS = 4


def sb3_throughput(cfg, steps: int, warm: int = 1000):
    """Env steps/s of SB3's A2C (Table IV) on :data:`SB3_N_ENVS` numpy point masses in a
    ``DummyVecEnv`` (``make_vec_env``), after ``warm`` steps; None when SB3 is not installed."""
    try:
        from stable_baselines3 import A2C
        from stable_baselines3.common.env_util import make_vec_env
    except ImportError as e:
        print(f"SB3 peer not measured: stable-baselines3 does not import ({e}); it is in the test "
              f"extras (deploy/install.sh, or pip install -e '.[test]'): sb3_steps_per_s and "
              f"ratio_vs_sb3 are null")
        return None
    from training.numpy_env import PointMassNumpyEnv
    venv = make_vec_env(PointMassNumpyEnv, n_envs=SB3_N_ENVS, seed=0, env_kwargs={"cfg": cfg})
    model = A2C("MlpPolicy", venv, learning_rate=4.25339846e-6, n_steps=4, gamma=0.99,
                ent_coef=3.371768978e-4, vf_coef=0.5, max_grad_norm=4.24498881, rms_prop_eps=3.938214948e-5,
                device="cpu", seed=0)
    model.learn(total_timesteps=warm)
    t0, s0 = time.perf_counter(), model.num_timesteps
    model.learn(total_timesteps=steps, reset_num_timesteps=False)
    return (model.num_timesteps - s0) / (time.perf_counter() - t0)


def sb3_version() -> str | None:
    try:
        import stable_baselines3
    except ImportError:
        return None
    return stable_baselines3.__version__


def zenoh_throughput(cfg, workers: int, seconds: float, envs: int = 0):
    """Env steps/s of A2C rounds whose segments come from ``workers`` worker processes, each with
    ``envs`` environments (0: the preset's ``num_envs / workers``, the in-process batch per update)."""
    from services.common.bus import ENV_CONNECT, Bus
    from services.common.config import load_config as load
    from training.distributed import ZenohTrainer
    pre = dataclasses.replace(PRESETS["default"], bc_iters=0, critic_warmup_iters=0)
    envs = envs or max(1, pre.num_envs // workers)
    with router_process() as endpoint:
        env = {**os.environ, ENV_CONNECT: endpoint, "PYTHONUNBUFFERED": "1"}
        procs = [subprocess.Popen([sys.executable, "-m", "services.cli", "--log-level", "WARNING",
                                   "rollout-worker", "--index", str(i), "--envs", str(envs),
                                   "--idle-exit", "60"], cwd=REPO, env=env,
                                  stdout=open(f"/tmp/a3cqp-bench-worker{i}.log", "w"),
                                  stderr=subprocess.STDOUT)
                 for i in range(workers)]
        try:
            with Bus("bench-trainer", load(overrides={"bus": {"router_endpoint": endpoint}})) as bus:
                zt = ZenohTrainer(Trainer(cfg, pre, seed=0), bus, workers, round_timeout=120)
                zt.step()                                 # waits for every worker to start
                s0, t0 = zt.tr.steps, time.perf_counter()
                while time.perf_counter() - t0 < seconds:
                    zt.step()
                sps = (zt.tr.steps - s0) / (time.perf_counter() - t0)
                print(zt.summary())
        finally:
            for p in procs:
                p.terminate()
            for p in procs:
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    print(f"worker {p.pid} did not stop on SIGTERM in 10 s: killed")
                    p.kill()
                    p.wait(10)
    return sps


def from_scratch_quality(cfg, preset_name: str, seeds: int, budget: float, fig4_path=None) -> dict:
    """:func:`training.quality.quality_run` for ``seeds`` seeds of ``preset_name`` (32 validation
    scenarios, the 64 held-out ones), one after the other; the figures of the last line.
    ``fig4_path``: also draw the runs' Fig. 4 (losses and learning curve) there."""
    val = validation_seeds(cfg, 32)
    bar, base = quality_bar(cfg, val)
    print(f"from scratch, preset {preset_name!r}, {seeds} seeds x {budget:.0f} s: quality bar "
          f"(validation, best of rule {base['rule']:.1f} / always-IK {base['ik']:.1f} + "
          f"{QUALITY_MARGIN:.0%}): {bar:.1f}")
    rows, histories = [], []
    for k in range(seeds):
        row = quality_run(cfg, PRESETS[preset_name], k, budget, val, bar)
        histories.append(row.pop("trainer").history)
        rows.append(row)
        print(summary_line(row), flush=True)
    if fig4_path:
        fig4(histories, fig4_path, baselines={"Fig. 5 rule (validation)": base["rule"],
                                              "always-IK (validation)": base["ik"]})
        print(f"wrote {fig4_path}")
    times = sorted(r["seconds_to_quality"] if r["seconds_to_quality"] is not None else float("inf")
                   for r in rows)
    median = times[len(times) // 2]
    good = sum(r["beats_rule_heldout"] and r["seconds_to_quality"] is not None for r in rows)
    return {"seconds_to_quality": None if median == float("inf") else median,
            "seconds_to_quality_per_seed": [r["seconds_to_quality"] for r in rows],
            "heldout_per_seed": [r["heldout_mean"] for r in rows], "heldout_rule": rows[0]["heldout_rule"],
            "quality_seeds_beating_rule": good, "quality_seeds": seeds, "quality_preset": preset_name,
            "quality_budget_s": budget, "quality_bar": round(bar, 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0, help="trainer timing window")
    ap.add_argument("--sb3-steps", type=int, default=20000)
    ap.add_argument("--quality-budget", type=float, default=120.0,
                    help="wall seconds per seed of the from-scratch runs (0: not measured)")
    ap.add_argument("--quality-seeds", type=int, default=5, help="from-scratch runs, one per seed")
    ap.add_argument("--quality-preset", default="scratch", choices=sorted(PRESETS),
                    help="the preset trained from scratch")
    ap.add_argument("--fig4", default=None, help="write the from-scratch runs' Fig. 4 to this PNG")
    ap.add_argument("--workers", type=int, default=4, help="zenoh rollout workers (0: not measured)")
    ap.add_argument("--zenoh-seconds", type=float, default=15.0, help="zenoh timing window")
    ap.add_argument("--envs-scaling", default="64,256",
                    help="also time the trainer with these numbers of environments (comma-separated; "
                         "empty: not measured): a rollout's cost is per step, nearly independent of N")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    cfg = load_config()
    env_sps = env_throughput(cfg)
    sps = trainer_throughput(cfg, args.seconds)
    np_env_sps = numpy_env_throughput(cfg)
    sb3 = sb3_throughput(cfg, args.sb3_steps)
    pre = PRESETS["default"]
    zsps = zenoh_throughput(cfg, args.workers, args.zenoh_seconds, pre.num_envs) if args.workers > 0 else None
    zsame = zenoh_throughput(cfg, args.workers, args.zenoh_seconds) if args.workers > 0 else None
    sps2 = trainer_throughput(cfg, args.seconds)          # again, after: the machine is shared
    sps = (sps + sps2) / 2
    by_envs = {pre.num_envs: round(sps, 1)}
    for n in (int(v) for v in args.envs_scaling.split(",") if v.strip()):
        by_envs[n] = round(trainer_throughput(cfg, args.seconds, n), 1)
    quality = (from_scratch_quality(cfg, args.quality_preset, args.quality_seeds, args.quality_budget,
                                    args.fig4) if args.quality_budget > 0 else {"seconds_to_quality": None})
    print(f"env only: {env_sps:.0f} steps/s; A2C training: {sps:.0f} steps/s (runs {sps2:.0f} and "
          f"{2 * sps - sps2:.0f}); SB3 A2C on {SB3_N_ENVS} numpy envs: "
          f"{'not measured' if sb3 is None else f'{sb3:.0f} steps/s'} (numpy env alone "
          f"{np_env_sps:.0f}); zenoh x{args.workers}: {zsps} ({pre.num_envs} envs each), "
          f"{zsame} ({max(1, pre.num_envs // max(1, args.workers))} envs each); by environments "
          f"(the default preset's batch changed only): {by_envs}")
    print(json.dumps({"steps_per_s": round(sps, 1), "env_steps_per_s": round(env_sps, 1),
                      "sb3_steps_per_s": None if sb3 is None else round(sb3, 1),
                      "ratio_vs_sb3": None if not sb3 else round(sps / sb3, 2),
                      "sb3_env": "numpy", "sb3_n_envs": SB3_N_ENVS, "sb3_version": sb3_version(),
                      "numpy_env_steps_per_s": round(np_env_sps, 1),
                      **quality,
                      "zenoh_steps_per_s": None if zsps is None else round(zsps, 1),
                      "zenoh_ratio": None if zsps is None else round(zsps / sps, 3),
                      "zenoh_same_batch_steps_per_s": None if zsame is None else round(zsame, 1),
                      "zenoh_same_batch_ratio": None if zsame is None else round(zsame / sps, 3),
                      "workers": args.workers, "steps_per_s_by_envs": by_envs}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""``a3cqp eval peg-in-hole|polishing --trials N --seed S --out DIR``: campaigns on the full stack.

Writes ``DIR/trials.csv`` (one row per trial, appended as each trial ends), ``DIR/table6.md``,
``DIR/fig6_misalignment.png``, ``DIR/fig7_trial0.png`` and the first failure's
``DIR/fig7_failure_trialN.png``; with ``--compare adaptive,ik,blend,rule`` one such folder per
controller on the same seeded trials plus ``DIR/comparison.md``.  ``polishing`` writes
``trials.csv`` (contact force RMS error, time in contact, operator relocations followed),
``polishing.md`` and a Fig. 8-style ``fig8_trial0.png``.  Every process is real (router, sim,
controller, six agents, job, operator over Zenoh, in lockstep), so the results are reproducible
from the seed to within the few steps an operator's wrench may arrive late.  Every trial is also
judged against a real FR3's collision reflex (``over_collision_threshold``: its 10 ms contact-force
peak above the largest of ``franka.upper_force_thresholds[:3]``, :func:`evaluation.campaign.contact_peaks`),
and the tables and the JSON summary count ``trials_over_collision_threshold``.
"""

from __future__ import annotations

import argparse
import json
import queue
import signal
import sys
import threading
from pathlib import Path

from services.common.config import load_config
from services.job.config import CONDITIONS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("job", choices=("peg-in-hole", "polishing"))
    parser.add_argument("--trials", type=int, default=20, help="number of trials (target: >= 100)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the trials' perturbations")
    parser.add_argument("--out", type=Path, default=Path("runs/eval"), help="output folder")
    parser.add_argument("--controller", choices=("adaptive", "ik", "blend", "rule"), default="adaptive")
    parser.add_argument("--compare", help="comma-separated controllers to run on the same trials, "
                                          "e.g. adaptive,ik,blend,rule")
    parser.add_argument("--conditions", choices=CONDITIONS,
                        help="peg-in-hole trials: the hole not where the job believes, touch-downs as "
                             "misaligned as the paper's (paper), or a hole whose pose the job is told "
                             "(known-hole); default job.eval.conditions")
    parser.add_argument("--parallel", type=int, default=1, help="stacks side by side (one per 2 cores)")
    parser.add_argument("--only", help="comma-separated trial indices of the campaign to run, e.g. 11,17 (a "
                                       "failure again, with its figure)")
    parser.add_argument("--resume", action="store_true",
                        help="keep the trials already in each OUT/trials.csv (same trial and seed) and run "
                             "only the others: an interrupted campaign goes on, and a controller already "
                             "run on these trials is not run again")
    parser.add_argument("--no-progress", action="store_true")


def run_controller(cfg, controller: str, trials, out: Path, parallel: int, progress: bool,
                   job: str = "peg-in-hole", resume: bool = False) -> list[dict]:
    """The trials on ``parallel`` lanes. Each finished trial is appended to ``out/trials.csv`` at
    once (a crash loses only the trials under way); with ``resume``, the trials already there (same
    index and seed) are kept and not run again."""
    from tqdm import tqdm

    from evaluation import report
    from evaluation.campaign import Lane
    from services.common.bus import ENV_LISTEN
    from services.common.net import loopback_endpoint
    from services.launcher.compose import ServiceSpec
    from services.launcher.supervisor import Supervisor

    out.mkdir(parents=True, exist_ok=True)
    router = loopback_endpoint()
    router_sup = Supervisor([ServiceSpec("router", ["a3cqp", "--log-level", "WARNING", "router"],
                                         environment={ENV_LISTEN: router}, liveliness=None)],
                            out / "logs", {}, console=False)
    fields = report.POLISH_FIELDS if job == "polishing" else report.CSV_FIELDS
    wanted = {(spec.index, spec.seed) for spec in trials}
    kept = report.read_csv(out / "trials.csv") if resume else []
    rows = [r for r in kept if (r["trial"], r["seed"]) in wanted]
    done = {(r["trial"], r["seed"]) for r in rows}
    report.write_csv(rows, out / "trials.csv", fields)
    lanes: list = []
    todo: queue.Queue = queue.Queue()
    for spec in trials:
        if (spec.index, spec.seed) not in done:
            todo.put(spec)
    bar = tqdm(total=len(trials), initial=len(rows), desc=f"{controller} trials", disable=not progress,
               file=sys.stderr)
    lock = threading.Lock()
    errors: list[Exception] = []

    def work(lane) -> None:
        try:
            lane.start()
            while True:
                try:
                    spec = todo.get_nowait()
                except queue.Empty:
                    return
                row = lane.run_trial(spec, cfg.job.eval.trial_sim_s, cfg.job.eval.trial_wall_s)
                with lock:
                    rows.append(row)
                    report.append_csv(row, out / "trials.csv", fields)
                    bar.update(1)
                    bar.set_postfix(success=f"{sum(r['success'] for r in rows)}/{len(rows)}")
        except Exception as exc:  # noqa: BLE001 - reported after the lanes stop
            errors.append(exc)

    try:
        if todo.empty():  # every trial resumed: no stack to start
            parallel = 0
        else:
            router_sup.start(router_sup.services["router"])
        lanes = [Lane(i, cfg, router, controller, out / "logs", job) for i in range(parallel)]
        threads = [threading.Thread(target=work, args=(lane,), daemon=True) for lane in lanes]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    finally:
        bar.close()
        for lane in lanes:
            lane.stop()
        router_sup.down()
    if errors:
        raise errors[0]
    rows.sort(key=lambda r: r["trial"])
    write_outputs(cfg, controller, rows, out, job)
    return rows


def write_outputs(cfg, controller: str, rows: list[dict], out: Path, job: str) -> None:
    """The table and figures; the trial-0 figure only when trial 0 ran here (a resumed one has no
    time series)."""
    from evaluation import report
    from evaluation.campaign import collision_threshold

    first = rows[0] if rows and rows[0]["trial"] == 0 and rows[0]["_series"] else None
    if job == "polishing":
        report.write_csv(rows, out / "trials.csv", report.POLISH_FIELDS)
        (out / "polishing.md").write_text(report.polishing_table(rows, controller, collision_threshold(cfg)))
        if first:
            report.fig8(first, out / "fig8_trial0.png")
        return
    report.write_csv(rows, out / "trials.csv")
    (out / "table6.md").write_text(report.table_vi(rows, cfg, controller))
    report.fig6(rows, out / "fig6_misalignment.png")
    if first:
        report.fig7(first, out / "fig7_trial0.png")
    failed = next((r for r in rows if not r["success"] and r["_series"]), None)
    if failed:  # what went wrong, on the first failure
        report.fig7(failed, out / f"fig7_failure_trial{failed['trial']}.png")


def main(args) -> int:
    from evaluation import report
    from evaluation.campaign import collision_threshold, draw_trials

    overrides = {"job": {"eval": {"conditions": args.conditions}}} if args.conditions else None
    cfg = load_config(args.config, overrides)
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    trials = draw_trials(args.trials, args.seed, cfg, cfg.job.eval.conditions)
    if args.only:
        keep = {int(i) for i in args.only.split(",")}
        if max(keep) >= args.trials:
            raise SystemExit(f"a3cqp eval: --only {args.only}: the campaign has trials 0..{args.trials - 1}")
        trials = [t for t in trials if t.index in keep]
    threshold = collision_threshold(cfg)  # the real arm's reflex, franka.upper_force_thresholds
    controllers = args.compare.split(",") if args.compare else [args.controller]
    results = {}
    for controller in controllers:
        out = args.out / controller if args.compare else args.out
        results[controller] = run_controller(cfg, controller, trials, out, args.parallel,
                                             not args.no_progress, args.job, args.resume)
        rows = results[controller]
        print(report.polishing_table(rows, controller, threshold) if args.job == "polishing"
              else report.table_vi(rows, cfg, controller))
    if args.compare:
        table = report.comparison if args.job == "peg-in-hole" else report.polishing_comparison
        text = table(results, threshold)
        (args.out / "comparison.md").write_text(text)
        print(text)
    if args.job == "peg-in-hole":
        summary = {name: {k: v for k, v in report.summary(rows, threshold).items() if not isinstance(v, str)}
                   for name, rows in results.items()}
        print(json.dumps(summary))
    else:
        print(json.dumps({name: {"peak_contact_force_10ms_n":
                                     max((r["peak_contact_force_10ms_n"] for r in rows), default=0.0),
                                 "trials_over_collision_threshold":
                                     report.trials_over_collision_threshold(rows, threshold),
                                 "collision_threshold_n": threshold}
                          for name, rows in results.items()}))
    return 0

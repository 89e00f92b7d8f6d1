"""The weight blend in the closed loop, on the whole stack over Zenoh with the shipped policy choosing
the weights (lockstep, so the figures do not depend on the machine's speed):

- hand guidance: constant pushes on link 7 (6 N for 1.5 s along W y, 15 N for 1 s along -W x and +W z),
  no job. Per push: the time until the agents hand the pushed axis to AC (w2 >= 0.9), the tool's speed
  along the push over eq. 17's F / C_d (settled, and at the push's end), and the distance travelled
  over F T / C_d (target: >= 0.6 for the 6 N push);
- force control: ``a3cqp eval polishing`` trials, the contact-force RMS error in contact at
  f_d = 20 N (target: <= 2 N) and the peak contact force.

    .venv/bin/python benchmarks/blend.py [--polish-trials 2]
"""

from __future__ import annotations

import argparse
import csv
import math
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import yaml
from _common import REPO, report, router_process, start_service, stop_services

from services.common.bus import Bus
from services.common.config import load_config
from services.common.keys import AXES
from services.operator.push_response import Push, PushRecorder, scenario_segments

PUSHES = [Push(axis=1, force=6.0, start_s=1.0, duration_s=1.5),
          Push(axis=0, force=-15.0, start_s=5.5, duration_s=1.0),
          Push(axis=2, force=15.0, start_s=9.5, duration_s=1.0)]
END_S = 11.0


def guidance(workdir: Path) -> list:
    scenario = workdir / "pushes.yaml"
    scenario.write_text(yaml.safe_dump(scenario_segments(PUSHES)))
    with router_process() as endpoint:
        cfg = load_config(overrides={"bus": {"router_endpoint": endpoint}})
        procs = []
        with Bus("bench-blend", cfg, health=False) as bus:
            rec = PushRecorder(bus, END_S)
            alive, ready = set(), threading.Event()
            names = {"controller"} | {f"agent-{a}" for a in AXES}

            def on_alive(name, up):
                (alive.add if up else alive.discard)(name)
                if names <= alive:
                    ready.set()

            bus.watch_alive(on_alive)
            try:
                procs = [start_service(["controller"], endpoint)]
                procs += [start_service(["agent", "--axis", a], endpoint) for a in AXES]
                procs.append(start_service(["operator", str(scenario)], endpoint))
                if not ready.wait(180):
                    raise RuntimeError(f"services did not come up: {sorted(names - alive)}")
                procs.append(start_service(["sim", "--scene", "empty"], endpoint))
                if not rec.done.wait(600):
                    last = rec.times[-1] if rec.times else None
                    raise RuntimeError(f"the stack stopped at sim time {last}")
            finally:
                stop_services(procs)
        return rec.figures(cfg, PUSHES)


def polishing(trials: int, workdir: Path) -> list[dict]:
    out = workdir / "polishing"
    subprocess.run([sys.executable, "-m", "services.cli", "--log-level", "WARNING", "eval", "polishing",
                    "--trials", str(trials), "--seed", "0", "--out", str(out), "--no-progress"],
                   cwd=REPO, check=True, timeout=3600)
    with open(out / "trials.csv") as f:
        return list(csv.DictReader(f))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--polish-trials", type=int, default=2)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        pushes = guidance(Path(tmp))
        rows = polishing(args.polish_trials, Path(tmp)) if args.polish_trials else []
    figures = {}

    def rounded(v: float):
        return None if math.isnan(v) else round(v, 3)  # JSON has no NaN: no window after a switch -> null

    for fig in pushes:
        name = f"push_{abs(fig.push.force):g}N_{'xyz'[fig.push.axis]}"
        figures[f"{name}_switch_s"] = rounded(fig.switch_s)
        figures[f"{name}_speed_ratio_min"] = rounded(fig.speed_ratio_min)  # from the switch to the end
        figures[f"{name}_speed_ratio_end"] = rounded(fig.end_speed_ratio)
        figures[f"{name}_displacement_ratio"] = rounded(fig.displacement_ratio)
    figures["push_displacement_ratio"] = figures["push_6N_y_displacement_ratio"]
    if rows:
        rms = [float(r["force_rms_error_n"]) for r in rows]
        figures["force_rms_error_n"] = round(max(rms), 3)
        figures["force_rms_error_n_per_trial"] = [round(v, 3) for v in rms]
        figures["peak_contact_force_n"] = round(max(float(r["peak_contact_force_n"]) for r in rows), 1)
    report(figures)


if __name__ == "__main__":
    main()

"""Tables and figures of an evaluation campaign: Table VI, the Fig. 6 box plot, a Fig. 7 trial."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

PHASE_COLOURS = {1: "tab:blue", 2: "tab:green", 3: "tab:red"}  # IK blue, AC green, FC red
CSV_FIELDS = ("trial", "seed", "success", "insertions", "disengagements", "insertion_time_s",
              "insertion2_time_s", "translation_misalignment_mm", "rotation_misalignment_deg",
              "translation2_misalignment_mm", "rotation2_misalignment_deg", "hole_dx_mm", "hole_dy_mm",
              "hole_tilt_deg", "approach_tolerance_mm", "approach_error_mm", "approach_tilt_deg",
              "disengage_time_s", "operator_effort_n", "peak_contact_force_n", "peak_contact_force_10ms_n",
              "peak_contact_force_10ms_phase", "over_collision_threshold", "power_violations",
              "joint_speed_share_max", "fc_force_error_pct",
              "reason")
PAPER = {"attempts": 26, "success_rate": 0.89, "insertion": "8.21 ± 0.24", "rotation": "3.66 ± 0.45",
         "translation": "12.30 ± 4.24"}


POLISH_FIELDS = ("trial", "seed", "success", "force_rms_error_n", "time_in_contact", "relocations",
                 "operator_effort_n", "peak_contact_force_n", "peak_contact_force_10ms_n",
                 "peak_contact_force_10ms_phase", "over_collision_threshold", "power_violations",
                 "joint_speed_share_max", "reason")


TEXT_FIELDS = ("reason", "peak_contact_force_10ms_phase")
INT_FIELDS = ("trial", "seed", "success", "insertions", "disengagements", "relocations", "power_violations",
              "over_collision_threshold")


def write_csv(rows: list[dict], path: Path, fields: tuple = CSV_FIELDS) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)


def append_csv(row: dict, path: Path, fields: tuple = CSV_FIELDS) -> None:
    """One more row at the end of a file :func:`write_csv` began."""
    with open(path, "a", newline="") as f:
        csv.DictWriter(f, fieldnames=fields, extrasaction="ignore").writerow(row)


def read_csv(path: Path) -> list[dict]:
    """Rows of a ``trials.csv`` with their numbers typed back (``[]`` when there is no file). Rows
    read back have no time series: the figures need a trial run in this process."""
    if not Path(path).exists():
        return []
    rows = []
    for raw in csv.DictReader(open(path, newline="")):
        row = {"_series": [], "_truth": []}
        for key, value in raw.items():
            if key in TEXT_FIELDS:
                row[key] = value
            elif key in INT_FIELDS:
                row[key] = int(value) if value != "" else 0
            else:
                row[key] = float(value) if value != "" else math.nan
        rows.append(row)
    return rows


def _mean_sd(values) -> str:
    values = [v for v in values if not math.isnan(v)]
    if not values:
        return "–"
    return f"{np.mean(values):.2f} ± {np.std(values, ddof=1) if len(values) > 1 else 0.0:.2f}"


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a success rate (95 % for z = 1.96)."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def _insertion_times(rows: list[dict]) -> list[float]:
    """Every successful insertion's time (first sensed contact to the success depth)."""
    times = [r.get(k, math.nan) for r in rows for k in ("insertion_time_s", "insertion2_time_s")]
    return [t for t in times if not math.isnan(t)]


def _finite_mean(values) -> float:
    values = [v for v in values if not math.isnan(v)]
    return float(np.mean(values)) if values else math.nan


def trials_over_collision_threshold(rows: list[dict], threshold: float | None = None) -> int:
    """How many trials' 10 ms contact-force peak exceeded the real arm's collision threshold
    (``over_collision_threshold``, :func:`evaluation.campaign.contact_peaks`); a row without the
    column (a ``trials.csv`` from before it) is judged on its ``peak_contact_force_10ms_n`` against
    ``threshold`` when one is given."""
    count = 0
    for r in rows:
        over = r.get("over_collision_threshold")
        if over is None and threshold is not None:
            over = r.get("peak_contact_force_10ms_n", 0.0) > threshold
        count += int(bool(over))
    return count


def _threshold_note(rows: list[dict], threshold: float | None) -> str:
    """``N of M trials above the 60 N collision threshold`` for the tables."""
    limit = f" {threshold:g} N" if threshold is not None else ""
    return (f"{trials_over_collision_threshold(rows, threshold)} of {len(rows)} trials above the "
            f"real arm's{limit} collision threshold")


def summary(rows: list[dict], threshold: float | None = None) -> dict:
    """The campaign's figures; with ``threshold`` (:func:`evaluation.campaign.collision_threshold`)
    also ``collision_threshold_n`` beside ``trials_over_collision_threshold``."""
    ok = [r for r in rows if r["success"]]
    times = _insertion_times(rows)
    low, high = wilson(len(ok), len(rows))
    return {
        "attempts": len(rows), "successes": len(ok),
        "success_rate": len(ok) / len(rows) if rows else 0.0,
        "success_rate_low": low, "success_rate_high": high,
        "insertions": int(sum(r.get("insertions", 0) for r in rows)),
        # an insertion that timed out was begun too: the paper's 23/26 counts insertions
        "insertion_attempts": int(sum(r.get("insertions", 0) + (r.get("reason") == "insertion timeout")
                                      for r in rows)),
        "disengagements": int(sum(r.get("disengagements", 0) for r in rows)),
        "median_insertion_s": float(np.median(times)) if times else float("nan"),
        "disengage": _mean_sd([r.get("disengage_time_s", math.nan) for r in rows]),
        "insertion": _mean_sd(times),
        "translation": _mean_sd([r["translation_misalignment_mm"] for r in rows]),
        "rotation": _mean_sd([r["rotation_misalignment_deg"] for r in rows]),
        "max_translation_mm": float(np.nanmax([r["translation_misalignment_mm"] for r in rows] or [0])),
        "operator_effort_n": _finite_mean([r["operator_effort_n"] for r in rows]),
        "operator_effort": _mean_sd([r["operator_effort_n"] for r in rows]),
        "peak_contact_force_n": float(np.max([r["peak_contact_force_n"] for r in rows])) if rows else 0.0,
        "peak_contact_force_10ms_n": max((r["peak_contact_force_10ms_n"] for r in rows), default=0.0),
        "trials_over_collision_threshold": trials_over_collision_threshold(rows, threshold),
        **({"collision_threshold_n": float(threshold)} if threshold is not None else {}),
        "power_violations": int(sum(r["power_violations"] for r in rows)),
        "joint_speed_share_max": max((r.get("joint_speed_share_max", 0.0) for r in rows), default=0.0),
        "fc_force_error_pct": _nanmedian([r.get("fc_force_error_pct", math.nan) for r in rows]),
    }


def _nanmedian(values) -> float:
    values = [v for v in values if not math.isnan(v)]
    return float(np.median(values)) if values else math.nan


def table_vi(rows: list[dict], cfg, controller: str) -> str:
    from evaluation.campaign import collision_threshold

    threshold = collision_threshold(cfg)
    s = summary(rows, threshold)
    ev = cfg.job.eval
    conditions = ev.conditions
    peg, hole = cfg.robot.peg_diameter * 1e3, cfg.sim.peg.hole_diameter * 1e3
    if conditions == "paper":
        from evaluation.campaign import TILT_STRATA

        clamp, taught = cfg.sim.peg, cfg.job.peg
        ours = (f"the hole clamped up to {clamp.position_error * 1e3:.1f} mm off and tilted "
                f"by a seeded {clamp.tilt_deg} ± {clamp.tilt_sd_deg}° (normal, stratified by blocks of "
                f"{TILT_STRATA} trials) from the nominal pose the "
                f"job knows; the taught approach {taught.approach_error_mm} ± "
                f"{taught.approach_error_sd_mm} mm off; "
                f"{cfg.job.peg.insertions} insertions per trial, the operator service pulling the peg "
                "out by hand after each (simulation, seeded)")
    else:
        ours = ("the job told the hole's true pose (offset up to "
                f"{ev.max_offset * 1e3:.0f} mm, tilt up to {ev.max_tilt_deg}°), approach errors up to "
                f"{ev.max_approach_error * 1e3:.0f} mm / {ev.max_approach_tilt_deg}° (simulation, seeded)")
    rate = (f"{100 * s['success_rate']:.1f} % ({100 * s['success_rate_low']:.0f}–"
            f"{100 * s['success_rate_high']:.0f} %)")
    low, high = wilson(round(PAPER["success_rate"] * PAPER["attempts"]), PAPER["attempts"])
    ins_low, ins_high = wilson(s["insertions"], s["insertion_attempts"])
    per_insertion = (f"{100 * s['insertions'] / max(1, s['insertion_attempts']):.1f} %, Wilson 95 % "
                     f"{100 * ins_low:.0f}–{100 * ins_high:.0f} %")
    return "\n".join([
        f"# Peg-in-hole results ({controller}) — Table VI layout",
        "",
        "| | Trials | Successes | Success rate (Wilson 95 %) | Insertion time [s] "
        "| Rotation misalignment [°] | Translation misalignment [mm] | Peg Ø [mm] | Hole Ø [mm] |",
        "|---|---|---|---|---|---|---|---|---|",
        f"| this project | {s['attempts']} | {s['successes']} | {rate} | {s['insertion']} "
        f"| {s['rotation']} | {s['translation']} | {peg:.1f} | {hole:.1f} |",
        f"| paper | {PAPER['attempts']} insertions | 23 | 89 % ({100 * low:.0f}–{100 * high:.0f} %) "
        f"| {PAPER['insertion']} | {PAPER['rotation']} | {PAPER['translation']} | 20.0 | 20.5 |",
        "",
        "| Conditions | |",
        "|---|---|",
        f"| this project | {ours} |",
        "| paper | a real Panda, the hole clamped in a vise at a known position; lenient approach "
        "tolerances leave the peg on the rim; three insertions, the operator disengaging two |",
        "",
        "What is timed: each insertion from the first sensed contact (|f_env| along the tool axis "
        f"> {cfg.job.contact_force:g} N) to the tip {cfg.job.peg.success_depth * 1e3:.0f} mm below "
        "the mouth; the misalignments are the simulator's, at the first touch-down of each trial. "
        f"A trial succeeds when all its insertions do. Per insertion, as the paper counts: "
        f"{s['insertions']} of {s['insertion_attempts']} ({per_insertion}); {s['disengagements']} "
        "disengagements by the operator's hand.",
        "",
        f"Median insertion time {s['median_insertion_s']:.2f} s; largest touch-down translation "
        f"misalignment {s['max_translation_mm']:.1f} mm. Operator effort while disengaging "
        f"(mean |f_ope|) {s['operator_effort']} N; time to disengage {s['disengage']} s.",
        "",
        f"Peak contact force {s['peak_contact_force_n']:.1f} N at 1 kHz, "
        f"{s['peak_contact_force_10ms_n']:.1f} N over 10 ms ({_threshold_note(rows, threshold)}, "
        "franka.upper_force_thresholds, on the 10 ms peak); FC's force error in steady contact "
        f"(median over trials) {s['fc_force_error_pct']:.1f} % of f_d; joints at most "
        f"{100 * s['joint_speed_share_max']:.0f} % of their speed limits.",
        "",
    ])


def polishing_table(rows: list[dict], controller: str, threshold: float | None = None) -> str:
    """The polishing campaign's table; ``threshold``: the real arm's collision threshold [N]
    (:func:`evaluation.campaign.collision_threshold`), for the trials over it."""
    ok = [r for r in rows if r["success"]]
    limit = f"{threshold:g} N " if threshold is not None else ""
    return "\n".join([
        f"# Polishing results ({controller})",
        "",
        "| Trials | Completed | Force RMS error in contact [N] | Time in contact | Relocations followed "
        "| Operator effort guided, mean ‖f_ope‖ [N] | Peak contact force, 1 kHz / 10 ms mean [N] "
        f"| Trials over the {limit}collision threshold (10 ms peak) |",
        "|---|---|---|---|---|---|---|---|",
        f"| {len(rows)} | {len(ok)} | {_mean_sd([r['force_rms_error_n'] for r in rows])} "
        f"| {_mean_sd([r['time_in_contact'] for r in rows])} | {sum(r['relocations'] for r in rows)} "
        f"| {_mean_sd([r['operator_effort_n'] for r in rows])} "
        f"| {max((r['peak_contact_force_n'] for r in rows), default=0.0):.1f} "
        f"/ {max((r['peak_contact_force_10ms_n'] for r in rows), default=0.0):.1f} "
        f"| {trials_over_collision_threshold(rows, threshold)} |",
        "",
    ])


def _over_header(threshold: float | None) -> str:
    limit = f"{threshold:g} N " if threshold is not None else ""
    return f"trials over the {limit}collision threshold (10 ms)"


def polishing_comparison(results: dict[str, list[dict]], threshold: float | None = None) -> str:
    lines = ["# Controllers compared on the same polishing trials", "",
             "| controller | completed | force RMS error in contact [N] | time in contact | relocations "
             "followed | operator effort guided [N] | peak contact force, 1 kHz / 10 ms mean [N] "
             f"| {_over_header(threshold)} | joints' speed, of the limit | stability-power violations |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, rows in results.items():
        ok = sum(r["success"] for r in rows)
        lines.append(
            f"| {name} | {ok}/{len(rows)} | {_mean_sd([r['force_rms_error_n'] for r in rows])} "
            f"| {_mean_sd([r['time_in_contact'] for r in rows])} | {sum(r['relocations'] for r in rows)} "
            f"| {_mean_sd([r['operator_effort_n'] for r in rows])} "
            f"| {max(r['peak_contact_force_n'] for r in rows):.1f} / "
            f"{max(r['peak_contact_force_10ms_n'] for r in rows):.1f} "
            f"| {trials_over_collision_threshold(rows, threshold)} "
            f"| {100 * max(r['joint_speed_share_max'] for r in rows):.0f} % "
            f"| {sum(r['power_violations'] for r in rows)} |")
    return "\n".join(lines) + "\n"


def comparison(results: dict[str, list[dict]], threshold: float | None = None) -> str:
    lines = ["# Controllers compared on the same trials", "",
             "| controller | success (Wilson 95 %) | median insertion [s] | disengagements "
             "| operator effort disengaging [N] | time to disengage [s] "
             "| peak contact force, 1 kHz / 10 ms mean [N] "
             f"| {_over_header(threshold)} | joints' speed, of the limit | stability-power violations |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, rows in results.items():
        s = summary(rows, threshold)
        lines.append(f"| {name} | {s['successes']}/{s['attempts']} ({100 * s['success_rate']:.0f} %, "
                     f"{100 * s['success_rate_low']:.0f}–{100 * s['success_rate_high']:.0f} %) "
                     f"| {s['median_insertion_s']:.2f} | {s['disengagements']} | {s['operator_effort']} "
                     f"| {s['disengage']} "
                     f"| {s['peak_contact_force_n']:.1f} / {s['peak_contact_force_10ms_n']:.1f} "
                     f"| {s['trials_over_collision_threshold']} "
                     f"| {100 * s['joint_speed_share_max']:.0f} % | {s['power_violations']} |")
    return "\n".join(lines) + "\n"


def fig6(rows: list[dict], path: Path) -> None:
    """Touch-down misalignment, successes vs failures (the paper's Fig. 6)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(8, 3.5))
    for ax, key, unit in ((axes[0], "translation_misalignment_mm", "mm"),
                          (axes[1], "rotation_misalignment_deg", "°")):
        groups = [[r[key] for r in rows if r["success"] == s and not math.isnan(r[key])] for s in (1, 0)]
        ax.boxplot([g or [np.nan] for g in groups],
                   tick_labels=[f"{name} ({len(g)})"
                                for name, g in zip(("success", "failure"), groups, strict=True)])
        for position, g in enumerate(groups, start=1):
            if not g:  # an empty group draws nothing: say so
                ax.text(position, 0.5, "none", transform=ax.get_xaxis_transform(), ha="center", color="0.4")
        ax.set_title(key.replace("_", " ").replace(" mm", "").replace(" deg", ""))
        ax.set_ylabel(unit)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig7(row: dict, path: Path, axis: int = 2) -> None:
    """One trial along one local axis: weights, f_d, agent state, misalignment, phase patches."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = row["_series"]
    if not series:
        return
    t = np.array([s[1] for s in series])
    t = t - t[0]
    w = np.array([s[2].reshape(6, 3)[axis] for s in series])
    fd = np.array([s[3][axis] for s in series])
    e = np.array([s[4][axis] for s in series])
    fe = np.array([s[5][axis] for s in series])
    fo = np.array([s[6][axis] for s in series])
    fig, axes = plt.subplots(5, 1, figsize=(9, 10), sharex=True)
    axes[0].stackplot(t, w.T, labels=["w1 IK", "w2 AC", "w3 FC"],
                      colors=["tab:blue", "tab:green", "tab:red"], alpha=0.8)
    axes[0].set_ylabel("weights")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[1].plot(t, fd, color="tab:red")
    axes[1].set_ylabel("f_d [N]")
    axes[2].plot(t, e * 1e3)
    axes[2].set_ylabel("e_x [mm]")
    axes[3].plot(t, fe, label="f_env")
    axes[3].plot(t, fo, label="f_ope")
    axes[3].set_ylabel("force [N]")
    axes[3].legend(fontsize=8)
    truth = row["_truth"]
    polishing = "force_rms_error_n" in row
    if truth:
        tt = np.array([m.stamp.sim_time for m in truth]) - series[0][1]
        if polishing:
            axes[4].plot(tt, [m.tip_height_m * 1e3 for m in truth], label="tool above the plate [mm]")
        else:
            axes[4].plot(tt, [m.translation_misalignment_mm for m in truth], label="translation [mm]")
            axes[4].plot(tt, [m.rotation_misalignment_deg for m in truth], label="rotation [°]")
        axes[4].legend(fontsize=8)
    axes[4].set_ylabel("tool height" if polishing else "misalignment")
    axes[4].set_xlabel("time [s]")
    dominant = np.argmax(w, axis=1) + 1
    for ax in axes[1:]:
        start = 0
        for i in range(1, len(t) + 1):
            if i == len(t) or dominant[i] != dominant[start]:
                ax.axvspan(t[start], t[min(i, len(t) - 1)], color=PHASE_COLOURS[dominant[start]],
                           alpha=0.08, lw=0)
                start = i
    names = ["x", "y", "z", "rx", "ry", "rz"]
    axes[0].set_title(f"trial {row['trial']} (seed {row['seed']}), local axis {names[axis]}: "
                      f"{'success' if row['success'] else 'failure'}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def fig8(row: dict, path: Path) -> None:
    """A polishing trial like the paper's Fig. 8: the weights and f_d of the tool axis z and of x, the
    contact and operator forces, and the tool's path on the plate (top view) with its relocations."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = row["_series"]
    t = np.array([s[1] for s in series]) - series[0][1]
    w = np.array([np.asarray(s[2]).reshape(6, 3) for s in series])
    phase = [s[7] for s in series]
    fig = plt.figure(figsize=(13, 9))
    grid = fig.add_gridspec(4, 2, width_ratios=(2.2, 1))
    axes = [fig.add_subplot(grid[i, 0]) for i in range(4)]
    for ax, axis, name in ((axes[0], 2, "z (tool axis)"), (axes[1], 0, "x")):
        ax.stackplot(t, w[:, axis].T, labels=["w1 IK", "w2 AC", "w3 FC"],
                     colors=["tab:blue", "tab:green", "tab:red"], alpha=0.8)
        ax.set_ylabel(f"weights {name}")
        ax.legend(loc="upper right", fontsize=7)
    axes[2].plot(t, [s[3][2] for s in series], color="tab:red", label="f_d z")
    axes[2].plot(t, [-s[5][2] for s in series], color="k", lw=0.8, label="-f_env z (sensed)")
    axes[2].set_ylabel("force [N]")
    axes[2].legend(fontsize=7)
    axes[3].plot(t, [np.linalg.norm(s[6][:3]) for s in series], color="tab:green", label="|f_ope|")
    axes[3].plot(t, [np.linalg.norm(s[4][:2]) * 1e3 for s in series], color="tab:blue",
                 label="|e_x| x-y [mm]")
    axes[3].set_xlabel("time [s]")
    axes[3].legend(fontsize=7)
    for ax in axes:
        start = 0
        for i in range(1, len(t) + 1):
            if i == len(t) or phase[i] != phase[start]:
                if phase[start] == "guided":
                    ax.axvspan(t[start], t[min(i, len(t) - 1)], color="tab:green", alpha=0.12, lw=0)
                start = i
    top = fig.add_subplot(grid[:, 1])
    truth = row["_truth"]
    xy = np.array([list(m.tip_on_plate_xy) for m in truth if len(m.tip_on_plate_xy) == 2]) * 1e3
    touching = np.array([m.in_contact for m in truth if len(m.tip_on_plate_xy) == 2], dtype=bool)
    if xy.size:
        top.plot(xy[:, 0], xy[:, 1], color="0.7", lw=0.8, label="tool tip")
        top.plot(xy[touching, 0], xy[touching, 1], ".", ms=1.5, color="tab:red", label="on the plate")
    top.set_aspect("equal")
    top.set_xlabel("x on the plate [mm]")
    top.set_ylabel("y on the plate [mm]")
    top.legend(fontsize=7, loc="upper right")
    top.set_title(f"{row['relocations']} relocations")
    axes[0].set_title(f"trial {row['trial']} (seed {row['seed']}): force RMS error "
                      f"{row['force_rms_error_n']} N (operator guiding: green)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)

"""``a3cqp report run.mcap -o out/``: the paper's figures and a summary table from a recording.

For each requested axis, ``out/axis_<a>.png`` in the layout of Figs. 7-8 of Testa et al. (2024):
the three weights of the axis stacked (w1 IK, w2 AC, w3 FC), the desired force f_d (the agent's
action), the agent state (e_x, f_env, f_ope in the local frame), the TCP position against the
target, with the dominant task of the axis as background patches (IK blue, FC red, AC green) and the
job phases marked.  ``out/summary.md`` holds the summary table (duration, phases, successes, late
steps, violations) and the messages per topic.  The time axis is the recording's ``log_time``
(simulation time, continued across resets).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections import Counter, defaultdict
from dataclasses import dataclass, field

from services.common.keys import AXES
from services.recorder.mcapio import ReadResult, RecordingError, iter_records, message_class

TASK_COLOURS = {1: ("IK", "tab:blue"), 3: ("FC", "tab:red"), 2: ("AC", "tab:green")}
MAX_POINTS = 20_000


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", help="MCAP file written by `a3cqp record`")
    parser.add_argument("-o", "--output", default="report", help="output folder (created)")
    parser.add_argument("--axis", action="append", choices=(*AXES, "all"), default=None,
                        help="axis of the figure (repeatable, or 'all'; default: z)")


@dataclass
class Run:
    """What the report needs from a recording, decoded."""

    status: list = field(default_factory=list)         # (t, ControllerStatus)
    events: list = field(default_factory=list)         # (t, JobEvent)
    truth: list = field(default_factory=list)          # (t, Truth)
    health: dict = field(default_factory=dict)         # service -> last Health
    counts: Counter = field(default_factory=Counter)   # topic -> messages
    bytes: Counter = field(default_factory=Counter)
    first_wall: int = 0
    last_wall: int = 0
    truncated: str = ""
    lost: Counter = field(default_factory=Counter)     # topic -> samples the recorder missed


def load_run(path: str) -> Run:
    run, result = Run(), ReadResult()
    for msg in iter_records(path, result):
        run.counts[msg.topic] += 1
        run.bytes[msg.topic] += len(msg.data)
        run.first_wall = run.first_wall or msg.publish_time
        run.last_wall = msg.publish_time
        cls = message_class(msg.topic)
        name = cls.DESCRIPTOR.name if cls is not None else ""
        if name not in ("ControllerStatus", "JobEvent", "Truth", "Health"):
            continue
        try:
            decoded = cls.FromString(msg.data)
        except Exception as exc:  # noqa: BLE001 - protobuf DecodeError
            raise RecordingError(f"{path}: a {name} on {msg.topic} does not decode: {exc}") from None
        t = msg.log_time / 1e9
        if name == "ControllerStatus":
            run.status.append((t, decoded))
        elif name == "JobEvent":
            run.events.append((t, decoded))
        elif name == "Truth":
            run.truth.append((t, decoded))
        else:
            run.health[decoded.service or msg.topic.rsplit("/", 1)[-1]] = decoded
    if result.truncated:
        run.truncated = result.reason
    for gap in result.gaps:
        run.lost[gap.topic] += gap.count
    if not run.counts:
        raise RecordingError(f"{path}: the recording holds no message")
    return run


def _runs(values) -> list[tuple[int, int, object]]:
    """(start, end, value) of the runs of equal consecutive values."""
    out, start = [], 0
    for i in range(1, len(values) + 1):
        if i == len(values) or values[i] != values[start]:
            out.append((start, i, values[start]))
            start = i
    return out


def phase_durations(run: Run) -> list[tuple[str, float]]:
    """Time spent in each job phase (as the controller tracked it), in order of first appearance."""
    if len(run.status) < 2:
        return []
    dt = (run.status[-1][0] - run.status[0][0]) / (len(run.status) - 1)
    spent: dict[str, float] = defaultdict(float)
    for _, st in run.status:
        spent[st.phase or "(none)"] += dt
    return list(spent.items())


def summary_markdown(run: Run, path: str) -> str:
    kinds = Counter(ev.kind for _, ev in run.events)
    from a3cqp.v1 import job_pb2

    successes, failures = kinds.get(job_pb2.JobEvent.SUCCESS, 0), kinds.get(job_pb2.JobEvent.FAILURE, 0)
    sim_span = run.status[-1][0] - run.status[0][0] if run.status else 0.0
    last = run.status[-1][1] if run.status else None
    episodes = len({st.episode for _, st in run.status})
    late = sum(h.late for h in run.health.values())
    rejected = sum(h.rejected for h in run.health.values())
    dropped = sum(v for h in run.health.values() for k, v in h.counters.items() if k.startswith("dropped/"))
    safe = sum(1 for _, st in run.status if st.safe_weights)
    phases = ", ".join(f"{p} {d:.2f} s" for p, d in phase_durations(run)) or "-"
    insertion = [f"{ev.duration_s:.2f}" for _, ev in run.events if ev.kind == job_pb2.JobEvent.SUCCESS]
    rows = [
        ("recording", os.path.basename(path) + (" (truncated)" if run.truncated else "")),
        ("duration (wall clock)", f"{(run.last_wall - run.first_wall) / 1e9:.2f} s"),
        ("duration (simulation)", f"{sim_span:.3f} s, {len(run.status)} controller statuses, "
                                  f"{episodes} episode(s)"),
        ("phases", phases),
        ("successes", f"{successes}" + (f" (durations {', '.join(insertion)} s)" if insertion else "")),
        ("failures", str(failures)),
        ("late steps (health)", str(late)),
        ("power violations (f_ctc^T xdot > 0)", str(last.power_violations if last else 0)),
        ("QP fallbacks", str(last.fallbacks if last else 0)),
        ("statuses on safe weights", str(safe)),
        ("rejected samples (health)", str(rejected)),
        ("recorder drops (health)", str(dropped)),
        ("samples lost (gaps in the publishers' sequence numbers)",
         f"{sum(run.lost.values())} on {len(run.lost)} channel(s)" if run.lost else "nothing lost"),
    ]
    if run.truth:
        tr = run.truth[-1][1]
        rows.append(("final misalignment", f"{tr.translation_misalignment_mm:.2f} mm, "
                                           f"{tr.rotation_misalignment_deg:.2f} deg"))
    lines = [f"# Run report: {os.path.basename(path)}", "", "| quantity | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in rows]
    if run.events:
        lines += ["", "## Job events", "", "| sim time [s] | kind | phase | reason |", "|---|---|---|---|"]
        lines += [f"| {t:.3f} | {job_pb2.JobEvent.Kind.Name(ev.kind)} | {ev.phase} | {ev.reason} |"
                  for t, ev in run.events]
    lines += ["", "## Messages per topic", "", "| topic | messages | bytes |", "|---|---:|---:|"]
    lines += [f"| `{k}` | {n} | {run.bytes[k]} |" for k, n in sorted(run.counts.items())]
    if run.truncated:
        lines += ["", f"Warning: {run.truncated}"]
    return "\n".join(lines) + "\n"


def axis_figure(run: Run, axis: str, out_path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.patches import Patch

    i = AXES.index(axis)
    step = max(1, len(run.status) // MAX_POINTS)
    rows = run.status[::step]
    t = np.array([tt for tt, _ in rows])

    def col(getter):
        return np.array([getter(st) for _, st in rows], dtype=float)

    w = np.array([list(st.weights_local[3 * i:3 * i + 3]) or [np.nan] * 3 for _, st in rows], dtype=float)
    dominant = np.array([st.dominant_task[i] if len(st.dominant_task) > i else 0 for _, st in rows])
    get = lambda field, k=i: (lambda st: getattr(st, field)[k] if len(getattr(st, field)) > k else np.nan)  # noqa: E731
    unit_f = "N" if i < 3 else "N m"
    unit_e = "m" if i < 3 else "rad"
    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True, constrained_layout=True)
    ax_w, ax_f, ax_s, ax_x = axes
    if len(t):
        ax_w.stackplot(t, np.nan_to_num(w.T), labels=("w1 (IK)", "w2 (AC)", "w3 (FC)"),
                       colors=("#6baed6", "#74c476", "#fb6a4a"), alpha=0.9)
        ax_f.plot(t, col(get("f_d")), color="k", label="f_d (action)")
        ax_s.plot(t, col(get("f_env_local")), label=f"f_env [{unit_f}]")
        ax_s.plot(t, col(get("f_ope_local")), label=f"f_ope [{unit_f}]")
        ax_e = ax_s.twinx()
        ax_e.plot(t, col(get("e_x_local")), color="tab:purple", ls="--", label=f"e_x [{unit_e}]")
        ax_e.set_ylabel(f"e_x [{unit_e}]")
        ax_e.legend(loc="upper right", fontsize=8)
        if i < 3:
            ax_x.plot(t, col(lambda st: st.pose.position[i] if len(st.pose.position) > i else np.nan),
                      label="TCP position")
            ax_x.plot(t, col(lambda st: st.target.position[i] if len(st.target.position) > i else np.nan),
                      ls="--", label="target x_d")
            ax_x.set_ylabel(f"{axis} (world) [m]")
        else:
            ax_x.plot(t, col(get("e_x_local")), label="orientation error")
            ax_x.set_ylabel(f"e_{axis} [rad]")
        if run.truth:
            ax_m = ax_x.twinx()
            ax_m.plot([tt for tt, _ in run.truth], [tr.translation_misalignment_mm for _, tr in run.truth],
                      color="tab:gray", lw=0.8, label="misalignment [mm]")
            ax_m.set_ylabel("misalignment [mm]")
    for ax in axes:
        for code, (_, colour) in TASK_COLOURS.items():
            if len(t):
                ax.fill_between(t, 0, 1, where=dominant == code, color=colour, alpha=0.12, step="post",
                                transform=ax.get_xaxis_transform(), linewidth=0)
        for tt, ev in run.events:
            if ev.kind == 1:  # PHASE
                ax.axvline(tt, color="0.4", lw=0.6, ls=":")
    for tt, ev in run.events:
        if ev.kind == 1:
            ax_w.text(tt, 1.02, ev.phase, fontsize=7, rotation=30, va="bottom",
                      transform=ax_w.get_xaxis_transform())
    ax_w.set_ylabel("weights")
    ax_w.set_ylim(0, max(1.0, float(np.nanmax(w.sum(axis=1))) if len(t) else 1.0))
    ax_f.set_ylabel(f"f_d [{unit_f}]")
    ax_s.set_ylabel(f"agent state [{unit_f}]")
    ax_x.set_xlabel("simulation time [s]")
    patches = [Patch(color=c, alpha=0.3, label=f"{n} dominant") for n, c in TASK_COLOURS.values()]
    ax_w.legend(handles=ax_w.get_legend_handles_labels()[0] + patches, loc="upper left", fontsize=8, ncol=2)
    for ax in (ax_f, ax_s, ax_x):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper left", fontsize=8)
    fig.suptitle(f"A3CQP, axis {axis}: weights, action, agent state, tracking", y=1.02)
    fig.savefig(out_path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def write_report(path: str, out_dir: str, axes: list[str]) -> list[str]:
    """Write the figures and the summary; the paths written."""
    run = load_run(path)
    if run.truncated:
        print(f"a3cqp report: warning: {run.truncated}", file=sys.stderr, flush=True)
    os.makedirs(out_dir, exist_ok=True)
    written = []
    if run.status:
        for axis in axes:
            fig_path = os.path.join(out_dir, f"axis_{axis}.png")
            axis_figure(run, axis, fig_path)
            written.append(fig_path)
    else:
        print(f"a3cqp report: warning: {path} has no controller/status: no figure", file=sys.stderr)
    md = os.path.join(out_dir, "summary.md")
    text = summary_markdown(run, path)
    if written:
        text += "\n## Figures\n\n" + "".join(f"![{os.path.basename(p)}]({os.path.basename(p)})\n"
                                             for p in written)
    with open(md, "w") as f:
        f.write(text)
    written.append(md)
    return written


def main(args) -> int:
    axes = args.axis or ["z"]
    axes = list(AXES) if "all" in axes else list(dict.fromkeys(axes))
    try:
        written = write_report(args.input, args.output, axes)
    except RecordingError as exc:
        print(f"a3cqp report: {exc}", file=sys.stderr)
        return 2
    for p in written:
        print(f"a3cqp report: wrote {p}")
    return 0

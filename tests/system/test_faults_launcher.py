"""Fault injection on the stack as ``a3cqp up`` runs it: a representative subset of
``benchmarks/faults.py`` (which kills every service on both jobs and prints the table): each
service kind killed once, all on one peg-in-hole stack (its bring-up is most of the time).

Per fault: the liveliness token goes at once, the launcher restarts the service
(``restart: on-failure``) and it rejoins (healthy: its token back; how fast, against the 2 s
target and the service's own cold start, is the benchmark's figure: on a shared 2-core machine
under a lockstep run it is CPU-bound), its work reaches the system again, the joints stay within
position, speed and torque limits, the tool tip under
``robot.tcp_speed_max``, the weights ramp smoothly to the safe ones while agents are away, and
the job goes on or fails with a reason.  Without the controller the lockstep sim brakes at once
(the realtime 10 ms case: ``test_faults.py``); without the router everyone is reachable through
it again once it is back, and no state was lost meanwhile.
"""

from __future__ import annotations

from pathlib import Path

from fault_harness import LauncherStack, markdown_table, recording_gap, run_fault

from services.launcher.compose import load_compose


def nice_of(pid: int) -> int:
    """The nice value of a process (field 19 of /proc/<pid>/stat)."""
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[16])


# A killed process's token goes when its link closes: 20-265 ms measured for the seven faults with a
# CPU-bound process beside the stack on the shared 2-core machine. 2 s holds under that load, and a
# token that went only when its link's lease ran out (Zenoh's 10 s) fails it.
DETECT_LIMIT_S = 2.0


def check(res) -> None:
    where = f"{res.name}: {res.summary()}"
    assert res.detect_s is not None and res.detect_s < DETECT_LIMIT_S, where
    assert res.rejoin_s is not None, where  # how fast (target 2 s): benchmarks/faults.py
    assert res.recover_s is not None, where
    assert res.worst.respected(), where
    assert res.job_after.startswith("resumed") or (res.job_after.startswith("failed: ")
                                                   and "no reason" not in res.job_after), where


def test_peg_in_hole_survives_a_kill_of_each_service_kind(tmp_path):
    """One stack, seven faults: an agent in the middle of an insertion, then at once after each
    recovery the operator, the job, the recorder, the dashboard, the router and the controller
    (all six agents at once: test_faults.py; every service on both jobs: benchmarks/faults.py)."""
    faults = ["agent", "operator", "job", "recorder", "dashboard", "router", "controller"]
    with LauncherStack(tmp_path, "peg-in-hole") as stack:
        stack.start()
        # The launcher applies compose.yaml's cpu_shares: what is not the 1 kHz loop yields to it.
        shares = {spec.name: spec.nice for spec in load_compose(profiles=("record",))}
        nice = {name: nice_of(pid) for name, pid in stack.pids().items()}
        assert nice == {name: shares.get(name, 0) for name in nice} and nice["dashboard"] > 0, nice
        results = []
        for i, fault in enumerate(faults):
            results.append(run_fault(stack, fault, in_phase=i == 0))
            print(f"{results[-1].name}: {results[-1].summary()}", flush=True)
    recording_gap(stack, results)
    print(markdown_table(results))
    for res in results:
        check(res)
    by = {r.fault: r for r in results}
    assert by["agent"].in_phase, "the agent was not killed during an insertion"
    # 1: the first step without a command is braked. The count starts at the last command the probe saw,
    # and the killed controller's final sample can die with its process before the probe receives it: 2.
    assert by["controller"].brake_steps in (1, 2), "lockstep: the sim must brake the first commandless step"
    assert by["router"].lost == "0 sim states", by["router"].lost
    assert by["recorder"].lost.endswith("not recorded"), by["recorder"].lost  # both files read back

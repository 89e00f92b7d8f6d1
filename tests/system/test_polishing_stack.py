"""A polishing cycle on the whole stack, with the operator relocating the tool mid-way."""

import threading

from stack_helpers import start_stack

from a3cqp.v1 import control_pb2, job_pb2, state_pb2
from services.common.bus import Bus


def test_polishing_with_an_operator_relocation(stack_cfg, router, services):
    events, truth, status = [], [], []
    done = threading.Event()
    with Bus("test-probe", stack_cfg, health=False) as bus:
        def on_event(msg, _key):
            events.append(msg)
            if msg.kind == job_pb2.JobEvent.FAILURE or (msg.kind == job_pb2.JobEvent.PHASE
                                                        and msg.phase == "done"):
                done.set()

        bus.subscribe(bus.keys.job_event, job_pb2.JobEvent, on_event)
        bus.subscribe(bus.keys.truth("polishing"), state_pb2.Truth, lambda m, _k: truth.append(m))
        bus.subscribe(bus.keys.controller_status, control_pb2.ControllerStatus,
                      lambda m, _k: m.stamp.step % 50 == 0 and status.append(m))
        # The operator grabs the tool 3 s in (polishing has begun) and moves it 6 cm along y.
        start_stack(services, router, ["polishing", "--cycles", "1"], "polishing",
                    extra=(["operator", "relocate"],))
        assert done.wait(300), [e.phase for e in events]
    phases = [e.phase for e in events if e.kind == job_pb2.JobEvent.PHASE]
    assert phases[:3] == ["approach", "contact", "polish"], phases
    assert "guided" in phases and "hold" in phases, f"the operator's push was not followed: {phases}"
    after = phases[phases.index("hold"):]
    assert after[:3] == ["hold", "contact", "polish"] and phases[-1] == "done", phases
    assert any(e.kind == job_pb2.JobEvent.SUCCESS for e in events)
    assert sum(t.in_contact for t in truth) > len(truth) // 3, "the tool was hardly ever on the plate"
    # Admittance while guided: the agents moved weight to AC along the push (local y ~ -W y).
    assert max(max(m.weights_local[4], m.weights_local[1]) for m in status) > 0.5

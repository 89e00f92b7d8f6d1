"""Bad input on every key the job subscribes to (``controller/status``, ``job/control``,
``robot/fault``),
in process: the node's real handlers on an isolated bus.  Every sample is received or rejected (and
counted in health) and the job answers the next good status with a finite target and a unit
quaternion; every failure it reports says why."""

from __future__ import annotations

import numpy as np
import pytest
from bad_input import Capture, inject_accounted, isolated_bus
from hypothesis import given, settings
from hypothesis import strategies as st

from a3cqp.v1 import control_pb2, job_pb2, robot_pb2
from services.common.config import load_config
from services.job.node import JOBS, JobNode

HOME = [0.307, 0.0, 0.457]


class Job:
    def __init__(self, cfg, name):
        self.cfg = cfg
        self.bus = isolated_bus(cfg, "job")
        self.node = JobNode(cfg, self.bus, name)
        self.targets, self.events = Capture(), Capture()
        self.node.pub_target, self.node.pub_event = self.targets, self.events
        self.k = 0

    def status(self, step=None):
        msg = control_pb2.ControllerStatus(f_ope_local=[0.0] * 6, f_env_local=[0.0] * 6, episode=1)
        msg.stamp.step = self.k + 10 if step is None else step
        msg.stamp.sim_time = msg.stamp.step * self.cfg.clock.dt
        msg.pose.position.extend(HOME)
        msg.pose.quaternion.extend([1.0, 0.0, 0.0, 0.0])
        return msg

    def control(self):
        msg = job_pb2.JobControl(command=job_pb2.JobControl.START, job=self.node.name)
        msg.stamp.step = self.k
        return msg

    def fault(self):
        msg = robot_pb2.RobotFault(kind="reflex", detail="cartesian_reflex", errors=["cartesian_reflex_flag"],
                                   step=self.k)
        msg.stamp.step = self.k
        return msg

    def tick(self) -> job_pb2.JobTarget:
        self.k += 10
        self.bus.inject(self.bus.keys.controller_status, self.status(self.k).SerializeToString())
        target = self.targets.last
        assert target is not None and target.stamp.step == self.k, "the job stopped answering"
        assert np.all(np.isfinite(target.pose.position)) and len(target.pose.position) == 3
        assert abs(np.linalg.norm(target.pose.quaternion) - 1.0) < 1e-6
        for event in self.events.items:
            assert event.kind != job_pb2.JobEvent.FAILURE or event.reason, event
        return target


@pytest.fixture(scope="module", params=JOBS)
def job(request):
    job = Job(load_config(), request.param)
    job.tick()
    yield job
    job.bus.close()


KEYS = {"controller_status": (control_pb2.ControllerStatus, Job.status),
        "job_control": (job_pb2.JobControl, Job.control),
        "robot_fault": (robot_pb2.RobotFault, Job.fault)}


@pytest.mark.parametrize("name", list(KEYS))
@settings(max_examples=50, deadline=None)
@given(data=st.data())
def test_bad_samples_are_counted_and_the_job_answers_on(job, name, data):
    cls, valid = KEYS[name]
    key = getattr(job.bus.keys, name)
    inject_accounted(data, job.bus, key, cls, valid(job))
    job.node.running, job.node.robot_fault = True, None  # a STOP or a fault is no bad input: go on
    job.tick()

"""The bus layer over a real Zenoh router on loopback."""

import threading

from a3cqp.v1 import health_pb2, state_pb2
from services.common.bus import Bus, zenoh_config


def joint_state(step):
    msg = state_pb2.JointState(q=[0.0] * 7, dq=[0.0] * 7, tau_ext=[0.0] * 7)
    msg.stamp.step = step
    return msg


class Inbox:
    def __init__(self):
        self.items = []
        self.cond = threading.Condition()

    def __call__(self, msg, key):
        with self.cond:
            self.items.append((msg, key))
            self.cond.notify_all()

    def wait(self, n, timeout=10.0):
        with self.cond:
            assert self.cond.wait_for(lambda: len(self.items) >= n, timeout), self.items
        return self.items


def test_default_config_is_loopback_without_multicast(cfg):
    text = str(zenoh_config(cfg.bus))
    assert "127.0.0.1" in text and "0.0.0.0" not in text


def test_typed_publish_subscribe_and_rejections(cfg):
    with Bus("pub", cfg) as pub_bus, Bus("sub", cfg) as sub_bus:
        inbox = Inbox()
        errors = Inbox()
        key = sub_bus.keys.joints
        sub_bus.subscribe(key, state_pb2.JointState, inbox)

        def explode(msg, key):
            errors(msg, key)
            raise RuntimeError("boom")

        sub_bus.subscribe(sub_bus.keys.ft, state_pb2.JointState, explode)
        appeared = threading.Event()
        pub_bus.watch_alive(lambda name, up: name == "sub" and up and appeared.set())
        assert appeared.wait(10)
        publisher = pub_bus.publisher(key)
        # Publish until the first sample arrives (the subscription propagates asynchronously).
        while not inbox.items:
            publisher.put(joint_state(0))
            with inbox.cond:
                inbox.cond.wait(0.05)
        before = len(inbox.items)
        publisher.put_bytes(b"\xff\xfe garbage")
        bad = joint_state(1)
        bad.q[0] = float("nan")
        publisher.put(bad)
        publisher.put(joint_state(7))
        items = inbox.wait(before + 1)
        assert items[-1][0].stamp.step == 7 and items[-1][1] == key
        assert sub_bus.counters.get(f"rejected/{key}") == 2
        pub_bus.publisher(sub_bus.keys.ft).put(joint_state(3))
        errors.wait(1)
        # The callback's exception was counted and the subscriber keeps working.
        publisher.put(joint_state(8))
        inbox.wait(before + 2)
        assert sub_bus.counters.get(f"errors/{sub_bus.keys.ft}") == 1


def test_liveliness_comes_and_goes(cfg):
    with Bus("watcher", cfg) as watcher:
        events = []
        cond = threading.Condition()

        def on_change(name, up):
            with cond:
                events.append((name, up))
                cond.notify_all()

        watcher.watch_alive(on_change)
        other = Bus("transient", cfg)
        with cond:
            assert cond.wait_for(lambda: ("transient", True) in events, 10)
        assert "transient" in watcher.alive_services(timeout_s=5.0)
        other.close()
        with cond:
            assert cond.wait_for(lambda: ("transient", False) in events, 10)


def test_health_is_published_with_counters(cfg):
    fast = cfg.__class__(sections={**cfg.sections, "clock": cfg.clock.__class__(
        **{**cfg.clock.__dict__, "health_period_s": 0.1})}, source="test")
    with Bus("listener", fast) as listener, Bus("worker", fast) as worker:
        inbox = Inbox()
        listener.subscribe(listener.keys.health("worker"), health_pb2.Health, inbox)
        worker.counters.add("rejected/some/key", 4)
        worker.counters.add("late", 2)
        worker.loop.record(50e-6)
        backlog = [0]
        worker.level("backlog", lambda: backlog[0])
        backlog[0] = 17

        def has_counts():
            return any(m.rejected == 4 and m.late == 2 for m, _ in inbox.items)

        with inbox.cond:
            assert inbox.cond.wait_for(has_counts, 10)
        msg = next(m for m, _ in inbox.items if m.rejected == 4)
        assert msg.service == "worker" and msg.counters["rejected/some/key"] == 4
        assert msg.loop_p50_us > 0
        assert msg.levels["backlog"] == 17  # read when the message is made, not when registered
        assert msg.levels["memory/rss_mb"] > 10 and msg.levels["memory/py_blocks"] > 0


def test_wait_matched_holds_the_first_sample_until_a_subscriber_is_routed(cfg):
    """A publisher that starts after its subscriber waits for the route, then loses nothing."""
    with Bus("sub", cfg) as sub_bus:
        inbox = Inbox()
        sub_bus.subscribe(sub_bus.keys.joints, state_pb2.JointState, inbox)
        with Bus("pub", cfg) as pub_bus:
            assert not pub_bus.publisher(sub_bus.keys.ft).wait_matched(0.2)  # nobody subscribes
            publisher = pub_bus.publisher(sub_bus.keys.joints)
            assert publisher.wait_matched(10)
            publisher.put(joint_state(0))      # the very first sample, sent once
            assert inbox.wait(1)[0][0].stamp.step == 0


def test_inject_goes_through_the_subscribers_handlers(cfg):
    """inject() hands a payload to the same handler as a Zenoh sample: decoded, validated, counted,
    with the sample's own key for a key expression with wildcards."""
    with Bus("under-test", cfg, health=False, connect=[], listen=[]) as bus:
        exact, wild, raw = Inbox(), Inbox(), []
        bus.subscribe(bus.keys.joints, state_pb2.JointState, exact)
        bus.subscribe(f"{bus.keys.prefix}/state/*", state_pb2.JointState, wild)
        bus.subscribe_raw(f"{bus.keys.prefix}/**", lambda key, payload: raw.append((key, payload)))
        good = joint_state(3).SerializeToString()
        assert bus.inject(bus.keys.joints, good) == 3
        assert exact.items[0][0].stamp.step == 3 and exact.items[0][1] == bus.keys.joints
        assert wild.items[0][1] == bus.keys.joints and raw == [(bus.keys.joints, good)]
        bad = joint_state(4)
        bad.dq[2] = float("inf")
        assert bus.inject(bus.keys.joints, bad.SerializeToString()) == 3
        assert len(exact.items) == len(wild.items) == 1 and len(raw) == 2
        assert bus.counters.get(f"received/{bus.keys.joints}") == 2  # one per typed subscriber
        assert bus.counters.get(f"rejected/{bus.keys.joints}") == 2

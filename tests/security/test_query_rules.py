"""Queries as an attacker: no service serves queries, so none may declare a queryable or reply.
A probe-only ``server`` identity that may serve is the positive control: its reply arrives, the
operator's (or the sim's) never does, though the querier may ask and receive replies."""

from __future__ import annotations

import zenoh

PANDA = "a3cqp/panda"


def _replies(session: zenoh.Session, key: str) -> list[bytes]:
    replies = session.get(key, target=zenoh.QueryTarget.ALL,
                          consolidation=zenoh.ConsolidationMode.NONE, timeout=2.0)
    return [r.ok.payload.to_bytes() for r in replies if r.ok is not None]


def test_only_a_serving_identity_answers_queries(connect):
    key = f"{PANDA}/state/joints"
    attackers = {name: connect(name) for name in ("operator", "sim", "dashboard")}
    for name, session in attackers.items():
        session.declare_queryable(key, lambda q, n=name: q.reply(key, f"forged by {n}".encode()))
    server = connect("server", "test")
    server.declare_queryable(key, lambda q: q.reply(key, b"genuine"))
    querier = connect("querier", "test")
    # the genuine queryable is declared last: once it answers, the others' declarations
    # have been through the router too
    deadline_tries = 50
    for _ in range(deadline_tries):
        answers = _replies(querier, key)
        if b"genuine" in answers:
            break
    assert b"genuine" in answers, "positive control: the probe server never answered"
    assert answers == [b"genuine"], answers


def test_roles_cannot_query(connect):
    """A service identity asking the probe server gets no reply: no role may query."""
    key = f"{PANDA}/state/joints"
    server = connect("server", "test")
    server.declare_queryable(key, lambda q: q.reply(key, b"genuine"))
    querier = connect("querier", "test")
    for _ in range(50):
        if _replies(querier, key) == [b"genuine"]:
            break
    assert _replies(querier, key) == [b"genuine"], "positive control"
    for name in ("operator", "dashboard", "controller"):
        assert _replies(connect(name), key) == [], name

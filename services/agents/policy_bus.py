"""Policy parameters on the bus (``train/policy``): the trainer publishes, agents and workers load.

Torch-free: ``actor`` is a torch :class:`services.agents.policy.Actor` (trainer, workers) or a
:class:`services.agents.runtime_policy.RuntimeActor` (agents); both offer ``state_dict`` and
``with_records``.

The message carries the actor's tensors, its version, the law parameters it was trained with and
a SHA-256 over names, shapes and values, so that a receiver can refuse a corrupt, mismatched or
older policy before it ever acts.
"""

from __future__ import annotations

import hashlib
import struct

from a3cqp.v1 import train_pb2
from services.agents.law import LawParams
from services.agents.policy_format import PolicyError, check_law, records_of


def tensors_hash(tensors) -> str:
    h = hashlib.sha256()
    for t in tensors:
        h.update(t.name.encode())
        h.update(struct.pack(f"<{len(t.shape)}I", *t.shape))
        h.update(struct.pack(f"<{len(t.data)}f", *t.data))
    return h.hexdigest()


def to_message(actor, version: int, law: LawParams) -> train_pb2.PolicyParameters:
    msg = train_pb2.PolicyParameters(version=int(version))
    for record in records_of(actor.state_dict()):
        msg.tensors.add(name=record["name"], shape=record["shape"], data=record["values"])
    msg.sha256 = tensors_hash(msg.tensors)
    msg.law.update({k: float(v) for k, v in law.as_dict().items() if isinstance(v, (int, float))})
    return msg


def from_message(msg: train_pb2.PolicyParameters, current, expected_law: LawParams, strict: bool = True,
                 floor: int | None = None):
    """A new actor built like ``current`` with the message's parameters; PolicyError if refused.

    The version must be above ``floor`` (default: ``current``'s version)."""
    floor = getattr(current, "version", 0) if floor is None else int(floor)
    if msg.version <= floor:
        raise PolicyError(f"policy version {msg.version} is not newer than {floor}")
    if tensors_hash(msg.tensors) != msg.sha256:
        raise PolicyError("policy hash mismatch: corrupt parameters")
    try:
        law = LawParams.from_dict({**expected_law.as_dict(), **dict(msg.law)})
    except (KeyError, TypeError, ValueError) as exc:
        raise PolicyError(f"policy law parameters malformed: {exc}") from exc
    check_law(law, expected_law, strict)
    return current.with_records([{"name": t.name, "shape": list(t.shape), "values": list(t.data)}
                                 for t in msg.tensors], msg.version)

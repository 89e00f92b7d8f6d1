"""The policy checkpoint's format, without torch: header, hash, law check, parameter records, export.

Shared by the torch side (:mod:`services.agents.policy`: the trainer's ``.pt`` checkpoints) and the
agents' torch-free runtime (:mod:`services.agents.runtime_policy`), so that both accept and refuse
exactly the same files and messages.  A parameter set ("state") maps names to arrays: numpy arrays
or torch tensors alike (both convert with ``np.asarray``).

- The checkpoint: ``{"format", "format_version", "version", "obs_mode", "hidden", "critic_dim",
  "shared", "law", "actor", "critic", "sha256", "meta"}``; :func:`validate_contents` checks all of
  it but the module shapes (format, keys, finite values, hash, law parameters) and raises
  :class:`PolicyError` with a message that names what is wrong.
- The runtime export (``.npz``, written next to every ``.pt`` by ``save_checkpoint``): the same
  header as JSON and every tensor as a numpy array of its dtype, so the same sha256 covers it
  (:func:`write_export`, :func:`read_export`).
- :func:`records_of` / :func:`arrays_from_records` — parameters as plain ``{"name", "shape",
  "values"}`` records (for the bus), checked against the receiver's names and shapes.
"""

from __future__ import annotations

import hashlib
import json
import math
import zipfile
from pathlib import Path

import numpy as np

from services.agents.law import LawParams

FORMAT = "a3cqp-policy"
FORMAT_VERSION = 1
N_ACTIONS = 4
HEADER_KEYS = ("format", "format_version", "version", "obs_mode", "hidden", "critic_dim", "shared", "law")
OPTIONAL_HEADER_KEYS = ("kind",)  # absent: the trained actor; "modes": services.agents.mode_policy
REQUIRED = ("version", "obs_mode", "hidden", "critic_dim", "shared", "law", "actor", "critic", "sha256")
PARTS = ("actor", "critic")


class PolicyError(ValueError):
    """A checkpoint or parameter set is corrupt, malformed or does not match the law."""


def as_numpy(t) -> np.ndarray:
    """A numpy array (same dtype) of an array or a CPU torch tensor."""
    detach = getattr(t, "detach", None)
    return np.asarray(detach().cpu() if detach else t)


def as_float64(t) -> np.ndarray:
    return as_numpy(t).astype(np.float64)


def state_hash(actor_state: dict, critic_state: dict, header: dict) -> str:
    """sha256 over the header (JSON, sorted) and every tensor (name, shape, float64 bytes)."""
    h = hashlib.sha256(json.dumps(header, sort_keys=True).encode())
    for part in (actor_state, critic_state):
        for k in sorted(part):
            t = np.ascontiguousarray(as_float64(part[k]))
            h.update(k.encode())
            h.update(str(tuple(t.shape)).encode())
            h.update(t.tobytes())
    return h.hexdigest()


def check_law(ckpt_law: LawParams, expected: LawParams, strict: bool = True) -> None:
    """Raise :class:`PolicyError` when the checkpoint's law differs from the running one.

    ``strict``: same bounds, σ's and Δt (the axis kind it was trained for); otherwise only the
    normalized law must agree (σ_w, Δt and the f_d sweep time), as for the rotational axes.
    """
    if strict:
        bad = ckpt_law.mismatch(expected, ("e_max", "f_env_max", "f_ope_max", "fd_max",
                                           "sigma_w", "sigma_f", "dt"))
        if bad:
            raise PolicyError("checkpoint law parameters differ from the config: " + ", ".join(
                f"{k}={getattr(ckpt_law, k)} (config {getattr(expected, k)})" for k in bad))
    elif not ckpt_law.scaled_like(expected):
        raise PolicyError("checkpoint law (σ_w, Δt, σ_f/f̄_d) does not match the config's")


def build_checkpoint(actor_state: dict, critic_state: dict, law: LawParams, *, version: int, obs_mode: str,
                     hidden, critic_dim, shared: bool, meta: dict | None = None, **extra) -> dict:
    """A checkpoint dict: the header (``extra``: :data:`OPTIONAL_HEADER_KEYS`), the states, their hash."""
    header = {"format": FORMAT, "format_version": FORMAT_VERSION, "version": int(version),
              "obs_mode": obs_mode, "hidden": list(hidden), "critic_dim": critic_dim,
              "shared": bool(shared), "law": law.as_dict(), **extra}
    return {**header, "actor": actor_state, "critic": critic_state,
            "sha256": state_hash(actor_state, critic_state, header), "meta": dict(meta or {})}


def header_of(ckpt: dict) -> dict:
    return {**{k: ckpt[k] for k in HEADER_KEYS}, **{k: ckpt[k] for k in OPTIONAL_HEADER_KEYS if k in ckpt}}


def validate_contents(ckpt, expected_law: LawParams | None = None, strict: bool = True) -> LawParams:
    """Check a checkpoint dict (everything but the module shapes); returns its law parameters."""
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise PolicyError("not an a3cqp policy checkpoint (missing or wrong 'format')")
    if ckpt.get("format_version") != FORMAT_VERSION:
        raise PolicyError(f"checkpoint format_version {ckpt.get('format_version')!r}, "
                          f"this code reads {FORMAT_VERSION}")
    for key in REQUIRED:
        if key not in ckpt:
            raise PolicyError(f"checkpoint lacks {key!r}")
    for part in PARTS:
        for name, t in ckpt[part].items():
            if not hasattr(t, "shape"):
                raise PolicyError(f"checkpoint {part}.{name} is not a tensor")
            if not np.isfinite(as_float64(t)).all():
                raise PolicyError(f"checkpoint {part}.{name} has non-finite values")
    if state_hash(ckpt["actor"], ckpt["critic"], header_of(ckpt)) != ckpt["sha256"]:
        raise PolicyError("checkpoint hash mismatch: the file is corrupt or was edited")
    try:
        law_p = LawParams.from_dict(ckpt["law"])
    except (KeyError, TypeError, ValueError) as exc:
        raise PolicyError(f"checkpoint law parameters malformed: {exc}") from exc
    if expected_law is not None:
        check_law(law_p, expected_law, strict)
    return law_p


def check_shapes(own: dict, state: dict, what: str) -> None:
    """``state`` has exactly ``own``'s names and shapes (``own``: name → shape)."""
    if set(own) != set(state):
        raise PolicyError(f"checkpoint {what} parameters {sorted(state)} != expected {sorted(own)}")
    for k, shape in own.items():
        if tuple(state[k].shape) != tuple(shape):
            raise PolicyError(f"checkpoint {what}.{k} has shape {tuple(state[k].shape)}, "
                              f"expected {tuple(shape)}")


def write_export(path, ckpt: dict) -> Path:
    """The runtime export of ``ckpt`` (``.npz``: header JSON + the arrays, same sha256)."""
    path = Path(path)
    header = {**header_of(ckpt), "sha256": ckpt["sha256"], "meta": ckpt.get("meta", {})}
    arrays = {f"{part}/{k}": as_numpy(v) for part in PARTS for k, v in ckpt[part].items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as fh:
        np.savez(fh, header=np.array(json.dumps(header, sort_keys=True, default=str)), **arrays)
    return path


def read_export(path) -> dict:
    """A checkpoint dict from a runtime export (numpy arrays; validate with :func:`validate_contents`)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            header = json.loads(str(data["header"][()]))
            if not isinstance(header, dict):
                raise ValueError("the header is not a JSON object")
            ckpt = {**header, "actor": {}, "critic": {}}
            for key in data.files:
                part, _, name = key.partition("/")
                if part in PARTS:
                    ckpt[part][name] = data[key]
    except FileNotFoundError:
        raise
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as exc:
        raise PolicyError(f"cannot read policy export {path}: {exc}") from exc
    return ckpt


def records_of(state: dict) -> list[dict]:
    """Parameters as ``[{"name", "shape", "values"}]`` (plain Python, no bytes)."""
    return [{"name": k, "shape": list(v.shape), "values": [float(x) for x in as_float64(v).ravel()]}
            for k, v in state.items()]


def arrays_from_records(records: list[dict], own: dict) -> dict[str, np.ndarray]:
    """Records of :func:`records_of` as float64 arrays, checked against ``own`` (name → shape)."""
    try:
        state = {r["name"]: (tuple(r["shape"]), r["values"]) for r in records}
    except (KeyError, TypeError) as exc:
        raise PolicyError(f"malformed parameter records: {exc}") from exc
    if set(state) != set(own):
        raise PolicyError(f"parameter names {sorted(state)} != expected {sorted(own)}")
    out = {}
    for k, (shape, values) in state.items():
        if shape != tuple(own[k]) or len(values) != math.prod(shape):
            raise PolicyError(f"parameter {k}: shape {shape} / {len(values)} values, "
                              f"expected {tuple(own[k])}")
        a = np.asarray(values, dtype=np.float64).reshape(shape)
        if not np.isfinite(a).all():
            raise PolicyError(f"parameter {k} has non-finite values")
        out[k] = a
    return out

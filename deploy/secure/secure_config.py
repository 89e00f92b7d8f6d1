"""The secured profile's router configuration: Zenoh user/password authentication and ACL.

Run ``python deploy/secure/secure_config.py --out runs/secure`` (or call :func:`write_secure_config`
from a test) to write, with fresh random passwords:

- ``credentials.txt``: the router's ``usrpwd`` dictionary (``user:password`` per line);
- ``access.json``: the extra router config for ``a3cqp router --access`` (``transport.auth.usrpwd``
  with ``dictionary_file`` and ``access_control``);
- ``secure.env``: ``VAR=value`` lines for ``a3cqp up -f deploy/compose.secure.yaml --set ...``
  (one ``A3CQP_PASSWORD_<ROLE>`` per role).

No secret is committed: every file is generated. The ACL:

- ``default_permission: deny``; every subject lists explicit ``usernames`` (a subject without
  attributes matches every session and voids the per-user policies, so there is none here);
- every user may declare subscribers, queryables, queries, replies and liveliness tokens /
  subscribers / queries anywhere, and receive (egress) every ``put``;
- ingress ``put`` is allowed per role only: the controller ``cmd/torque``, ``agent/obs``,
  ``controller/status``; the agents ``agent/*/out`` and ``train/rollouts/**``; the sim ``state/**``
  and ``truth/**``; the job ``job/target``, ``job/event``, ``job/control``, ``sim/control``; the
  operator ``operator/wrench``; the dashboard ``operator/wrench``, ``job/control``, ``sim/control``;
  the recorder nothing (replay runs on an unsecured bus); each role its own ``health/<service>``.
"""

from __future__ import annotations

import argparse
import json
import secrets
from pathlib import Path

AXES = ("x", "y", "z", "rx", "ry", "rz")
ROBOT = "*"  # one chunk: any robot name

# role -> (services whose health it may publish, key suffixes it may put under a3cqp/<robot>/)
ROLES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "sim": (("sim",), ("state/**", "truth/**")),
    "controller": (("controller",), ("cmd/torque", "agent/obs", "controller/status")),
    "agents": (tuple(f"agent-{a}" for a in AXES), ("agent/*/out", "train/rollouts/**")),
    "job": (("job",), ("job/target", "job/event", "job/control", "sim/control")),
    "operator": (("operator",), ("operator/wrench",)),
    "dashboard": (("dashboard",), ("operator/wrench", "job/control", "sim/control")),
    "recorder": (("recorder",), ()),
    # the launcher, `a3cqp alive` health checks and test probes: watch, never publish
    "monitor": ((), ()),
}

NON_PUT_MESSAGES = ["declare_subscriber", "declare_queryable", "query", "reply",
                    "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]


def username(role: str) -> str:
    return f"a3cqp-{role}"


def access_control(robot: str = ROBOT) -> dict:
    """The ``access_control`` section for the router."""
    prefix = f"a3cqp/{robot}"
    everyone = [username(r) for r in ROLES]
    rules = [
        {"id": "observe", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": NON_PUT_MESSAGES, "key_exprs": ["**"]},
        {"id": "receive", "permission": "allow", "flows": ["egress"], "messages": ["put"],
         "key_exprs": ["**"]},
    ]
    subjects = [{"id": "everyone", "usernames": everyone}]
    policies = [{"id": "everyone", "rules": ["observe", "receive"], "subjects": ["everyone"]}]
    for role, (services, suffixes) in ROLES.items():
        keys = [f"{prefix}/{s}" for s in suffixes] + [f"{prefix}/health/{s}" for s in services]
        subjects.append({"id": f"role-{role}", "usernames": [username(role)]})
        if not keys:
            continue
        rules.append({"id": f"publish-{role}", "permission": "allow", "flows": ["ingress"],
                      "messages": ["put"], "key_exprs": keys})
        policies.append({"id": f"publish-{role}", "rules": [f"publish-{role}"],
                         "subjects": [f"role-{role}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def router_config(dictionary_file: Path, robot: str = ROBOT) -> dict:
    """The extra config for ``a3cqp router --access`` (merged at the top level)."""
    return {"transport": {"auth": {"usrpwd": {"dictionary_file": str(dictionary_file)}}},
            "access_control": access_control(robot)}


def write_secure_config(out: Path, passwords: dict[str, str] | None = None,
                        robot: str = ROBOT) -> dict[str, tuple[str, str]]:
    """Write credentials.txt, access.json and secure.env in ``out``; returns role -> (user, password)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    passwords = dict(passwords or {})
    creds = {role: (username(role), passwords.get(role) or secrets.token_urlsafe(18)) for role in ROLES}
    dictionary = out / "credentials.txt"
    dictionary.write_text("".join(f"{user}:{pw}\n" for user, pw in creds.values()))
    dictionary.chmod(0o600)
    (out / "access.json").write_text(json.dumps(router_config(dictionary.resolve(), robot), indent=2))
    env = out / "secure.env"
    env.write_text(f"SECURE_DIR={out.resolve()}\n"
                   + "".join(f"A3CQP_PASSWORD_{role.upper()}={pw}\n" for role, (_, pw) in creds.items()))
    env.chmod(0o600)
    return creds


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("runs/secure"))
    parser.add_argument("--robot", default=ROBOT, help="robot name in the ACL keys (default: any)")
    args = parser.parse_args(argv)
    creds = write_secure_config(args.out, robot=args.robot)
    print(f"wrote {args.out}/credentials.txt, access.json, secure.env for {len(creds)} roles")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

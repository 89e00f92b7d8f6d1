"""The router's Zenoh ``access_control`` section, from the table of :mod:`.identities`.

``default_permission`` is deny, so whatever no rule allows is dropped by the router: a put on a
key the sender may not publish, a subscriber on keys it may not read (and every put it may not
receive), a liveliness token under another service's name, any queryable, reply or delete.
Each identity is a subject of its own, bound to its certificate's common name (mutual TLS) or to
its user name (user/password): never a subject without attributes, which would match everyone.

Per identity, the rules allow:

- ingress ``put`` on the keys it publishes (its own ``health/<name>`` included);
- ingress ``declare_subscriber`` on the keys it subscribes to, egress ``put`` on those it receives;
- ingress ``liveliness_token`` on its own ``alive/<name>``;
- ingress ``declare_liveliness_subscriber`` and ``liveliness_query`` on the services it watches,
  egress ``liveliness_token`` on the same (the tokens it is shown);
- egress ``declare_subscriber`` on its robot's keys: which key expressions have subscribers (no
  data), so that a publisher knows where its samples are wanted.
"""

from __future__ import annotations

from services.security.identities import Identity


def _rule(rule_id: str, flow: str, messages: list[str], keys: list[str]) -> dict:
    return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages,
            "key_exprs": keys}


def identity_rules(ident: Identity) -> list[dict]:
    rid = ident.name
    watch = ident.watch_keys()
    rules = [
        _rule(f"{rid}/publish", "ingress", ["put"], ident.publish_keys()),
        _rule(f"{rid}/subscribe", "ingress", ["declare_subscriber"], ident.keys(ident.rights.subscribe)),
        _rule(f"{rid}/receive", "egress", ["put"], ident.keys(ident.rights.received)),
        _rule(f"{rid}/token", "ingress", ["liveliness_token"], ident.token_keys()),
        _rule(f"{rid}/watch", "ingress", ["declare_liveliness_subscriber", "liveliness_query"], watch),
        _rule(f"{rid}/shown", "egress", ["liveliness_token"], watch),
        _rule(f"{rid}/routes", "egress", ["declare_subscriber"], [f"{ident.prefix}/**"]),
    ]
    return [r for r in rules if r["key_exprs"]]  # Zenoh rejects a rule without keys


def access_control(idents: list[Identity], auth: str) -> dict:
    """``auth``: ``tls`` (subjects by certificate common name) or ``password`` (by user name)."""
    attribute = {"tls": "cert_common_names", "password": "usernames"}[auth]
    rules, subjects, policies = [], [], []
    for ident in idents:
        own = identity_rules(ident)
        rules += own
        subjects.append({"id": ident.name, attribute: [ident.name]})
        policies.append({"id": ident.name, "rules": [r["id"] for r in own], "subjects": [ident.name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}

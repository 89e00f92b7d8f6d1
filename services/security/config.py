"""Configuration of the secured profile (section ``security`` of ``a3cqp.yaml``): what
``a3cqp secure init`` generates by default."""

from __future__ import annotations

from services.common.config import param, section


@section("security")
class SecurityConfig:
    dir: str = param("runs/secure", doc="where `a3cqp secure init` writes the CA, the identities and "
                                        "the router's access control (a 0700 folder; never committed)")
    auth: str = param("tls", choices=("tls", "password"),
                      doc="tls: mutual TLS, one certificate per process, rules on its common name; "
                          "password: Zenoh user/password over plain TCP (the fallback where TLS cannot "
                          "be used: nothing is encrypted), rules on the user name")
    robots: list[str] = param(["panda"], length=None,
                              doc="robot names to make identities for (each its own, rights on its "
                                  "own a3cqp/<robot>/ keys only)")
    router_hosts: list[str] = param(["localhost", "127.0.0.1", "::1"], length=None,
                                    doc="names and addresses in the router's certificate: the clients "
                                        "check the one they connect to (add the robot PC's address "
                                        "for a stack across hosts)")
    cert_days: int = param(365, 1, 3650, doc="validity of the CA and of every certificate [days]")

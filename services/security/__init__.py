"""The secured profile: one identity per process, a project CA, the router's access control.

- :mod:`.identities`: who exists (one identity per service, per agent axis, per robot) and what
  each may publish, read, announce and watch: the one table of rights;
- :mod:`.acl`: that table as the router's Zenoh ``access_control`` section;
- :mod:`.pki`: the project CA and one certificate per identity (mutual TLS);
- :mod:`.files`: secret files and folders created with their final permissions;
- :mod:`.setup`: ``a3cqp secure init`` writes all of it;
- :mod:`.client`: what a process reads of its own identity to open its Zenoh session.
"""

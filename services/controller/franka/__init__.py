"""The controller on a real arm: libfranka's 1 kHz loop in a process of its own, the bus side beside it."""

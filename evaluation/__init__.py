"""Evaluation campaigns (``a3cqp eval``): whole stacks per lane, seeded trials, tables and figures.

Above the services: it starts stacks with the launcher and reads the jobs', the simulator's and the
controller's outputs over the bus."""

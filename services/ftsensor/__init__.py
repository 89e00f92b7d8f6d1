"""``a3cqp ftsensor``: an ATI Net F/T force/torque sensor (RDT over UDP, through pynetft) on the bus."""

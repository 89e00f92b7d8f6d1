# The one configuration file of a3cqp. Every value is validated on load (range, type);
# the justification of each parameter is in the `doc` of its field in the section's module:
#   bus, clock      -> services/common/settings.py
#   sim             -> services/sim/config.py
#   controller      -> services/controller/config.py
#   agents          -> services/agents/config.py
#   training        -> training/config.py
# A section or field left out takes its default.
bus:
  robot: panda
  mode: peer
  multicast_scouting: false

clock:
  mode: lockstep
  dt: 0.001
  agent_decimation: 10

# The operator pulls the tool (the peg) 8 cm straight up, then lets go.
name: disengage
segments:
  - {kind: spring, start_s: 4.0, duration_s: 1.5, offset: [0.0, 0.0, 0.08], stiffness: 800.0, max_force: 30.0}
